"""Import AEDAT 4.0 files (iniVation DV) through ``dv-processing``.

``dv-processing`` is iniVation's own, maintained library for the format (the DV software
writes these files with it): it reads every stream type the format defines, undoes the
LZ4/ZSTD packet compression in C++, and hands events to numpy without a per-event copy
in Python.  The alternative decoder ``aedat`` (used by tonic) reads the same streams but
is not installed here; one decoder is enough.

What is taken: the event stream (µs since the Unix epoch, as DV stores them), the
camera's APS frames (``timestamp`` = exposure start, plus the exposure length; grey
frames of a stream whose ``colorFilter`` attribute names a layout, as ``export aedat4``
writes raw colour mosaics, become ``bayer_*`` frames), IMU
samples (DV stores g and °/s; converted to m/s² and rad/s) and triggers (as special
events with libcaer's numbering).  Streams of other types (poses, bounding boxes, ...)
are listed as skipped.  A frame's ``source`` says who made it: ``SENSOR`` frames are the
camera's, and so are ``UNDEFINED`` ones (what DV writes for a DAVIS346's own frames in
real recordings); frames that DV made from events or for display (``ACCUMULATION``,
``RECONSTRUCTION``, ``VISUALIZATION``, ...) are not APS images and are left out, counted
by source in a note.  An accelerometer that reads 0 in every sample (the IMU was off or
not calibrated) is imported as it is, with a warning on stderr.
"""

from __future__ import annotations

import datetime as _dt
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from evpr_dataset.errors import EvprError
from evpr_dataset.events import EventArray, SensorSize, from_dv
from evpr_dataset.importers.common import (
    DEFAULT_SORT_WINDOW_US,
    IMPORTER,
    EventOrderer,
    ImporterError,
    ImportReport,
    check_color_filter,
    check_policy,
    progress,
    staged_output,
    store_color_filter,
    time_range,
)
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.samples import (
    DV_COLOR_FILTERS,
    DV_TRIGGER_KINDS,
    IMU_DTYPE,
    SPECIAL_DTYPE,
    STANDARD_GRAVITY,
)

TRIGGER_KINDS = DV_TRIGGER_KINDS
"""dv::TriggerType -> libcaer special-event type (the numbering the recording uses)."""
COLOR_FILTER_ATTRIBUTE = "colorFilter"
"""A frame stream's attribute naming the colour filter of raw mosaic frames (``RGBG`` ...,
libcaer's names; ``export aedat4`` writes it)."""
_IMU_BATCH = 4096
CAMERA_FRAME_SOURCES = frozenset({"SENSOR", "UNDEFINED"})
"""dv::FrameSource names of frames the camera itself took (its APS images)."""


def _dv() -> Any:
    try:
        import dv_processing
    except ImportError:
        raise ImporterError(
            "reading AEDAT4 needs dv-processing; install it with "
            "`pip install 'evpr-dataset[aedat4]'` (or `pip install dv-processing`)"
        ) from None
    return dv_processing


def _check_not_empty(path: Path) -> None:
    """Refuse an empty file here: dv-processing's message for one is a C++ signature."""
    if path.stat().st_size == 0:
        raise ImporterError(f"{path} is not a readable AEDAT 4.0 file (it is empty); pass a "
                            ".aedat4 file recorded by iniVation DV")


def _dv_message(exc: BaseException) -> str:
    """Return the useful line of a dv-processing error (they carry a C++ stack trace)."""
    text = str(exc)
    for line in text.splitlines():
        if "Error:" in line:
            return line.split(" - Error info")[0].strip()
    return text.splitlines()[0].strip() if text else type(exc).__name__


def _microseconds(value: Any) -> int:
    if isinstance(value, _dt.timedelta):
        return value // _dt.timedelta(microseconds=1)
    return int(value)


