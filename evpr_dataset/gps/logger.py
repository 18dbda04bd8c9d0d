"""``record --gps``: a GPS receiver's NMEA logged into the recording beside the camera.

:class:`GpsLogger` is a capture observer (:class:`~evpr_dataset.davis.capture.CaptureObserver`).
Its own thread reads the receiver (:mod:`~evpr_dataset.gps.sources`), stamps each chunk
with the host time it arrived at, cuts it into sentences and reads their fixes
(:mod:`~evpr_dataset.gps.sentences`); ``poll``, on the capture thread, writes what came
since the last call: every sentence raw on ``/gps/nmea`` and every fix on ``/gps/fix``.
``finish`` stops the thread and stores the ``evpr.gps`` metadata record: the receiver,
the totals and the GPS-to-host clock fit (:mod:`~evpr_dataset.gps.clock`).

Nothing a receiver does stops the recording.  Unplugged (or gpsd gone), it is opened
again once a second; garbage bytes, a wrong baud rate, no fix for minutes are counted.
The counts go into every ``/evpr/stats`` message (:meth:`GpsLogger.sink` wraps the
recording so that each stats message gets the GPS fields of its interval) and into the
status line (:meth:`GpsLogger.status_text`).
"""

from __future__ import annotations

import dataclasses
import enum
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol, cast

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis.capture import RecordingSink
from evpr_dataset.davis.device import Davis346
from evpr_dataset.events import EventArray
from evpr_dataset.gps.sentences import Fix, LineFramer, SentenceReader
from evpr_dataset.gps.sources import GpsUrl, NmeaSource, open_source, parse_gps_url
from evpr_dataset.samples import GPS_DTYPE, Frame, RecordingStats

GPS_METADATA = "evpr.gps"
"""Metadata record: the receiver's URL, totals and the GPS-to-host clock fit."""
RECONNECT_S = 1.0
SILENT_S = 2.0
"""A receiver that sent no sentence for this long is reported silent."""


class GpsState(enum.IntEnum):
    """``RecordingStats.gps_state``."""

    NONE = 0
    FIX = 1
    NO_FIX = 2
    SILENT = 3
    DISCONNECTED = 4


class GpsSink(RecordingSink, Protocol):
    """What the logger writes into (``RecordingWriter`` has these methods)."""

    def write_nmea(self, t_us: int, sentence: str, *, frame_id: str | None = None) -> None:
        """Append one raw sentence."""
        ...

    def write_gps(self, fixes: npt.NDArray[np.void], *,
                  covariance: npt.NDArray[np.float64] | None = None,
                  frame_id: str | None = None) -> None:
        """Append fixes."""
        ...


@dataclasses.dataclass
class _Totals:
    sentences: int = 0
    fixes: int = 0
    bad_bytes: int = 0
    disconnects: int = 0


