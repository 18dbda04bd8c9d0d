"""AEDAT 4.0, the file format of iniVation DV, written through dv-processing's writer.

``dv.io.MonoCameraWriter`` writes one camera's streams: ``events`` (the sensor size is
the event stream's resolution), ``frames``, ``imu`` and ``triggers``, each only when the
recording has that channel.  Everything is the exact inverse of ``import aedat4``
(:mod:`evpr_dataset.importers.aedat4`), so a recording comes back as it was:

* events: ``t`` µs since the Unix epoch (DV's own time base), ``x``, ``y``, polarity;
* frames: ``timestamp`` = the exposure start, ``exposure`` = its length, source
  ``SENSOR``; ``mono8``/``mono16`` as grey 8/16-bit images, ``bgr8`` as is, ``rgb8``
  turned into BGR (DV's images are OpenCV's, so it comes back as ``bgr8``, the same
  colours); a ``bayer_*`` mosaic is written raw as a grey image and its layout as the
  frame stream's ``colorFilter`` attribute (libcaer's names, ``RGBG`` ...), which the
  importer reads back.  A frame's own time is kept only where it is the exposure start,
  the recording's convention (the report counts the others);
* IMU: DV stores float32 g and °/s, so m/s² and rad/s are divided by
  :data:`~evpr_dataset.samples.STANDARD_GRAVITY` and turned into degrees (the axes are
  the same in both); back in, each value is the float32 nearest to the original, turned
  back into SI units;
* special events: the kinds DV has a trigger type for (timestamp reset, external input
  and generator edges, APS frame and exposure start/end); others, and the data words,
  have no place and are counted in a note.

Streams are written interleaved in time, one event batch at a time, so memory stays
bounded whatever the recording's length.  dv-processing takes events one by one from
Python (it has no bulk constructor), about a microsecond each.
"""

from __future__ import annotations

import collections
import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.exporters._common import (
    BATCH_US,
    ExporterError,
    ExportReport,
    frames_in_order,
    left_out,
    staged_output,
)
from evpr_dataset.progress import Progress
from evpr_dataset.recording import RecordingReader
from evpr_dataset.recording import channels as ch
from evpr_dataset.samples import (
    DV_COLOR_FILTERS,
    DV_TRIGGER_KINDS,
    STANDARD_GRAVITY,
    Frame,
)

COMPRESSIONS = {"lz4": "LZ4", "lz4-high": "LZ4_HIGH", "zstd": "ZSTD",
                "zstd-high": "ZSTD_HIGH", "none": "NONE"}
"""``compression`` names -> ``dv.CompressionType`` (LZ4 is dv-processing's default)."""
COLOR_FILTER_ATTRIBUTE = "colorFilter"
"""The frame stream's attribute that names a raw mosaic's layout (``RGBG``, ...)."""
_CAER_FILTERS = {layout: name for name, layout in DV_COLOR_FILTERS.items()}
_TRIGGER_TYPES = {int(kind): value for value, kind in DV_TRIGGER_KINDS.items()}
_PUSH_EVENTS = 1 << 16
_KEPT = tuple(ch.CHANNELS_BY_KEY[k].topic
              for k in ("events", "image", "exposure", "imu", "temperature", "special"))


def _dv() -> Any:
    try:
        import dv_processing
    except ImportError:
        raise ExporterError(
            "writing AEDAT4 needs dv-processing; install it with "
            "`pip install 'evpr-dataset[aedat4]'` (or `pip install dv-processing`)"
        ) from None
    return dv_processing


