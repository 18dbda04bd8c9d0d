"""Exporters: a recording into the formats other event-camera tools read.

Each keeps every event of the recording and states its time unit:

==============  ===========================================================  ==============
exporter        layout                                                       time
==============  ===========================================================  ==============
``e2vid``       rpg_e2vid text (or a zip holding it): ``W H``, then          s, 6 decimals
                ``t x y p`` per line
``h5``          ``events/xs, ys`` int16, ``ts`` float64, ``ps`` bool;        s (float64)
                ``images/image%09d`` with attrs ``timestamp``, ``event_idx``
``frames``      ``frame_%010d.png``, ``timestamps.txt`` (one time per line),  s, 6 decimals
                ``images.txt`` (``t file``, the RPG dataset's index)
``ros2``        rosbag2 folder: ``<name>_0.mcap`` + ``metadata.yaml``          ns (ROS time)
==============  ===========================================================  ==============

Only ``ros2`` keeps every channel (it copies the recording).  The others hold what their
layout has room for: ``e2vid`` the events, ``h5`` events and frames, ``frames`` the
frames; what else the recording holds (IMU, special events, GNSS fixes, vehicle signals,
camera calibration, exposure bounds ...) is named in the report's notes.

Times are Unix seconds by default (what ROS-based tools wrote: rpg_e2vid used the bag's
ROS time); ``time_origin="first"`` counts from the first event instead.  Float64 holds
Unix seconds to better than 0.25 µs, so reading any of these back and rounding to the
microsecond gives the recording's times exactly.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import h5py
import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvprError, OutputExistsError
from evpr_dataset.importers.common import (
    ExportReport,
    ImporterError,
    ImportOutputExistsError,
    progress,
    staged_output,
)
from evpr_dataset.importers.text import format_event_lines
from evpr_dataset.recording import RecordingReader, export_ros2_bag
from evpr_dataset.samples import Frame

BATCH_US = 200_000
TIME_ORIGINS = ("unix", "first")


def _open_reader(recording: Path) -> RecordingReader:
    reader = RecordingReader(recording)
    if not reader.has("events"):
        reader.close()
        raise ImporterError(f"{recording} has no events channel; there is nothing to export")
    return reader


def _origin(reader: RecordingReader, time_origin: str) -> int:
    if time_origin not in TIME_ORIGINS:
        raise ImporterError(
            f"time_origin={time_origin!r} is unknown; use 'unix' (seconds since 1970-01-01 "
            "UTC) or 'first' (seconds since the first event)"
        )
    if time_origin == "unix":
        return 0
    for batch in reader.iter_events(batch_us=1):
        return int(batch["t"][0])
    return 0


def _left_out(reader: RecordingReader, kept: tuple[str, ...]) -> tuple[str, ...]:
    """Name the recording's channels an export does not carry, with their counts."""
    if not reader.complete:  # an unfinished recording has no message counts
        return ()
    summary = reader.summary()
    rest = [f"{topic} ({int(info['messages']):,})" for topic, info in summary.channels.items()
            if topic not in kept and int(info["messages"])]
    if not rest:
        return ()
    return ("not in this format (export ros2 keeps them): " + ", ".join(rest),)


def _seconds(t_us: int, origin_us: int) -> str:
    sec, us = divmod(t_us - origin_us, 1_000_000)
    return f"{sec}.{us:06d}"


def export_e2vid(
    recording: str | os.PathLike[str], target: str | os.PathLike[str], *,
    time_origin: str = "unix", overwrite: bool = False, show_progress: bool = False,
) -> ExportReport:
    """Write the events as an E2VID text file, or a zip holding one (``target`` ``.zip``).

    The first line is ``width height``; each further line ``t x y p`` with ``t`` in
    seconds (6 decimals, from ``time_origin``), ``p`` 1 = ON, 0 = OFF.
    """
    src, dst = Path(recording), Path(target)
    with _open_reader(src) as reader:
        origin = _origin(reader, time_origin)
        total = reader.count_events()
        width, height = reader.sensor_size
        left_out = _left_out(reader, ("/dvs/events",))
        n = 0
        with staged_output(dst, overwrite=overwrite) as path, _text_sink(path, dst) as sink:
            sink.write(f"{width} {height}\n".encode())
            with progress(total, f"export {dst.name}", "ev", enabled=show_progress) as bar:
                for batch in reader.iter_events(batch_us=BATCH_US):
                    sink.write(format_event_lines(batch, time_origin_us=origin))
                    n += batch.size
                    bar.update(batch.size)
    kind = "e2vid-zip" if _is_zip(dst) else "e2vid-text"
    return ExportReport(str(src), str(dst), kind, events=n, time_unit="s",
                        notes=(f"t = seconds since {_origin_name(origin)}", *left_out))


def _is_zip(path: Path) -> bool:
    return path.suffix.lower() == ".zip"


class _text_sink:  # noqa: N801 - used as a context manager like open()
    """A binary sink: a plain file, or one deflated text member of a zip archive."""

    def __init__(self, path: Path, named: Path) -> None:
        self._zip: zipfile.ZipFile | None = None
        if _is_zip(named):
            self._zip = zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED,
                                        compresslevel=6)
            self._fh: IO[bytes] = self._zip.open(named.stem + ".txt", "w", force_zip64=True)
        else:
            self._fh = open(path, "wb")  # noqa: SIM115 - closed in __exit__

    def __enter__(self) -> IO[bytes]:
        return self._fh

    def __exit__(self, *exc: object) -> None:
        self._fh.close()
        if self._zip is not None:
            self._zip.close()


