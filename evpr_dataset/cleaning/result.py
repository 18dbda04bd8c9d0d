"""What a cleaning run learned and did: :class:`Detection` (pass 1), :class:`CleanResult`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset._version import __version__
from evpr_dataset.cleaning.bursts import DEFAULT_BIN_US, Burst, BurstStats
from evpr_dataset.cleaning.hotpixels import HotPixels
from evpr_dataset.cleaning.options import CleanOptions
from evpr_dataset.events import SensorSize


@dataclass(frozen=True, eq=False)
class Detection:
    """What pass 1 learned: the input's extent, per-pixel counts, hot pixels, bin statistics."""

    sensor_size: SensorSize
    events: int
    first_event_us: int
    last_event_us: int
    counts: npt.NDArray[np.int64]
    hot_pixels: HotPixels
    burst_stats: BurstStats | None


def _empty_counts() -> npt.NDArray[np.int64]:
    return np.zeros((2, 0, 0), dtype=np.int64)


@dataclass(frozen=True, eq=False)
class CleanResult:
    """What a cleaning run removed and kept.

    Attributes:
        options: the options used.
        sensor_size: ``(width, height)``.
        events_in, events_out: events read and written.
        removed: events removed per stage (:data:`STAGES`).
        first_event_us, last_event_us: extent of the input's events.
        hot_pixels: the hot pixels (with their counts in the input).
        burst_stats: the bin statistics (None when bursts were not removed).
        bursts: the removed bursts.
        counts_before, counts_after: ``(2, H, W)`` per-pixel counts of input and output.
        timeline_bin_us: bin of the timelines, µs; ``timeline_in``/``timeline_out`` are
            the events per bin from ``first_event_us``.
        timeline_removed: per stage, the events it removed per timeline bin.
        scores: precision, recall and F1 per stage and noise kind, when the input was
            labelled (:func:`evpr_dataset.cleaning.scoring.score_table`), else None.
        copied: messages copied per other channel (recordings only).
        source, target: file paths (recordings only).

    """

    options: CleanOptions
    sensor_size: SensorSize
    events_in: int
    events_out: int
    removed: dict[str, int]
    first_event_us: int
    last_event_us: int
    hot_pixels: HotPixels
    burst_stats: BurstStats | None
    bursts: tuple[Burst, ...]
    counts_before: npt.NDArray[np.int64] = field(default_factory=_empty_counts)
    counts_after: npt.NDArray[np.int64] = field(default_factory=_empty_counts)
    timeline_bin_us: int = DEFAULT_BIN_US
    timeline_in: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    timeline_out: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    timeline_removed: dict[str, npt.NDArray[np.int64]] = field(default_factory=dict)
    scores: dict[str, Any] | None = None
    copied: dict[str, int] = field(default_factory=dict)
    source: str | None = None
    target: str | None = None

    @property
    def events_removed(self) -> int:
        """Events removed by all stages together."""
        return self.events_in - self.events_out

    def summary(self) -> dict[str, Any]:
        """Return the JSON summary (of the report and of the output's metadata record)."""
        duration_s = (self.last_event_us - self.first_event_us) / 1e6
        return {
            "tool": "evpr-dataset clean", "version": __version__,
            "source": self.source, "target": self.target,
            "sensor_size": list(self.sensor_size),
            "first_event_us": self.first_event_us, "last_event_us": self.last_event_us,
            "duration_s": duration_s,
            "events_in": self.events_in, "events_out": self.events_out,
            "events_removed": self.events_removed,
            "removed_fraction": self.events_removed / self.events_in if self.events_in else 0.0,
            "removed": dict(self.removed),
            "removed_share": {stage: n / self.events_in if self.events_in else 0.0
                              for stage, n in self.removed.items()},
            "options": self.options.to_dict(),
            "hot_pixels": self.hot_pixels.to_dict(),
            "bursts": {
                "stats": None if self.burst_stats is None else self.burst_stats.to_dict(),
                "count": len(self.bursts),
                "events": sum(b.events for b in self.bursts),
                "list": [b.to_dict() for b in self.bursts],
            },
            "copied": dict(self.copied),
            **({} if self.scores is None else {"scores": self.scores}),
        }
