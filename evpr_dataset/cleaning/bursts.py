"""Bursts: short windows in which the sensor fires far more than usual.

The DAVIS346 triggers most of its pixels at once when, for instance, sunlight hits its
bias generator.  The rule (DESIGN §6, the Brisbane-Event-VPR post-processing):

* the recording is cut into bins of ``bin_us`` (500 µs by default) starting at its
  first event: bin ``b`` holds the events with ``origin + b·bin_us <= t < origin +
  (b + 1)·bin_us``; every bin from the first event's to the last event's counts, empty
  ones included;
* count rule: a bin is a burst when its event count is **strictly greater** than
  ``mean + k·std`` of all bins (population deviation, ``k = 5`` by default);
* active-pixel rule: a bin is a burst when the fraction of the sensor's pixels that fired
  in it (each pixel once, whatever its polarity or number of events) is strictly greater
  than ``active_fraction``;
* with both rules set, a bin that either rule flags is a burst.  All events of a burst
  bin are removed; neighbouring burst bins are reported as one burst.

Pass 1 (:class:`BurstScanner`) learns the statistics; pass 2 (:class:`BurstRemover`)
flags and removes.  Both hold back the last, possibly incomplete bin of each batch until
the next batch (or the end) completes it, so batches may be cut anywhere; memory is one
batch plus the bins flagged by the active-pixel rule, whatever the recording's length.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar, cast

import numpy as np
import numpy.typing as npt

from evpr_dataset.cleaning._common import (
    CleaningError,
    check_inside,
    check_number,
    check_sensor_size,
    compress,
    flat_pixels,
    mean_std,
    sum_squares,
)
from evpr_dataset.events import EventArray, SensorSize, validate_events

DEFAULT_BIN_US = 500
DEFAULT_BURST_K = 5.0
BLOCK_BINS = 32
"""Bins per block of :class:`BinMaxima` at the start (16 ms at the default bin): about a
chunk's span at the camera's busiest, so that a burst sends few chunks bin by bin."""
MAX_BLOCKS = 1 << 17
"""Most blocks :class:`BinMaxima` keeps (1 MiB; 35 min before the first merge at the
default bin); beyond, neighbouring blocks are merged."""


class BinMaxima:
    """The largest bin count of each block of consecutive bins, in bounded memory.

    Pass 2 asks, for each chunk, whether any of its bins can be a burst; a block whose
    largest count is below the threshold holds none, and its chunks need no bin counts.
    Blocks start at bin 0 and hold :data:`BLOCK_BINS` bins; when the recording needs
    more than :data:`MAX_BLOCKS` of them, neighbours merge (the block doubles), so a
    recording of any length costs at most ``MAX_BLOCKS`` counts.
    """

    def __init__(self) -> None:
        self.block_bins = BLOCK_BINS
        self._max = np.zeros(0, dtype=np.int64)
        self._used = 0

    def add(self, b0: int, counts: npt.NDArray[np.int64]) -> None:
        """Account the complete counts of bins ``b0, b0 + 1, ...`` (in any order)."""
        if counts.size == 0:
            return
        last_block = (b0 + counts.size - 1) // self.block_bins
        while last_block >= MAX_BLOCKS:
            self._merge()
            last_block = (b0 + counts.size - 1) // self.block_bins
        if last_block >= self._max.size:
            grown = np.zeros(max(2 * self._max.size, last_block + 1, 64), dtype=np.int64)
            grown[: self._max.size] = self._max
            self._max = grown
        self._used = max(self._used, last_block + 1)
        first_block = b0 // self.block_bins
        if first_block == last_block:
            self._max[first_block] = max(int(self._max[first_block]), int(counts.max()))
            return
        # Where each block starts inside ``counts``: the first block, then every boundary.
        starts = np.arange(first_block + 1, last_block + 1, dtype=np.int64) * self.block_bins - b0
        peaks = np.maximum.reduceat(counts, np.concatenate(([0], starts)))
        blocks = slice(first_block, last_block + 1)
        np.maximum(self._max[blocks], peaks, out=self._max[blocks])

    def _merge(self) -> None:
        used = self._max[: self._used]
        if used.size % 2:
            used = np.append(used, 0)
        self._max = used.reshape(-1, 2).max(axis=1)
        self._used = self._max.size
        self.block_bins *= 2

    @property
    def maxima(self) -> npt.NDArray[np.int64]:
        """The largest count of each block so far (block ``i`` holds bins from ``i·block_bins``)."""
        return self._max[: self._used].copy()


@dataclass(frozen=True)
class BurstRule:
    """How bursts are found (see the module docstring).

    Attributes:
        bin_us: bin length, µs.
        k: count rule, standard deviations above the mean bin count (None: off).
        active_fraction: active-pixel rule, fraction of the sensor's pixels in (0, 1]
            (None: off).

    """

    bin_us: int = DEFAULT_BIN_US
    k: float | None = DEFAULT_BURST_K
    active_fraction: float | None = None

    def __post_init__(self) -> None:
        check_number("burst bin_us", self.bin_us, unit="µs", minimum=1, strict=False,
                     integer=True)
        if self.k is not None:
            check_number("burst k", self.k, unit="standard deviations", minimum=0.0,
                         strict=False)
        if self.active_fraction is not None:
            check_number("burst active_fraction", self.active_fraction,
                         unit="(fraction of the sensor's pixels)", minimum=0.0, strict=True,
                         maximum=1.0)
        if self.k is None and self.active_fraction is None:
            raise CleaningError(
                "the burst rule needs k (count rule) or active_fraction (active-pixel rule), "
                "or both; to keep bursts, switch burst removal off instead"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view."""
        return {"bin_us": int(self.bin_us), "k": self.k, "active_fraction": self.active_fraction}