def _eight_bit(frame: Frame) -> npt.NDArray[np.uint8]:
    img = np.asarray(frame.image)
    if img.dtype == np.uint8:
        return img
    # mono16 holds the ADC value in the high bits (libcaer's shift), so the top byte is it.
    return (img >> 8).astype(np.uint8)


def _frames_in_order(reader: RecordingReader) -> Iterator[Frame]:
    last: int | None = None
    for frame in reader.iter_frames():
        if last is not None and frame.t_us < last:
            raise ImporterError(
                f"{reader.path}: frame {frame.index} at t={frame.t_us} µs comes after one at "
                f"t={last} µs; the recording's frames are out of order"
            )
        last = frame.t_us
        yield frame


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
        raise ImporterError(f"image_depth={image_depth!r} is unknown; use '8' or 'native'")
    src, dst = Path(recording), Path(target)
    with _open_reader(src) as reader, RecordingReader(src) as frame_reader:
        origin = _origin(reader, time_origin)
        total = reader.count_events()
        width, height = reader.sensor_size
        # exposure bounds travel as image attributes
        left_out = _left_out(reader, ("/dvs/events", "/dvs/image_raw", "/dvs/exposure"))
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
            frames = _frames_in_order(frame_reader)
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

            with progress(total, f"export {dst.name}", "ev", enabled=show_progress) as bar:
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
                        notes=(f"ts = seconds since {_origin_name(origin)}", *left_out))


def _origin_name(origin_us: int) -> str:
    return "the Unix epoch" if origin_us == 0 else f"the first event ({origin_us} µs)"


def _png(frame: Frame, eight_bit: bool) -> npt.NDArray[Any]:
    import cv2

    img = np.asarray(frame.image)
    if frame.encoding == "rgb8":
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)  # PNG writers take OpenCV's BGR
    if eight_bit and img.dtype != np.uint8:
        img = (img >> 8).astype(np.uint8)
    return img


def export_frames(
    recording: str | os.PathLike[str], target: str | os.PathLike[str], *,
    eight_bit: bool = False, time_origin: str = "unix", overwrite: bool = False,
    show_progress: bool = False,
) -> ExportReport:
    """Write every APS frame as ``target/frame_%010d.png`` with ``timestamps.txt``.

    ``timestamps.txt`` has one time per line (seconds, 6 decimals), the frame's ``t``;
    ``images.txt`` repeats it as ``t frame_%010d.png`` (the RPG Event-Camera Dataset's
    index, which ``import text`` reads back).  PNGs are lossless: 16-bit frames become
    16-bit PNGs unless ``eight_bit`` (top byte); colour frames are written in colour.
    """
    import cv2

    src, dst = Path(recording), Path(target)
    with RecordingReader(src) as reader:
        # An unfinished recording has no message counts: count while writing instead.
        total = reader.summary().frames if reader.complete else None
        if not reader.has("image") or total == 0:
            raise ImporterError(f"{src} holds no APS frames; there is nothing to export")
        origin = _origin(reader, time_origin) if reader.has("events") else 0
        left_out = _left_out(reader, ("/dvs/image_raw",))
        n = 0
        with staged_output(dst, overwrite=overwrite) as folder:
            folder.mkdir()
            with open(folder / "timestamps.txt", "w", encoding="ascii") as stamps, open(
                folder / "images.txt", "w", encoding="ascii"
            ) as index, progress(total, f"export {dst.name}", "frame",
                                 enabled=show_progress) as bar:
                for frame in _frames_in_order(reader):
                    name = f"frame_{n:010d}.png"
                    if not cv2.imwrite(str(folder / name), _png(frame, eight_bit)):
                        raise ImporterError(f"cannot write {dst / name}")
                    t = _seconds(frame.t_us, origin)
                    stamps.write(t + "\n")
                    index.write(f"{t} {name}\n")
                    n += 1
                    bar.update()
            if n == 0:
                raise ImporterError(f"{src} holds no APS frames; there is nothing to export")
    return ExportReport(str(src), str(dst), "frames", frames=n, files=n + 2,
                        time_unit="s", notes=("frame t = the recording's frame time",
                                              *left_out))


def export_ros2(
    recording: str | os.PathLike[str], target: str | os.PathLike[str], *,
    overwrite: bool = False,
) -> ExportReport:
    """Write the recording as a rosbag2 folder (``ros2 bag play`` and rosbags open it)."""
    src, dst = Path(recording), Path(target)
    if dst.exists() and not dst.is_dir():
        raise ImporterError(f"{dst} exists and is not a folder; choose another name")
    try:
        with RecordingReader(src) as reader:
            summary = reader.summary()
        export_ros2_bag(src, dst, overwrite=overwrite)
    except ImporterError:
        raise
    except OutputExistsError as exc:  # keep the command line's wording of the fix
        raise ImportOutputExistsError(exc.path, state=exc.state, instead=exc.instead,
                                      cli_instead=exc.cli_instead) from None
    except EvprError as exc:
        raise ImporterError(str(exc)) from None
    return ExportReport(str(src), str(dst), "ros2", events=summary.events,
                        frames=summary.frames, files=2, time_unit="ns",
                        notes=("message stamps are ROS time (s + ns since the Unix epoch)",))
