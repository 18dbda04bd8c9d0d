"""What live place recognition answers, who hears it, and the summary at the end.

An :class:`Answer` per place: the best reference place of each method asked for (the
ensemble, the approximate ensemble), its distance and margin to the second best, the
window each member used, and how long it took.  :class:`AnswerBus` hands answers to
subscribers as they come (the JSON-lines printer, the status line, a live view page);
:class:`Tally` adds up latencies, drops and, with a ground truth, P@100R.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.vpr.metrics import precision_at_100_recall


@dataclass(frozen=True)
class Match:
    """One method's answer: best reference place, its distance, the margin to the second."""

    method: str
    reference_place: int
    distance: float
    margin: float
    column: npt.NDArray[np.float32] = field(repr=False, compare=False)
    """The method's distances to every reference place (kept for the summary)."""


@dataclass(frozen=True)
class Answer:
    """The answer at one query place.

    ``latency_ms`` runs from the place time (on the wall clock) to the answer; NaN when
    the stream has no wall clock (a replay as fast as possible).  ``compute_ms`` is the
    time spent on the place itself (windows read, reconstructed, described, matched).
    """

    place: int
    t_us: int
    matches: tuple[Match, ...]
    members: dict[str, int]
    windows: dict[str, int]
    compute_ms: float
    latency_ms: float
    truth: int | None
    reference_t_us: npt.NDArray[np.int64] = field(repr=False, compare=False)
    dropped: int = field(default=0, compare=False)
    """Places of the stream dropped unanswered before this one (lost events, a gap)."""
    stages: dict[str, float] = field(default_factory=dict, compare=False)
    """Where the latency went, ms, in the order things happen (see :data:`STAGES`); only
    the stages the run could time (none without a wall clock but the compute ones)."""
    made_s: float = field(default=math.nan, compare=False)
    """Wall-clock time (``time.time()``) the answer was made; NaN without a wall clock."""

    @property
    def best(self) -> Match:
        """The first method's match (the ensemble, or the approximate one alone)."""
        return self.matches[0]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the first method's answer at the top, every method under ``methods``."""
        def one(m: Match) -> dict[str, Any]:
            return {"method": m.method, "reference_place": m.reference_place,
                    "reference_t_us": int(self.reference_t_us[m.reference_place]),
                    "distance": _num(m.distance), "margin": _num(m.margin)}

        out: dict[str, Any] = {"place": self.place, "t_us": self.t_us, **one(self.best),
                               "latency_ms": _num(self.latency_ms),
                               "compute_ms": round(self.compute_ms, 3)}
        if len(self.matches) > 1:
            out["methods"] = [one(m) for m in self.matches]
        if self.members:
            out["members"] = self.members
        if self.truth is not None:
            out["truth"] = self.truth
        return out

    def records(self) -> list[dict[str, Any]]:
        """One record per method, the fields of an ``/evpr/localization`` message."""
        lat = self.latency_ms
        return [{"place": self.place, "reference_place": m.reference_place,
                 "reference_t_us": int(self.reference_t_us[m.reference_place]),
                 "distance": m.distance, "margin": m.margin, "latency_ms": lat,
                 "method": m.method} for m in self.matches]

    def status(self) -> str:
        """One short line for a terminal's status line."""
        m = self.best
        lat = "" if math.isnan(self.latency_ms) else f", {self.latency_ms:.0f} ms"
        return (f"place {self.place} -> reference {m.reference_place} "
                f"(d {m.distance:.4g}, margin {m.margin:.3g}{lat})")


STAGES: dict[str, str] = {
    "wait_windows": "from the place time to the event closing the last member window "
                    "it needs (stream time: the windows' own length)",
    "capture": "from that event to its batch being handed to the worker (the camera's "
               "transfer and the capture loop)",
    "handover": "from the hand-over to the worker taking the batch (the queue, and the "
                "worker still busy with earlier work)",
    "index": "from the worker taking the batch to the last members' reconstruction "
             "(windows indexed, earlier places)",
    "reconstruct": "reconstructing the member windows left after the last one closed",
    "describe": "describing them",
    "match": "distances to the reference, the ensemble rule, the approximate ensemble",
    "emit": "from the answer made in the worker to the recording process having it",
}
"""The stages of :attr:`Answer.stages`; ``latency_ms`` spans all of them but ``emit``."""


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 6)


Subscriber = Callable[[Answer], None]
"""Called with each answer as it comes, from the thread that made it: return quickly."""


