"""Temporal windows over an event stream and the alignment of places to windows.

Two kinds of window, both cut as the E2VID readers cut them (rpg_e2vid
``utils/event_readers.py``: ``FixedSizeEventReader``, ``FixedDurationEventReader``),
non-overlapping and from the first event of the stream:

* **count** windows of ``N = int(W * H * Ñ)`` consecutive events (``int`` truncates, as
  rpg_e2vid's ``run_reconstruction.py`` does: 15119 at 240×180 for Ñ = 0.35).  The final,
  partial window is kept (the reference reconstructs it).
* **duration** windows of τ: a window closes on the first event with
  ``t > t_close + τ`` (strict), that event *is* the window's last, and its time becomes the
  next ``t_close`` (the first window measures from the first event).  Boundaries therefore
  drift with the event times, and a trailing window that never crosses its threshold is
  dropped.

Each place time t* is aligned to **the window that contains the event closest to t***
(Fischer & Milford 2020).  When equally close events lie in several windows: the first
window whose span (first to last event) contains t*, else the earliest of them — the
earlier neighbour on an exact tie across a gap, and the first of the windows that share a
timestamp.  A place before the first event gets window 0; a place after the last event
gets the window of the last event (for duration windows the last *complete* window's,
since the reference drops the trailing one).

Window tables are built in one streaming pass over any number of window specs, holding
only per-window numbers in memory; :func:`iter_windows` then reads windows back by
seeking (``start_us``) instead of re-reading the stream from its start, and
:func:`iter_window_events` reads the windows of many window sets in one forward pass.
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalConfigError, EvalError
from evpr_dataset.events import EventArray, SensorSize, empty_events, join_events

WindowKind = Literal["count", "duration"]
"""``count``: a fixed number of events per window; ``duration``: a fixed time span."""

Int64Array = npt.NDArray[np.int64]

K = TypeVar("K")
"""The key a caller attaches to each window it asks :func:`iter_window_events` for."""

_NAME = re.compile(r"^(?:N(?P<n>[0-9.]+(?:e-?\d+)?)|T(?P<t>[0-9.]+(?:e-?\d+)?)(?:ms)?)$")


@dataclass(frozen=True)
class WindowSpec:
    """One set of temporal windows.

    Args:
        kind: ``"count"`` or ``"duration"``.
        value: for ``count`` windows Ñ, events per pixel (N = int(W·H·Ñ)); for
            ``duration`` windows τ in milliseconds.

    """

    kind: WindowKind
    value: float

    def __post_init__(self) -> None:
        if self.kind not in ("count", "duration"):
            raise EvalConfigError(
                f"window kind {self.kind!r} is unknown; use 'count' (events per pixel) or "
                "'duration' (milliseconds)"
            )
        value = float(self.value)
        if not math.isfinite(value) or value <= 0:
            unit = "events per pixel" if self.kind == "count" else "ms"
            raise EvalConfigError(
                f"window {self.kind} value {self.value!r} {unit} must be positive")
        object.__setattr__(self, "value", value)

    @property
    def name(self) -> str:
        """``"N0.1"`` for Ñ = 0.1 events per pixel, ``"T44ms"`` for τ = 44 ms."""
        return f"N{self.value:g}" if self.kind == "count" else f"T{self.value:g}ms"

    @property
    def duration_us(self) -> int:
        """τ in µs (duration windows only)."""
        if self.kind != "duration":
            raise EvalError(f"window set {self.name} has a count, not a duration")
        return round(self.value * 1000)

    def events_per_window(self, sensor_size: SensorSize) -> int:
        """N = int(W·H·Ñ) for a sensor of ``(width, height)`` (count windows only)."""
        if self.kind != "count":
            raise EvalError(f"window set {self.name} has a duration, not an event count")
        width, height = sensor_size
        n = int(width * height * self.value)
        if n < 1:
            raise EvalConfigError(
                f"window set {self.name} gives N = int({width}·{height}·{self.value:g}) = {n} "
                "events per window; use a larger events-per-pixel value"
            )
        return n

    @classmethod
    def from_name(cls, name: str) -> WindowSpec:
        """Parse ``"N0.3"`` (events per pixel) or ``"T66ms"`` / ``"T66"`` (milliseconds)."""
        match = _NAME.match(name.strip())
        if match is None:
            raise EvalConfigError(
                f"window set name {name!r} is not understood; write N<events per pixel> "
                "(e.g. N0.1) or T<milliseconds>ms (e.g. T44ms)"
            )
        try:
            if match.group("n") is not None:
                return cls("count", float(match.group("n")))
            return cls("duration", float(match.group("t")))
        except ValueError as exc:
            raise EvalConfigError(f"window set name {name!r} holds no valid number") from exc


PAPER_EVENTS_PER_PIXEL: tuple[float, ...] = (0.1, 0.3, 0.6, 0.8)
"""Ñ of the paper's fixed-count window sets."""

