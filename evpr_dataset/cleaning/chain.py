"""The optional noise filters of a cleaning run, and the per-stage account of what it did.

:func:`noise_filters` builds the filters :class:`CleanOptions` asks for, in the order
they run.  :class:`StageLog` keeps, for each stage, the timeline of the events it
removed (for the report's picture of what each step did when) and, when the input is
labelled, hands each event's fate to a :class:`~evpr_dataset.cleaning.scoring.Scorer`.
"""

from __future__ import annotations

import threading

import numpy as np
import numpy.typing as npt

from evpr_dataset.cleaning.bursts import bin_counts
from evpr_dataset.cleaning.denoisers import FastDecayFilter, KNoiseFilter
from evpr_dataset.cleaning.filters import BackgroundActivityFilter, RefractoryFilter
from evpr_dataset.cleaning.options import STAGES, CleanOptions
from evpr_dataset.cleaning.scoring import FATE, Scorer
from evpr_dataset.events import SensorSize

NoiseFilter = RefractoryFilter | BackgroundActivityFilter | FastDecayFilter | KNoiseFilter


def noise_filters(options: CleanOptions, sensor_size: SensorSize
                  ) -> list[tuple[str, NoiseFilter]]:
    """Build the noise filters the options ask for, by stage, in the order they run."""
    opts = options
    out: list[tuple[str, NoiseFilter]] = []
    if opts.refractory_us is not None:
        out.append(("refractory", RefractoryFilter(sensor_size, opts.refractory_us,
                                                   refresh=opts.refractory_refresh)))
    if opts.ba_duration_us is not None:
        out.append(("background_activity",
                    BackgroundActivityFilter(sensor_size, opts.ba_duration_us)))
    if opts.fast_decay_us is not None:
        out.append(("fast_decay", FastDecayFilter(
            sensor_size, opts.fast_decay_us, subdivision=opts.fast_decay_subdivision,
            threshold=opts.fast_decay_threshold)))
    if opts.knoise_us is not None:
        out.append(("knoise", KNoiseFilter(sensor_size, opts.knoise_us)))
    return out


def warm_up(options: CleanOptions, sensor_size: SensorSize, *,
            count_cells: bool = False) -> threading.Thread | None:
    """Load the kernels the options need on a thread of its own; join it before using them.

    Importing numba and loading the compiled kernels from its cache (or compiling them
    the first time) takes a second or two; a recording's pass 1 does not need them, so
    that time overlaps with it.  ``count_cells``: also the kernel that tallies the
    input's counts when there is no pass 1.  Returns None when nothing is to be loaded.
    """
    filters = noise_filters(options, sensor_size)
    if not filters and not count_cells:
        return None

    def run() -> None:
        t, data = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.uint32)
        if count_cells:
            from evpr_dataset.cleaning._kernels import count_cells as count

            count(data, t, 1, 1)
        if not filters:
            return
        for _stage, filt in filters:
            filt.keep_mask_words(t, data)
            if isinstance(filt, BackgroundActivityFilter):  # no events: the state stays
                cells = np.zeros(2 * sensor_size[0] * sensor_size[1], dtype=np.int64)
                filt.drop_checked(t, data, cells, t, 0, 1, t, data, cells)
        from evpr_dataset.cleaning._kernels import drop_hot, drop_rejected

        drop_hot(t, data, np.zeros(1, dtype=bool), 1, 1, False, t, data, t)

        counts = np.zeros(2, dtype=np.int64)
        drop_rejected(t, data, np.zeros(0, dtype=bool), counts, counts, 0, 1, 1, 1, t, data)

    thread = threading.Thread(target=run, name="evpr-kernels", daemon=True)
    thread.start()
    return thread


class StageLog:
    """Per stage, the timeline of removed events; per event, its fate (when scoring).

    The timelines share the cleaner's bins (``origin_us``, ``bin_us``, ``n_points``).
    """

    def __init__(self, origin_us: int, bin_us: int, n_points: int,
                 scorer: Scorer | None = None) -> None:
        self.origin_us = origin_us
        self.bin_us = bin_us
        self.timelines = {stage: np.zeros(n_points, dtype=np.int64) for stage in STAGES}
        self.scorer = scorer

    def fates(self, n: int) -> npt.NDArray[np.uint8] | None:
        """Return a fresh fate array for a piece of ``n`` events (None when not scoring)."""
        return None if self.scorer is None else np.zeros(n, dtype=np.uint8)

    def removed(self, stage: str, t: npt.NDArray[np.int64],
                fate: npt.NDArray[np.uint8] | None = None,
                where: npt.NDArray[np.bool_] | npt.NDArray[np.intp] | None = None) -> None:
        """Account the events at times ``t`` removed by ``stage`` (``where`` in ``fate``)."""
        if t.size:
            b0, n = bin_counts(t, self.origin_us, self.bin_us)
            self.timelines[stage][b0 : b0 + n.size] += n
        if fate is not None and where is not None:
            fate[where] = FATE[stage]

    def score(self, start: int, fate: npt.NDArray[np.uint8] | None) -> None:
        """Hand a piece's fates (events ``start ..`` of the input) to the scorer."""
        if self.scorer is not None and fate is not None:
            self.scorer.add(start, fate)