def import_aedat4(
    source: str | os.PathLike[str], target: str | os.PathLike[str], *,
    sensor_size: SensorSize | None = None, events_stream: str | None = None,
    frames_stream: str | None = None, imu_stream: str | None = None,
    triggers_stream: str | None = None, unsorted: str = "error",
    sort_window_us: int = DEFAULT_SORT_WINDOW_US, compression: str = "zstd",
    overwrite: bool = False, show_progress: bool = False,
    color_filter: str | None = None,
) -> ImportReport:
    """Import an AEDAT 4.0 file into the recording ``target``.

    Args:
        source: the ``.aedat4`` file (one camera).
        target: the ``.mcap`` recording to write.
        sensor_size: ``(width, height)``; by default the event stream's resolution.
        events_stream: name of the event stream; by default the one of its type
            (``events`` in DV files).
        frames_stream: name of the frame stream (default: the one, ``frames``).
        imu_stream: name of the IMU stream (default: the one, ``imu``).
        triggers_stream: name of the trigger stream (default: the one, ``triggers``).
        unsorted: ``"error"`` rejects event times that go back; ``"sort"`` reorders them.
        sort_window_us: with ``"sort"``, how late (µs) an event may arrive and be placed.
        compression: chunk compression of the recording (``zstd``, ``lz4``, ``none``).
        overwrite: replace ``target`` if it exists.
        color_filter: the camera's colour filter layout (libcaer's name: ``RGBG``, ...,
            ``mono``), stored in the recording's metadata; None: not known.
        show_progress: show progress (a bar on a terminal, a line now and then elsewhere).

    """
    dv = _dv()
    src = Path(source)
    policy = check_policy(unsorted)
    layout = check_color_filter(color_filter)
    if not src.is_file():
        raise ImporterError(f"{src} does not exist or is not a file")
    _check_not_empty(src)
    try:
        rec = dv.io.MonoCameraRecording(str(src))
    except RuntimeError as exc:
        raise ImporterError(
            f"{src} is not a readable AEDAT 4.0 file (dv-processing: {_dv_message(exc)})"
        ) from None
    names = list(rec.getStreamNames())
    kinds = {
        "events": [n for n in names if rec.isStreamOfEventType(n)],
        "frames": [n for n in names if rec.isStreamOfFrameType(n)],
        "imu": [n for n in names if rec.isStreamOfImuType(n)],
        "triggers": [n for n in names if rec.isStreamOfTriggerType(n)],
    }
    chosen: dict[str, str | None] = {}
    for kind, wanted in (("events", events_stream), ("frames", frames_stream),
                         ("imu", imu_stream), ("triggers", triggers_stream)):
        chosen[kind] = _choose(src, kind, wanted, kinds[kind], names)
    events_name = chosen["events"]
    if events_name is None:
        raise ImporterError(
            f"{src} has no event stream (its streams: {', '.join(names) or 'none'}); "
            "there are no events to import"
        )
    resolution = rec.getEventResolution(events_name)
    size = _sensor_size(src, sensor_size, resolution)
    used = {n for n in chosen.values() if n}
    unused = [n for n in names if n not in used]
    orderer = EventOrderer(policy, window_us=sort_window_us, source=str(src),
                           hint="--unsorted sort (or a larger --sort-window-ms)")
    with staged_output(Path(target), overwrite=overwrite) as path, RecordingWriter(
        path, sensor_size=size, overwrite=True, compression=compression,
        warm_messages=False,
    ) as writer:
        store_color_filter(writer, layout)
        writer.set_metadata("source", {
            "format": "aedat4", "file": src.name, "bytes": src.stat().st_size,
            "camera": str(rec.getCameraName()),
            "time_range_us": [int(v) for v in rec.getTimeRange()],
            "streams": {n: {"type": next((k for k, v in kinds.items() if n in v), "other"),
                            "metadata": dict(rec.getStreamMetadata(n))} for n in names},
            "event_resolution": None if resolution is None else [int(v) for v in resolution],
        })
        run = _Aedat4Copy(src, rec, writer, orderer)
        try:
            run.events(events_name, show_progress)
            if chosen["frames"]:
                run.frames(chosen["frames"])
            if chosen["imu"]:
                run.imu(chosen["imu"])
            if chosen["triggers"]:
                run.triggers(chosen["triggers"])
        except RuntimeError as exc:
            raise ImporterError(
                f"{src} is corrupt or truncated (dv-processing: {_dv_message(exc)})"
            ) from None
        notes: list[str] = (
            [f"streams not imported: {', '.join(unused)} (no channel for their type)"]
            if unused else [])
        notes += run.notes()
        warnings = run.warnings()
        report = ImportReport(
            source=str(src), output=str(target), format="aedat4", sensor_size=size,
            events=orderer.count, frames=run.counts["frames"], imu_samples=run.counts["imu"],
            special_events=run.counts["special"], start_us=run.first, end_us=run.last,
            reordered_events=orderer.reordered, max_backstep_us=orderer.max_backstep_us,
            notes=tuple(notes),
        )
        writer.set_metadata("import", {
            "importer": IMPORTER, "command": "import aedat4", "decoder": "dv-processing "
            + str(getattr(dv, "__version__", "")).strip(), "streams": chosen,
            "options": {"sensor_size": list(size), "unsorted": policy,
                        "sort_window_us": sort_window_us},
            "time_source": "AEDAT4 timestamps (µs since the Unix epoch); frame time = "
            "exposure start; IMU converted from g and °/s to m/s² and rad/s",
            "frame_sources": run.frame_sources, "skipped_frames": run.skipped_frames,
            "warnings": warnings, "events": report.events,
            "frames": report.frames, "imu_samples": report.imu_samples,
            "special_events": report.special_events,
            "reordered_events": report.reordered_events, "notes": list(report.notes),
        })
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return report


