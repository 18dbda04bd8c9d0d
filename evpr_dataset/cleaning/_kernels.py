"""Compiled event-by-event kernels of the per-pixel noise filters (numba).

Why compiled: each of these filters reads and writes a per-pixel (or per-row, per-cell)
state event by event, and an event's decision depends on every earlier event's write,
so the work is sequential.  numpy can express the background-activity and refractory
rules only through sorts and binary searches (the reference implementations in
:mod:`evpr_dataset.cleaning.filters`), which cost several passes over each batch; a
loop compiled by numba does one pass and touches a few cache lines per event.  numba is
a pip wheel (with llvmlite) and needs no compiler on the user's machine.

This module is imported only when a filter runs (importing :mod:`evpr_dataset` does not
load numba), and each kernel is compiled on its first call with ``cache=True``: the
machine code is kept in numba's cache, so later processes load it instead of compiling.
Every kernel takes the events as the recording stores them — times (int64) and libcaer
data words (uint32: ``x << 17 | y << 2 | p << 1 | 1``) — so there is one signature per
kernel and pass 2 of cleaning never builds event arrays for the filters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt

_F = TypeVar("_F", bound=Callable[..., Any])


def _compiled(func: _F) -> _F:
    """Compile ``func`` with numba on its first call, kept in numba's cache; GIL released."""
    return cast("_F", numba.njit(cache=True, nogil=True)(func))


I64 = npt.NDArray[np.int64]
U32 = npt.NDArray[np.uint32]
BOOL = npt.NDArray[np.bool_]


@_compiled
def pack_words(t_in: npt.NDArray[np.int64], x: npt.NDArray[np.uint16],
               y: npt.NDArray[np.uint16], p: npt.NDArray[np.uint8], t: I64,
               data: U32) -> None:  # pragma: no cover - compiled
    """Copy an event array's fields (strided views) into times and libcaer data words.

    One pass; numpy needs one per field and operation on the packed 13-byte records.
    """
    for i in range(t.size):
        t[i] = t_in[i]
        data[i] = (np.uint32(x[i]) << 17) | (np.uint32(y[i]) << 2) | (
            np.uint32(p[i] & 1) << 1) | np.uint32(1)


@_compiled
def background_activity(t: I64, data: U32, surface: I64, width: int, duration: int,
                        keep: BOOL) -> None:  # pragma: no cover - compiled
    """Keep an event when one of its 8 neighbours' last time is ``> t - duration``.

    ``surface`` is the time surface with a border of one pixel that never fires, row
    length ``width + 2``: every event has 8 neighbours there, so the loop needs no edge
    tests.  The neighbours are read, then the event's own time is written, kept or not.
    """
    row = width + 2
    for i in range(t.size):
        w = data[i]
        c = (np.int64((w >> 2) & 0x7FFF) + 1) * row + np.int64(w >> 17) + 1
        ti = t[i]
        since = ti - duration  # supported by a neighbour that fired after this
        up = c - row
        down = c + row
        keep[i] = (surface[up - 1] > since or surface[up] > since or surface[up + 1] > since
                   or surface[c - 1] > since or surface[c + 1] > since
                   or surface[down - 1] > since or surface[down] > since
                   or surface[down + 1] > since)
        surface[c] = ti


@_compiled
def drop_hot(t: I64, data: U32, hot: BOOL, width: int, height: int, per_plane: bool,
             t_out: I64, data_out: U32,
             hot_t: I64) -> tuple[int, int, np.int64, np.int64]:  # pragma: no cover - compiled
    """Copy the events off hot pixels to ``t_out``/``data_out``, the others' times to ``hot_t``.

    ``hot`` is the flat hot-cell mask, ``(2, H, W)`` when ``per_plane`` else ``(H, W)``.
    One pass instead of numpy's eight (the cell index in four, the lookup, its count,
    two compressions).  Returns the events kept, the events on hot pixels, and the
    largest x and y: a word outside the sensor is kept here, and the caller refuses it
    by those.
    """
    plane = width * height
    n = 0
    n_hot = 0
    x_max = np.int64(0)
    y_max = np.int64(0)
    for i in range(t.size):
        w = data[i]
        x = np.int64(w >> 17)
        y = np.int64((w >> 2) & 0x7FFF)
        x_max = np.maximum(x_max, x)
        y_max = np.maximum(y_max, y)
        cell = y * width + x
        if per_plane:
            cell += np.int64((w >> 1) & 1) * plane
        if x < width and y < height and hot[cell]:
            hot_t[n_hot] = t[i]
            n_hot += 1
        else:
            t_out[n] = t[i]
            data_out[n] = w
            n += 1
    return n, n_hot, x_max, y_max