PAPER_DURATIONS_MS: tuple[float, ...] = (44.0, 66.0, 88.0, 120.0, 140.0)
"""τ of the paper's fixed-duration window sets, ms."""

PAPER_WINDOWS: tuple[WindowSpec, ...] = tuple(
    [WindowSpec("count", v) for v in PAPER_EVENTS_PER_PIXEL]
    + [WindowSpec("duration", v) for v in PAPER_DURATIONS_MS]
)
"""The nine window sets of Fischer & Milford 2020: N0.1 … N0.8, T44ms … T140ms."""


def parse_windows(items: Iterable[str | WindowSpec]) -> tuple[WindowSpec, ...]:
    """Turn names (``"N0.1"``, ``"T44ms"``) or specs into specs; duplicates are refused."""
    out = tuple(i if isinstance(i, WindowSpec) else WindowSpec.from_name(i) for i in items)
    names = [s.name for s in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise EvalConfigError(f"window set(s) {dupes} are listed twice; list each once")
    if not out:
        raise EvalConfigError("no window sets given; pass at least one, e.g. PAPER_WINDOWS")
    return out


# --- window tables ------------------------------------------------------------------------


@dataclass(frozen=True)
class WindowTable:
    """The windows of one :class:`WindowSpec` over one stream.

    All arrays have one entry per window.  ``start``/``stop`` are global event indices
    (``stop`` exclusive); ``t_first_us``/``t_last_us`` the times of the window's first and
    last event; ``lead`` the number of events *before* ``start`` that share the time
    ``t_first_us`` (what a reader seeking to ``t_first_us`` must skip).

    Attributes:
        spec: the window set.
        total_events: events in the stream.
        dropped_events: trailing events in no window (duration windows only).

    """

    spec: WindowSpec
    start: Int64Array
    stop: Int64Array
    t_first_us: Int64Array
    t_last_us: Int64Array
    lead: Int64Array
    total_events: int
    dropped_events: int = 0

    def __len__(self) -> int:
        return int(self.start.size)

    @property
    def last_is_partial(self) -> bool:
        """Whether the last count window holds fewer than N events."""
        if self.spec.kind != "count" or not len(self):
            return False
        sizes = self.stop - self.start
        return bool(sizes[-1] < sizes[0])

    def events_in(self, index: int) -> int:
        """Return the number of events in window ``index``."""
        return int(self.stop[index] - self.start[index])


class _Indexer(Protocol):
    def feed(self, t: Int64Array, g0: int, run_t: int, run_len: int) -> None: ...

    def finish(self, total: int) -> WindowTable: ...

    def complete(self, total: int) -> WindowTable: ...

    def last_closed_us(self) -> int: ...


def _lead(t: Int64Array, i: Int64Array, run_t: int, run_len: int) -> Int64Array:
    """Events before local index ``i`` with the same time as ``t[i]`` (``t`` sorted)."""
    j = np.searchsorted(t, t[i], side="left")
    lead = i - j
    # Equal times may straddle two batches: add the run left over from the previous one.
    carried: Int64Array = lead + np.where((j == 0) & (t[i] == run_t), run_len, 0)
    return carried


class _CountIndexer:
    def __init__(self, spec: WindowSpec, n: int) -> None:
        self.spec, self.n = spec, n
        self.starts: list[Int64Array] = []
        self.t_first: list[Int64Array] = []
        self.leads: list[Int64Array] = []
        self.t_last: list[Int64Array] = []
        self.last_t = 0

    def feed(self, t: Int64Array, g0: int, run_t: int, run_len: int) -> None:
        g1 = g0 + t.size
        first_k = -(-g0 // self.n)
        starts = np.arange(first_k * self.n, g1, self.n, dtype=np.int64)
        if starts.size:
            local = starts - g0
            self.starts.append(starts)
            self.t_first.append(t[local])
            self.leads.append(_lead(t, local, run_t, run_len))
        # last events of complete windows: global index k*n - 1
        ends = np.arange(first_k * self.n - 1, g1, self.n, dtype=np.int64)
        ends = ends[ends >= g0]
        if ends.size:
            self.t_last.append(t[ends - g0])
        self.last_t = int(t[-1])

    def finish(self, total: int) -> WindowTable:
        if total < self.n:
            raise EvalError(
                f"the stream has {total} events, fewer than one {self.spec.name} window of "
                f"N = {self.n} events; use a smaller events-per-pixel value or a longer "
                "recording"
            )
        start = _cat(self.starts)
        t_last = _cat(self.t_last)
        if t_last.size < start.size:  # the final, partial window
            t_last = np.append(t_last, np.int64(self.last_t))
        stop = np.minimum(start + self.n, total)
        return WindowTable(self.spec, start, stop, _cat(self.t_first), t_last,
                           _cat(self.leads), total)

    def last_closed_us(self) -> int:
        return int(self.t_last[-1][-1]) if self.t_last else -(1 << 62)

    def complete(self, total: int) -> WindowTable:
        t_last = _cat(self.t_last)
        m = t_last.size
        start = _cat(self.starts)[:m]
        return WindowTable(self.spec, start, start + self.n, _cat(self.t_first)[:m], t_last,
                           _cat(self.leads)[:m], total)


class _DurationIndexer:
    def __init__(self, spec: WindowSpec) -> None:
        self.spec, self.tau = spec, spec.duration_us
        self.threshold: int | None = None
        self.open_start = 0  # global index of the open window's first event
        self.open_t_first: int | None = None
        self.open_lead = 0
        self.rows: list[tuple[int, int, int, int, int]] = []

    def feed(self, t: Int64Array, g0: int, run_t: int, run_len: int) -> None:
        pos = 0  # local index of the next unseen event
        n = t.size
        while pos < n:
            if self.open_t_first is None:
                self.open_start = g0 + pos
                self.open_t_first = int(t[pos])
                self.open_lead = int(_lead(t, np.array([pos]), run_t, run_len)[0])
            threshold = self.threshold
            if threshold is None:  # the first window measures from the first event
                threshold = self.threshold = int(t[pos]) + self.tau
            k = int(np.searchsorted(t, threshold, side="right"))
            k = max(k, pos)
            if k >= n:
                return
            t_close = int(t[k])
            self.rows.append((self.open_start, g0 + k + 1, self.open_t_first, t_close,
                              self.open_lead))
            self.threshold = t_close + self.tau
            self.open_t_first = None
            pos = k + 1

    def finish(self, total: int) -> WindowTable:
        if not self.rows:
            raise EvalError(
                f"the stream (of {total} events) is shorter than one {self.spec.name} window: "
                f"no event comes more than {self.spec.value:g} ms after the first; use a "
                "shorter window or a longer recording"
            )
        a = np.array(self.rows, dtype=np.int64)
        return WindowTable(self.spec, a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy(),
                           a[:, 3].copy(), a[:, 4].copy(), total,
                           dropped_events=total - int(a[-1, 1]))

    def last_closed_us(self) -> int:
        return self.rows[-1][3] if self.rows else -(1 << 62)

    def complete(self, total: int) -> WindowTable:
        a = np.array(self.rows, dtype=np.int64).reshape(-1, 5)
        return WindowTable(self.spec, a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy(),
                           a[:, 3].copy(), a[:, 4].copy(), total)


def _cat(parts: list[Int64Array]) -> Int64Array:
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


class EventSource(Protocol):
    """Anything that streams events by time, like the recording reader."""

    @property
    def sensor_size(self) -> SensorSize:
        """``(width, height)`` of the sensor."""
        ...

    def iter_events(
        self, *, start_us: int | None = None, end_us: int | None = None, batch_us: int = ...
    ) -> Iterator[EventArray]:
        """Yield sorted event batches with ``start_us <= t < end_us``."""
        ...


@dataclass
class ArraySource:
    """An in-memory :class:`EventSource` (small streams, tests, text files).

    Args:
        events: a sorted event array.
        sensor_size: ``(width, height)``.

    """

    events: EventArray
    sensor_size: SensorSize
    _t: Int64Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._t = np.ascontiguousarray(self.events["t"])

    def iter_events(
        self, *, start_us: int | None = None, end_us: int | None = None,
        batch_us: int = 100_000,
    ) -> Iterator[EventArray]:
        """Yield batches on a ``batch_us`` grid, like the recording reader."""
        t = self._t
        lo = 0 if start_us is None else int(np.searchsorted(t, start_us, side="left"))
        hi = t.size if end_us is None else int(np.searchsorted(t, end_us, side="left"))
        if lo >= hi:
            return
        t0 = int(t[lo])
        edges = np.arange(t0 + batch_us, int(t[hi - 1]) + batch_us, batch_us, dtype=np.int64)
        cuts = np.searchsorted(t[lo:hi], edges, side="left") + lo
        prev = lo
        for c in [*cuts.tolist(), hi]:
            c = min(int(c), hi)
            if c > prev:
                yield self.events[prev:c]
                prev = c


class WindowIndexer:
    """Index the windows of several specs as event batches arrive (one streaming pass).

    :func:`build_window_tables` feeds it a recording; a live stream feeds it as events
    come, and :meth:`complete` gives the windows closed so far: every row of it is
    final, the same row the table of the whole stream will have.
    """

    def __init__(self, specs: Sequence[WindowSpec], sensor_size: SensorSize) -> None:
        self._indexers: dict[str, _Indexer] = {}
        for spec in specs:
            if spec.kind == "count":
                n = spec.events_per_window(sensor_size)
                self._indexers[spec.name] = _CountIndexer(spec, n)
            else:
                self._indexers[spec.name] = _DurationIndexer(spec)
        self.total = 0  # events fed so far
        self._run_t, self._run_len = -(1 << 62), 0

    def feed(self, t: Int64Array) -> None:
        """Add the times of the next sorted batch of events."""
        if not t.size:
            return
        t = np.ascontiguousarray(t, dtype=np.int64)
        for ix in self._indexers.values():
            ix.feed(t, self.total, self._run_t, self._run_len)
        last = int(t[-1])
        same = t.size - int(np.searchsorted(t, last, side="left"))
        self._run_len = self._run_len + same if (same == t.size and last == self._run_t) \
            else same
        self._run_t = last
        self.total += int(t.size)

    def complete(self, name: str) -> WindowTable:
        """Return the windows of window set ``name`` closed so far (rows final)."""
        return self._indexers[name].complete(self.total)

    def last_closed_us(self, name: str) -> int:
        """Time of the last event of window set ``name``'s last closed window (-2⁶² if none)."""
        return self._indexers[name].last_closed_us()

    def finish(self) -> dict[str, WindowTable]:
        """Return the tables of the whole stream (the final partial count window included)."""
        return {name: ix.finish(self.total) for name, ix in self._indexers.items()}


def build_window_tables(
    source: EventSource, specs: Sequence[WindowSpec], *, batch_us: int = 500_000,
    progress: object | None = None,
) -> dict[str, WindowTable]:
    """Index the windows of every spec in one streaming pass over ``source``.

    Args:
        source: the event stream.
        specs: window sets.
        batch_us: read size, µs.
        progress: an optional :class:`~evpr_dataset.progress.Progress` (or any object with
            ``update(n_events)``), updated per batch.

    Returns:
        ``spec.name -> WindowTable``.

    Raises:
        EvalError: the stream is shorter than one window of some spec.

    """
    indexer = WindowIndexer(specs, source.sensor_size)
    for batch in source.iter_events(batch_us=batch_us):
        if not batch.size:
            continue
        indexer.feed(batch["t"])
        update = getattr(progress, "update", None)
        if update is not None:
            update(batch.size)
    return indexer.finish()


def build_window_table(source: EventSource, spec: WindowSpec) -> WindowTable:
    """Build the :class:`WindowTable` of one spec (see :func:`build_window_tables`)."""
    return build_window_tables(source, [spec])[spec.name]


# --- alignment ----------------------------------------------------------------------------


def align_places(
    table: WindowTable, place_times_us: npt.ArrayLike, *, max_offset_us: int | None = None
) -> Int64Array:
    """Index of the window holding the event closest to each place time.

    Args:
        table: the windows.
        place_times_us: int64 µs since the Unix epoch, one per place (any order).
        max_offset_us: if given, refuse a place whose closest windowed event is farther
            than this from it (a place outside the recording).

    Returns:
        int64 window indices, one per place.

    Raises:
        EvalError: no windows, a non-integer place time, or a place too far from every event.

    """
    t = np.asarray(place_times_us)
    if t.ndim != 1 or (t.size and not np.issubdtype(t.dtype, np.integer)):
        raise EvalError(
            f"place times must be a 1-D array of integer µs since the Unix epoch, got dtype "
            f"{t.dtype} and shape {t.shape}; convert seconds with np.round(t_s * 1e6)"
        )
    t = t.astype(np.int64)
    n = len(table)
    if n == 0:
        raise EvalError(f"window set {table.spec.name} has no windows")
    first, last = table.t_first_us, table.t_last_us
    lo = np.searchsorted(last, t, side="left")  # first window ending at or after t*
    idx = np.minimum(lo, n - 1)
    after = lo >= n
    gap = ~after & (first[idx] > t)  # t* lies before window lo's first event
    prev = np.maximum(lo - 1, 0)
    use_prev = after | (gap & (lo > 0) & ((t - last[prev]) <= (first[idx] - t)))
    # The closest event is then the last event of window lo - 1; its timestamp may be
    # shared by earlier windows, and ties go to the earliest.
    earliest = np.searchsorted(last, last[prev], side="left")
    out = np.where(use_prev, earliest, idx).astype(np.int64)
    if max_offset_us is not None:
        off = np.maximum(first[out] - t, 0) + np.maximum(t - last[out], 0)
        bad = np.flatnonzero(off > max_offset_us)
        if bad.size:
            i = int(bad[0])
            raise EvalError(
                f"place {i} at t={int(t[i])} µs is {int(off[i])} µs from the nearest event of "
                f"window set {table.spec.name} (limit {max_offset_us} µs): the place lies "
                "outside the recording; check the ground-truth times"
            )
    return out


def regular_place_times(start_us: int, end_us: int, *, period_us: int = 1_000_000) -> Int64Array:
    """Place times on a regular grid (default 1 Hz) from ``start_us`` up to ``end_us``."""
    if period_us <= 0:
        raise EvalError(f"place period {period_us} µs must be positive")
    if end_us < start_us:
        raise EvalError(f"end_us={end_us} is before start_us={start_us}")
    return np.arange(start_us, end_us + 1, period_us, dtype=np.int64)


# --- reading windows back -----------------------------------------------------------------


def iter_windows(
    source: EventSource, table: WindowTable, first: int = 0, last: int | None = None,
    *, batch_us: int = 200_000,
) -> Iterator[tuple[int, EventArray]]:
    """Yield ``(index, events)`` for windows ``first..last`` (inclusive) in order.

    Seeks to the first window's first event, so windows late in a recording cost no read
    of what comes before them; memory holds one window plus one read batch.
    """
    n = len(table)
    last = n - 1 if last is None else last
    if not (0 <= first <= last < n):
        raise EvalError(f"windows {first}..{last} are outside 0..{n - 1} of {table.spec.name}")
    skip = int(table.lead[first])
    g = int(table.start[first]) - skip  # global index of the next event read
    w = first
    stop = int(table.stop[w])
    pieces: list[EventArray] = []
    end_us = int(table.t_last_us[last]) + 1
    for batch in source.iter_events(start_us=int(table.t_first_us[first]), end_us=end_us,
                                    batch_us=batch_us):
        pos = 0
        if skip:
            take = min(skip, batch.size)
            skip -= take
            pos = take
            g += take
        while pos < batch.size:
            # events pos.. of this batch: fill window w up to its stop
            want = stop - g
            take = min(want, batch.size - pos)
            if take > 0:
                pieces.append(batch[pos:pos + take])
                pos += take
                g += take
            if g == stop:
                yield w, join_events(pieces) if pieces else empty_events()
                pieces = []
                if w == last:
                    return
                w += 1  # windows are contiguous: stop[w - 1] == start[w]
                stop = int(table.stop[w])
    raise EvalError(
        f"the stream ended inside window {w} of {table.spec.name}: it changed since its "
        "windows were indexed; delete the cache and run again"
    )


def iter_window_events(
    source: EventSource, targets: Iterable[tuple[WindowTable, int, K]],
    *, batch_us: int = 200_000, gap_events: int = 100_000,
) -> Iterator[tuple[K, EventArray]]:
    """Yield ``(key, events)`` for windows of any window sets of one stream, in one pass.

    Reading every window on its own seeks and decodes the stream around it once per
    window set; here the windows near each other share one read, and memory holds the
    events from the earliest window still to come to the read position (about the
    longest window plus one read batch).

    Args:
        source: the event stream the tables were built from.
        targets: ``(table, window, key)``; tables of several window sets may be mixed,
            and their windows may overlap; ``key`` is passed back.
        batch_us: read size, µs.
        gap_events: where more events than this lie between windows, the pass seeks
            ahead instead of reading through them.  A seek decodes the stream from the
            start of the chunk holding the next window, so it pays off once the gap is
            longer than about a chunk (a recording's 1 MiB chunk holds some 90 000 events):
            at a few Mev/s places 1 s apart are seeks, at a low rate one read.

    Yields:
        ``(key, events)`` in increasing order of the window's end (``stop``), each window
        holding exactly the events :func:`iter_windows` gives it.

    """
    rows = sorted(
        ((int(t.start[w]), int(t.stop[w]), int(t.t_first_us[w]), int(t.t_last_us[w]),
          int(t.lead[w]), i, key)
         for i, (t, w, key) in enumerate(targets)),
        key=lambda r: (r[0], r[5]),
    )
    run: list[tuple[int, int, int, int, int, int, K]] = []
    run_stop = 0  # the last event any window of the run needs (exclusive)
    for row in rows:
        if run and row[0] - run_stop > gap_events:
            yield from _run_events(source, run, batch_us)
            run = []
        run_stop = row[1] if not run else max(run_stop, row[1])
        run.append(row)
    if run:
        yield from _run_events(source, run, batch_us)


def _run_events(
    source: EventSource, run: list[tuple[int, int, int, int, int, int, K]],
    batch_us: int,
) -> Iterator[tuple[K, EventArray]]:
    """One read of the stream serving windows that lie close together (sorted by start)."""
    by_stop = sorted(run, key=lambda r: (r[1], r[5]))
    # The earliest start among the windows still to come: events before it can go.
    need = [0] * (len(by_stop) + 1)
    need[-1] = by_stop[-1][1]
    for j in range(len(by_stop) - 1, -1, -1):
        need[j] = min(need[j + 1], by_stop[j][0])
    first = run[0]
    skip = first[4]
    g = first[0] - skip  # global index of the next event read
    end_us = max(r[3] for r in run) + 1
    pieces: deque[tuple[int, EventArray]] = deque()  # (global index of [0], events)
    i = 0
    for batch in source.iter_events(start_us=first[2], end_us=end_us, batch_us=batch_us):
        if skip:
            take = min(skip, batch.size)
            skip -= take
            g += take
            batch = batch[take:]
        if not batch.size:
            continue
        if g + batch.size > need[i]:
            pieces.append((g, batch))
        g += batch.size
        while i < len(by_stop) and by_stop[i][1] <= g:
            start, stop = by_stop[i][0], by_stop[i][1]
            parts = [ev[max(0, start - g0):stop - g0] for g0, ev in pieces
                     if g0 < stop and g0 + ev.size > start]
            yield by_stop[i][6], join_events(parts) if parts else empty_events()
            i += 1
            while pieces and pieces[0][0] + pieces[0][1].size <= need[i]:
                pieces.popleft()
        if i == len(by_stop):
            return
    start = by_stop[i][0]
    raise EvalError(
        f"the stream ended before event {by_stop[i][1]} (a window starting at event {start}): "
        "it changed since its windows were indexed; delete the cache and run again"
    )
