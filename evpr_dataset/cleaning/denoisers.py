"""dv-processing's two other noise filters: fast decay and Khodamoradi's k-noise.

Both run a compiled event-by-event kernel (:mod:`evpr_dataset.cleaning._kernels`) and
carry their state across calls, so a stream fed batch by batch gives the result of the
whole; :meth:`reset` clears it.  Each agrees event for event with its dv-processing
namesake (``dv.noise.FastDecayNoiseFilter``, ``dv.noise.KNoiseFilter``) on time-ordered
events with timestamps since the Unix epoch (tests/cleaning/test_denoisers.py).

Where dv-processing leaves something to its initial state, the choice here:

* **fast decay** — a cell's counter starts at 0 and its time at 0, as dv-processing's;
  the first event of a cell sees a counter of 0 whatever the time, so nothing depends on
  that time.
* **k-noise** — dv-processing starts every row and column memory as an OFF event at
  time 0 at address 0, so for times below ``delta_us`` (µs near zero rather than since
  the epoch) an event near column or row 0 is supported by an event that never
  happened; here the memories start as "never fired" (as the background-activity
  filter's time surface does).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from evpr_dataset.cleaning._common import (
    NEVER_US,
    check_inside,
    check_number,
    check_sensor_size,
    compress,
)
from evpr_dataset.cleaning.filters import event_words
from evpr_dataset.cleaning.hotpixels import check_words_inside
from evpr_dataset.events import EventArray, SensorSize, validate_events

DEFAULT_HALF_LIFE_US = 10_000
"""Fast decay: counter half-life, µs (dv-processing's default)."""
DEFAULT_SUBDIVISION = 4
"""Fast decay: side of the square cells that share a counter, pixels (dv-processing's)."""
DEFAULT_NOISE_THRESHOLD = 6.0
"""Fast decay: an event is kept when its cell's counter exceeds this (dv-processing's)."""
DEFAULT_KNOISE_US = 1000
"""K-noise: the time window, µs (dv-processing's default)."""


class _WordFilter:
    """Plumbing shared by the filters below: events or words in, a keep mask out."""

    _what = "noise filter"

    def __init__(self, sensor_size: SensorSize) -> None:
        self.sensor_size = check_sensor_size(sensor_size)

    def keep_mask(self, events: EventArray) -> npt.NDArray[np.bool_]:
        """Return, per event, whether it is kept; updates the state."""
        check_inside(events, self.sensor_size, self._what)
        return self._keep(*event_words(events))

    def keep_mask_words(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        """:meth:`keep_mask` for times and libcaer data words."""
        # The kernels index the state without bounds checks.
        check_words_inside(data, self.sensor_size)
        return self._keep(np.ascontiguousarray(t, dtype=np.int64),
                          np.ascontiguousarray(data, dtype=np.uint32))

    def keep_mask_checked(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        """:meth:`keep_mask_words` for words already known to lie inside the sensor."""
        return self._keep(np.ascontiguousarray(t, dtype=np.int64),
                          np.ascontiguousarray(data, dtype=np.uint32))

    def __call__(self, events: EventArray) -> EventArray:
        """Return the kept events of a batch (state carried to the next call)."""
        return compress(events, self.keep_mask(events))

    def _keep(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        raise NotImplementedError


class FastDecayFilter(_WordFilter):
    """Fast-decay filter: keep events of cells that have been busy lately.

    The sensor is cut into square cells of ``subdivision`` pixels; each holds a counter
    that halves every ``half_life_us`` and grows by 1 with each of its events.  An event
    is kept when, after adding it, its cell's counter exceeds ``threshold``: isolated
    events (background activity) are removed, as are the first few events of any
    cell that wakes up.  Polarity is ignored.  float32 arithmetic, as dv-processing's
    ``FastDecayNoiseFilter``, with which it agrees event for event.
    """

    _what = "fast-decay filter"

    def __init__(self, sensor_size: SensorSize, half_life_us: int = DEFAULT_HALF_LIFE_US, *,
                 subdivision: int = DEFAULT_SUBDIVISION,
                 threshold: float = DEFAULT_NOISE_THRESHOLD) -> None:
        super().__init__(sensor_size)
        check_number("fast-decay half_life_us", half_life_us, unit="µs", minimum=1,
                     strict=False, integer=True)
        check_number("fast-decay subdivision", subdivision, unit="pixels", minimum=1,
                     strict=False, integer=True)
        check_number("fast-decay threshold", threshold, unit="events", minimum=0.0,
                     strict=False)
        self.half_life_us = int(half_life_us)
        self.subdivision = int(subdivision)
        self.threshold = float(threshold)
        width, height = self.sensor_size
        # dv-processing's cell grid: (size // subdivision) + 1 cells along each side.
        self._cells_w = width // self.subdivision + 1
        n_cells = self._cells_w * (height // self.subdivision + 1)
        self._last = np.zeros(n_cells, dtype=np.int64)
        self._value = np.zeros(n_cells, dtype=np.float32)

    def reset(self) -> None:
        """Forget every cell's counter."""
        self._last.fill(0)
        self._value.fill(0)

    def _keep(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        from evpr_dataset.cleaning import _kernels

        keep = np.empty(t.size, dtype=bool)
        _kernels.fast_decay(t, data, self._last, self._value, self._cells_w, self.subdivision,
                            np.float32(self.half_life_us), np.float32(self.threshold), keep)
        return keep


class KNoiseFilter(_WordFilter):
    """Khodamoradi's k-noise filter: background activity removed with O(W + H) memory.

    Each column remembers its last event (time, row, polarity) and each row its last
    event (time, column, polarity).  An event at ``(x, y)`` with polarity ``p`` is kept
    when one of the columns ``x-1, x, x+1`` or one of the rows ``y-1, y, y+1`` remembers
    an event of polarity ``p`` at most ``delta_us`` before (``t - t_mem <= delta_us``)
    within one pixel of ``(x, y)`` along the other axis — the pixel itself included;
    then its column's and row's memories take the event, kept or not.  These are the
    semantics of dv-processing's ``KNoiseFilter`` (one supporting event suffices), with
    which it agrees event for event.
    """

    _what = "k-noise filter"

    def __init__(self, sensor_size: SensorSize, delta_us: int = DEFAULT_KNOISE_US) -> None:
        super().__init__(sensor_size)
        check_number("k-noise delta_us", delta_us, unit="µs", minimum=1, strict=False,
                     integer=True)
        self.delta_us = int(delta_us)
        width, height = self.sensor_size
        # Time and address word (2·other coordinate + polarity) per column and per row,
        # with a border entry at each end that never fires (see the kernel).
        self._col = np.zeros((2, width + 2), dtype=np.int64)
        self._row = np.zeros((2, height + 2), dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        """Forget every row's and column's last event."""
        for mem in (self._col, self._row):
            mem.fill(0)
            mem[0] = NEVER_US

    def _keep(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> npt.NDArray[np.bool_]:
        from evpr_dataset.cleaning import _kernels

        keep = np.empty(t.size, dtype=bool)
        col, row = self._col, self._row
        _kernels.knoise(t, data, col[0], col[1], row[0], row[1], self.delta_us, keep)
        return keep


def fast_decay_filter(
    events: EventArray, sensor_size: SensorSize, half_life_us: int = DEFAULT_HALF_LIFE_US, *,
    subdivision: int = DEFAULT_SUBDIVISION, threshold: float = DEFAULT_NOISE_THRESHOLD,
) -> EventArray:
    """Apply :class:`FastDecayFilter` to an in-memory array (see it for the semantics)."""
    validate_events(events, check_sensor_size(sensor_size))
    return FastDecayFilter(sensor_size, half_life_us, subdivision=subdivision,
                           threshold=threshold)(events)


def knoise_filter(
    events: EventArray, sensor_size: SensorSize, delta_us: int = DEFAULT_KNOISE_US
) -> EventArray:
    """Apply :class:`KNoiseFilter` to an in-memory array (see it for the semantics)."""
    validate_events(events, check_sensor_size(sensor_size))
    return KNoiseFilter(sensor_size, delta_us)(events)