@_compiled
def background_activity_drop(t: I64, data: U32, surface: I64, width: int, duration: int,
                             counts: I64, timeline: I64, origin: int, bin_us: int, plane: int,
                             t_out: I64, data_out: U32, before: I64, tally: bool,
                             pairs: npt.NDArray[np.int32]) -> int:  # pragma: no cover
    """:func:`background_activity` and :func:`drop_rejected` in one pass.

    The same decision per event and the same time surface afterwards; the kept events are
    copied out and the rejected ones accounted as :func:`drop_rejected` does, without the
    keep mask between the two loops.  With ``tally`` every event is also added to its
    cell of ``before`` (flat ``(2, H, W)``), what :func:`count_cells` would do in a pass
    of its own.  Returns how many events were kept.

    ``pairs`` (int32, ``2 · 2·H·W``, zero) is scratch: each cell's two counts are kept side
    by side in it during the pass, in one cache line and half the bytes of the two int64
    images, and added to ``before`` and ``counts`` at the end (``pairs`` is left zero;
    ``counts`` and ``before`` are flat ``(2, H, W)``, which the caller checks).
    The pass is bound by these random accesses: this makes it about 15 % faster.  A
    chunk holds far fewer than 2**31 events, so the int32 counts cannot overflow.
    """
    row = width + 2
    n = 0
    # The timeline's bin of the event at hand, [edge - bin_us, edge): times grow, so
    # it is recomputed (a division) only when an event leaves it.
    b = np.int64(0)
    edge = np.int64(origin)
    for i in range(t.size):
        w = data[i]
        y = np.int64((w >> 2) & 0x7FFF)
        x = np.int64(w >> 17)
        pair = 2 * (np.int64((w >> 1) & 1) * plane + y * width + x)
        c = (y + 1) * row + x + 1
        ti = t[i]
        up = c - row
        down = c + row
        # Without branches: the newest of the 8 neighbours, the event written out
        # whatever the decision (the next kept one overwrites a rejected one) and the
        # rejects accounted by adding 0 or 1.  Keep or reject is data-dependent, about
        # one event in four each way, so branches on it are mispredicted often.
        newest = max(max(max(surface[up - 1], surface[up]), max(surface[up + 1], surface[c - 1])),
                     max(max(surface[c + 1], surface[down - 1]),
                         max(surface[down], surface[down + 1])))
        surface[c] = ti
        t_out[n] = ti
        data_out[n] = w
        kept = newest > ti - duration
        n += int(kept)
        rejected = 1 - int(kept)
        if tally:
            pairs[pair] += 1
        pairs[pair + 1] += rejected
        if ti >= edge or ti < edge - bin_us:
            b = (ti - origin) // bin_us
            edge = origin + (b + 1) * bin_us
        timeline[b] += rejected
    # Add the scratch to the images and zero it: cell by cell in order, or, for a batch of
    # under an eighth as many events as cells (a 500 µs bin of the bin-by-bin path), by
    # the batch's own events (a cell met twice adds 0 the second time), so that a small
    # batch costs its size only.  Random accesses cost several sequential ones: hence
    # the eighth.
    dense = 8 * t.size >= counts.size
    for k in range(counts.size if dense else t.size):
        if dense:
            pair = np.int64(2 * k)
        else:
            w = data[k]
            pair = 2 * (np.int64((w >> 1) & 1) * plane + np.int64((w >> 2) & 0x7FFF) * width
                        + np.int64(w >> 17))
        if tally:
            before[pair // 2] += pairs[pair]
        counts[pair // 2] -= pairs[pair + 1]
        pairs[pair] = 0
        pairs[pair + 1] = 0
    return n


@_compiled
def refractory(t: I64, data: U32, last: I64, width: int, period: int, refresh_all: bool,
               keep: BOOL) -> None:  # pragma: no cover - compiled
    """Keep an event when ``t - last >= period`` at its pixel.

    ``refresh_all``: every event writes its time (libcaer's rule); else only kept ones.
    """
    for i in range(t.size):
        w = data[i]
        pix = np.int64((w >> 2) & 0x7FFF) * width + np.int64(w >> 17)
        ti = t[i]
        ok = ti - last[pix] >= period
        keep[i] = ok
        if ok or refresh_all:
            last[pix] = ti


@_compiled
def fast_decay(t: I64, data: U32, last: I64, value: npt.NDArray[np.float32], cells_w: int,
               subdivision: int, half_life: np.float32, threshold: np.float32,
               keep: BOOL) -> None:  # pragma: no cover - compiled
    """dv-processing's fast-decay rule on ``subdivision``-pixel square cells.

    Per cell a counter decays by ``2^(-dt / half_life)`` and grows by 1 per event; the
    event is kept when the counter then exceeds ``threshold``.  float32 arithmetic, as
    the reference does it, so the decisions agree to the last bit.
    """
    for i in range(t.size):
        w = data[i]
        cell = (np.int64((w >> 2) & 0x7FFF) // subdivision) * cells_w + (
            np.int64(w >> 17) // subdivision)
        ti = t[i]
        dt = np.float32(ti - last[cell])
        decay = np.exp2(-dt / half_life)
        last[cell] = ti
        v = value[cell] * decay + np.float32(1.0)
        value[cell] = v
        keep[i] = v > threshold


@_compiled
def knoise(t: I64, data: U32, col_t: I64, col_a: I64, row_t: I64, row_a: I64, delta: int,
           keep: BOOL) -> None:  # pragma: no cover - compiled
    """Khodamoradi's O(W + H) filter: the last event of each column and of each row.

    An event at ``(x, y)`` is kept when the last event of column ``x - 1``, ``x`` or
    ``x + 1`` (or of row ``y - 1``, ``y``, ``y + 1``) has the same polarity, happened at
    most ``delta`` µs before and lies on the event's pixel or a neighbouring one (its
    3x3 neighbourhood: dv-processing counts the pixel itself too); then the memories of
    its column and its row are overwritten, kept or not.

    Memories are indexed ``x + 1`` and ``y + 1``, with a border entry at each end that
    never fired (no edge tests).  A memory's address word is ``2 * other + polarity``
    (the row of a column's event, the column of a row's), so "same polarity, at most one
    pixel away" is one test: the difference from ``2 * near + p`` is -2, 0 or 2.
    """
    for i in range(t.size):
        w = data[i]
        x = np.int64(w >> 17) + 1
        y = np.int64((w >> 2) & 0x7FFF) + 1
        p = np.int64((w >> 1) & 1)
        ti = t[i]
        since = ti - delta  # at most delta before: a memory at or after this
        col_want = 2 * (y - 1) + p
        row_want = 2 * (x - 1) + p
        ok = False
        for q in range(x - 1, x + 2):
            d = col_a[q] - col_want
            if col_t[q] >= since and (d == 0 or d == 2 or d == -2):
                ok = True
        if not ok:
            for q in range(y - 1, y + 2):
                d = row_a[q] - row_want
                if row_t[q] >= since and (d == 0 or d == 2 or d == -2):
                    ok = True
        keep[i] = ok
        col_t[x] = ti
        col_a[x] = col_want
        row_t[y] = ti
        row_a[y] = row_want


@_compiled
def drop_rejected(t: I64, data: U32, keep: BOOL, counts: I64, timeline: I64, origin: int,
                  bin_us: int, width: int, plane: int, t_out: I64,
                  data_out: U32) -> int:  # pragma: no cover - compiled
    """Copy the kept events to ``t_out``/``data_out`` and account for the others.

    Each rejected event is taken off ``counts`` (flat ``(2, H, W)``: ``plane = H·W``) and
    added to ``timeline`` (bin ``(t - origin) // bin_us``).  One pass instead of numpy's
    six (two compressions, the inverted mask, the rejected words, their cells, their
    bins).  Returns how many events were kept.
    """
    n = 0
    for i in range(t.size):
        if keep[i]:
            t_out[n] = t[i]
            data_out[n] = data[i]
            n += 1
        else:
            w = data[i]
            cell = (np.int64((w >> 1) & 1) * plane + np.int64((w >> 2) & 0x7FFF) * width
                    + np.int64(w >> 17))
            counts[cell] -= 1
            timeline[(t[i] - origin) // bin_us] += 1
    return n



@_compiled
def count_cells(data: U32, counts: I64, width: int,
                height: int) -> tuple[np.int64, np.int64]:  # pragma: no cover - compiled
    """Add each event to its cell of ``counts`` (flat ``(2, H, W)``); return the largest x, y.

    The counts of ``plane_counts_of_words`` in one pass, into an image the caller keeps
    (no image allocated per chunk).  A word outside the sensor is not counted, and the
    caller refuses it by the largest x and y.
    """
    plane = width * height
    x_max = np.int64(0)
    y_max = np.int64(0)
    for i in range(data.size):
        w = data[i]
        x = np.int64(w >> 17)
        y = np.int64((w >> 2) & 0x7FFF)
        x_max = np.maximum(x_max, x)
        y_max = np.maximum(y_max, y)
        if x < width and y < height:
            counts[np.int64((w >> 1) & 1) * plane + y * width + x] += 1
    return x_max, y_max
