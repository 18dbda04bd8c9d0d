"""One recording of several cameras: :class:`MultiCameraWriter`.

Camera ``i`` gets its own channels, the single-camera ones with ``/dvs/`` renamed
``/dvs{i}/`` (``/dvs0/events``, ``/dvs1/image_raw``, …) and its health on
``/evpr/dvs{i}/stats``; its metadata records are named ``evpr.dvs{i}.…``
(``evpr.dvs1.device``).  A single-camera recording is unchanged.  Each camera writes
through its own :meth:`MultiCameraWriter.camera` sink, from a thread of its own: the
sinks share the file under one lock.  ``RecordingReader(path, camera="dvs1")`` reads one
camera; without ``camera`` a reader reads camera 0.  The rig's GPS receiver is the whole
recording's (``/gps/nmea``, ``/gps/fix``, ``evpr.gps``), read alike with any ``camera``.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.events import DAVIS346_SENSOR_SIZE, EventArray, SensorSize
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording.channels import camera_metadata, camera_name, camera_topic
from evpr_dataset.recording.writer import (
    _NO_EVENTS,
    RecordingWriter,
    rosbag2_info,
    rosbag2_metadata_record,
)
from evpr_dataset.samples import Frame, RecordingStats


class _CameraChannels(RecordingWriter):
    """A camera's part of a :class:`MultiCameraWriter`: its own channels, the shared file.

    Made by copying the writer that owns the file (sharing its MCAP stream) and starting
    the per-camera state afresh; it never closes the file.
    """

    camera: str

    def _channel_id(self, key: str) -> int:
        channel_id = self._channel_ids.get(key)
        if channel_id is None:
            cdef = ch.CHANNELS_BY_KEY[key]
            schema_id = self._mcap.register_schema(
                cdef.msgtype, ch.SCHEMA_ENCODING, ch.schema_text(cdef.msgtype).encode())
            meta = {"offered_qos_profiles": ch.OFFERED_QOS_PROFILES}
            if cdef is ch.EVENTS:
                meta["evpr.packet_us"] = str(self.packet_us)
            channel_id = self._channel_ids[key] = self._mcap.register_channel(
                camera_topic(cdef.topic, self.camera), ch.MESSAGE_ENCODING, schema_id, meta)
        return channel_id

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Store a metadata record under this camera's name for it."""
        super().set_metadata(camera_metadata(name, self.camera), data)

    def finish_events(self) -> None:
        """Write the events of the still open packet (the file stays open)."""
        self._flush_events()
        self._closed = True


def _camera_view(owner: RecordingWriter, camera: str) -> _CameraChannels:
    view = object.__new__(_CameraChannels)
    view.__dict__.update(owner.__dict__)
    view.camera = camera
    view._pending = _NO_EVENTS
    view._n_events = view._n_special = view._seq = view._frame_index = 0
    view._first_event_t = view._last_t = view._first_ns = view._last_ns = None
    view._counts = {c.key: 0 for c in ch.ALL_CHANNELS}
    view._signal_names = []
    view._channel_ids = {}
    return view


