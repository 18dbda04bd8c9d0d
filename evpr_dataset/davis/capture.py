"""Recording a running camera into a sink (a :class:`evpr_dataset.recording.RecordingWriter`).

The driver does not import the recording package (DESIGN §2 layering); it writes to any
object with the writer's methods (:class:`RecordingSink`).  :func:`capture` loops over
the camera's batches, writes events, frames, IMU samples and special events, writes one
:class:`~evpr_dataset.samples.RecordingStats` per device-time second, stores the device
configuration as metadata at the start and again, with the clock report and totals, at
the end, and reports a live :class:`CaptureStatus`.  Ctrl-C and an unplugged camera both
end it cleanly: everything received is written first.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis.decoder import DecoderStats
from evpr_dataset.davis.device import Davis346, DeviceBatch
from evpr_dataset.davis.errors import (
    CameraError,
    DeviceConfigError,
    DeviceDisconnectedError,
    DeviceStateError,
)
from evpr_dataset.events import EventArray, time_slice
from evpr_dataset.samples import Frame, RecordingStats

DEVICE_METADATA = "evpr.device"
"""Metadata record with the camera, its configuration and the host↔device clock."""
CAPTURE_METADATA = "evpr.capture"
"""Metadata record written at the end: why the capture stopped and its totals."""


class RecordingSink(Protocol):
    """What :func:`capture` writes to (``RecordingWriter`` has exactly these methods)."""

    def write_events(self, events: EventArray) -> None:
        """Append events (sorted, after earlier ones)."""
        ...

    def write_frame(self, image: Frame) -> None:
        """Append one APS frame."""
        ...

    def write_imu(self, samples: npt.NDArray[np.void]) -> None:
        """Append IMU samples."""
        ...

    def write_special(self, specials: npt.NDArray[np.void]) -> None:
        """Append special events."""
        ...

    def write_stats(self, stats: RecordingStats) -> None:
        """Append one interval of recording health."""
        ...

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Store a named metadata record."""
        ...


class CaptureObserver(Protocol):
    """Something that rides along a capture: a GPS logger, a live view, auto-exposure.

    :func:`capture` calls every observer from its own thread, in this order: ``on_batch``
    after each batch is written (with exactly what was written, after the duration
    limit), ``poll`` once per loop turn (also when no batch came, at least every 0.5 s)
    so an observer can write data of its own into the sink from the capture thread (the
    sink is not thread-safe), and ``finish`` once at the end, before the last metadata.
    Observers must return quickly and must not raise: a slow or broken observer would
    slow or end the recording, so each one absorbs its own errors and counts them.
    """

    def on_batch(self, device: Davis346, events: EventArray, frames: tuple[Frame, ...],
                 imu: npt.NDArray[np.void]) -> None:
        """See what was just written (events in time order)."""
        ...

    def poll(self, sink: RecordingSink) -> None:
        """Write side data (e.g. GPS sentences received since the last call)."""
        ...

    def finish(self, sink: RecordingSink) -> None:
        """Write what is left and any metadata of the observer's own."""
        ...


@dataclass(frozen=True)
class CaptureStatus:
    """Live figures for a status line (rates over the last status interval)."""

    elapsed_s: float
    events: int
    frames: int
    imu_samples: int
    event_rate_hz: float
    frame_rate_hz: float
    imu_rate_hz: float
    dropped_transfers: int
    dropped_bytes: int
    dropped_events: int
    garbled_words: int
    queue_depth: int
    queue_capacity: int
    queue_lag_us: int = 0
    """The largest queue lag (a transfer's arrival to its decoding) since the last status."""