def export_aedat4(
    recording: str | os.PathLike[str], target: str | os.PathLike[str], *,
    compression: str = "lz4", overwrite: bool = False, show_progress: bool = False,
) -> ExportReport:
    """Write ``recording`` as the AEDAT 4.0 file ``target``, which DV opens.

    Args:
        recording: the ``.mcap`` recording.
        target: the ``.aedat4`` file to write.
        compression: packet compression: ``lz4`` (dv-processing's default),
            ``lz4-high``, ``zstd``, ``zstd-high`` or ``none``.
        overwrite: replace ``target`` if it exists.
        show_progress: show progress (a bar on a terminal, a line now and then elsewhere).

    Raises:
        ExporterError: dv-processing is not installed, ``target`` exists, the recording
            has nothing to export, or a frame's encoding has no AEDAT4 equivalent.

    """
    dv = _dv()
    if compression not in COMPRESSIONS:
        raise ExporterError(f"compression={compression!r} is unknown; use one of "
                            f"{', '.join(COMPRESSIONS)}")
    src, dst = Path(recording), Path(target)
    with contextlib.ExitStack() as stack:
        # Not open_reader: a file of frames or IMU only is worth a DV file too (its event
        # stream is then empty, which DV and `import aedat4` read).
        reader = stack.enter_context(RecordingReader(src))
        side = {key: stack.enter_context(RecordingReader(src))
                for key in ("image", "imu", "special") if reader.has(key)}
        total = reader.count_events()
        frames = _FrameQueue(side["image"]) if "image" in side else None
        imu = _Queue(side["imu"].iter_imu()) if "imu" in side else None
        special = _Queue(side["special"].iter_special()) if "special" in side else None
        if total == 0 and (frames is None or frames.pending is None) and (
                imu is None or imu.empty()):
            raise ExporterError(f"{src} holds no events, frames or IMU samples; there is "
                                "nothing to export")
        config = dv.io.MonoCameraWriter.Config(
            _camera_name(reader.metadata, reader.sensor_size),
            getattr(dv.CompressionType, COMPRESSIONS[compression]))
        config.addEventStream(reader.sensor_size)
        if frames is not None:
            config.addFrameStream(frames.resolution(reader.sensor_size))
            if frames.layout is not None:
                config.addStreamMetadata("frames", (COLOR_FILTER_ATTRIBUTE,
                                                    _CAER_FILTERS[frames.layout]))
        if imu is not None:
            config.addImuStream()
        if special is not None:
            config.addTriggerStream()
        with staged_output(dst, overwrite=overwrite) as path:
            copy = _Copy(dv, dv.io.MonoCameraWriter(str(path), config))
            try:
                with Progress(f"export {dst.name}", total=total, unit="ev", unit_scale=True,
                              enabled=show_progress) as bar:
                    for batch in reader.iter_events(batch_us=BATCH_US):
                        copy.others(frames, imu, special, until=int(batch["t"][-1]))
                        copy.events(batch)
                        bar.update(batch.size)
                copy.others(frames, imu, special, until=None)
            except RuntimeError as exc:  # dv-processing's errors
                raise ExporterError(f"cannot write {dst}: {str(exc).splitlines()[0]}") from None
            finally:
                # The file is finished when the writer is destroyed; drop the one reference
                # here so that this happens before the staged file is moved (or removed).
                del copy.writer
    return ExportReport(str(src), str(dst), "aedat4", events=copy.counts["events"],
                        frames=copy.counts["frames"], time_unit="µs",
                        notes=(*copy.notes(), *left_out(reader, _KEPT)))


def _camera_name(metadata: dict[str, dict[str, Any]], size: tuple[int, int]) -> str:
    """Name the camera as DV shows it: an imported file's own name, else model and serial."""
    source = metadata.get("source", {})
    if source.get("format") == "aedat4" and source.get("camera"):
        return str(source["camera"])
    serial = str(metadata.get("device", {}).get("serial") or "")
    model = "DAVIS346" if tuple(size) == (346, 260) else f"camera{size[0]}x{size[1]}"
    return f"{model}_{serial}" if serial else model


