"""Running a :class:`~evpr_dataset.localize.core.Localizer` beside a recording or a replay.

:class:`LocalizeObserver` rides along :func:`evpr_dataset.davis.capture` as a
:class:`~evpr_dataset.davis.capture.CaptureObserver`: ``on_batch`` only appends the
batch to a bounded hand-over queue; a worker thread feeds the localizer (windows, images,
descriptors, matches) and publishes each answer on an :class:`AnswerBus`; ``poll``
writes the answers into the recording from the capture thread (``/evpr/localization``).
The recording never waits for the worker: when the worker falls more than
``max_backlog_events`` behind, the oldest batches go from the hand-over queue (never from
the recording), the places they held are counted as dropped and the windows start afresh.

:func:`replay` feeds a recording at ``speed`` times real time (0: as fast as possible,
on the calling thread, so nothing is ever dropped and the answers are those of ``eval``).
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.events import EventArray
from evpr_dataset.localize.answers import Answer, AnswerBus, Tally
from evpr_dataset.localize.core import Localizer

LOCALIZATION_METADATA = "evpr.localization"
"""Metadata record with the run's summary, written at the end of a recording."""


class LocalizeObserver:
    """Live localisation beside a capture (see the module docstring).

    Args:
        localizer: answers the places; used by the worker thread only.
        bus: where answers go as they come.
        tally: counts them (latencies, late, P@100R).
        record: write the answers into the recording (``sink.write_localization``).
        max_backlog_events: events the worker may fall behind before batches are dropped
            from the hand-over queue.

    """

    def __init__(self, localizer: Localizer, *, bus: AnswerBus | None = None,
                 tally: Tally | None = None, record: bool = False,
                 max_backlog_events: int = 20_000_000) -> None:
        self.localizer = localizer
        self.bus = bus or AnswerBus()
        self.tally = tally or Tally()
        self.record = record
        self.max_backlog_events = max_backlog_events
        self.skipped_events = 0  # handed-over events the worker never saw (all recorded)
        self.errors = 0
        self.error: str | None = None
        self._pending: deque[EventArray] = deque()
        self._backlog = 0
        self._gap_to_us: int | None = None
        self._cond = threading.Condition()
        self._stop = False
        self._out: queue.SimpleQueue[Answer] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name="evpr-localize", daemon=True)
        self._thread.start()

    # --- the capture thread -------------------------------------------------------------

    def on_batch(self, device: object, events: EventArray, frames: tuple[Any, ...],
                 imu: npt.NDArray[np.void]) -> None:
        """Hand the batch's events to the worker (O(1); the oldest go when it lags)."""
        if not events.size:
            return
        with self._cond:
            self._pending.append(events)
            self._backlog += int(events.size)
            while self._backlog > self.max_backlog_events and len(self._pending) > 1:
                gone = self._pending.popleft()
                self._backlog -= int(gone.size)
                self.skipped_events += int(gone.size)
                self._gap_to_us = int(gone["t"][-1])
            self._cond.notify()

    def poll(self, sink: object) -> None:
        """Write the answers made since the last call into the recording."""
        write = getattr(sink, "write_localization", None) if self.record else None
        while True:
            try:
                answer = self._out.get_nowait()
            except queue.Empty:
                return
            if write is None:
                continue
            try:
                for rec in answer.records():
                    write(answer.t_us, rec)
            except Exception:  # noqa: BLE001 - the recording goes on without this answer
                self.errors += 1

    def finish(self, sink: object) -> None:
        """Let the worker answer what is left, write it and the summary."""
        self.close()
        self.poll(sink)
        setter = getattr(sink, "set_metadata", None)
        if self.record and setter is not None:
            try:
                setter(LOCALIZATION_METADATA, self.summary())
            except Exception:  # noqa: BLE001 - never end a recording over its summary
                self.errors += 1

    # --- the worker ---------------------------------------------------------------------

    def close(self, timeout_s: float | None = None) -> None:
        """Stop the worker after it has answered every event handed over."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout_s)

    def _work(self) -> None:
        loc = self.localizer
        while True:
            with self._cond:
                while not self._pending and not self._stop:
                    self._cond.wait()
                batches = list(self._pending)
                self._pending.clear()
                self._backlog = 0
                gap, self._gap_to_us = self._gap_to_us, None
                stop = self._stop
            try:
                if gap is not None:
                    loc.restart()
                    loc.skip_to(gap)
                for events in batches:
                    self._emit(loc.feed(events))
                if stop:
                    self._emit(loc.finish())
                    return
            except Exception as exc:  # noqa: BLE001 - a failing worker must not end the capture
                self.errors += 1
                self.error = f"{type(exc).__name__}: {exc}"
                if stop:
                    return

    def _emit(self, answers: list[Answer]) -> None:
        for a in answers:
            self.tally.add(a)
            self.bus.publish(a)
            self._out.put(a)

    def summary(self) -> dict[str, Any]:
        """The run's figures: answers, drops, latency percentiles, P@100R."""
        loc = self.localizer
        return self.tally.summary(
            dropped=loc.dropped, places=loc.places.total,
            extra={"skipped_events": self.skipped_events, "restarts": loc.restarts,
                   "errors": self.errors + self.bus.errors,
                   **({"error": self.error} if self.error else {})})


def replay(localizer: Localizer, path: Path, *, speed: float = 0.0,
           bus: AnswerBus | None = None, tally: Tally | None = None,
           batch_us: int = 10_000, stop: Callable[[], bool] | None = None,
           start_us: int | None = None) -> Tally:
    """Feed the recording ``path`` to ``localizer`` at ``speed`` × real time (0: at once).

    At ``speed > 0`` batches are released when their last event is due on the wall clock
    and the latency runs from that moment; at 0 the latency is NaN and only the compute
    time counts.  Returns the tally of the answers (each also goes to ``bus``).
    """
    from evpr_dataset.recording import RecordingReader

    bus = bus or AnswerBus()
    tally = tally or Tally()

    def emit(answers: list[Answer]) -> None:
        for a in answers:
            tally.add(a)
            bus.publish(a)

    with RecordingReader(path) as reader:
        wall0: float | None = None
        t_start: int | None = None
        for batch in reader.iter_events(batch_us=batch_us, start_us=start_us):
            if not batch.size:
                continue
            if stop is not None and stop():
                break
            if speed > 0:
                if wall0 is None:
                    wall0, t_start = time.time(), int(batch["t"][0])
                    origin, w0 = t_start, wall0
                    localizer.wall_of = lambda t: w0 + (t - origin) / (speed * 1e6)
                assert t_start is not None
                due = wall0 + (int(batch["t"][-1]) - t_start) / (speed * 1e6)
                delay = due - time.time()
                if delay > 0:
                    time.sleep(delay)
            emit(localizer.feed(batch))
        emit(localizer.finish())
    return tally