def _sensor_size(src: Path, sensor_size: SensorSize | None, resolution: Any) -> SensorSize:
    """Return the size asked for, else the event stream's stated resolution."""
    if sensor_size is None:
        if resolution is None:
            raise ImporterError(
                f"{src}: the event stream states no resolution; pass --sensor-size WxH"
            )
        sensor_size = (int(resolution[0]), int(resolution[1]))
    return (int(sensor_size[0]), int(sensor_size[1]))


class _Aedat4Copy:
    """The copy of one AEDAT4 file's streams into a recording, and what it saw on the way."""

    def __init__(self, src: Path, rec: Any, writer: RecordingWriter,
                 orderer: EventOrderer) -> None:
        self.src, self.rec, self.writer, self.orderer = src, rec, writer, orderer
        self.first: int | None = None
        self.last: int | None = None
        self.counts = {"frames": 0, "imu": 0, "special": 0}
        self.frame_sources: dict[str, int] = {}
        self.skipped_frames: dict[str, int] = {}
        self.offset_frames = 0
        self.accel_nonzero = False

    def _write(self, events: EventArray) -> None:
        if events.size == 0:
            return
        try:
            self.writer.write_events(events)
        except EvprError as exc:
            raise ImporterError(f"{self.src}: {exc}") from None
        self.first, self.last = time_range(self.first, self.last, events["t"][[0, -1]])

    def events(self, name: str, show_progress: bool) -> None:
        """Copy the event stream, in time order (or refused) as the orderer says."""
        with progress(None, f"import {self.src.name}", "ev", enabled=show_progress) as bar:
            while (batch := self.rec.getNextEventBatch(name)) is not None:
                events = from_dv(batch.numpy())
                self._write(self.orderer.push(events))
                bar.update(events.size)
            self._write(self.orderer.flush())

    def frames(self, name: str) -> None:
        """Copy the camera's APS frames (frames DV made itself are counted and skipped)."""
        layout = _mosaic_layout(self.src, dict(self.rec.getStreamMetadata(name)))
        while (frame := self.rec.getNextFrame(name)) is not None:
            source_name = str(frame.source).split(".")[-1]
            self.frame_sources[source_name] = self.frame_sources.get(source_name, 0) + 1
            if source_name not in CAMERA_FRAME_SOURCES:
                self.skipped_frames[source_name] = self.skipped_frames.get(source_name, 0) + 1
                continue
            img = np.asarray(frame.image)
            enc = _encoding(self.src, img)
            if layout is not None and enc.startswith("mono"):
                # A raw colour mosaic travels as a grey image; the stream names its layout.
                enc = f"bayer_{layout}{enc.removeprefix('mono')}"
            start = int(frame.timestamp)
            self.writer.write_frame(np.ascontiguousarray(img), t_us=start,
                                    exposure_start_us=start,
                                    exposure_end_us=start + _microseconds(frame.exposure),
                                    encoding=enc)
            self.counts["frames"] += 1
            if int(frame.positionX) or int(frame.positionY):
                self.offset_frames += 1

    def imu(self, name: str) -> None:
        """Copy the IMU samples, converted to SI units."""
        while (imu := self.rec.getNextImuBatch(name)) is not None:
            for lo in range(0, len(imu), _IMU_BATCH):
                samples = _imu(imu[lo : lo + _IMU_BATCH])
                self.writer.write_imu(samples)
                self.counts["imu"] += samples.size
                self.accel_nonzero = self.accel_nonzero or bool(
                    np.any(samples["ax"] != 0) or np.any(samples["ay"] != 0)
                    or np.any(samples["az"] != 0))

    def triggers(self, name: str) -> None:
        """Copy the triggers as special events."""
        while (triggers := self.rec.getNextTriggerBatch(name)) is not None:
            specials = np.zeros(len(triggers), dtype=SPECIAL_DTYPE)
            for i, trig in enumerate(triggers):
                specials["t"][i] = int(trig.timestamp)
                specials["kind"][i] = TRIGGER_KINDS.get(int(trig.type.value), 255)
            if specials.size:
                self.writer.write_special(specials[np.argsort(specials["t"], kind="stable")])
                self.counts["special"] += specials.size

    def notes(self) -> list[str]:
        """Return the notes for the report: ROI frames, skipped frames, sorted events."""
        notes = []
        if self.offset_frames:
            notes.append(f"{self.offset_frames} frames are a region of interest (position not "
                         "0,0); stored without their offset")
        if self.skipped_frames:
            by_source = ", ".join(f"{n} {name}"
                                  for name, n in sorted(self.skipped_frames.items()))
            notes.append(f"{sum(self.skipped_frames.values())} frames not imported: made by "
                         f"DV, not the camera's APS images (source {by_source})")
        if self.orderer.reordered:
            notes.append(f"{self.orderer.reordered} events were out of time order (up to "
                         f"{self.orderer.max_backstep_us} µs back) and were sorted")
        return notes

    def warnings(self) -> list[str]:
        """Return the warnings: an accelerometer that read nothing."""
        if self.counts["imu"] and not self.accel_nonzero:
            # A real accelerometer always feels gravity: all zeros means it sent nothing.
            return [
                f"{self.src}: the IMU accelerometer reads 0 on every axis in all "
                f"{self.counts['imu']:,} samples, so the IMU was probably off or not "
                "calibrated; imported as it is (do not use its acceleration)"]
        return []