class AnswerBus:
    """Hands each answer to every subscriber; a subscriber that raises is counted, not fatal."""

    def __init__(self) -> None:
        self._subscribers: list[Subscriber] = []
        self._lock = threading.Lock()
        self.errors = 0

    def subscribe(self, subscriber: Subscriber) -> Callable[[], None]:
        """Add a subscriber; return the call that removes it again."""
        with self._lock:
            self._subscribers.append(subscriber)

        def unsubscribe() -> None:
            with self._lock:
                if subscriber in self._subscribers:
                    self._subscribers.remove(subscriber)
        return unsubscribe

    def publish(self, answer: Answer) -> None:
        """Give ``answer`` to every subscriber."""
        with self._lock:
            subscribers = list(self._subscribers)
        for s in subscribers:
            try:
                s(answer)
            except Exception:
                self.errors += 1


def json_lines(stream: IO[str]) -> Subscriber:
    """Return a subscriber that writes each answer as one JSON line to ``stream``."""
    def write(answer: Answer) -> None:
        stream.write(json.dumps(answer.to_dict()) + "\n")
        stream.flush()
    return write


def live_view(show: Callable[[dict[str, Any]], None], tally: Tally,
              skipped_events: Callable[[], int] | None = None) -> Subscriber:
    """Return a subscriber that hands each answer to a live view page (``show``).

    ``show`` (e.g. :meth:`~evpr_dataset.liveview.LiveView.show_localization`) gets the
    answer's JSON fields (:meth:`Answer.to_dict`) and the run's counts so far: places
    ``answered`` (``tally`` must count each answer before it is published), ``dropped``
    and ``late``, and the events the localiser was not handed (``skipped_events``).
    """
    def put(answer: Answer) -> None:
        show({**answer.to_dict(), "answered": tally.answered, "dropped": answer.dropped,
              "late": tally.late, "budget_ms": tally.budget_ms,
              "skipped_events": 0 if skipped_events is None else skipped_events()})
    return put


def percentiles(values: list[float]) -> dict[str, float | None]:
    """p50, p90, p99 and max of ``values`` (None for each when empty)."""
    finite = np.array([v for v in values if math.isfinite(v)], dtype=np.float64)
    if not finite.size:
        return {"p50": None, "p90": None, "p99": None, "max": None}
    p50, p90, p99 = np.percentile(finite, [50, 90, 99]).tolist()
    return {"p50": round(p50, 3), "p90": round(p90, 3), "p99": round(p99, 3),
            "max": round(float(finite.max()), 3)}


@dataclass
class Tally:
    """Answers counted as they come: latencies, late ones and the columns for P@100R."""

    budget_ms: float = 250.0
    tolerance: int = 0
    answered: int = 0
    late: int = 0
    latencies: list[float] = field(default_factory=list)
    computes: list[float] = field(default_factory=list)
    stages: dict[str, list[float]] = field(default_factory=dict)
    _columns: dict[str, list[npt.NDArray[np.float32]]] = field(default_factory=dict)
    _truth: list[int] = field(default_factory=list)

    def add(self, answer: Answer) -> None:
        """Count one answer."""
        self.answered += 1
        self.latencies.append(answer.latency_ms)
        self.computes.append(answer.compute_ms)
        for name, ms in answer.stages.items():
            self.stages.setdefault(name, []).append(ms)
        if math.isfinite(answer.latency_ms) and answer.latency_ms > self.budget_ms:
            self.late += 1
        if answer.truth is not None:
            self._truth.append(answer.truth)
            for m in answer.matches:
                self._columns.setdefault(m.method, []).append(m.column)

    def p100r(self) -> dict[str, float]:
        """P@100R (2020 convention) per method over the answered places with a truth."""
        if not self._truth:
            return {}
        gt = np.asarray(self._truth, dtype=np.int64)
        return {name: float(precision_at_100_recall(np.stack(cols, axis=1), gt,
                                                    self.tolerance))
                for name, cols in self._columns.items()}

    def summary(self, *, dropped: int, places: int | None = None,
                extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """Return the figures of the run, JSON-ready."""
        out: dict[str, Any] = {
            "answered": self.answered, "dropped": dropped, "late": self.late,
            "budget_ms": self.budget_ms,
            "latency_ms": percentiles(self.latencies),
            "compute_ms": percentiles(self.computes),
        }
        if self.stages:
            order = [k for k in STAGES if k in self.stages] + \
                [k for k in self.stages if k not in STAGES]
            out["stages_ms"] = {k: percentiles(self.stages[k]) for k in order}
        if places is not None:
            out["places"] = places
        scores = self.p100r()
        if scores:
            out["p100r"] = {k: round(v, 6) for k, v in scores.items()}
            out["tolerance_places"] = self.tolerance
        if extra:
            out.update(extra)
        return out
