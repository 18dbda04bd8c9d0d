"""Running a :class:`~evpr_dataset.localize.core.Localizer` beside a recording or a replay.

:class:`LocalizeObserver` rides along :func:`evpr_dataset.davis.capture` as a
:class:`~evpr_dataset.davis.capture.CaptureObserver`: ``on_batch`` only puts the batch
on a queue to the worker, a child process (by default; its numpy work would otherwise
hold the interpreter lock the camera's reader thread needs, and the camera would drop
events) that feeds the localizer (windows, images, descriptors, matches) and sends the
answers back; a thread publishes each on an :class:`AnswerBus` as it comes, and ``poll``
writes them into the recording from the capture thread (``/evpr/localization``).  The
recording never waits for the worker: while the worker is more than
``max_backlog_events`` behind, batches are not handed over (they are still recorded),
the places they held are counted as dropped and the windows start afresh after them.

:func:`replay` feeds a recording at ``speed`` times real time (0: as fast as possible,
on the calling thread, so nothing is ever dropped and the answers are those of ``eval``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import multiprocessing as mp
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.localize.answers import Answer, AnswerBus, Tally
from evpr_dataset.localize.core import Localizer

if TYPE_CHECKING:
    from evpr_dataset.localize.session import Plan

LOCALIZATION_METADATA = "evpr.localization"
"""Metadata record with the run's summary, written at the end of a recording."""


class LocalizeObserver:
    """Live localisation beside a capture (see the module docstring).

    Args:
        plan: what to localise against (the localiser is built by the worker).
        sensor_size: ``(width, height)`` of the stream.
        bus: where answers go as they come.
        tally: counts them (latencies, late, P@100R).
        record: write the answers into the recording (``sink.write_localization``).
        process: run the worker in a child process (the default), so that its numpy work
            never holds the capture's interpreter lock; False: a thread of this process.
        unix_clock: stream times are µs since the Unix epoch (a camera's): the latency
            runs from them; False: no latency.
        max_backlog_events: events the worker may fall behind before batches are no
            longer handed over (they are still recorded).
        ready_timeout_s: how long to wait for the worker to start (a child process
            imports and builds its localiser first: seconds), so that the first places of
            the stream do not wait for it.

    """

    def __init__(self, plan: Plan, sensor_size: SensorSize, *, bus: AnswerBus | None = None,
                 tally: Tally | None = None, record: bool = False, process: bool = True,
                 unix_clock: bool = True, max_backlog_events: int = 4_000_000,
                 ready_timeout_s: float = 600.0) -> None:
        self.bus = bus or AnswerBus()
        self.tally = tally or Tally()
        self.record = record
        self.max_backlog_events = max_backlog_events
        self.skipped_events = 0  # events the worker was not handed (all recorded)
        self.errors = 0
        self.worker: dict[str, Any] = {}  # the worker's own figures, when it is done
        self._sent = 0
        self._gap_to_us: int | None = None
        self._out: queue.SimpleQueue[Answer] = queue.SimpleQueue()
        self._closed = self._failed = False
        ctx = mp.get_context("spawn")
        if process:
            self._consumed: Any = ctx.Value("q", 0)
            self._in: Any = ctx.Queue()
            self._results: Any = ctx.Queue()
            self._proc: Any = ctx.Process(
                target=_work, name="evpr-localize", daemon=True,
                args=(plan, sensor_size, unix_clock, self._in, self._results, self._consumed))
            with _worker_env():
                self._proc.start()
        else:
            self._consumed = _Counter()
            self._in = queue.SimpleQueue()
            self._results = queue.SimpleQueue()
            self._proc = threading.Thread(
                target=_work, name="evpr-localize", daemon=True,
                args=(plan, sensor_size, unix_clock, self._in, self._results, self._consumed))
            self._proc.start()
        self._wait_ready(ready_timeout_s)
        self._receiver = threading.Thread(target=self._receive, name="evpr-localize-answers",
                                          daemon=True)
        self._receiver.start()

    # --- the capture thread -------------------------------------------------------------

    def on_batch(self, device: object, events: EventArray, frames: tuple[Any, ...],
                 imu: npt.NDArray[np.void]) -> None:
        """Hand the batch's events to the worker, unless it is too far behind."""
        if not events.size or self._closed:
            return
        if self._sent - self._consumed.value > self.max_backlog_events:
            self.skipped_events += int(events.size)
            self._gap_to_us = int(events["t"][-1])
            return
        if self._gap_to_us is not None:
            self._in.put(("gap", self._gap_to_us))
            self._gap_to_us = None
        # The hand-over time goes along, for the stages of the latency.
        self._in.put(("events", events, time.time()))
        self._sent += int(events.size)

    def on_fix(self, fix: np.void) -> None:
        """Hand a GNSS fix (``GPS_DTYPE``) to the worker: places every N metres.

        Set as a :class:`~evpr_dataset.gps.logger.GpsLogger`'s ``on_fix``; it is called
        on the capture thread, in order with the batches.
        """
        if not self._closed:
            self._in.put(("fix", (int(fix["t"]), float(fix["latitude_deg"]),
                                  float(fix["longitude_deg"]), int(fix["status"]))))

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
            except Exception:
                self.errors += 1

    def finish(self, sink: object) -> None:
        """Let the worker answer what is left, write it and the summary."""
        self.close()
        self.poll(sink)
        setter = getattr(sink, "set_metadata", None)
        if self.record and setter is not None:
            try:
                setter(LOCALIZATION_METADATA, self.summary())
            except Exception:
                self.errors += 1

    # --- the worker ---------------------------------------------------------------------

    def close(self, timeout_s: float | None = None) -> None:
        """Stop the worker after it has answered every event handed over."""
        if not self._closed:
            self._closed = True
            self._in.put(None)
        self._receiver.join(timeout_s)
        if self._failed:  # a worker that never started waits for nothing
            if isinstance(self._proc, BaseProcess) and self._proc.is_alive():
                self._proc.terminate()
            return
        self._proc.join(timeout_s)

    def _wait_ready(self, timeout_s: float) -> None:
        try:
            kind, payload = self._results.get(timeout=timeout_s)
        except queue.Empty:
            kind, payload = "done", {"errors": 1, "error": "the worker did not start"}
        if kind == "done":  # it could not build its localiser
            self._closed = self._failed = True
            self.worker = payload
            self._results.put(("done", payload))

    def _receive(self) -> None:
        while True:
            kind, payload = self._results.get()
            if kind == "done":
                self.worker = payload
                return
            now = time.time()
            for a in payload:
                if math.isfinite(a.made_s):
                    a = dataclasses.replace(a, stages={**a.stages,
                                                       "emit": (now - a.made_s) * 1e3})
                self.tally.add(a)
                self.bus.publish(a)
                self._out.put(a)

    def summary(self) -> dict[str, Any]:
        """Return the run's figures: answers, drops, latency percentiles, P@100R."""
        w = self.worker
        errors = self.errors + self.bus.errors + int(w.get("errors", 0))
        return self.tally.summary(
            dropped=int(w.get("dropped", 0)), places=w.get("places"),
            extra={"skipped_events": self.skipped_events, "restarts": w.get("restarts", 0),
                   "worker_cpu_s": w.get("cpu_s"),
                   "errors": errors, **({"error": w["error"]} if w.get("error") else {})})


WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1",
              "MALLOC_MMAP_THRESHOLD_": str(32 << 20), "MALLOC_TRIM_THRESHOLD_": str(64 << 20)}
"""Environment of the worker process (a user's own values win).  One place's matrix
products (the SAD thumbnails) are small: on two loaded cores, OpenBLAS waking a second
thread for them took 9x longer than one thread doing the arithmetic (72 against 8 ms
per place), and the second thread takes CPU from the capture.  A window's temporaries
are arrays of a few MB, which glibc's malloc maps fresh from the kernel and unmaps
again each time: the high-pass image of a 280 000-event window (the paper's T140ms at
2 Mev/s) took some 3 900 page faults and about 9 ms of system time on top of 30 ms;
keeping such blocks on the heap (below 32 MiB, up to 64 MiB of it free) takes none."""


@contextlib.contextmanager
def _worker_env() -> Iterator[None]:
    """Set :data:`WORKER_ENV` while a spawned worker starts (it inherits the environment)."""
    added = {k: v for k, v in WORKER_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


class _Counter:
    """What a worker thread counts into (a process gets a shared ``Value``)."""

    def __init__(self) -> None:
        self.value = 0

    def get_lock(self) -> contextlib.nullcontext[None]:
        return contextlib.nullcontext()


def _unix_seconds(t_us: int) -> float:
    return t_us / 1e6


def _work(plan: Plan, sensor_size: SensorSize, unix_clock: bool, inbox: Any, results: Any,
          consumed: Any) -> None:
    """Feed the localiser what comes in and send the answers back (the worker)."""
    stats: dict[str, Any] = {"errors": 0}
    try:
        loc = plan.localizer(sensor_size)
        if unix_clock:
            loc.wall_of = _unix_seconds
    except Exception as exc:  # said in the summary; the recording goes on without it
        stats.update(errors=1, error=f"{type(exc).__name__}: {exc}")
        results.put(("done", stats))
        return
    results.put(("ready", None))
    cpu0 = time.process_time()  # from here on: the stream's work, not the start-up
    while True:
        item = inbox.get()
        try:
            if item is None:
                results.put(("answers", loc.finish()))
                break
            kind, payload, *more = item
            if kind == "fix":
                answers = loc.add_fix(*payload)
                if answers:
                    results.put(("answers", answers))
                continue
            if kind == "gap":
                loc.restart()
                loc.skip_to(payload)
                continue
            answers = loc.feed(payload, sent_s=more[0] if more else math.nan)
            with consumed.get_lock():
                consumed.value += int(payload.size)
            if answers:
                results.put(("answers", answers))
        except Exception as exc:
            stats["errors"] += 1
            stats["error"] = f"{type(exc).__name__}: {exc}"
            if item is None:
                break
    stats.update(dropped=loc.dropped, restarts=loc.restarts, places=loc.places.total)
    if isinstance(inbox, queue.SimpleQueue):  # a thread: the process's time is not its own
        stats["cpu_s"] = None
    else:
        stats["cpu_s"] = round(time.process_time() - cpu0, 3)
    results.put(("done", stats))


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
                    localizer.wall_of = _replay_clock(wall0, t_start, speed)
                assert t_start is not None
                due = wall0 + (int(batch["t"][-1]) - t_start) / (speed * 1e6)
                delay = due - time.time()
                if delay > 0:
                    time.sleep(delay)
            emit(localizer.feed(batch))
        emit(localizer.finish())
    return tally


def _replay_clock(wall0: float, t0_us: int, speed: float) -> Callable[[int], float]:
    """Return when a replayed stream time is due on the wall clock (s)."""
    def wall_of(t_us: int) -> float:
        return wall0 + (t_us - t0_us) / (speed * 1e6)
    return wall_of