class _Queue:
    """Batches of a time-sorted structured array (``t`` µs), handed out up to a time."""

    def __init__(self, batches: Iterator[npt.NDArray[np.void]]) -> None:
        self._batches = batches
        self._head: npt.NDArray[np.void] | None = next(batches, None)

    def empty(self) -> bool:
        """Whether nothing is left."""
        return self._head is None

    def take(self, until: int | None) -> Iterator[npt.NDArray[np.void]]:
        """Yield the rows with ``t <= until`` (all of them for ``None``), in batches."""
        while self._head is not None:
            head = self._head
            cut = head.size if until is None else int(
                np.searchsorted(head["t"], until, side="right"))
            if cut < head.size:
                self._head = head[cut:]
                if cut:
                    yield head[:cut]
                return
            self._head = next(self._batches, None)
            if head.size:
                yield head


class _FrameQueue:
    """The recording's frames in order, with the layout of a raw colour mosaic."""

    def __init__(self, reader: RecordingReader) -> None:
        self._frames = frames_in_order(reader)
        self.pending: Frame | None = next(self._frames, None)
        enc = "" if self.pending is None else self.pending.encoding
        self.layout = enc[len("bayer_"):len("bayer_") + 4] if enc.startswith("bayer_") else None

    def resolution(self, default: tuple[int, int]) -> tuple[int, int]:
        """``(width, height)`` of the first frame (frames may differ from the sensor)."""
        if self.pending is None:
            return default
        height, width = self.pending.image.shape[:2]
        return int(width), int(height)

    def take(self, until: int | None) -> Iterator[Frame]:
        """Yield the frames with ``t <= until`` (all of them for ``None``)."""
        while self.pending is not None and (until is None or self.pending.t_us <= until):
            frame, self.pending = self.pending, next(self._frames, None)
            yield frame


