"""The mocked DAVIS346's on-camera DVS filters: pixel mask, ROI, background activity, refractory.

The FPGA filters DVS events before they reach the USB FIFO (reference §3.2), as the DVS
registers set it:

* **pixel filter** (params 11..26): up to 8 pixels, each a row (Y) and column (X) in output
  coordinates, never send events; a coordinate equal to (or beyond) the sensor's size
  leaves that slot unused;
* **ROI filter** (41..44): only events inside ``[start, end]`` (inclusive) in both axes
  pass; a start after its end passes nothing;
* **background-activity filter** (31, 32) and **refractory filter** (33, 34), one state
  machine in logic 18.1 (``DVSBAFilterStateMachine``): the array is cut into cells of 4 x 4
  pixels, each holding the time of the last event in it, in ticks of 250 µs.  Every event
  that reaches the filter reads its own cell's time and writes its own time there.  With
  the refractory filter on, an event less than the refractory time after its cell's last
  one is dropped.  With the background-activity filter on, an event more than the BA time
  after its cell's last one needs support: a pixel on a cell's border also looks at the
  cell across that border (a corner pixel at the three cells around the corner), and it
  passes if any of them saw an event within the BA time; a pixel inside a cell has no such
  chance.  Isolated noise is dropped; a hot pixel, which keeps its own cell busy, is not.

The FPGA's map starts at zero when the filter is enabled, so for its first BA time every
event passes; here a cell that never saw an event gives no support (the state resets
when both filters are turned off).  Skip and polarity filters are not emulated.  A mocked
camera applies the background-activity and refractory filters only when its identity
says so (``MockIdentity.activity_filter``, ``mock://?ba_filter=1``).

Every rule above depends on the event's past only through its cell's last time, which
every event writes whether it passes or not, so a step's events are filtered together:
a stable sort by cell gives each event its cell's previous time, and a search in the same
order gives each border pixel its neighbour cell's time at that moment.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis import constants as k
from evpr_dataset.events import EventArray
from evpr_dataset.mock.registers import RegisterFile

CELL_SHIFT = 2
"""log2 of the cell size of the BA/refractory map (logic 18.1's default subsampling)."""
TICK_US = 250
"""The filter's time unit (the BA and refractory time registers count these)."""
_NEVER = -(1 << 40)
"""A cell's time before any event: older than any filter time."""

I64 = npt.NDArray[np.int64]


class DvsFilters:
    """The DVS filter stage of one mocked camera, with the state it keeps between steps.

    Args:
        sensor_size: output ``(width, height)``.
        activity: emulate the background-activity and refractory filters (see
            :class:`~evpr_dataset.mock.registers.MockIdentity`'s ``activity_filter``).

    Attributes:
        filtered: events dropped so far by each filter (``pixel``, ``roi``,
            ``background_activity``, ``refractory``); the first, third and fourth are what
            the DVS statistics registers 87..92 report.

    """

    def __init__(self, sensor_size: tuple[int, int], *, activity: bool = True) -> None:
        self.activity = activity
        self.width, self.height = sensor_size
        self.cells_x = (self.width + (1 << CELL_SHIFT) - 1) >> CELL_SHIFT
        self.cells_y = (self.height + (1 << CELL_SHIFT) - 1) >> CELL_SHIFT
        self._last = np.full(self.cells_x * self.cells_y, _NEVER, dtype=np.int64)
        self.filtered = {"pixel": 0, "roi": 0, "background_activity": 0, "refractory": 0}

    def apply(self, events: EventArray, regs: RegisterFile) -> EventArray:
        """Return the events the filters the registers enable let through (in order)."""
        dvs = k.Module.DVS
        ba = self.activity and regs.on(dvs, k.Dvs.FILTER_BACKGROUND_ACTIVITY)
        refractory = self.activity and regs.on(dvs, k.Dvs.FILTER_REFRACTORY_PERIOD)
        if not (ba or refractory):
            self._last.fill(_NEVER)  # the FPGA clears the filter's clock while it is off
        if not events.size:
            return events
        keep = self._pixels_and_roi(events, regs)
        if keep is not None:
            events = events[keep]
        if (ba or refractory) and events.size:
            ba_time = regs.value(dvs, k.Dvs.FILTER_BACKGROUND_ACTIVITY_TIME) if ba else None
            ref_time = regs.value(dvs, k.Dvs.FILTER_REFRACTORY_PERIOD_TIME) if refractory \
                else None
            events = events[self._activity(events, ba_time, ref_time)]
        return events

    def _pixels_and_roi(self, events: EventArray, regs: RegisterFile
                        ) -> npt.NDArray[np.bool_] | None:
        """Which events the pixel and ROI filters pass (None: all of them)."""
        dvs = k.Module.DVS
        x, y = events["x"], events["y"]
        keep: npt.NDArray[np.bool_] | None = None
        for n in range(8):
            py = regs.value(dvs, k.Dvs.FILTER_PIXEL_0_ROW + 2 * n)
            px = regs.value(dvs, k.Dvs.FILTER_PIXEL_0_ROW + 2 * n + 1)
            if px >= self.width or py >= self.height:
                continue  # an unused slot
            hit = (x == px) & (y == py)
            if keep is None:
                keep = np.ones(events.size, dtype=bool)
            self.filtered["pixel"] += int(np.count_nonzero(hit & keep))
            keep &= ~hit
        x0 = regs.value(dvs, k.Dvs.FILTER_ROI_START_COLUMN)
        y0 = regs.value(dvs, k.Dvs.FILTER_ROI_START_ROW)
        x1 = regs.value(dvs, k.Dvs.FILTER_ROI_END_COLUMN)
        y1 = regs.value(dvs, k.Dvs.FILTER_ROI_END_ROW)
        if x0 > 0 or y0 > 0 or x1 < self.width - 1 or y1 < self.height - 1:
            inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
            if keep is None:
                keep = np.ones(events.size, dtype=bool)
            self.filtered["roi"] += int(np.count_nonzero(keep & ~inside))
            keep &= inside
        return keep

    def _activity(self, events: EventArray, ba_time: int | None, ref_time: int | None
                  ) -> npt.NDArray[np.bool_]:
        """Which events the background-activity and refractory filters pass."""
        n = events.size
        x = events["x"].astype(np.int64)
        y = events["y"].astype(np.int64)
        tick = events["t"].astype(np.int64) // TICK_US
        cx, cy = x >> CELL_SHIFT, y >> CELL_SHIFT
        cell = cx * self.cells_y + cy
        order = np.argsort(cell, kind="stable")
        cs, ts = cell[order], tick[order]
        first = np.ones(n, dtype=bool)
        first[1:] = cs[1:] != cs[:-1]
        prev = np.empty(n, dtype=np.int64)
        prev[1:] = ts[:-1]
        prev[first] = self._last[cs[first]]
        age = np.empty(n, dtype=np.int64)
        age[order] = ts - prev
        keep = np.ones(n, dtype=bool)
        if ref_time is not None:
            early = age < ref_time
            self.filtered["refractory"] += int(np.count_nonzero(early))
            keep &= ~early
        if ba_time is not None:
            alone = keep & (age > ba_time)
            if alone.any():
                supported = self._neighbour_support(np.flatnonzero(alone), x, y, cx, cy, tick,
                                                    order, cs, ts, ba_time)
                alone[np.flatnonzero(alone)[supported]] = False
                self.filtered["background_activity"] += int(np.count_nonzero(alone))
                keep &= ~alone
        last = np.ones(n, dtype=bool)
        last[:-1] = cs[1:] != cs[:-1]
        self._last[cs[last]] = ts[last]
        return keep

    def _neighbour_support(self, idx: I64, x: I64, y: I64, cx: I64, cy: I64, tick: I64,
                           order: I64, cs: I64, ts: I64, ba_time: int) -> npt.NDArray[np.bool_]:
        """Whether a neighbour cell of each event ``idx`` saw an event within ``ba_time``.

        A pixel on the low (high) border of its cell in x looks one cell lower (higher) in
        x; the same in y; a corner pixel also looks at the diagonal cell.
        """
        top = (1 << CELL_SHIFT) - 1
        sub_x, sub_y = x[idx] & top, y[idx] & top
        sx = np.where(sub_x == 0, -1, np.where(sub_x == top, 1, 0))
        sy = np.where(sub_y == 0, -1, np.where(sub_y == top, 1, 0))
        n = tick.size
        keys = cs * n + order  # sorted: by cell, then by stream position
        supported = np.zeros(idx.size, dtype=bool)
        zero = np.zeros_like(sx)
        # Across the x border, across the y border, and the diagonal (corners only).
        for dx, dy, wanted in ((sx, zero, sx != 0), (zero, sy, sy != 0),
                               (sx, sy, (sx != 0) & (sy != 0))):
            nx, ny = cx[idx] + dx, cy[idx] + dy
            look = wanted & (nx >= 0) & (nx < self.cells_x) & (ny >= 0) & (ny < self.cells_y)
            if not look.any():
                continue
            q = nx[look] * self.cells_y + ny[look]
            # The neighbour cell's last event before this one in the stream, if this
            # step has one; otherwise the time it kept from earlier steps.
            j = np.searchsorted(keys, q * n + idx[look]) - 1
            jc = np.clip(j, 0, n - 1)
            inside = (j >= 0) & (cs[jc] == q)
            when = np.where(inside, ts[jc], self._last[q])
            ok = tick[idx[look]] - when <= ba_time
            supported[np.flatnonzero(look)[ok]] = True
        return supported
