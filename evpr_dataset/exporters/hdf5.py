"""The HDF5 layout of events_contrast_maximization and event_cnn_minimal.

``events/xs, ys`` int16, ``ts`` float64 seconds, ``ps`` bool; ``images/image%09d`` with
attributes ``timestamp`` and ``event_idx``.  Float64 holds Unix seconds to better than
0.25 µs, so reading the times back and rounding to the µs gives the recording's times.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import numpy.typing as npt

from evpr_dataset.exporters._common import (
    BATCH_US,
    ExporterError,
    ExportReport,
    frames_in_order,
    left_out,
    open_reader,
    origin_name,
    resolve_origin,
    staged_output,
)
from evpr_dataset.progress import Progress
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import Frame


def _eight_bit(frame: Frame) -> npt.NDArray[np.uint8]:
    img = np.asarray(frame.image)
    if img.dtype == np.uint8:
        return img
    # mono16 holds the ADC value in the high bits (libcaer's shift), so the top byte is it.
    return (img >> 8).astype(np.uint8)


def export_h5(
    recording: str | os.PathLike[str], target: str | os.PathLike[str], *,
    image_depth: str = "8", time_origin: str = "unix", overwrite: bool = False,
    show_progress: bool = False,
) -> ExportReport:
    """Write the HDF5 layout of events_contrast_maximization / event_cnn_minimal.

    ``events/xs``, ``events/ys`` (int16), ``events/ts`` (float64 seconds), ``events/ps``
    (bool, True = ON); ``images/image%09d`` with attributes ``timestamp`` (s),
    ``event_idx`` (index of the last event before the frame, as their packager sets it),
    ``size``, plus ``exposure_start``/``exposure_end`` (s) and ``encoding``; root attributes
    ``num_events, num_pos, num_neg, duration, t0, tk, num_imgs, num_flow``,
    ``sensor_resolution`` (``[height, width]``) and ``ts_unit = "s"``.

    ``image_depth="8"`` stores 8-bit images as that layout expects (16-bit frames keep
    their top byte); ``"native"`` keeps the recording's pixel type.
    """
    if image_depth not in ("8", "native"):
        raise ExporterError(f"image_depth={image_depth!r} is unknown; use '8' or 'native'")
    src, dst = Path(recording), Path(target)
    with open_reader(src) as reader, RecordingReader(src) as frame_reader:
        origin = resolve_origin(reader, time_origin)
        total = reader.count_events()
        width, height = reader.sensor_size
        # exposure bounds travel as image attributes
        kept_out = left_out(reader, ("/dvs/events", "/dvs/image_raw", "/dvs/exposure"))
        n = n_pos = 0
        n_frames = 0
        first_t: int | None = None
        last_t: int | None = None
        with staged_output(dst, overwrite=overwrite) as path, h5py.File(path, "w") as h5:
            chunk = (1 << 18,)
            ds = {
                name: h5.create_dataset(f"events/{name}", (0,), maxshape=(None,), dtype=dt,
                                        chunks=chunk)
                for name, dt in (("xs", np.int16), ("ys", np.int16), ("ts", np.float64),
                                 ("ps", np.bool_))
            }
            images: h5py.Group | None = None
            frames = frames_in_order(frame_reader)
            pending = next(frames, None)

            def put_frame(frame: Frame, event_idx: int) -> None:
                nonlocal images, n_frames
                if images is None:
                    images = h5.create_group("images")
                img = _eight_bit(frame) if image_depth == "8" else np.asarray(frame.image)
                dset = images.create_dataset(f"image{n_frames:09d}", data=img)
                dset.attrs["size"] = img.shape
                dset.attrs["timestamp"] = (frame.t_us - origin) / 1e6
                dset.attrs["exposure_start"] = (frame.exposure_start_us - origin) / 1e6
                dset.attrs["exposure_end"] = (frame.exposure_end_us - origin) / 1e6
                dset.attrs["event_idx"] = max(0, event_idx - 1)
                dset.attrs["encoding"] = frame.encoding if image_depth == "native" else (
                    "mono8" if img.ndim == 2 else frame.encoding)
                n_frames += 1

            with Progress(f"export {dst.name}", total=total, unit="ev", unit_scale=True,
                          enabled=show_progress) as bar:
                for batch in reader.iter_events(batch_us=BATCH_US):
                    t = batch["t"]
                    while pending is not None and pending.t_us <= int(t[-1]):
                        put_frame(pending, n + int(np.searchsorted(t, pending.t_us)))
                        pending = next(frames, None)
                    lo, hi = n, n + batch.size
                    for name in ds.values():
                        name.resize((hi,))
                    ds["xs"][lo:hi] = batch["x"]
                    ds["ys"][lo:hi] = batch["y"]
                    ds["ts"][lo:hi] = (t - origin) / 1e6
                    ds["ps"][lo:hi] = batch["p"].astype(bool)
                    n_pos += int(np.count_nonzero(batch["p"]))
                    first_t = int(t[0]) if first_t is None else first_t
                    last_t = int(t[-1])
                    n = hi
                    bar.update(batch.size)
            while pending is not None:
                put_frame(pending, n)
                pending = next(frames, None)
            t0 = 0.0 if first_t is None else (first_t - origin) / 1e6
            tk = 0.0 if last_t is None else (last_t - origin) / 1e6
            h5.attrs.update({
                "num_events": n, "num_pos": n_pos, "num_neg": n - n_pos, "t0": t0, "tk": tk,
                "duration": tk - t0, "num_imgs": n_frames, "num_flow": 0,
                "sensor_resolution": np.array([height, width]), "ts_unit": "s",
                "time_origin_us": origin, "source": src.name,
            })
            if images is not None:
                images.attrs["num_images"] = n_frames
    return ExportReport(str(src), str(dst), "h5", events=n, frames=n_frames, time_unit="s",
                        notes=(f"ts = seconds since {origin_name(origin)}", *kept_out))
