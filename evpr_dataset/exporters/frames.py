"""APS frames as PNG files with the times E2VID and the RPG Event-Camera Dataset index.

``frame_%010d.png`` (lossless, 16-bit unless asked for 8), ``timestamps.txt`` (one time
per line, seconds) and ``images.txt`` (``t file``), so that the folder plus an
``events.txt`` imports back with ``import text``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.color_filter import MONO, ColorFilter, encoding_pattern
from evpr_dataset.color_filter import demosaic as demosaic_image
from evpr_dataset.exporters._common import (
    ExporterError,
    ExportReport,
    frames_in_order,
    left_out,
    resolve_origin,
    seconds,
    staged_output,
)
from evpr_dataset.progress import Progress
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import Frame


def _png(frame: Frame, eight_bit: bool, mosaic: ColorFilter | None = None) -> npt.NDArray[Any]:
    """Return the PNG's pixels; ``mosaic``: demosaic raw mosaics (grey ones: this layout)."""
    import cv2

    img = np.asarray(frame.image)
    if mosaic is not None:
        pattern = encoding_pattern(frame.encoding)
        if pattern is None and frame.encoding in ("mono8", "mono16") and mosaic.is_color:
            pattern = mosaic.bayer_pattern()
        if pattern is not None:
            img = cv2.cvtColor(demosaic_image(img, pattern), cv2.COLOR_RGB2BGR)
    elif frame.encoding == "rgb8":
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)  # PNG writers take OpenCV's BGR
    if eight_bit and img.dtype != np.uint8:
        img = (img >> 8).astype(np.uint8)
    return img


def export_frames(
    recording: str | os.PathLike[str], target: str | os.PathLike[str], *,
    eight_bit: bool = False, time_origin: str = "unix", overwrite: bool = False,
    show_progress: bool = False, demosaic: bool = False,
) -> ExportReport:
    """Write every APS frame as ``target/frame_%010d.png`` with ``timestamps.txt``.

    ``timestamps.txt`` has one time per line (seconds, 6 decimals), the frame's ``t``;
    ``images.txt`` repeats it as ``t frame_%010d.png`` (the RPG Event-Camera Dataset's
    index, which ``import text`` reads back).  PNGs are lossless: 16-bit frames become
    16-bit PNGs unless ``eight_bit`` (top byte); colour frames are written in colour.
    With ``demosaic``, raw colour mosaics (``bayer_*`` frames, or ``mono*`` frames of a
    recording whose metadata names a colour filter layout) are demosaiced by OpenCV
    (:func:`evpr_dataset.color_filter.demosaic`) and written in colour too.
    """
    import cv2

    src, dst = Path(recording), Path(target)
    with RecordingReader(src) as reader:
        # An unfinished recording has no message counts: count while writing instead.
        total = reader.summary().frames if reader.complete else None
        if not reader.has("image") or total == 0:
            raise ExporterError(f"{src} holds no APS frames; there is nothing to export")
        origin = resolve_origin(reader, time_origin) if reader.has("events") else 0
        kept_out = left_out(reader, ("/dvs/image_raw",))
        mosaic = (reader.color_filter or MONO) if demosaic else None
        n = 0
        with staged_output(dst, overwrite=overwrite) as folder:
            folder.mkdir()
            with open(folder / "timestamps.txt", "w", encoding="ascii") as stamps, open(
                folder / "images.txt", "w", encoding="ascii"
            ) as index, Progress(f"export {dst.name}", total=total, unit="frame",
                                 unit_scale=True, enabled=show_progress) as bar:
                for frame in frames_in_order(reader):
                    name = f"frame_{n:010d}.png"
                    if not cv2.imwrite(str(folder / name), _png(frame, eight_bit, mosaic)):
                        raise ExporterError(f"cannot write {dst / name}")
                    t = seconds(frame.t_us, origin)
                    stamps.write(t + "\n")
                    index.write(f"{t} {name}\n")
                    n += 1
                    bar.update()
            if n == 0:
                raise ExporterError(f"{src} holds no APS frames; there is nothing to export")
    return ExportReport(str(src), str(dst), "frames", frames=n, files=n + 2,
                        time_unit="s", notes=("frame t = the recording's frame time",
                                              *kept_out))
