"""What the live view shows, gathered while a capture runs and never slowing it down.

:class:`LiveView` rides along :func:`evpr_dataset.davis.capture` as a
:class:`~evpr_dataset.davis.capture.CaptureObserver`.  The capture thread only hands it
what was just written: :meth:`LiveView.on_batch` marks the most recent events of the
batch (at most :data:`MAX_EVENTS_PER_BATCH`) in a small pre-allocated plane of polarity
codes, one vectorised assignment, and keeps a reference to the batch's last APS frame;
:meth:`LiveView.on_status` keeps a minute of :class:`CaptureStatus`.  Nothing there
waits, encodes or allocates more than the batch's index array.

The web server's threads call :meth:`LiveView.snapshot`, at most every
``min_interval_s`` (20 Hz by default; more often the last snapshot is returned again, so
any number of browsers costs the same): it swaps the two planes, PNG-encodes the one the
capture just left (as grey codes the page colours) and clears it.  The swap takes no
lock: a batch being marked during the swap lands partly in the next picture, which a
viewer cannot tell.
A browser that asks slowly gets fewer pictures (each holding the events since the last
one); a browser that asks nothing costs nothing.
"""

from __future__ import annotations

import shutil
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from evpr_dataset.davis.capture import CaptureStatus, RecordingSink
from evpr_dataset.davis.device import Davis346
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.pictures import POLARITY_RGB, mark_latest
from evpr_dataset.recording.split import recording_bytes
from evpr_dataset.samples import Frame
from evpr_dataset.vpr.aps_frames import frame_to_rgb8

MAX_EVENTS_PER_BATCH = 1 << 16
"""Events of one batch drawn at most (its most recent): bounds the capture thread's work."""
HISTORY_S = 60.0
"""Seconds of capture status kept for the page's last-minute figures."""


CODE_STEP = 127
"""Grey level per polarity code in the event picture (0, 127, 254: easy to tell apart)."""