@dataclass(frozen=True)
class Burst:
    """One burst: consecutive burst bins ``[start_us, end_us)`` and the events they held."""

    start_us: int
    end_us: int
    events: int
    bins: int
    peak_bin_events: int

    def to_dict(self) -> dict[str, int]:
        """JSON-ready view."""
        return {"start_us": self.start_us, "end_us": self.end_us, "events": self.events,
                "bins": self.bins, "peak_bin_events": self.peak_bin_events}


def _no_bins() -> npt.NDArray[np.int64]:
    return np.zeros(0, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class BurstStats:
    """What pass 1 learned about the bins of a recording.

    Attributes:
        rule: the rule.
        origin_us: time of the first event (bin 0 starts there); None without events.
        n_bins: bins from the first event's to the last event's, empty ones included.
        events: events counted.
        mean, std: mean and population deviation of the bin counts.
        count_threshold: ``mean + k·std`` in events per bin (None when the count rule is off).
        max_bin_events: the largest bin count.
        active_bins: bins (indices from ``origin_us``) the active-pixel rule flags.
        max_active_fraction: largest active-pixel fraction of a bin (None when that
            rule is off, since it costs a sort per batch).
        block_bins, block_max: the largest bin count of each block of ``block_bins``
            bins (see :class:`BinMaxima`); ``block_bins = 0`` when not known.

    """

    rule: BurstRule
    origin_us: int | None
    n_bins: int
    events: int
    mean: float
    std: float
    count_threshold: float | None
    max_bin_events: int
    active_bins: npt.NDArray[np.int64] = field(default_factory=_no_bins)
    max_active_fraction: float | None = None
    block_bins: int = 0
    block_max: npt.NDArray[np.int64] = field(default_factory=_no_bins)

    def may_flag(self, first_bin: int, last_bin: int) -> bool:
        """Whether a bin in ``first_bin..last_bin`` can be a burst.

        False means none is, so their events need no bin counting; True means one may
        be (the block maxima are coarser than the bins) or that no maxima are known.
        """
        if self.count_threshold is not None:
            if self.block_bins <= 0:
                return True
            peaks = self.block_max[first_bin // self.block_bins : last_bin // self.block_bins + 1]
            # The same comparison as the flagging itself, so the two cannot disagree.
            if peaks.size and bool((peaks.astype(np.float64) > self.count_threshold).any()):
                return True
        if self.active_bins.size:
            lo, hi = np.searchsorted(self.active_bins, [first_bin, last_bin + 1])
            return bool(hi > lo)
        return False

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view (without the bin list)."""
        return {"rule": self.rule.to_dict(), "origin_us": self.origin_us, "bins": self.n_bins,
                "events": self.events, "mean_bin_events": self.mean, "std_bin_events": self.std,
                "count_threshold": self.count_threshold, "max_bin_events": self.max_bin_events,
                "active_rule_bins": int(self.active_bins.size),
                "max_active_fraction": self.max_active_fraction}


def _accept_batch(
    first: int, last: int, origin_us: int | None, last_t: int | None
) -> tuple[int, int]:
    """Check a batch spanning ``first..last`` µs; return the bin origin and the new last time.

    The origin is fixed by the first batch's first event unless it was given.
    """
    if last_t is not None and first < last_t:
        raise CleaningError(
            f"batches are out of time order: t={first} µs after t={last_t} µs; "
            "pass batches sorted by time"
        )
    origin = first if origin_us is None else origin_us
    if first < origin:
        raise CleaningError(
            f"event at t={first} µs lies before the bin origin {origin} µs "
            "(the first event of the recording)"
        )
    return origin, last


Words = tuple["npt.NDArray[np.int64]", "npt.NDArray[np.uint32]"]
"""Events as a recording stores them: times (µs) and ``libcaer`` data words."""

_Payload = TypeVar("_Payload", bound="np.ndarray[Any, Any]")


class TimedBinCutter(Generic[_Payload]):
    """Re-cut a time-ordered stream of batches into pieces that end on bin boundaries.

    A batch is its sorted times (int64 µs, contiguous) and a payload array of the same
    length whose items go with them (data words, or the events themselves).  ``push``
    returns ``(times, payload)`` pieces of the bins that are complete; the last bin seen
    is held back, since the next batch may add to it, and ``flush`` returns it.  Pieces
    are views of the batches where possible: only a bin that straddles two batches is
    copied.  ``origin_us`` is fixed by the first event unless given.
    """

    def __init__(self, bin_us: int, origin_us: int | None = None) -> None:
        self.bin_us = int(bin_us)
        self.origin_us = origin_us
        self._tail: tuple[npt.NDArray[np.int64], _Payload] | None = None
        self._tail_bin = -1
        self._last_t: int | None = None

    def push(
        self, t: npt.NDArray[np.int64], payload: _Payload
    ) -> list[tuple[npt.NDArray[np.int64], _Payload]]:
        """Add a batch; return the pieces of the bins it completed (maybe none)."""
        if t.size == 0:
            return []
        first = int(t[0])
        self.origin_us, self._last_t = _accept_batch(first, int(t[-1]), self.origin_us,
                                                     self._last_t)
        origin, step = self.origin_us, self.bin_us
        last_bin = (self._last_t - origin) // step
        cut = int(np.searchsorted(t, origin + last_bin * step, "left"))
        pieces: list[tuple[npt.NDArray[np.int64], _Payload]] = []
        start = 0
        if self._tail is not None:
            tail_t, tail_p = self._tail
            if (first - origin) // step == self._tail_bin:
                # The batch continues the held-back bin: join just that bin's events.
                start = int(np.searchsorted(t, origin + (self._tail_bin + 1) * step, "left"))
                joined = (np.concatenate((tail_t, t[:start])),
                          cast(_Payload, np.concatenate((tail_p, payload[:start]))))
                if start == t.size:
                    self._tail = joined
                    return []
                pieces.append(joined)
            else:
                pieces.append(self._tail)
        if cut > start:
            pieces.append((t[start:cut], cast(_Payload, payload[start:cut])))
        lo = max(cut, start)
        self._tail = t[lo:].copy(), cast(_Payload, payload[lo:].copy())
        self._tail_bin = last_bin
        return pieces

    def flush(self) -> list[tuple[npt.NDArray[np.int64], _Payload]]:
        """Return the held-back events (the last bin)."""
        out, self._tail = self._tail, None
        return [out] if out is not None and out[0].size else []


class BinCutter:
    """:class:`TimedBinCutter` for event arrays: pieces are events, cut on bin boundaries."""

    def __init__(self, bin_us: int, origin_us: int | None = None) -> None:
        self._cutter: TimedBinCutter[EventArray] = TimedBinCutter(bin_us, origin_us)

    @property
    def origin_us(self) -> int | None:
        """Start of bin 0, µs (the first event's time unless given)."""
        return self._cutter.origin_us

    @origin_us.setter
    def origin_us(self, value: int | None) -> None:
        self._cutter.origin_us = value

    def push(self, events: EventArray) -> list[EventArray]:
        """Add a batch; return the pieces of the bins it completed (maybe none)."""
        return [p for _t, p in self._cutter.push(np.ascontiguousarray(events["t"]), events)]

    def flush(self) -> list[EventArray]:
        """Return the held-back events (the last bin)."""
        return [p for _t, p in self._cutter.flush()]


def bin_counts(
    t: npt.NDArray[np.int64], origin_us: int, bin_us: int
) -> tuple[int, npt.NDArray[np.int64]]:
    """Return the first bin of sorted times ``t`` and the event count of each bin from it.

    The bin edges inside ``t`` are found by binary search, which for sorted times is far
    cheaper than an integer division per event.
    """
    t = np.ascontiguousarray(t)  # searchsorted would copy a strided field on every call
    b0 = (int(t[0]) - origin_us) // bin_us
    b1 = (int(t[-1]) - origin_us) // bin_us
    edges = origin_us + np.arange(b0 + 1, b1 + 1, dtype=np.int64) * bin_us
    bounds = np.concatenate(([0], np.searchsorted(t, edges, "left"), [t.size]))
    return b0, np.diff(bounds)


def _active_pixels(
    counts: npt.NDArray[np.int64], events: EventArray, sensor_size: SensorSize
) -> npt.NDArray[np.int64]:
    """Distinct pixels that fired in each bin of a piece (a sort, so kept optional)."""
    width, height = sensor_size
    local = np.repeat(np.arange(counts.size, dtype=np.int64), counts)
    key = local * (width * height) + flat_pixels(events, width)
    key.sort()
    first = np.ones(key.size, dtype=bool)
    first[1:] = key[1:] != key[:-1]
    return np.bincount(key[first] // (width * height), minlength=counts.size)


class BurstScanner:
    """Pass 1 of burst detection: bin statistics over the whole stream."""

    def __init__(
        self, sensor_size: SensorSize, rule: BurstRule | None = None, *,
        origin_us: int | None = None,
    ) -> None:
        self.sensor_size = check_sensor_size(sensor_size)
        self.rule = rule if rule is not None else BurstRule()
        self._cutter = BinCutter(self.rule.bin_us, origin_us)
        self._maxima = BinMaxima()
        self._total = 0
        self._total_sq = 0
        self._max = 0
        self._last_bin = -1
        self._active: list[npt.NDArray[np.int64]] = []
        self._max_active = 0
        # The count rule alone needs only times: the last bin seen and its count.
        self._held: tuple[int, int] | None = None
        self._last_t: int | None = None

    def add(self, events: EventArray) -> None:
        """Scan one batch (batches in time order, cut anywhere)."""
        check_inside(events, self.sensor_size, "burst detection")
        if self.rule.active_fraction is None:
            self.add_times(events["t"])
            return
        for piece in self._cutter.push(events):
            self._scan(piece)

    def add_times(self, t: npt.NDArray[np.int64]) -> None:
        """Scan the times of one batch (batches in time order, cut anywhere).

        Enough for the count rule alone; the active-pixel rule needs the events
        (:meth:`add`).  The last bin is held back, as the next batch may add to it.
        """
        if self.rule.active_fraction is not None:
            raise CleaningError("the active-pixel burst rule needs the events; use add()")
        if t.size == 0:
            return
        t = np.ascontiguousarray(t)
        origin, self._last_t = _accept_batch(int(t[0]), int(t[-1]), self._cutter.origin_us,
                                             self._last_t)
        self._cutter.origin_us = origin
        self.add_bin_counts(*bin_counts(t, origin, self.rule.bin_us))

    def add_bin_counts(self, b0: int, counts: npt.NDArray[np.int64]) -> None:
        """Scan bin counts made elsewhere: ``counts[i]`` events in bin ``b0 + i``.

        What :meth:`add_times` does after counting, for counts made from the origin
        given to the constructor (e.g. on worker threads with :func:`bin_counts`).
        Batches come in time order; the first and last bin of each may be partial.
        """
        if self.rule.active_fraction is not None:
            raise CleaningError("the active-pixel burst rule needs the events; use add()")
        if counts.size == 0:
            return
        counts = counts.copy()  # the first bin may take the held-back count
        if self._held is not None:
            if b0 < self._held[0]:
                raise CleaningError(
                    f"bin counts are out of time order: bin {b0} after bin {self._held[0]}; "
                    "pass batches sorted by time"
                )
            if self._held[0] == b0:
                counts[0] += self._held[1]
            else:
                self._add_bins(self._held[0], np.array([self._held[1]], dtype=np.int64))
        self._held = (b0 + counts.size - 1, int(counts[-1]))
        if counts.size > 1:
            self._add_bins(b0, counts[:-1])

    def _add_bins(self, b0: int, counts: npt.NDArray[np.int64]) -> None:
        """Account complete bins ``b0 ...`` of the count rule."""
        self._total += int(counts.sum())
        self._total_sq += sum_squares(counts)
        self._max = max(self._max, int(counts.max()))
        self._last_bin = max(self._last_bin, b0 + counts.size - 1)
        self._maxima.add(b0, counts)

    def _scan(self, piece: EventArray) -> None:
        assert self._cutter.origin_us is not None
        b0, counts = bin_counts(piece["t"], self._cutter.origin_us, self.rule.bin_us)
        self._total += int(piece.size)
        self._total_sq += sum_squares(counts)
        self._max = max(self._max, int(counts.max()))
        self._last_bin = b0 + counts.size - 1
        self._maxima.add(b0, counts)
        if self.rule.active_fraction is not None:
            active = _active_pixels(counts, piece, self.sensor_size)
            self._max_active = max(self._max_active, int(active.max()))
            width, height = self.sensor_size
            flagged = np.flatnonzero(active > self.rule.active_fraction * (width * height))
            if flagged.size:
                self._active.append(flagged + b0)

    def finish(self) -> BurstStats:
        """Scan the held-back bin and return the statistics."""
        for piece in self._cutter.flush():
            self._scan(piece)
        if self._held is not None:
            self._add_bins(self._held[0], np.array([self._held[1]], dtype=np.int64))
            self._held = None
        n_bins = self._last_bin + 1
        mean, std = mean_std(self._total, self._total_sq, n_bins)
        k = self.rule.k
        width, height = self.sensor_size
        return BurstStats(
            rule=self.rule, origin_us=self._cutter.origin_us, n_bins=n_bins,
            events=self._total, mean=mean, std=std,
            count_threshold=None if k is None else mean + float(k) * std,
            max_bin_events=self._max,
            active_bins=np.concatenate(self._active) if self._active else _no_bins(),
            max_active_fraction=(None if self.rule.active_fraction is None
                                 else self._max_active / (width * height)),
            block_bins=self._maxima.block_bins, block_max=self._maxima.maxima,
        )


Flagged = tuple[EventArray, "npt.NDArray[np.bool_] | None"]
"""A piece of events and, per event, whether it lies in a burst (None: none does)."""

FlaggedWords = tuple["npt.NDArray[np.int64]", "npt.NDArray[np.uint32]",
                     "npt.NDArray[np.bool_] | None"]
""":data:`Flagged` for events given as times and data words."""


class BurstRemover:
    """Pass 2 of burst detection: flag the burst bins of each piece and list the bursts."""

    def __init__(self, stats: BurstStats) -> None:
        self.stats = stats
        self._cutter = BinCutter(stats.rule.bin_us, stats.origin_us)
        self._word_cutter: TimedBinCutter[npt.NDArray[np.uint32]] = TimedBinCutter(
            stats.rule.bin_us, stats.origin_us)
        self._bursts: list[Burst] = []
        self._open: list[int] | None = None  # [first bin, last bin, events, peak]

    def push(self, events: EventArray) -> list[Flagged]:
        """Add a batch; return the completed pieces with their burst flags."""
        return [(piece, self._flag(piece["t"])) for piece in self._cutter.push(events)]

    def flush(self) -> list[Flagged]:
        """Return the held-back piece with its burst flags; closes the last burst."""
        out = [(piece, self._flag(piece["t"])) for piece in self._cutter.flush()]
        self._close()
        return out

    def push_words(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> list[FlaggedWords]:
        """:meth:`push` for events given as times and data words (see :data:`Words`)."""
        return [(pt, pd, self._flag(pt)) for pt, pd in self._word_cutter.push(t, data)]

    def flush_words(self) -> list[FlaggedWords]:
        """:meth:`flush` for events given as times and data words."""
        out = [(pt, pd, self._flag(pt)) for pt, pd in self._word_cutter.flush()]
        self._close()
        return out

    @property
    def bursts(self) -> tuple[Burst, ...]:
        """Bursts found so far, in time order (complete after :meth:`flush`)."""
        return tuple(self._bursts)

    def _close(self) -> None:
        if self._open is not None:
            first, last, n, peak = self._open
            origin, bin_us = self._origin(), self.stats.rule.bin_us
            self._bursts.append(Burst(origin + first * bin_us, origin + (last + 1) * bin_us,
                                      n, last - first + 1, peak))
            self._open = None

    def _origin(self) -> int:
        assert self.stats.origin_us is not None
        return self.stats.origin_us

    def _flag(self, t: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_] | None:
        """Flag the events of bin-aligned times ``t`` that lie in bursts (None: none)."""
        b0, counts = bin_counts(t, self._origin(), self.stats.rule.bin_us)
        flagged = np.zeros(counts.size, dtype=bool)
        if self.stats.count_threshold is not None:
            flagged |= counts.astype(np.float64) > self.stats.count_threshold
        active = self.stats.active_bins
        if active.size:
            lo, hi = np.searchsorted(active, [b0, b0 + counts.size])
            flagged[active[lo:hi] - b0] = True
        flagged &= counts > 0
        idx = np.flatnonzero(flagged)
        if idx.size == 0:
            return None
        for run in np.split(idx, np.flatnonzero(np.diff(idx) != 1) + 1):
            first, last = int(run[0]) + b0, int(run[-1]) + b0
            n, peak = int(counts[run].sum()), int(counts[run].max())
            if self._open is not None and first == self._open[1] + 1:
                self._open[1] = last
                self._open[2] += n
                self._open[3] = max(self._open[3], peak)
            else:
                self._close()
                self._open = [first, last, n, peak]
        return np.repeat(flagged, counts)


def scan_bursts(
    batches: Iterable[EventArray], sensor_size: SensorSize, rule: BurstRule | None = None
) -> BurstStats:
    """Run pass 1 over time-ordered batches and return the bin statistics."""
    scanner = BurstScanner(sensor_size, rule)
    for batch in batches:
        scanner.add(batch)
    return scanner.finish()


def find_bursts(
    events: EventArray, sensor_size: SensorSize, rule: BurstRule | None = None
) -> tuple[BurstStats, tuple[Burst, ...], npt.NDArray[np.bool_]]:
    """Find the bursts of an in-memory array.

    Returns the bin statistics, the bursts, and per event whether it lies in a burst.
    """
    validate_events(events, check_sensor_size(sensor_size))
    stats = scan_bursts([events], sensor_size, rule)
    remover = BurstRemover(stats)
    masks = [np.zeros(piece.size, dtype=bool) if mask is None else mask
             for piece, mask in remover.push(events) + remover.flush()]
    return stats, remover.bursts, (np.concatenate(masks) if masks
                                   else np.zeros(0, dtype=bool))


def remove_bursts(
    events: EventArray, sensor_size: SensorSize, rule: BurstRule | None = None
) -> EventArray:
    """Return ``events`` without the events of burst bins (order kept)."""
    _stats, _bursts, mask = find_bursts(events, sensor_size, rule)
    return compress(events, ~mask)
