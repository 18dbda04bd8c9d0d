"""Live place recognition against a prior traverse: the stream cut into windows as it comes.

:class:`Localizer` takes a live stream's events in order (:meth:`Localizer.feed`) and,
at every place time, answers with the reference place the ensemble matches best.  It
runs the offline benchmark's own code on the stream as far as it has arrived, so that a
stream fed in full gives exactly the matches ``eval`` gives for the same pair:

* the windows are indexed as events arrive by the indexer that indexes a recording
  (:class:`~evpr_dataset.vpr.windows.WindowIndexer`); every window it has closed is the
  row the whole stream's table will have;
* a place is answered once every window set it needs has closed a window ending at or
  after the place time: from then on :func:`~evpr_dataset.vpr.windows.align_places`
  picks the same window as on the whole stream's table (it looks only at the first
  window ending at or after the place and the one before);
* the place windows are read back from a ring of the recent events
  (:class:`EventRing`, an :class:`~evpr_dataset.vpr.windows.EventSource`) by the same
  readers, reconstructions and descriptors as ``eval``; distances, the ensemble rule and
  the approximate ensemble are those of :mod:`evpr_dataset.vpr.ensembles`, one query
  column at a time (every rule but a normalisation works column by column).

The reference traverse is described once, through the eval cache
(:func:`load_reference`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.localize.answers import Answer, Match
from evpr_dataset.localize.distance import DistanceClock
from evpr_dataset.vpr import ensembles as ens
from evpr_dataset.vpr.config import EvalConfig
from evpr_dataset.vpr.descriptors import make_descriptor
from evpr_dataset.vpr.distances import FloatMatrix, distance_matrix
from evpr_dataset.vpr.pipeline import to_uint8
from evpr_dataset.vpr.reconstruction import (
    FloatImage,
    RecurrentReconstruction,
    WindowReconstruction,
    make_reconstruction,
    window_images,
)
from evpr_dataset.vpr.traverse_descriptors import TraverseDescriptors
from evpr_dataset.vpr.windows import (
    WindowIndexer,
    WindowSpec,
    WindowTable,
    align_places,
    iter_windows,
    parse_windows,
)

Int64Array = npt.NDArray[np.int64]

MODES = ("full", "approximate", "both")
"""``full``: every window set of the query described per place, combined by the rule;
``approximate``: one query window set against every reference one (the paper's
approximate ensemble); ``both``: every window set, answering with both."""


class LostEventsError(EvalError):
    """A place's windows reach back before the oldest event the ring still holds."""


@dataclass(frozen=True)
class Reference:
    """The reference traverse, described once: place times and descriptors per window set."""

    path: Path
    place_times_us: Int64Array
    descriptors: dict[str, FloatMatrix]


def load_reference(config: EvalConfig, path: Path, place_times_us: Int64Array, *,
                   progress: bool = False) -> Reference:
    """Describe ``path`` at ``place_times_us`` for every window set, as ``eval`` does.

    Goes through the eval's :class:`~evpr_dataset.vpr.traverse_descriptors.TraverseDescriptors`
    with its cache (``config.cache_dir``), so a reference ``eval`` described is read back
    and one described here serves the next ``eval``.
    """
    from evpr_dataset.vpr.pipeline import describe_traverse

    store = TraverseDescriptors(describe_traverse, cache_dir=config.cache_dir, progress=progress)
    times = np.asarray(place_times_us, dtype=np.int64)
    store.request(path, times, config.windows, config.model)
    store.run({str(path.resolve()): "reference"})
    return Reference(path, times, {w: store.get(path, times, w, config.model)
                                   for w in config.windows})


@dataclass(frozen=True)
class LocalizeSpec:
    """What to answer with: the eval configuration's model and windows, a mode, a rule."""

    config: EvalConfig
    mode: str = "full"
    rule: str = "mean"

    def __post_init__(self) -> None:
        cfg = self.config
        if self.mode not in MODES:
            raise EvalError(f"unknown mode {self.mode!r}; use one of {', '.join(MODES)}")
        if self.rule not in ens.RULES:
            raise EvalError(f"ensemble rule {self.rule!r} cannot answer live; use one of "
                            f"{', '.join(ens.RULES)}")
        if self.rule == "weighted" and cfg.weights is None:
            raise EvalError("the weighted rule needs `weights` in the configuration")
        if cfg.normalisation != "none":
            raise EvalError(
                f"normalisation {cfg.normalisation!r} scales each member by the whole "
                "query traverse, which a live stream does not have yet; set normalisation: "
                "none")
        if self.mode != "full" and self.approximate_window is None:
            raise EvalError(f"mode {self.mode!r} needs the approximate ensemble's query "
                            "window set (approximate: {query_window: ...} or "
                            "--approximate-window)")

    @property
    def approximate_window(self) -> str | None:
        """The one query window set of the approximate ensemble."""
        return self.config.approximate_window

    @property
    def query_windows(self) -> tuple[str, ...]:
        """Window sets described per query place."""
        if self.mode == "approximate":
            assert self.approximate_window is not None
            return (self.approximate_window,)
        return self.config.windows

    @property
    def metric(self) -> str:
        """The distance of the descriptors."""
        return self.config.metric_for(self.config.model)