class _LockedSink:
    """A camera's sink for :func:`~evpr_dataset.davis.capture`: each write under the lock."""

    def __init__(self, view: _CameraChannels, lock: threading.Lock) -> None:
        self.view = view
        self._lock = lock

    def write_events(self, events: EventArray) -> None:
        """Append events of this camera."""
        with self._lock:
            self.view.write_events(events)

    def write_frame(self, image: Frame) -> None:
        """Append a frame of this camera."""
        with self._lock:
            self.view.write_frame(image)

    def write_imu(self, samples: npt.NDArray[np.void]) -> None:
        """Append IMU samples of this camera."""
        with self._lock:
            self.view.write_imu(samples)

    def write_special(self, specials: npt.NDArray[np.void]) -> None:
        """Append special events of this camera."""
        with self._lock:
            self.view.write_special(specials)

    def write_stats(self, stats: RecordingStats) -> None:
        """Append recording health of this camera."""
        with self._lock:
            self.view.write_stats(stats)

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Store a metadata record of this camera."""
        with self._lock:
            self.view.set_metadata(name, data)


class _Owner(RecordingWriter):
    """The writer that owns the file; its summary and rosbag2 record cover every camera."""

    views: list[_CameraChannels]

    def _rosbag2_metadata(self) -> dict[str, str]:
        counts: dict[str, tuple[str, int]] = {}
        for c in ch.ALL_CHANNELS:  # the recording's own channels (the rig's GPS)
            if c.key in self._channel_ids:
                counts[c.topic] = (c.msgtype, self._counts[c.key])
        for view in self.views:
            for c in ch.ALL_CHANNELS:
                if c.key in view._channel_ids:
                    counts[camera_topic(c.topic, view.camera)] = (c.msgtype, view._counts[c.key])
        firsts = [v._first_ns for v in (self, *self.views) if v._first_ns is not None]
        lasts = [v._last_ns for v in (self, *self.views) if v._last_ns is not None]
        first = min(firsts) if firsts else 0
        info = rosbag2_info(file_name=self.path.name, starting_ns=first,
                            duration_ns=(max(lasts) if lasts else 0) - first, counts=counts,
                            message_count=sum(n for _t, n in counts.values()))
        return rosbag2_metadata_record(info)


class MultiCameraWriter:
    """Write several cameras into one recording (see the module's description).

    Args:
        path: the ``.mcap`` file to create.
        cameras: how many cameras.
        sensor_size, overwrite: as for :class:`RecordingWriter`.

    """

    def __init__(self, path: str | os.PathLike[str], cameras: int, *,
                 sensor_size: SensorSize = DAVIS346_SENSOR_SIZE,
                 overwrite: bool = False) -> None:
        self._owner = _Owner(path, sensor_size=sensor_size, overwrite=overwrite)
        self.path = self._owner.path
        self._lock = threading.Lock()
        self._owner.views = [_camera_view(self._owner, camera_name(i)) for i in range(cameras)]
        self._sinks = [_LockedSink(v, self._lock) for v in self._owner.views]
        self._closed = False

    def camera(self, index: int) -> _LockedSink:
        """Return the sink camera ``index`` writes to (thread-safe)."""
        return self._sinks[index]

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Store a metadata record of the whole recording (e.g. ``evpr.sync``)."""
        with self._lock:
            self._owner.set_metadata(name, data)

    def write_nmea(self, t_us: int, sentence: str, *, frame_id: str | None = None) -> None:
        """Append one raw NMEA sentence of the rig's receiver (``/gps/nmea``, thread-safe)."""
        with self._lock:
            self._owner.write_nmea(t_us, sentence, frame_id=frame_id)

    def write_gps(self, fixes: npt.NDArray[np.void], *,
                  covariance: npt.NDArray[np.float64] | None = None,
                  frame_id: str | None = None) -> None:
        """Append GNSS fixes of the rig's receiver (``/gps/fix``, thread-safe)."""
        with self._lock:
            self._owner.write_gps(fixes, covariance=covariance, frame_id=frame_id)

    def close(self) -> None:
        """Write every camera's last events, the summary, and finish the file."""
        if self._closed:
            return
        self._closed = True
        with self._lock:
            owner = self._owner
            for view in owner.views:
                view.finish_events()
            firsts = [v._first_event_t for v in owner.views if v._first_event_t is not None]
            lasts = [v._last_t for v in owner.views if v._last_t is not None]
            # The summary record counts every camera's events.
            owner._n_events = sum(v._n_events for v in owner.views)
            owner._n_special = sum(v._n_special for v in owner.views)
            owner._first_event_t = min(firsts) if firsts else None
            owner._last_t = max(lasts) if lasts else None
            owner.close()

    def __enter__(self) -> MultiCameraWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
