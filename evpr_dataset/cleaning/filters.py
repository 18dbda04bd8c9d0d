"""Optional per-pixel noise filters: refractory period and background activity.

Both are stateful (one timestamp per pixel).  By default they run a compiled
event-by-event kernel (:mod:`evpr_dataset.cleaning._kernels`, numba), one pass per
batch.  ``engine="numpy"`` selects the reference implementation, kept for tests:
exact vectorised passes over a batch.  The batch is put in pixel order (a stable sort,
so each pixel's events stay in stream order) and each event's predecessor at its own or
a neighbouring pixel is found by binary search, with the state from earlier batches
standing in where a pixel has no earlier event in the batch.  Feeding a stream batch by
batch therefore gives exactly the result of filtering the whole array at once, and
equals an event-by-event loop.
Memory is a few arrays of the batch's length plus one timestamp per pixel.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from evpr_dataset.cleaning._common import (
    NEVER_US,
    CleaningError,
    check_inside,
    check_number,
    check_sensor_size,
    compress,
    flat_pixels,
)
from evpr_dataset.cleaning.hotpixels import check_words_inside
from evpr_dataset.events import EVENT_DTYPE, EventArray, SensorSize, validate_events
from evpr_dataset.recording.messages import libcaer_data, libcaer_events

Refresh = Literal["all", "kept"]
Engine = Literal["compiled", "numpy"]
ENGINES: tuple[Engine, ...] = ("compiled", "numpy")
DEFAULT_BA_US = 2000
"""Background-activity window, µs (dv-processing's and libcaer's default)."""


def pixel_order(pix: npt.NDArray[np.int64], n_pixels: int) -> npt.NDArray[np.intp]:
    """Return the stable permutation that sorts events by pixel.

    numpy sorts 16-bit keys stably by radix; pixel indices above 65535 are sorted as
    two 16-bit digits (least significant first), which beats a comparison sort of the
    64-bit keys by about a factor of two.
    """
    if n_pixels <= 1 << 16:
        return np.argsort(pix.astype(np.uint16), kind="stable")
    if n_pixels > 1 << 32:
        return np.argsort(pix, kind="stable")
    first = np.argsort((pix & 0xFFFF).astype(np.uint16), kind="stable")
    second = np.argsort((pix[first] >> 16).astype(np.uint16), kind="stable")
    order: npt.NDArray[np.intp] = first[second]
    return order


def _group_edges(ps: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Masks of the first and the last event of each pixel in pixel-sorted order."""
    starts = np.ones(ps.size, dtype=bool)
    starts[1:] = ps[1:] != ps[:-1]
    ends = np.ones(ps.size, dtype=bool)
    ends[:-1] = starts[1:]
    return starts, ends


def check_engine(engine: str) -> Engine:
    """Return ``engine`` if it names an implementation, else raise :class:`CleaningError`."""
    if engine not in ENGINES:
        raise CleaningError(
            f"engine={engine!r} is unknown; use 'compiled' (the numba kernel) or 'numpy' "
            "(the vectorised reference)"
        )
    return engine


def event_words(events: EventArray) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32]]:
    """Return the times (contiguous int64) and libcaer data words of an event array.

    In one compiled pass over the records (the kernels' input form; the filters that
    take an event array run compiled anyway).
    """
    if events.dtype != EVENT_DTYPE or events.ndim != 1:
        return np.ascontiguousarray(events["t"], dtype=np.int64), libcaer_data(events)
    from evpr_dataset.cleaning import _kernels

    t = np.empty(events.size, dtype=np.int64)
    data = np.empty(events.size, dtype=np.uint32)
    _kernels.pack_words(events["t"], events["x"], events["y"], events["p"], t, data)
    return t, data