class EventRing:
    """The recent events of a live stream, as an :class:`~evpr_dataset.vpr.windows.EventSource`.

    Holds whole batches in arrival order; :meth:`trim` lets go of batches that end before
    a time.  Reading from before the oldest event held raises :class:`LostEventsError`.
    """

    def __init__(self, sensor_size: SensorSize) -> None:
        self._size = sensor_size
        self._chunks: deque[EventArray] = deque()
        self.events = 0
        self.trimmed_to_us = -(1 << 62)  # every event before or at it may be gone

    @property
    def sensor_size(self) -> SensorSize:
        """``(width, height)``."""
        return self._size

    @property
    def last_t_us(self) -> int | None:
        """Time of the newest event held (None: none)."""
        return int(self._chunks[-1]["t"][-1]) if self._chunks else None

    def append(self, events: EventArray) -> None:
        """Add the next batch (sorted, after earlier ones)."""
        if events.size:
            self._chunks.append(events)
            self.events += int(events.size)

    def trim(self, keep_from_us: int) -> None:
        """Drop the batches whose last event is before ``keep_from_us``."""
        chunks = self._chunks
        while chunks and int(chunks[0]["t"][-1]) < keep_from_us:
            gone = chunks.popleft()
            self.events -= int(gone.size)
            self.trimmed_to_us = max(self.trimmed_to_us, int(gone["t"][-1]))

    def clear(self) -> None:
        """Forget every event (a gap in the stream)."""
        if self._chunks:
            self.trimmed_to_us = int(self._chunks[-1]["t"][-1])
        self._chunks.clear()
        self.events = 0

    def iter_events(self, *, start_us: int | None = None, end_us: int | None = None,
                    batch_us: int = 0) -> Iterator[EventArray]:
        """Yield the held events with ``start_us <= t < end_us``, batch by batch."""
        if start_us is None or start_us <= self.trimmed_to_us:
            raise LostEventsError(f"events from {start_us} µs are no longer held (the ring "
                             f"keeps those after {self.trimmed_to_us} µs)")
        for chunk in self._chunks:
            t = chunk["t"]
            if int(t[-1]) < start_us:
                continue
            if end_us is not None and int(t[0]) >= end_us:
                return
            lo = int(np.searchsorted(t, start_us, side="left"))
            hi = t.size if end_us is None else int(np.searchsorted(t, end_us, side="left"))
            if hi > lo:
                yield chunk[lo:hi]


@dataclass
class PlaceClock:
    """The place times to answer at: a ground truth's, or every ``period_us`` from the start.

    With ``times`` the places are those (answered in time order, each keeping its index);
    without, place k is at ``first event + k·period_us``.
    """

    times: Int64Array | None = None
    period_us: int = 1_000_000
    _order: Int64Array = field(init=False, repr=False)
    _next: int = field(default=0, init=False)
    _t0: int | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if self.period_us <= 0:
            raise EvalError(f"place period {self.period_us} µs must be positive")
        if self.times is not None:
            self.times = np.asarray(self.times, dtype=np.int64)
            self._order = np.argsort(self.times, kind="stable").astype(np.int64)
        else:
            self._order = np.zeros(0, dtype=np.int64)

    def start(self, first_t_us: int) -> None:
        """Anchor a regular grid at the stream's first event."""
        if self._t0 is None:
            self._t0 = first_t_us

    def horizon_us(self) -> int | None:
        """Return the earliest time a place not known yet can have (None: all are known)."""
        return None

    def peek(self) -> tuple[int, int] | None:
        """``(place index, time)`` of the next place to answer, None when none is left."""
        if self.times is not None:
            if self._next >= self._order.size:
                return None
            i = int(self._order[self._next])
            return i, int(self.times[i])
        if self._t0 is None:
            return None
        return self._next, self._t0 + self._next * self.period_us

    def pop(self) -> None:
        """Move on to the place after."""
        self._next += 1

    @property
    def total(self) -> int | None:
        """How many places there are (None: as many as the stream lasts)."""
        return None if self.times is None else int(self.times.size)