@dataclass(frozen=True)
class CaptureResult:
    """How a capture ended.  ``stop_reason``: duration, interrupted, disconnected, ended."""

    stop_reason: str
    duration_s: float
    events: int
    frames: int
    imu_samples: int
    special_events: int
    usb_bytes: int
    dropped_transfers: int
    dropped_bytes: int
    dropped_events: int
    stalls: int
    decoder: DecoderStats
    max_lag_us: int
    mean_lag_us: float
    max_queue_depth: int
    device_dropped_events: int = 0
    error: CameraError | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form (the error as its message)."""
        d = {f: getattr(self, f) for f in self.__dataclass_fields__ if f not in
             ("decoder", "error")}
        d["decoder"] = self.decoder.to_dict()
        d["error"] = str(self.error) if self.error else None
        return d


class _Second:
    """Counters of one device-time second of /evpr/stats."""

    def __init__(self, start_us: int) -> None:
        self.start_us = start_us
        self.events = self.frames = self.imu = self.transfers = self.bytes = 0


def capture(
    device: Davis346,
    sink: RecordingSink,
    *,
    duration_s: float | None = None,
    on_status: Callable[[CaptureStatus], None] | None = None,
    status_interval_s: float = 0.5,
    monotonic: Callable[[], float] = time.monotonic,
    extra_metadata: Mapping[str, Any] | None = None,
    stop_requested: Callable[[], bool] | None = None,
    observers: Sequence[CaptureObserver] = (),
) -> CaptureResult:
    """Start ``device`` (if needed) and record it into ``sink`` until a stop condition.

    Stops after ``duration_s`` seconds of device time (events at or after the limit are
    not written), on Ctrl-C (``KeyboardInterrupt``), or when the camera disconnects or
    its stream ends, or when ``stop_requested()`` turns true (a signal handler's flag:
    safer than an exception arriving in the middle of a write); the camera is stopped and
    everything already received is written in every case.  ``observers`` ride along (see
    :class:`CaptureObserver`).  Exceptions other than camera
    errors propagate after the camera is stopped.  A ``duration_s`` that is not a positive
    number of seconds raises :class:`~evpr_dataset.davis.errors.DeviceConfigError`.
    """
    if duration_s is not None and not 0 < duration_s < math.inf:
        raise DeviceConfigError(f"duration_s = {duration_s} must be positive (seconds), "
                                "or None to record until stopped")
    if not device.running:
        device.start()
    return _Capture(device, sink, duration_s=duration_s, on_status=on_status,
                    status_interval_s=status_interval_s, monotonic=monotonic,
                    extra_metadata=extra_metadata, stop_requested=stop_requested,
                    observers=observers).run()


class _Capture:
    """One run of :func:`capture`: what it has written so far, and one method per step."""

    def __init__(self, device: Davis346, sink: RecordingSink, *, duration_s: float | None,
                 on_status: Callable[[CaptureStatus], None] | None, status_interval_s: float,
                 monotonic: Callable[[], float], extra_metadata: Mapping[str, Any] | None,
                 stop_requested: Callable[[], bool] | None,
                 observers: Sequence[CaptureObserver] = ()) -> None:
        if device.anchor is None:
            raise DeviceStateError("the camera streams without a clock anchor (its start() "
                                   "sets one); stop it and start it again")
        self.device = device
        self.sink = sink
        self.on_status = on_status
        self.status_interval_s = status_interval_s
        self.monotonic = monotonic
        self.extra_metadata = extra_metadata
        self.stop_requested = stop_requested
        self.observers = tuple(observers)
        self.t0 = device.anchor.host_time_us
        self.limit = None if duration_s is None else self.t0 + round(duration_s * 1e6)
        self.events = self.frames = self.imu = self.special = self.bytes = 0
        self.lag_max, self.lag_sum, self.lag_n = 0, 0.0, 0
        self.second = _Second(self.t0)
        self.last: DeviceBatch | None = None
        self.reason = "ended"
        self.error: CameraError | None = None
        self.status_t = 0.0
        self.status_counts = (0, 0, 0)
        self.status_lag = 0
        # Decoder and queue counters are cumulative; each stats second records its increase.
        self.prev_garbled = self.prev_incomplete = self.prev_dropped = 0

    def run(self) -> CaptureResult:
        """Record until a stop condition; finish the stats and metadata; say how it ended."""
        self.sink.set_metadata(DEVICE_METADATA, self._metadata())
        self.status_t = self.monotonic()
        try:
            self._loop()
        except KeyboardInterrupt:
            self.reason = "interrupted"
        finally:
            self.device.stop()
        if self.reason == "interrupted":
            self._drain()  # everything the reader had received before the stop
        last = self.last
        end_us = last.end_time_us if last is not None else self.t0
        if self.limit is not None and self.reason == "duration":
            end_us = self.limit
        if last is not None and end_us > self.second.start_us:
            self._flush_second(end_us, last)
        for observer in self.observers:
            observer.poll(self.sink)
            observer.finish(self.sink)
        result = self._result(end_us)
        self.sink.set_metadata(DEVICE_METADATA, self._metadata())
        self.sink.set_metadata(CAPTURE_METADATA, result.to_dict())
        return result

    def _metadata(self) -> dict[str, Any]:
        """Return the device record: the camera's metadata plus the caller's extra entries."""
        meta = self.device.metadata()
        if self.extra_metadata:
            meta.update(self.extra_metadata)
        return meta

    def _loop(self) -> None:
        """Write batches until the duration, a stop request, a camera error or the end."""
        while True:
            batch = self._read(timeout_s=0.5)
            for observer in self.observers:
                observer.poll(self.sink)
            if self.error is not None:
                return
            if batch is not None and self._write(batch):
                self.reason = "duration"
                return
            if self.stop_requested is not None and self.stop_requested():
                self.reason = "interrupted"
                return
            if batch is None:
                if self.device.stream_ended:
                    self.reason = "ended"
                    return
                continue
            self._report_status(batch)

    def _drain(self) -> None:
        """Write what the camera delivered before it stopped."""
        while True:
            batch = self._read(timeout_s=0.0)
            if batch is None or self._write(batch):
                return

    def _read(self, *, timeout_s: float) -> DeviceBatch | None:
        """Read the next batch; a camera error ends the capture (kept in :attr:`error`)."""
        try:
            return self.device.read(timeout_s=timeout_s)
        except CameraError as exc:
            self.error = exc
            self.reason = "disconnected" if isinstance(exc, DeviceDisconnectedError) else "error"
            return None

    def _write(self, batch: DeviceBatch) -> bool:
        """Write a batch; True when the duration limit was reached."""
        self.last = batch
        limit = self.limit
        events, frames, imu, special = batch.events, batch.frames, batch.imu, batch.special
        done = limit is not None and batch.end_time_us >= limit
        if limit is not None:
            events = time_slice(events, None, limit)
            frames = tuple(f for f in frames if f.t_us < limit)
            imu = imu[imu["t"] < limit]
            special = special[special["t"] < limit]
        self._count_seconds(batch, events["t"], frames, imu["t"])
        if events.size:
            self.sink.write_events(events)
        for frame in frames:
            self.sink.write_frame(frame)
        if imu.size:
            self.sink.write_imu(imu)
        if special.size:
            self.sink.write_special(special)
        for observer in self.observers:
            observer.on_batch(self.device, events, frames, imu)
        self.events += int(events.size)
        self.frames += len(frames)
        self.imu += int(imu.size)
        self.special += int(special.size)
        self.bytes += batch.bytes
        self.lag_max = max(self.lag_max, batch.max_lag_us)
        self.status_lag = max(self.status_lag, batch.max_lag_us)
        self.lag_sum += batch.mean_lag_us * batch.transfers
        self.lag_n += batch.transfers
        return done

    def _count_seconds(self, batch: DeviceBatch, ev_t: npt.NDArray[np.int64],
                       frames: tuple[Frame, ...], imu_t: npt.NDArray[np.int64]) -> None:
        """Add a batch to the stats seconds, writing each second the batch completes.

        Stats seconds follow device time: events, frames and IMU samples count in the
        second they happened in, transfers and bytes in the second their batch ended.
        """
        limit = self.limit
        fr_t = np.array([f.t_us for f in frames], dtype=np.int64)
        while True:
            second = self.second
            boundary = second.start_us + 1_000_000
            if batch.end_time_us < boundary or (limit is not None and boundary > limit):
                break
            second.events += int(np.searchsorted(ev_t, boundary))
            second.frames += int(np.count_nonzero(fr_t < boundary))
            second.imu += int(np.count_nonzero(imu_t < boundary))
            ev_t = ev_t[np.searchsorted(ev_t, boundary):]
            fr_t, imu_t = fr_t[fr_t >= boundary], imu_t[imu_t >= boundary]
            self._flush_second(boundary, batch)
            self.second = _Second(boundary)
        second = self.second
        second.events += int(ev_t.size)
        second.frames += int(fr_t.size)
        second.imu += int(imu_t.size)
        second.transfers += batch.transfers
        second.bytes += batch.bytes

    def _flush_second(self, end_us: int, batch: DeviceBatch) -> None:
        """Write the current stats second, ending at ``end_us``."""
        second = self.second
        garbled = batch.decoder.garbled_words
        incomplete = batch.decoder.incomplete_frames
        self.sink.write_stats(RecordingStats(
            interval_start_us=second.start_us, interval_end_us=end_us, events=second.events,
            frames=second.frames, imu_samples=second.imu, usb_transfers=second.transfers,
            usb_bytes=second.bytes,
            dropped_words=(batch.dropped_bytes - self.prev_dropped) // 2,
            garbled_words=garbled - self.prev_garbled,
            incomplete_frames=incomplete - self.prev_incomplete,
            queue_depth=batch.queue_depth, queue_capacity=batch.queue_capacity,
        ))
        self.prev_garbled, self.prev_incomplete = garbled, incomplete
        self.prev_dropped = batch.dropped_bytes

    def _report_status(self, batch: DeviceBatch) -> None:
        """Call ``on_status`` when a status interval has passed since the last call."""
        now = self.monotonic()
        if self.on_status is None or now - self.status_t < self.status_interval_s:
            return
        dt = now - self.status_t
        counts = (self.events, self.frames, self.imu)
        before = self.status_counts
        self.on_status(CaptureStatus(
            elapsed_s=(batch.end_time_us - self.t0) / 1e6, events=counts[0],
            frames=counts[1], imu_samples=counts[2],
            event_rate_hz=(counts[0] - before[0]) / dt,
            frame_rate_hz=(counts[1] - before[1]) / dt,
            imu_rate_hz=(counts[2] - before[2]) / dt,
            dropped_transfers=batch.dropped_transfers,
            dropped_bytes=batch.dropped_bytes, dropped_events=batch.dropped_events,
            garbled_words=batch.decoder.garbled_words, queue_depth=batch.queue_depth,
            queue_capacity=batch.queue_capacity, queue_lag_us=self.status_lag))
        self.status_t, self.status_counts, self.status_lag = now, counts, 0

    def _result(self, end_us: int) -> CaptureResult:
        """How the capture ended, with its totals (the last batch holds the counters)."""
        last = self.last
        return CaptureResult(
            stop_reason=self.reason, duration_s=max(0, end_us - self.t0) / 1e6,
            events=self.events, frames=self.frames, imu_samples=self.imu,
            special_events=self.special, usb_bytes=self.bytes,
            dropped_transfers=last.dropped_transfers if last is not None else 0,
            dropped_bytes=last.dropped_bytes if last is not None else 0,
            dropped_events=last.dropped_events if last is not None else 0,
            stalls=last.stalls if last is not None else 0,
            decoder=last.decoder if last is not None else DecoderStats(),
            max_lag_us=self.lag_max,
            mean_lag_us=self.lag_sum / self.lag_n if self.lag_n else 0.0,
            max_queue_depth=self.device.queue_max_depth,
            device_dropped_events=self.device.device_statistics.get("dvs_dropped", 0),
            error=self.error,
        )