def _choose(src: Path, kind: str, wanted: str | None, candidates: list[str],
            names: list[str]) -> str | None:
    if wanted is not None:
        if wanted not in candidates:
            raise ImporterError(
                f"{src} has no {kind} stream {wanted!r}; its {kind} streams are: "
                f"{', '.join(candidates) or 'none'} (all streams: {', '.join(names)})"
            )
        return wanted
    if kind in candidates:
        return kind
    if len(candidates) > 1:
        raise ImporterError(
            f"{src} has several {kind} streams ({', '.join(candidates)}); choose one with "
            f"--{kind}-stream"
        )
    return candidates[0] if candidates else None


def _mosaic_layout(src: Path, metadata: dict[str, Any]) -> str | None:
    """Return the Bayer layout (``rggb`` ...) a frame stream's colour filter names, if any."""
    name = str(metadata.get(COLOR_FILTER_ATTRIBUTE, "MONO")).upper()
    if name == "MONO":
        return None
    if name not in DV_COLOR_FILTERS:
        raise ImporterError(
            f"{src}: the frame stream's {COLOR_FILTER_ATTRIBUTE} {name!r} is unknown (known: "
            f"MONO, {', '.join(DV_COLOR_FILTERS)})")
    return DV_COLOR_FILTERS[name]


def _encoding(src: Path, img: np.ndarray[Any, Any]) -> str:
    if img.ndim == 2 and img.dtype == np.uint8:
        return "mono8"
    if img.ndim == 2 and img.dtype == np.uint16:
        return "mono16"
    if img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8:
        return "bgr8"  # dv-processing frames are OpenCV images, channels in BGR order
    if img.ndim == 3 and img.shape[2] == 1:
        return "mono8" if img.dtype == np.uint8 else "mono16"
    raise ImporterError(
        f"{src}: a frame of shape {img.shape} and type {img.dtype} is not supported "
        "(grey 8/16-bit or 8-bit BGR are)"
    )


def _imu(batch: Any) -> np.ndarray[Any, Any]:
    out = np.zeros(len(batch), dtype=IMU_DTYPE)
    raw = np.array([(m.accelerometerX, m.accelerometerY, m.accelerometerZ,
                     m.gyroscopeX, m.gyroscopeY, m.gyroscopeZ, m.temperature) for m in batch],
                   dtype=np.float64).reshape(-1, 7)
    out["t"] = [int(m.timestamp) for m in batch]
    for i, name in enumerate(("ax", "ay", "az")):
        out[name] = raw[:, i] * STANDARD_GRAVITY
    for i, name in enumerate(("gx", "gy", "gz"), start=3):
        out[name] = np.deg2rad(raw[:, i])
    out["temperature_c"] = raw[:, 6]
    return out
