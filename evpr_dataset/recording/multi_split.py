"""Several cameras into a split recording set: :class:`SplitMultiCameraWriter`.

The set's layout is :mod:`evpr_dataset.recording.split`'s (``NAME/NAME_0.mcap``, …,
``metadata.yaml``), and each part is a recording of every camera, as
:class:`~evpr_dataset.recording.multi.MultiCameraWriter` writes one (``/dvs0/...``,
``/dvs1/...``, the rig's ``/gps/...``).  Where a part ends is
:class:`~evpr_dataset.recording.split.PartSpan`'s rule, the single-camera set's: by time on
a grid from the set's first message, cutting a batch of any camera that crosses it, or by
size on disk before the next write.  The cameras write under one lock, so each camera's
messages stay in time order across the parts; the camera ahead moves the grid on, and one
whose batches run behind writes them into the open part (so a part may hold one camera).
Every part carries every metadata record set so far, the cameras' own included, so any
part opens alone.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import RecordingError
from evpr_dataset.events import DAVIS346_SENSOR_SIZE, EventArray, SensorSize
from evpr_dataset.recording.multi import MultiCameraWriter
from evpr_dataset.recording.split import (
    SPLIT_METADATA,
    PartSpan,
    part_name,
    prepare_set_folder,
    write_set_metadata,
)
from evpr_dataset.samples import Frame, RecordingStats


class _SetCameraSink:
    """Camera ``index``'s sink for :func:`~evpr_dataset.davis.capture` (thread-safe)."""

    def __init__(self, owner: SplitMultiCameraWriter, index: int) -> None:
        self._owner = owner
        self._index = index

    def write_events(self, events: EventArray) -> None:
        """Append events of this camera, in a new part if due."""
        with self._owner._lock:
            self._owner._write(events["t"], lambda lo, hi: self._owner._part.camera(
                self._index).write_events(events[lo:hi]))

    def write_frame(self, image: Frame) -> None:
        """Append a frame of this camera, in a new part if due."""
        with self._owner._lock:
            self._owner._write(np.array([image.t_us], np.int64), lambda lo, hi: self._owner._part
                               .camera(self._index).write_frame(image))

    def write_imu(self, samples: npt.NDArray[np.void]) -> None:
        """Append IMU samples of this camera, in a new part if due."""
        with self._owner._lock:
            self._owner._write(samples["t"], lambda lo, hi: self._owner._part.camera(
                self._index).write_imu(samples[lo:hi]))

    def write_special(self, specials: npt.NDArray[np.void]) -> None:
        """Append special events of this camera to the open part."""
        with self._owner._lock:
            self._owner._part.camera(self._index).write_special(specials)

    def write_stats(self, stats: RecordingStats) -> None:
        """Append recording health of this camera to the open part."""
        with self._owner._lock:
            self._owner._part.camera(self._index).write_stats(stats)

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Store a metadata record of this camera, in the open part and every later one."""
        with self._owner._lock:
            self._owner._camera_metadata[self._index][name] = dict(data)
            self._owner._part.camera(self._index).set_metadata(name, data)


class SplitMultiCameraWriter:
    """Write several cameras as a set of parts in a folder (see the module's description).

    Args:
        folder: the set's folder ``NAME/`` (created; its parts are ``NAME_0.mcap``, …).
        cameras: how many cameras.
        split_bytes: start a new part once the open one holds this many bytes on disk.
        split_us: start a new part once the open one spans this much time, µs.
        sensor_size, overwrite: as for :class:`~evpr_dataset.recording.split.SplitRecordingWriter`.

    """

    def __init__(self, folder: str | os.PathLike[str], cameras: int, *,
                 split_bytes: int | None = None, split_us: int | None = None,
                 sensor_size: SensorSize = DAVIS346_SENSOR_SIZE,
                 overwrite: bool = False) -> None:
        if split_bytes is not None and split_bytes <= 0:
            raise RecordingError(f"split size {split_bytes} bytes must be positive")
        if split_us is not None and split_us <= 0:
            raise RecordingError(f"split duration {split_us} µs must be positive")
        self.path = Path(folder)
        self.split_bytes = split_bytes
        self.split_us = split_us
        self._cameras = cameras
        self._sensor_size = sensor_size
        prepare_set_folder(self.path, overwrite=overwrite)
        self._lock = threading.Lock()
        self._metadata: dict[str, dict[str, Any]] = {}
        self._camera_metadata: list[dict[str, dict[str, Any]]] = [{} for _ in range(cameras)]
        self._closed_parts: list[Path] = []
        self._span = PartSpan(split_us=split_us, split_bytes=split_bytes)
        self._closed = False
        self._sinks = [_SetCameraSink(self, i) for i in range(cameras)]
        self._part = self._open_part(None)

    def __enter__(self) -> SplitMultiCameraWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def parts(self) -> list[Path]:
        """The part files written so far, the open one last (once closed, each part once)."""
        return list(self._closed_parts) if self._closed else [*self._closed_parts,
                                                               self._part.path]

    def camera(self, index: int) -> _SetCameraSink:
        """Return the sink camera ``index`` writes to (thread-safe)."""
        return self._sinks[index]

    def _open_part(self, previous: MultiCameraWriter | None) -> MultiCameraWriter:
        index = len(self._closed_parts)
        part = MultiCameraWriter(self.path / part_name(self.path, index), self._cameras,
                                 sensor_size=self._sensor_size)
        if previous is not None:
            # Frame and packet numbers go on across the parts, camera by camera.
            for old, new in zip(previous._owner.views, part._owner.views, strict=True):
                new.continue_numbering(old)
            part._owner.continue_numbering(previous._owner)
        part.set_metadata(SPLIT_METADATA, {
            "set": self.path.name, "part": index, "split_bytes": self.split_bytes,
            "split_us": self.split_us})
        for name, data in self._metadata.items():
            part.set_metadata(name, data)
        for i, records in enumerate(self._camera_metadata):
            for name, data in records.items():
                part.camera(i).set_metadata(name, data)
        return part

    def _write(self, t: npt.NDArray[np.int64], write: Callable[[int, int], None]) -> None:
        """Write a batch with times ``t`` across the parts it spans (the caller holds the lock)."""
        self._span.write(t, lambda: self._part.path, write, self._rotate)

    def _rotate(self, t_us: int) -> None:
        previous = self._part
        self._finish_part()
        self._part = self._open_part(previous)
        self._span.begin(t_us)

    def _finish_part(self) -> None:
        self._part.close()
        self._closed_parts.append(self._part.path)
        write_set_metadata(self.path, self._closed_parts)

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Store a metadata record of the whole recording, in this part and every later one."""
        with self._lock:
            self._metadata[name] = dict(data)
            self._part.set_metadata(name, data)

    def write_nmea(self, t_us: int, sentence: str, *, frame_id: str | None = None) -> None:
        """Append one raw NMEA sentence of the rig's receiver to the open part."""
        with self._lock:
            self._part.write_nmea(t_us, sentence, frame_id=frame_id)

    def write_gps(self, fixes: npt.NDArray[np.void], *,
                  covariance: npt.NDArray[np.float64] | None = None,
                  frame_id: str | None = None) -> None:
        """Append GNSS fixes of the rig's receiver to the open part."""
        with self._lock:
            self._part.write_gps(fixes, covariance=covariance, frame_id=frame_id)

    def close(self) -> None:
        """Finish the open part and write metadata.yaml; calling it again does nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._finish_part()