class _Copy:
    """The writing of one AEDAT4 file, and what it could not hold."""

    def __init__(self, dv: Any, writer: Any) -> None:
        self.dv, self.writer = dv, writer
        self.counts = collections.Counter[str]()

    def events(self, batch: npt.NDArray[np.void]) -> None:
        """Write one batch of events (dv-processing takes them one call each)."""
        store = self.dv.EventStore()
        # map() drives the calls from C, the fastest way to feed pybind11 one by one; the
        # Python lists it reads (~130 B an event) are made a slice at a time, so a burst
        # of events in one batch costs no more memory than a quiet one.
        for lo in range(0, batch.size, _PUSH_EVENTS):
            part = batch[lo : lo + _PUSH_EVENTS]
            collections.deque(map(store.push_back, part["t"].tolist(), part["x"].tolist(),
                                  part["y"].tolist(), (part["p"] != 0).tolist()), maxlen=0)
        self.writer.writeEvents(store)
        self.counts["events"] += batch.size

    def others(self, frames: _FrameQueue | None, imu: _Queue | None,
               special: _Queue | None, *, until: int | None) -> None:
        """Write the frames, IMU samples and triggers up to ``until`` (µs; None: all)."""
        for frame in frames.take(until) if frames is not None else ():
            self.frame(frame, frames.layout if frames is not None else None)
        for samples in imu.take(until) if imu is not None else ():
            self.imu(samples)
        for specials in special.take(until) if special is not None else ():
            self.triggers(specials)

    def frame(self, frame: Frame, layout: str | None) -> None:
        """Write one frame: exposure start and length, the image as DV holds it."""
        exposure = frame.exposure_end_us - frame.exposure_start_us
        if exposure < 0:
            raise ExporterError(f"frame {frame.index} at t={frame.t_us} µs ends its exposure "
                                "before it starts; the recording's exposure record is wrong")
        self.writer.writeFrame(self.dv.Frame(
            frame.exposure_start_us, exposure, 0, 0, _image(frame, layout),
            self.dv.FrameSource.SENSOR))
        self.counts["frames"] += 1
        if frame.t_us != frame.exposure_start_us:
            self.counts["frame_time_not_start"] += 1
        if frame.encoding == "rgb8":
            self.counts["rgb8"] += 1

    def imu(self, samples: npt.NDArray[np.void]) -> None:
        """Write IMU samples as DV's float32 g and °/s (the inverse of the importer)."""
        acc = np.stack([samples[a] for a in ("ax", "ay", "az")], axis=1) / STANDARD_GRAVITY
        gyro = np.rad2deg(np.stack([samples[g] for g in ("gx", "gy", "gz")], axis=1))
        # Rounded to float32 here, so the C++ side stores exactly these values.
        values = np.concatenate([samples["temperature_c"][:, None], acc, gyro],
                                axis=1).astype(np.float32).tolist()
        make = self.dv.IMU
        packet = self.dv.IMUPacket(self.dv.IMUPacket.ImuVector(
            [make(t, *row, 0.0, 0.0, 0.0) for t, row in zip(samples["t"].tolist(), values,
                                                           strict=True)]))
        self.writer.writeImuPacket(packet)
        self.counts["imu"] += samples.size

    def triggers(self, specials: npt.NDArray[np.void]) -> None:
        """Write the special events DV has a trigger type for; count the others."""
        kinds = specials["kind"].tolist()
        keep = [_TRIGGER_TYPES.get(k) is not None for k in kinds]
        self.counts["special_skipped"] += len(kinds) - sum(keep)
        self.counts["special_data"] += int(np.count_nonzero(specials["data"][keep]))
        trigger, types = self.dv.Trigger, self.dv.TriggerType
        vector = self.dv.TriggerPacket.TriggersVector(
            [trigger(t, types(_TRIGGER_TYPES[k]))
             for t, k, ok in zip(specials["t"].tolist(), kinds, keep, strict=True) if ok])
        if len(vector):
            self.writer.writeTriggerPacket(self.dv.TriggerPacket(vector))
            self.counts["triggers"] += len(vector)

    def notes(self) -> list[str]:
        """Say what the file holds differently from the recording, for the report."""
        c = self.counts
        notes = []
        if c["imu"]:
            notes.append(f"{c['imu']:,} IMU samples as float32 g and °/s")
        if c["triggers"]:
            notes.append(f"{c['triggers']:,} special events as triggers")
        if c["rgb8"]:
            notes.append(f"{c['rgb8']} rgb8 frames written in BGR (DV's channel order); "
                         "they import back as bgr8")
        if c["frame_time_not_start"]:
            notes.append(f"{c['frame_time_not_start']} frames have a time other than their "
                         "exposure start; AEDAT4 keeps the exposure start and length only")
        if c["special_skipped"]:
            notes.append(f"{c['special_skipped']} special events of kinds DV has no trigger "
                         "type for were left out")
        if c["special_data"]:
            notes.append(f"{c['special_data']} special events carry a data word, which "
                         "AEDAT4 triggers have no place for")
        return notes


def _image(frame: Frame, layout: str | None) -> npt.NDArray[Any]:
    """Return the image as DV (OpenCV) holds it: grey, BGR, or a raw mosaic as grey."""
    enc, img = frame.encoding, np.asarray(frame.image)
    is_mosaic = enc.startswith("bayer_")
    if is_mosaic != (layout is not None) or (
            is_mosaic and enc[len("bayer_"):len("bayer_") + 4] != layout):
        raise ExporterError(
            f"frame {frame.index} at t={frame.t_us} µs is {enc}, but the first frame is "
            f"{'bayer_' + layout if layout else 'not a colour mosaic'}; an AEDAT4 frame "
            "stream has one colour filter layout")
    if enc == "rgb8":
        return np.ascontiguousarray(img[..., ::-1])
    if enc in ("mono8", "mono16", "bgr8") or is_mosaic:
        return np.ascontiguousarray(img)
    raise ExporterError(f"frame {frame.index} at t={frame.t_us} µs has encoding {enc!r}, "
                        "which AEDAT4 has no place for")