class _PixelTimerFilter:
    """State and plumbing shared by the per-pixel timestamp filters below.

    Both keep the latest relevant time of every pixel across calls; the numpy engine
    visits a batch sorted by pixel, then by stream position; subclasses decide what is
    kept.
    """

    def __init__(self, sensor_size: SensorSize, engine: Engine = "compiled") -> None:
        self.sensor_size = check_sensor_size(sensor_size)
        self.engine = check_engine(engine)
        width, height = self.sensor_size
        self._last = np.full(width * height, NEVER_US, dtype=np.int64)

    def reset(self) -> None:
        """Forget every pixel's timestamp."""
        self._last.fill(NEVER_US)

    def time_surface(self) -> npt.NDArray[np.int64]:
        """Return each pixel's latest relevant time, ``(height, width)`` (a copy)."""
        width, height = self.sensor_size
        return self._last.reshape(height, width).copy()

    def _by_pixel(
        self, events: EventArray, what: str
    ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """Return the pixel-major ``order`` and the sorted pixels and times of a batch."""
        check_inside(events, self.sensor_size, what)
        width, height = self.sensor_size
        pix = flat_pixels(events, width)
        order = pixel_order(pix, width * height)
        return order, pix[order], events["t"].astype(np.int64)[order]

    def keep_mask(self, events: EventArray) -> npt.NDArray[np.bool_]:
        """Return, per event, whether it is kept; updates the state."""
        if self.engine == "numpy":
            return self._keep_numpy(events)
        check_inside(events, self.sensor_size, self._what)
        return self._keep_compiled(*event_words(events))

    def keep_mask_words(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        """:meth:`keep_mask` for times and libcaer data words."""
        # The kernels index the state without bounds checks: a pixel off the sensor
        # would write into another pixel's (or outside the) state.
        check_words_inside(data, self.sensor_size)
        if self.engine == "numpy":
            return self._keep_numpy(libcaer_events(t, data))
        return self._keep_compiled(np.ascontiguousarray(t, dtype=np.int64),
                                   np.ascontiguousarray(data, dtype=np.uint32))

    def keep_mask_checked(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        """:meth:`keep_mask_words` for words already known to lie inside the sensor.

        For a caller that checked them itself (the cleaning pipeline does, once per
        batch): the check reads every word once more.
        """
        if self.engine == "numpy":
            return self._keep_numpy(libcaer_events(t, data))
        return self._keep_compiled(np.ascontiguousarray(t, dtype=np.int64),
                                   np.ascontiguousarray(data, dtype=np.uint32))

    _what = "noise filter"

    def _keep_numpy(self, events: EventArray) -> npt.NDArray[np.bool_]:
        raise NotImplementedError

    def _keep_compiled(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        raise NotImplementedError

    def __call__(self, events: EventArray) -> EventArray:
        """Return the kept events of a batch (state carried to the next call)."""
        return compress(events, self.keep_mask(events))


class RefractoryFilter(_PixelTimerFilter):
    """Refractory-period filter: a pixel may not fire again within ``period_us``.

    An event at pixel ``q`` and time ``t`` is kept when ``t - t_ref(q) >= period_us``; a
    pixel's first event is always kept; polarity is ignored.  ``t_ref(q)`` depends on
    ``refresh``, i.e. on whether suppressed events refresh the pixel's timer:

    * ``"all"`` (default) — **every** event, kept or suppressed, refreshes it: ``t_ref`` is
      the previous event at ``q``.  This is libcaer's software filter (whose timestamp
      map is written by every event), tonic's ``RefractoryPeriod`` and evlib's.  A
      pixel that keeps firing faster than ``1/period_us`` stays silent until it pauses.
    * ``"kept"`` — only **kept** events refresh it: ``t_ref`` is the last kept event at
      ``q``, a dead time after each emitted event.  A pixel firing steadily fast yields
      one event per period.

    Equal to libcaer's rule (suppressed when the difference is ``< period``); tonic
    keeps only differences strictly greater than its ``delta``, so tonic's
    ``delta = d`` equals ``period_us = d + 1`` here.  The state carries over between
    calls (a stream cut into batches gives the result of the whole), :meth:`reset`
    clears it.
    """

    _what = "refractory filter"

    def __init__(
        self, sensor_size: SensorSize, period_us: int, *, refresh: Refresh = "all",
        engine: Engine = "compiled",
    ) -> None:
        super().__init__(sensor_size, engine)
        check_number("refractory period_us", period_us, unit="µs", minimum=1, strict=False,
                     integer=True)
        if refresh not in ("all", "kept"):
            raise CleaningError(
                f"refractory refresh={refresh!r} is unknown; use 'all' (every event restarts "
                "the period) or 'kept' (only kept events do)"
            )
        self.period_us = int(period_us)
        self.refresh: Refresh = refresh

    def _keep_compiled(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        from evpr_dataset.cleaning import _kernels

        keep = np.empty(t.size, dtype=bool)
        _kernels.refractory(t, data, self._last, self.sensor_size[0], self.period_us,
                            self.refresh == "all", keep)
        return keep

    def _keep_numpy(self, events: EventArray) -> npt.NDArray[np.bool_]:
        n = events.size
        if n == 0:
            return np.zeros(0, dtype=bool)
        order, ps, ts = self._by_pixel(events, "refractory filter")
        starts, ends = _group_edges(ps)
        if self.refresh == "all":
            prev = np.empty(n, dtype=np.int64)
            prev[1:] = ts[:-1]
            prev[starts] = self._last[ps[starts]]
            keep_sorted = (ts - prev) >= self.period_us
            self._last[ps[ends]] = ts[ends]
        else:
            keep_sorted = self._chains(ps, ts, starts)
            kept = np.flatnonzero(keep_sorted)
            kp = ps[kept]
            last = np.ones(kept.size, dtype=bool)
            last[:-1] = kp[1:] != kp[:-1]
            self._last[kp[last]] = ts[kept[last]]
        keep = np.empty(n, dtype=bool)
        keep[order] = keep_sorted
        return keep

    def _chains(
        self, ps: npt.NDArray[np.int64], ts: npt.NDArray[np.int64], starts: npt.NDArray[np.bool_]
    ) -> npt.NDArray[np.bool_]:
        """Kept events under ``refresh="kept"``, without a per-event loop.

        Within a pixel the kept events form a chain: the first event due after the last
        kept one, then repeatedly the first event at least ``period`` after the previous
        kept one.  ``nxt[i]`` (that successor of event ``i``) comes from one binary
        search; the chain is then marked by pointer doubling: after step ``l`` every
        chain member up to ``2^l`` links from its head is marked, so ``log2`` of the
        longest chain steps suffice.
        """
        n = ps.size
        period = self.period_us
        t0 = int(ts.min())
        span = int(ts.max()) - t0
        scale = 1 << (span + period + 1).bit_length()
        if int(ps.max()) * scale >= 1 << 62:
            raise CleaningError(
                f"the batch spans {span} µs, too long for the refractory filter's keys; "
                "filter the recording in shorter batches"
            )
        key = ps * scale + (ts - t0)  # sorted: by pixel, then time
        nxt = np.searchsorted(key, key + period, side="left")
        same = nxt < n
        same[same] = ps[nxt[same]] == ps[same]
        nxt[~same] = n
        gidx = np.flatnonzero(starts)
        gp = ps[gidx]
        due = np.clip(self._last[gp] + period - t0, 0, scale - 1)
        head = np.searchsorted(key, gp * scale + due, side="left")
        ok = head < n
        ok[ok] = ps[head[ok]] == gp[ok]
        mark = np.zeros(n + 1, dtype=bool)
        mark[head[ok]] = True
        jump = np.append(nxt, n)  # n is the end of every chain and maps to itself
        while True:
            targets = jump[np.flatnonzero(mark)]
            targets = targets[targets < n]
            if targets.size == 0:
                break
            mark[targets] = True
            jump = jump[jump]
        return mark[:n]


class BackgroundActivityFilter(_PixelTimerFilter):
    """Background-activity filter: keep an event only when a neighbour fired just before.

    An event at ``(x, y)`` and time ``t`` is kept when at least one of its 8 neighbours
    (``x±1``, ``y±1``; the pixel itself does not count, neighbours beyond the sensor's
    edge do not exist) holds a timestamp ``t_n`` with ``t - t_n < duration_us``.  A pixel's
    timestamp is that of the latest earlier event at it: **every** event that reaches the
    filter refreshes its own pixel, kept or removed, so the decisions never feed back
    into the state.  Events with equal timestamps count in stream order (an earlier
    event of the same microsecond supports a later one, not the reverse).  Polarity is
    ignored.

    These are the semantics of dv-processing's ``dv::noise::BackgroundActivityNoiseFilter``
    (check all 8 neighbours with ``<``, then write the event's own time), with which it
    agrees event for event.  One difference: here no pixel has fired at the start, while
    dv-processing starts its time surface at 0, so an event with ``t < duration_us``
    (times near zero rather than µs since the Unix epoch) counts as supported there.
    libcaer's software filter differs: it writes the timestamps of a whole packet before
    checking any of its events, so it compares each event with its neighbours' latest
    events of the packet rather than with those before it.  The state carries over
    between calls; :meth:`reset` clears it.
    """

    _what = "background-activity filter"

    def __init__(self, sensor_size: SensorSize, duration_us: int = DEFAULT_BA_US, *,
                 engine: Engine = "compiled") -> None:
        super().__init__(sensor_size, engine)
        check_number("background-activity duration_us", duration_us, unit="µs", minimum=1,
                     strict=False, integer=True)
        self.duration_us = int(duration_us)

        width, height = self.sensor_size
        # The compiled kernel's time surface has a border that never fires (no edge
        # tests); the numpy engine uses the plain one of the base class.
        self._padded = np.full((height + 2) * (width + 2), NEVER_US, dtype=np.int64)
        self._pairs: npt.NDArray[np.int32] | None = None  # the fused kernel's scratch

    def reset(self) -> None:
        """Forget every pixel's timestamp."""
        super().reset()
        self._padded.fill(NEVER_US)

    def time_surface(self) -> npt.NDArray[np.int64]:
        """Return each pixel's latest time, ``(height, width)`` (a copy; never: very low)."""
        if self.engine == "numpy":
            return super().time_surface()
        width, height = self.sensor_size
        return self._padded.reshape(height + 2, width + 2)[1:-1, 1:-1].copy()

    def _keep_compiled(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        from evpr_dataset.cleaning import _kernels

        keep = np.empty(t.size, dtype=bool)
        _kernels.background_activity(t, data, self._padded, self.sensor_size[0],
                                     self.duration_us, keep)
        return keep

    def drop_checked(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32],
        counts: npt.NDArray[np.int64], timeline: npt.NDArray[np.int64], origin_us: int,
        bin_us: int, t_out: npt.NDArray[np.int64], data_out: npt.NDArray[np.uint32],
        before: npt.NDArray[np.int64] | None = None,
    ) -> int | None:
        """Filter checked events straight into ``t_out``/``data_out``; return how many.

        What :meth:`keep_mask_checked` followed by ``_kernels.drop_rejected`` does, in one
        compiled pass: each rejected event is taken off ``counts`` (flat ``(2, H, W)``)
        and added to ``timeline`` (bins of ``bin_us`` from ``origin_us``); with
        ``before`` (flat ``(2, H, W)`` too) every event is added to it.  Returns None
        (and does nothing) with the numpy engine.
        """
        if self.engine != "compiled":
            return None
        from evpr_dataset.cleaning import _kernels

        width, height = self.sensor_size
        for image in (counts, before):  # the kernel does not check its indices
            if image is not None and image.size != 2 * width * height:
                raise ValueError(f"counts of {image.size} cells, not the sensor's "
                                 f"2·{height}·{width}")
        if self._pairs is None:
            self._pairs = np.zeros(4 * width * height, dtype=np.int32)
        return int(_kernels.background_activity_drop(
            t, data, self._padded, width, self.duration_us, counts, timeline, origin_us,
            bin_us, width * height, t_out, data_out,
            counts if before is None else before, before is not None, self._pairs))

    def _keep_numpy(self, events: EventArray) -> npt.NDArray[np.bool_]:
        n = events.size
        if n == 0:
            return np.zeros(0, dtype=bool)
        order, ps, ts = self._by_pixel(events, "background-activity filter")
        width, height = self.sensor_size
        xs = events["x"].astype(np.int64)[order]
        ys = events["y"].astype(np.int64)[order]
        # Sorted by pixel, then by stream position: the latest event at pixel q before
        # stream position i is the element just below key q·n + i.
        rank = order.astype(np.int64)
        key = ps * n + rank
        inside_x = {-1: xs > 0, 0: None, 1: xs < width - 1}
        inside_y = {-1: ys > 0, 0: None, 1: ys < height - 1}
        supported = np.zeros(n, dtype=bool)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dx == 0 and dy == 0:
                    continue
                q = ps + (dy * width + dx)
                pos = np.searchsorted(key, q * n + rank, side="left") - 1
                in_batch = pos >= 0
                np.maximum(pos, 0, out=pos)
                t_n = ts[pos]
                in_batch &= ps[pos] == q
                t_state = self._last[np.clip(q, 0, width * height - 1)]
                t_n = np.where(in_batch, t_n, t_state)
                ok = (ts - t_n) < self.duration_us
                for cond in (inside_x[dx], inside_y[dy]):
                    if cond is not None:
                        ok &= cond
                supported |= ok
        _starts, ends = _group_edges(ps)
        self._last[ps[ends]] = ts[ends]
        keep = np.empty(n, dtype=bool)
        keep[order] = supported
        return keep


def refractory_filter(
    events: EventArray, sensor_size: SensorSize, period_us: int, *, refresh: Refresh = "all",
    engine: Engine = "compiled",
) -> EventArray:
    """Apply :class:`RefractoryFilter` to an in-memory array (see it for the semantics)."""
    validate_events(events, check_sensor_size(sensor_size))
    return RefractoryFilter(sensor_size, period_us, refresh=refresh, engine=engine)(events)


def background_activity_filter(
    events: EventArray, sensor_size: SensorSize, duration_us: int = DEFAULT_BA_US, *,
    engine: Engine = "compiled",
) -> EventArray:
    """Apply :class:`BackgroundActivityFilter` to an in-memory array (see it for the semantics)."""
    validate_events(events, check_sensor_size(sensor_size))
    return BackgroundActivityFilter(sensor_size, duration_us, engine=engine)(events)
