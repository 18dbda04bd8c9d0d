"""Overlapping windows read together, so work on the events they share is done once.

The windows of one place overlap: the nine window sets of the paper all end near the
place time, and the longest holds the shorter ones' events.  A reconstruction that sorts
a window's events by pixel (the high-pass filter) can sort their union once and take each
window's events from that order (:meth:`~evpr_dataset.vpr.reconstruction.
WindowReconstruction.reconstruct_spans`); :func:`iter_window_groups` reads them so.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Generic

import numpy as np

from evpr_dataset.events import EventArray
from evpr_dataset.vpr.windows import EventSource, K, WindowTable, iter_window_events


@dataclass
class _Group(Generic[K]):
    """Windows read together by :func:`iter_window_groups` (global event indices)."""

    start: int
    stop: int
    t_first_us: int
    t_last_us: int
    lead: int
    held: int  # the events of its windows, counted once per window
    members: list[tuple[K, int, int]]


MAX_GROUP_EVENTS = 1 << 22
"""Most events one group of :func:`iter_window_groups` spans (bounds its memory)."""


def iter_window_groups(
    source: EventSource, targets: Iterable[tuple[WindowTable, int, K]],
    *, batch_us: int = 200_000, gap_events: int = 100_000,
    max_group_events: int = MAX_GROUP_EVENTS,
) -> Iterator[tuple[EventArray, list[tuple[K, int, int]]]]:
    """Yield overlapping windows together: the events they span and each one's slice.

    The windows of one place overlap (the nine paper window sets all end near the place
    time), so work on the events they share (a sort by pixel, say) can be done once per
    group instead of once per window.  A window joins the group before it when it
    overlaps it and the group then spans no more events than its windows hold together
    (nor ``max_group_events``), so a group never costs more than its windows read alone.

    Args:
        source: the event stream the tables were built from.
        targets: ``(table, window, key)`` as for :func:`iter_window_events`.
        batch_us: read size, µs.
        gap_events: as for :func:`iter_window_events` (between groups).
        max_group_events: most events one group spans.

    Yields:
        ``(events, members)`` per group, in increasing order of the group's first event:
        ``events`` from the group's first window's first event to its last window's last,
        and per window ``(key, lo, hi)``, its events being exactly ``events[lo:hi]``
        (those :func:`iter_window_events` gives it), in increasing order of ``hi``.

    """
    rows = sorted(
        ((int(t.start[w]), int(t.stop[w]), int(t.t_first_us[w]), int(t.t_last_us[w]),
          int(t.lead[w]), i, key, t)
         for i, (t, w, key) in enumerate(targets)),
        key=lambda r: (r[0], r[5]),
    )
    if not rows:
        return
    groups: list[_Group[K]] = []
    for start, stop, t_first, t_last, lead, _i, key, _t in rows:
        g = groups[-1] if groups else None
        if g is not None and start < g.stop and (
                max(g.stop, stop) - g.start <= min(max_group_events, g.held + stop - start)):
            if stop > g.stop:
                g.stop, g.t_last_us = stop, t_last
            g.held += stop - start
            g.members.append((key, start, stop))
        else:
            groups.append(_Group(start, stop, t_first, t_last, lead, stop - start,
                                 [(key, start, stop)]))
    spans = WindowTable(
        rows[0][7].spec,
        start=np.array([g.start for g in groups], np.int64),
        stop=np.array([g.stop for g in groups], np.int64),
        t_first_us=np.array([g.t_first_us for g in groups], np.int64),
        t_last_us=np.array([g.t_last_us for g in groups], np.int64),
        lead=np.array([g.lead for g in groups], np.int64),
        total_events=max(r[7].total_events for r in rows),
    )
    for k, events in iter_window_events(source, [(spans, k, k) for k in range(len(groups))],
                                        batch_us=batch_us, gap_events=gap_events):
        g0 = groups[k].start
        yield events, sorted(((key, a - g0, b - g0) for key, a, b in groups[k].members),
                             key=lambda m: m[2])