def _png(img: npt.NDArray[np.uint8]) -> bytes:
    """PNG of a grey or RGB picture, at the fastest zlib level: it lives 50 ms."""
    bgr = img if img.ndim == 2 else img[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover - OpenCV fails only on unsupported shapes
        raise ValueError(f"cannot PNG-encode an image of shape {img.shape}")
    return bytes(buf.tobytes())


@dataclass(frozen=True)
class Snapshot:
    """One picture of the live view: the state as JSON and the event picture as PNG.

    The picture holds polarity codes times :data:`CODE_STEP` as grey, which the page
    colours with the state's ``palette``: a third of the work of encoding colours, on the
    recorder's side.
    """

    number: int
    state: dict[str, Any]
    events_png: bytes


def gps_fields(fix: Mapping[str, Any] | np.void) -> dict[str, Any]:
    """Return a fix (a ``GPS_DTYPE`` record or a mapping with its fields) as JSON fields."""
    names = ("t", "latitude_deg", "longitude_deg", "altitude_m", "status")
    present = fix.dtype.names or () if isinstance(fix, np.void) else tuple(fix)
    values = {n: fix[n] for n in names if n in present}

    def num(v: Any) -> float | None:
        f = float(v)
        return None if np.isnan(f) else f

    return {
        "t_us": int(values["t"]) if "t" in values else None,
        "latitude_deg": num(values.get("latitude_deg", np.nan)),
        "longitude_deg": num(values.get("longitude_deg", np.nan)),
        "altitude_m": num(values.get("altitude_m", np.nan)),
        "status": int(values.get("status", 0)),  # a position without a status is a fix
    }


class LiveView:
    """A capture observer that the live page reads (see the module docstring).

    Args:
        sensor_size: the camera's ``(width, height)``.
        out: the recording being written (its size and the disk's free space are shown).
        min_interval_s: shortest time between two snapshots (0.05 s: 20 Hz).
        clock: seconds on a monotonic clock (tests pass their own).

    """

    def __init__(self, sensor_size: SensorSize, out: Path | None = None, *,
                 min_interval_s: float = 0.05,
                 clock: Callable[[], float] = time.monotonic) -> None:
        width, height = sensor_size
        self.sensor_size = (int(width), int(height))
        self.out = out
        self.min_interval_s = min_interval_s
        self._clock = clock
        self._planes = (np.zeros(width * height, np.uint8), np.zeros(width * height, np.uint8))
        self._active = 0
        self._last_t_us: int | None = None
        self._events_seen = 0
        self._frame: Frame | None = None
        self._frame_png: tuple[int, bytes] | None = None
        self._gps: dict[str, Any] | None = None
        self._localization: dict[str, Any] | None = None
        self._history: deque[tuple[float, CaptureStatus]] = deque()
        self._before: CaptureStatus | None = None  # the last status older than the minute
        self._finished = False
        self.errors = 0
        """Batches the view could not draw (counted, never raised into the capture)."""
        self._snap_lock = threading.Lock()
        self._snap: Snapshot | None = None
        self._snap_t = -np.inf
        self._snap_n = 0

    # --- the capture thread ---------------------------------------------------------

    def on_batch(self, device: Davis346, events: EventArray, frames: tuple[Frame, ...],
                 imu: npt.NDArray[np.void]) -> None:
        """Mark the batch's most recent events and keep its last frame (bounded work)."""
        try:
            if events.size:
                recent = events[-MAX_EVENTS_PER_BATCH:]
                mark_latest(self._planes[self._active], recent, self.sensor_size[0])
                self._last_t_us = int(recent["t"][-1])
                self._events_seen += int(events.size)
            if frames:
                self._frame = frames[-1]
        except Exception:  # an event outside the sensor: the recording goes on regardless
            self.errors += 1

    def poll(self, sink: RecordingSink) -> None:
        """Nothing to write: the view only reads."""

    def finish(self, sink: RecordingSink) -> None:
        """Note that the capture ended (the page says so)."""
        self._finished = True

    def on_status(self, status: CaptureStatus) -> None:
        """Keep one capture status (pass this as, or call it from, ``capture(on_status=)``)."""
        now = self._clock()
        self._history.append((now, status))
        while self._history and self._history[0][0] < now - HISTORY_S:
            self._before = self._history.popleft()[1]

    def show_gps(self, fix: Mapping[str, Any] | np.void | None) -> None:
        """Show this GNSS fix (a ``GPS_DTYPE`` record or a mapping of its fields; None: none).

        Any thread may call it (a GPS logger's reader, an observer's ``poll``).
        """
        self._gps = None if fix is None else gps_fields(fix)

    def show_localization(self, fields: Mapping[str, Any] | None) -> None:
        """Show this live localisation answer (JSON-ready fields; None: none).

        Any thread may call it (``evpr-dataset localize`` calls it for each answer); the
        page shows the fields it knows (reference place, distance, margin, latency, the
        answered and dropped counts) and the state carries them all.
        """
        self._localization = None if fields is None else dict(fields)

    # --- the server's threads -------------------------------------------------------

    def snapshot(self, *, fresh: bool = True) -> Snapshot:
        """Return the current picture, made afresh at most every ``min_interval_s``.

        ``fresh=False`` returns the last one made (if any): the picture of the figures a
        page has just been given.
        """
        with self._snap_lock:
            now = self._clock()
            if self._snap is not None and (
                    not fresh or now - self._snap_t < self.min_interval_s):
                return self._snap
            drawn = self._active
            self._active = 1 - drawn  # the capture marks the other plane from now on
            plane = self._planes[drawn]
            width, height = self.sensor_size
            png = _png(plane.reshape(height, width) * np.uint8(CODE_STEP))
            plane.fill(0)
            self._snap_n += 1
            self._snap = Snapshot(self._snap_n, self._state(), png)
            self._snap_t = now
            return self._snap

    def frame_png(self) -> tuple[int, bytes] | None:
        """Return the latest APS frame's index and PNG (encoded once per frame), or None."""
        frame = self._frame
        if frame is None:
            return None
        with self._snap_lock:
            cached = self._frame_png
            if cached is None or cached[0] != frame.index:
                cached = (frame.index, _png(frame_to_rgb8(frame)))
                self._frame_png = cached
            return cached

    def _state(self) -> dict[str, Any]:
        frame = self._frame
        # One copy (a single C call under the GIL) while the capture thread appends.
        history = list(self._history)
        return {
            "snapshot": self._snap_n,
            "sensor": {"width": self.sensor_size[0], "height": self.sensor_size[1]},
            "palette": POLARITY_RGB.tolist(), "code_step": CODE_STEP,
            "t_us": self._last_t_us,
            "events_seen": self._events_seen,
            "frame": None if frame is None else {
                "index": frame.index, "t_us": frame.t_us, "exposure_us": frame.exposure_us},
            "status": _status_fields(history[-1][1]) if history else None,
            "minute": _minute(history, self._before),
            "gps": self._gps,
            "localization": self._localization,
            "disk": self._disk(),
            "finished": self._finished,
            "view_errors": self.errors,
        }

    def _disk(self) -> dict[str, Any]:
        if self.out is None:
            return {"path": None, "file_bytes": None, "free_bytes": None}
        # A split set's folder counts all its parts.
        size: int | None = recording_bytes(self.out) if self.out.exists() else None
        try:
            free: int | None = shutil.disk_usage(self.out.parent).free
        except OSError:
            free = None
        return {"path": str(self.out), "file_bytes": size, "free_bytes": free}


def _status_fields(s: CaptureStatus) -> dict[str, Any]:
    return {
        "elapsed_s": s.elapsed_s, "events": s.events, "frames": s.frames,
        "imu_samples": s.imu_samples, "event_rate_hz": s.event_rate_hz,
        "frame_rate_hz": s.frame_rate_hz, "dropped_transfers": s.dropped_transfers,
        "dropped_events": s.dropped_events, "garbled_words": s.garbled_words,
        "queue_depth": s.queue_depth, "queue_capacity": s.queue_capacity,
        "queue_lag_ms": s.queue_lag_us / 1000,
    }


def _minute(history: Sequence[tuple[float, CaptureStatus]],
            before: CaptureStatus | None) -> dict[str, Any] | None:
    """Return the last minute's figures: the rate series, drops in it, the largest queue lag.

    Drop counters are cumulative: the minute's drops are their increase since ``before``
    (the last status older than the minute; none: since the start).
    """
    if not history:
        return None
    last = history[-1][1]
    rates = [s.event_rate_hz for _t, s in history]
    return {
        "span_s": history[-1][0] - history[0][0],
        "event_rate_hz": rates,
        "mean_event_rate_hz": float(np.mean(rates)),
        "max_event_rate_hz": float(np.max(rates)),
        "dropped_transfers": last.dropped_transfers - (
            before.dropped_transfers if before is not None else 0),
        "dropped_events": last.dropped_events - (
            before.dropped_events if before is not None else 0),
        "max_queue_lag_ms": max(s.queue_lag_us for _t, s in history) / 1000,
        "max_queue_depth": max(s.queue_depth for _t, s in history),
    }