class Localizer:
    """Answer each place of a live stream (see the module docstring); not thread-safe.

    Args:
        spec: model, windows, mode and rule.
        reference: the described reference traverse.
        sensor_size: ``(width, height)`` of the live stream.
        places: the place times (see :class:`PlaceClock`).
        wall_of: the wall-clock time (s, ``time.time()``) at which a stream time
            happened, for the latency; None when there is none (replay at full speed).
        truth: per place, the reference place it truly is (-1: none), for the summary.
        reconstruction_config: overrides the model's reconstruction configuration.
        pipeline: describe each member as soon as its window has closed (the default),
            instead of all of them once the last has; the answers are the same.

    """

    def __init__(self, spec: LocalizeSpec, reference: Reference, sensor_size: SensorSize, *,
                 places: PlaceClock | DistanceClock | None = None,
                 wall_of: Callable[[int], float] | None = None,
                 truth: npt.ArrayLike | None = None,
                 reconstruction_config: dict[str, Any] | None = None,
                 pipeline: bool = True) -> None:
        model = spec.config.model
        self.spec = spec
        self.reference = reference
        config = (reconstruction_config if reconstruction_config is not None
                  else dict(model.reconstruction_config) or None)
        self.method = make_reconstruction(model.reconstruction, config, sensor_size=sensor_size)
        if isinstance(self.method, RecurrentReconstruction):
            if self.method.warmup_windows is None:
                raise EvalError(
                    f"reconstruction {model.reconstruction} runs every window from the stream "
                    "start; live it needs a finite warm-up (set warmup_windows, e.g. 20)")
        elif not isinstance(self.method, WindowReconstruction):
            raise EvalError(
                f"reconstruction {model.reconstruction} filters the whole stream and cannot "
                "answer live; use a window method (highpass, event_count, time_surface) or a "
                "recurrent network with a warm-up")
        self.desc = make_descriptor(model.descriptor, dict(model.descriptor_config) or None,
                                    image_size=sensor_size)
        self.specs: tuple[WindowSpec, ...] = parse_windows(spec.query_windows)
        missing = [w for w in spec.config.windows if w not in reference.descriptors]
        if missing:
            raise EvalError(f"the reference has no descriptors of window sets {missing}")
        self.sensor_size = sensor_size
        self.places: PlaceClock | DistanceClock = places or PlaceClock()
        self.wall_of = wall_of
        self.truth = None if truth is None else np.asarray(truth, dtype=np.int64)
        self.ring = EventRing(sensor_size)
        self.indexer = WindowIndexer(self.specs, sensor_size)
        self.dropped = 0
        self.restarts = 0
        self.events = 0
        self.last_t_us: int | None = None
        self.pipeline = pipeline
        self._since_trim = 0
        self._pending: _Pending | None = None
        self._received_s = self._sent_s = math.nan

    # --- the stream ---------------------------------------------------------------------

    def feed(self, events: EventArray, *, sent_s: float = math.nan) -> list[Answer]:
        """Take the next batch of events; return the answers for places now decided.

        ``sent_s``: when the batch was handed over (``time.time()``), for the stages of
        the latency.
        """
        if not events.size:
            return []
        self._received_s, self._sent_s = time.time(), sent_s
        self.places.start(int(events["t"][0]))
        self.ring.append(events)
        self.indexer.feed(events["t"])
        self.events += int(events.size)
        self.last_t_us = int(events["t"][-1])
        self._since_trim += int(events.size)
        out = self._answer_ready(final=None)
        if self._since_trim > 200_000:
            self._trim()
        return out

    def finish(self) -> list[Answer]:
        """Answer the places the stream covers that are still open (it has ended)."""
        if self.indexer.total == 0:
            return []
        self._received_s, self._sent_s = time.time(), math.nan
        try:
            tables = self.indexer.finish()
        except EvalError:
            return []  # shorter than one window of some set: nothing can be answered
        return self._answer_ready(final=tables)

    def add_fix(self, t_us: int, latitude_deg: float, longitude_deg: float,
                status: int = 0) -> list[Answer]:
        """Take a GNSS fix (places every N metres); return the answers now decided."""
        if not isinstance(self.places, DistanceClock):
            return []
        self.places.add_fix(t_us, latitude_deg, longitude_deg, status)
        return self._answer_ready(final=None) if self.indexer.total else []

    def restart(self) -> None:
        """Events were lost: cut windows afresh from the next event on."""
        self.ring.clear()
        self.indexer = WindowIndexer(self.specs, self.sensor_size)
        self._pending = None  # its members were described from windows now gone
        self.restarts += 1

    def skip_to(self, t_us: int) -> int:
        """Drop the places before ``t_us`` unanswered (a gap); return how many."""
        n = 0
        while (nxt := self.places.peek()) is not None and nxt[1] < t_us:
            self.places.pop()
            n += 1
        self.dropped += n
        return n

    # --- answering ----------------------------------------------------------------------

    def _answer_ready(self, final: dict[str, WindowTable] | None) -> list[Answer]:
        out = []
        last_t = self.last_t_us if final is not None else None
        while (nxt := self.places.peek()) is not None:
            i, t = nxt
            if last_t is not None and self.places.total is None and t > last_t:
                break  # a regular grid ends with the stream
            pending = self._pending
            if pending is None or pending.place != i:
                pending = self._pending = _Pending(i, t)
            try:
                if not self._describe_closed(pending, final):
                    break
                out.append(self._answer(pending))
            except LostEventsError:
                self.dropped += 1
            self._pending = None
            self.places.pop()
        return out

    def _describe_closed(self, pending: _Pending, final: dict[str, WindowTable] | None
                         ) -> bool:
        """Describe the place's members whose window has closed; True once all have.

        A member's window is final once its set has closed a window ending at or after
        the place time (see the module docstring), so each is described as soon as that
        happens (``pipeline``) and only the last to close is left for after it; without
        ``pipeline``, all of them together once the last has closed.  The members that
        closed in one batch of events are reconstructed together (they share one sort).
        """
        t = pending.t_us
        todo = [s.name for s in self.specs if s.name not in pending.wins]
        if final is None:
            closed = [w for w in todo if self.indexer.last_closed_us(w) >= t]
            if not self.pipeline and len(closed) < len(todo):
                closed = []
        else:
            closed = todo
        if closed:
            t0, start = time.perf_counter(), time.time()
            tables = final or {w: self.indexer.complete(w) for w in closed}
            wins: dict[str, int] = {}
            for w in closed:
                table = tables[w]
                wins[w] = int(align_places(table, np.array([t]))[0])
                # The event that closed the window this place needs: its set's first
                # window ending at or after the place (or the stream's last event).
                k = min(int(np.searchsorted(table.t_last_us, t, side="left")), len(table) - 1)
                pending.close_us = max(pending.close_us, int(table.t_last_us[k]))
            images = self._images(tables, wins)
            t1 = time.perf_counter()
            rows = self.desc.describe(np.stack([to_uint8(images[w]) for w in closed]))
            t2 = time.perf_counter()
            pending.wins.update(wins)
            pending.rows.update({w: rows[k:k + 1] for k, w in enumerate(closed)})
            pending.compute_s += t2 - t0
            # The last round is the one the answer waited for.
            pending.last_round = (self._received_s, self._sent_s, start,
                                  t1 - t0, t2 - t1)
        return len(pending.wins) == len(self.specs)

    def _trim(self) -> None:
        """Let go of events no open place can need any more."""
        self._since_trim = 0
        nxt = self.places.peek()
        if nxt is None:
            horizon = self.places.horizon_us()
            if horizon is None:
                self.ring.trim(1 << 62)
                return
            # Places every N metres: the next one is not known yet, but it cannot be
            # before the last fix.
            nxt = (-1, horizon)
        k = getattr(self.method, "warmup_windows", 0) or 0
        keep = 1 << 62
        for s in self.specs:
            table = self.indexer.complete(s.name)
            if not len(table):
                return
            lo = int(np.searchsorted(table.t_last_us, nxt[1], side="left"))
            keep = min(keep, int(table.t_first_us[max(0, min(lo, len(table)) - 1 - k)]))
        self.ring.trim(keep)

    def _images(self, tables: dict[str, WindowTable], wins: dict[str, int]
                ) -> dict[str, FloatImage]:
        method = self.method
        if isinstance(method, WindowReconstruction):
            return dict(window_images(method, self.ring,
                                      [(tables[w], win, w) for w, win in wins.items()]))
        assert isinstance(method, RecurrentReconstruction)
        k = method.warmup_windows or 0
        by_length: dict[int, list[str]] = {}
        for w, win in wins.items():
            by_length.setdefault(min(win, k) + 1, []).append(w)
        images: dict[str, FloatImage] = {}
        size = max(1, method.warmup_batch_size)
        # The members' warm-up sequences of one length go through the network together.
        for n, names in by_length.items():
            for b in range(0, len(names), size):
                group = names[b:b + size]
                sequences = [self._sequence(tables[w], wins[w] - n + 1, wins[w]) for w in group]
                got = method.warmup_images(sequences, lambda _n: None)
                images.update(zip(group, got, strict=True))
        return images

    def _sequence(self, table: WindowTable, first: int, last: int) -> Iterator[EventArray]:
        return (events for _w, events in iter_windows(self.ring, table, first, last))

    def _answer(self, pending: _Pending) -> Answer:
        t0 = time.perf_counter()
        spec = self.spec
        place, t_us = pending.place, pending.t_us
        query = pending.rows
        ref = self.reference.descriptors
        metric = spec.metric
        matches: list[Match] = []
        columns: dict[str, FloatMatrix] = {}
        if spec.mode != "approximate":
            columns = {w: distance_matrix(ref[w], query[w], metric) for w in spec.config.windows}
            cfg = spec.config
            d = ens.combine(columns, spec.rule,
                            weights=cfg.weights if spec.rule == "weighted" else None,
                            trim_proportion=cfg.trim_proportion)
            matches.append(_match(f"ensemble_{spec.rule}", d))
        if spec.mode != "full":
            w = spec.approximate_window
            assert w is not None
            known = {r: d for r, d in columns.items() if r == w}
            d = ens.approximate_ensemble(ref, query[w], metric,
                                         rule=spec.config.approximate_rule, known=known)
            matches.append(_match(f"approximate_{w}", d))
        members = {w: int(np.argmin(c[:, 0])) for w, c in columns.items()}
        match_s = time.perf_counter() - t0
        compute_ms = (pending.compute_s + match_s) * 1e3
        latency_ms = math.nan
        made_s = math.nan
        stages: dict[str, float] = {}
        received_s, sent_s, started_s, reconstruct_s, describe_s = pending.last_round
        if self.wall_of is not None:
            made_s = time.time()
            latency_ms = (made_s - self.wall_of(t_us)) * 1e3
            closed_s = self.wall_of(pending.close_us)
            stages["wait_windows"] = (closed_s - self.wall_of(t_us)) * 1e3
            if math.isfinite(sent_s):
                stages["capture"] = (sent_s - closed_s) * 1e3
                stages["handover"] = (received_s - sent_s) * 1e3
            else:  # no hand-over timed (a replay): all of it is the arrival
                stages["handover"] = (received_s - closed_s) * 1e3
            stages["index"] = (started_s - received_s) * 1e3
        stages.update(reconstruct=reconstruct_s * 1e3, describe=describe_s * 1e3,
                      match=match_s * 1e3)
        truth = None
        if self.truth is not None and place < self.truth.size:
            truth = int(self.truth[place])
        return Answer(place=place, t_us=t_us, matches=tuple(matches), members=members,
                      windows={s.name: pending.wins[s.name] for s in self.specs},
                      compute_ms=compute_ms, latency_ms=latency_ms,
                      truth=truth, reference_t_us=self.reference.place_times_us,
                      dropped=self.dropped, stages=stages, made_s=made_s)


@dataclass
class _Pending:
    """The place being answered: the members described so far, and the times to report."""

    place: int
    t_us: int
    wins: dict[str, int] = field(default_factory=dict)
    rows: dict[str, FloatMatrix] = field(default_factory=dict)
    compute_s: float = 0.0
    close_us: int = -(1 << 62)
    # received, handed over (NaN: not timed), started (wall s), reconstruct, describe (s)
    last_round: tuple[float, float, float, float, float] = (
        math.nan, math.nan, math.nan, 0.0, 0.0)


def _match(method: str, d: FloatMatrix) -> Match:
    """Best reference place of one query column, its distance and margin to the second."""
    col = np.asarray(d[:, 0], dtype=np.float32)
    best = int(np.argmin(col))
    margin = math.nan
    if col.size > 1:
        second = float(np.partition(col, 1)[1])
        margin = second - float(col[best])
    return Match(method, best, float(col[best]), margin, col)


def describe_places(localizer: Localizer, batches: Sequence[EventArray]) -> list[Answer]:
    """Feed ``batches`` and finish: every answer of a whole stream (tests, replays)."""
    out: list[Answer] = []
    for b in batches:
        out.extend(localizer.feed(b))
    out.extend(localizer.finish())
    return out