class GpsLogger:
    """Log a GPS receiver into a recording (module notes); start it, then hand it to capture.

    Args:
        url: ``serial:///dev/ttyUSB0?baud=9600`` or ``gpsd://127.0.0.1:2947``.
        frame_id: ``header.frame_id`` of the GPS messages (the antenna's frame).
        clock_us: host time in µs since the Unix epoch (the recording's clock).
        source: a source to read instead of the one ``url`` names (tests).

    """

    def __init__(self, url: str, *, frame_id: str = "gps",
                 clock_us: Callable[[], int] | None = None,
                 source: NmeaSource | None = None) -> None:
        self.url: GpsUrl = parse_gps_url(url)
        self.frame_id = frame_id
        self._clock_us = clock_us or (lambda: time.time_ns() // 1000)
        self._source = source or open_source(self.url)
        self._queue: queue.SimpleQueue[tuple[int, str, Fix | None]] = queue.SimpleQueue()
        self._framer = LineFramer()
        self._reader = SentenceReader()
        self._lock = threading.Lock()
        self._totals = _Totals()  # cumulative; counted by the reader thread
        self._written = 0  # fixes written, counted on the capture thread
        self._reported = _Totals()  # what earlier stats messages already counted
        self._connected = False
        self._last_sentence_us: int | None = None
        self._last_error = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._finished = False
        self._started_us = self._clock_us()  # reset by start(): "no fix since" counts from it
        self.on_fix: Callable[[np.void], None] | None = None
        """Called from the capture thread with the newest fix each poll (the live view)."""

    # --- the reader thread ----------------------------------------------------------------

    def start(self) -> GpsLogger:
        """Start reading the receiver (a receiver that is not there yet is retried)."""
        if self._thread is None:
            self._started_us = self._clock_us()
            self._thread = threading.Thread(target=self._run, name="evpr-gps", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        was_connected = False
        while not self._stop.is_set():
            if not self._connected:
                try:
                    self._source.open()
                except OSError as exc:
                    self._lost(exc, count=was_connected)
                    was_connected = False
                    self._stop.wait(RECONNECT_S)
                    continue
                with self._lock:
                    self._connected = was_connected = True
            try:
                chunk = self._source.read()
            except OSError as exc:
                self._lost(exc, count=True)
                was_connected = False
                continue
            if chunk:
                self._take(self._clock_us(), chunk)
        self._source.close()

    def _lost(self, exc: OSError, *, count: bool) -> None:
        """Note that the receiver went away (or cannot be opened): one loss per outage."""
        self._source.close()
        with self._lock:
            self._connected = False
            self._last_error = str(exc) or type(exc).__name__
            if count or self._totals.disconnects == 0:
                self._totals.disconnects += 1

    def _take(self, t_us: int, chunk: bytes) -> None:
        sentences = self._framer.feed(chunk)
        for sentence in sentences:
            self._queue.put((t_us, sentence, self._reader.take(t_us, sentence)))
        with self._lock:
            self._totals.sentences += len(sentences)
            self._totals.bad_bytes = self._framer.bad_bytes
            if sentences:
                self._last_sentence_us = t_us

    # --- the capture observer ---------------------------------------------------------------

    def on_batch(self, device: Davis346, events: EventArray, frames: tuple[Frame, ...],
                 imu: npt.NDArray[np.void]) -> None:
        """Camera data is of no interest here."""

    def poll(self, sink: RecordingSink) -> None:
        """Write the sentences and fixes received since the last call (capture thread)."""
        items: list[tuple[int, str, Fix | None]] = []
        while True:
            try:
                items.append(self._queue.get_nowait())
            except queue.Empty:
                break
        if not items:
            return
        # The sink capture was handed: this logger's sink() wrapper, or a recording writer.
        gps_sink = cast(GpsSink, sink)
        for t_us, sentence, _fix in items:
            gps_sink.write_nmea(t_us, sentence, frame_id=self.frame_id)
        fixes = [fix for _t, _s, fix in items if fix is not None]
        if fixes:
            rows = np.array([f.row() for f in fixes], dtype=GPS_DTYPE)
            cov = np.array([f.covariance if f.covariance is not None else (np.nan,) * 9
                            for f in fixes], dtype=np.float64)
            gps_sink.write_gps(rows, covariance=cov, frame_id=self.frame_id)
            self._written += len(fixes)
            if self.on_fix is not None:
                self.on_fix(rows[-1])

    def finish(self, sink: RecordingSink) -> None:
        """Stop reading, write what is left and store the ``evpr.gps`` metadata."""
        if self._finished:
            return
        self._finished = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.poll(sink)
        sink.set_metadata(GPS_METADATA, self.metadata())

    def close(self) -> None:
        """Stop the reader thread without writing anything (the recording failed)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    # --- health ---------------------------------------------------------------------------

    @property
    def received(self) -> int:
        """Sentences received so far (written or still waiting for ``poll``)."""
        with self._lock:
            return self._totals.sentences

    def metadata(self) -> dict[str, Any]:
        """Return the ``evpr.gps`` record: URL, frame, totals, clock fit (None: no epoch).

        Call it once the reader has stopped (:meth:`finish` does).
        """
        fit = self._reader.clock.fit()
        with self._lock:
            totals = dataclasses.asdict(self._totals)
        return {"url": self.url.text, "frame_id": self.frame_id, **totals,
                "fixes": self._written, "unparsable": self._reader.unparsable,
                "last_error": self._last_error, "clock": None if fit is None else fit.to_dict()}

    def state(self, now_us: int | None = None) -> GpsState:
        """Return the receiver's state now."""
        now = self._clock_us() if now_us is None else now_us
        with self._lock:
            if not self._connected:
                return GpsState.DISCONNECTED
            last = self._last_sentence_us
        if last is None or now - last > SILENT_S * 1e6:
            return GpsState.SILENT
        fix = self._reader.last_fix_us
        return GpsState.FIX if fix is not None and now - fix <= SILENT_S * 1e6 else \
            GpsState.NO_FIX

    def no_fix_s(self, now_us: int | None = None) -> int:
        """Whole seconds since the last fix (since the start when none came); 0 with a fix."""
        now = self._clock_us() if now_us is None else now_us
        if self.state(now) is GpsState.FIX:
            return 0
        since = self._reader.last_fix_us or self._started_us
        return max(0, (now - since) // 1_000_000)

    def stats_fields(self) -> dict[str, int]:
        """Return one stats message's GPS fields: counts since the previous one, state now."""
        with self._lock:
            now = _Totals(self._totals.sentences, self._written, self._totals.bad_bytes,
                          self._totals.disconnects)
        before, self._reported = self._reported, now
        return {"gps_sentences": now.sentences - before.sentences,
                "gps_fixes": now.fixes - before.fixes,
                "gps_bad_bytes": now.bad_bytes - before.bad_bytes,
                "gps_disconnects": now.disconnects - before.disconnects,
                "gps_no_fix_s": min(self.no_fix_s(), 2**32 - 1),
                "gps_state": int(self.state())}

    def status_text(self) -> str:
        """Say in a few words for the status line: fix, satellites, or what is wrong."""
        state = self.state()
        with self._lock:
            bad, error = self._totals.bad_bytes, self._last_error
        if state is GpsState.FIX:
            sats = self._reader.satellites
            hdop = self._reader.hdop
            return ("GPS fix" + (f" {sats} sats" if sats is not None else "")
                    + (f" HDOP {hdop:.1f}" if hdop is not None else ""))
        if state is GpsState.NO_FIX:
            return f"GPS no fix {self.no_fix_s()} s"
        if state is GpsState.DISCONNECTED:
            return f"GPS unplugged ({error})" if error else "GPS unplugged"
        return (f"GPS silent, {bad / 1e3:.1f} kB garbage (wrong baud rate?)" if bad
                else "GPS silent")

    def sink(self, recording: GpsSink) -> GpsStatsSink:
        """Wrap the recording: its stats messages get the GPS fields (hand this to capture)."""
        for name in ("write_nmea", "write_gps"):
            if not callable(getattr(recording, name, None)):
                raise TypeError(f"{type(recording).__name__} has no {name}(): GPS needs a "
                                "recording writer")
        return GpsStatsSink(recording, self)


def gps_summary(meta: dict[str, Any]) -> str:
    """Say in one line what the ``evpr.gps`` record ``meta`` holds (``record``'s last words)."""
    clock = meta.get("clock")
    fit = ("no GPS time received" if clock is None else
           f"host clock {clock['offset_us'] / 1e6:+.3f} s from GPS time, drift "
           f"{clock['drift_ppm']:+.2f} ppm over {clock['span_s']:.0f} s")
    return (f"GPS {meta['url']}: {meta['sentences']:,} sentences, {meta['fixes']:,} fixes, "
            f"{meta['bad_bytes']:,} bad bytes, {meta['disconnects']} disconnects; {fit}")


class GpsStatsSink:
    """A recording whose ``write_stats`` adds the logger's GPS fields; all else passes on."""

    def __init__(self, inner: GpsSink, logger: GpsLogger) -> None:
        self.inner = inner
        self.logger = logger

    def write_stats(self, stats: RecordingStats) -> None:
        """Write one stats interval, with the GPS fields of the same interval."""
        self.inner.write_stats(dataclasses.replace(stats, **self.logger.stats_fields()))

    def write_events(self, events: EventArray) -> None:
        """Pass on."""
        self.inner.write_events(events)

    def write_frame(self, image: Frame) -> None:
        """Pass on."""
        self.inner.write_frame(image)

    def write_imu(self, samples: npt.NDArray[np.void]) -> None:
        """Pass on."""
        self.inner.write_imu(samples)

    def write_special(self, specials: npt.NDArray[np.void]) -> None:
        """Pass on."""
        self.inner.write_special(specials)

    def set_metadata(self, name: str, data: Any) -> None:
        """Pass on."""
        self.inner.set_metadata(name, data)

    def write_nmea(self, t_us: int, sentence: str, *, frame_id: str | None = None) -> None:
        """Pass on."""
        self.inner.write_nmea(t_us, sentence, frame_id=frame_id)

    def write_gps(self, fixes: npt.NDArray[np.void], *,
                  covariance: npt.NDArray[np.float64] | None = None,
                  frame_id: str | None = None) -> None:
        """Pass on."""
        self.inner.write_gps(fixes, covariance=covariance, frame_id=frame_id)
