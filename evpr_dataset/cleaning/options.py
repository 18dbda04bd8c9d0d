"""What a cleaning run removes: :class:`CleanOptions`, with the defaults of DESIGN §6."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from typing import Any

from evpr_dataset.cleaning._common import CleaningError, check_number
from evpr_dataset.cleaning.bursts import DEFAULT_BIN_US, DEFAULT_BURST_K, BurstRule
from evpr_dataset.cleaning.denoisers import DEFAULT_NOISE_THRESHOLD, DEFAULT_SUBDIVISION
from evpr_dataset.cleaning.filters import Refresh
from evpr_dataset.cleaning.hotpixels import DEFAULT_HOT_K

STAGES = ("hot_pixels", "bursts", "first_seconds", "refractory", "background_activity",
          "fast_decay", "knoise")
"""The stages of cleaning, in the order they run (each sees what the earlier ones kept)."""
FILTER_STAGES = STAGES[3:]
"""The optional noise filters among :data:`STAGES`."""


@dataclass(frozen=True)
class CleanOptions:
    """What cleaning removes; every field has the documented default of DESIGN §6.

    Attributes:
        hot_pixels: remove hot pixels.
        hot_k: hot when the count is > mean + ``hot_k``·std of the pixels that fired.
        hot_top_n: instead, the N highest-count pixels are hot.
        hot_per_polarity: judge ON and OFF counts separately.
        hot_pixels_file: read the hot pixels from this ``hot_pixels.txt`` instead of
            detecting them.
        bursts: remove bursts.
        burst_bin_us: burst bin length, µs.
        burst_k: count rule, bins with count > mean + k·std (None: rule off).
        burst_active_fraction: active-pixel rule, bins in which more than this fraction
            of the pixels fired (None: rule off).
        drop_first_us: remove the events of the first microseconds after the first event.
        refractory_us: refractory period, µs (None: filter off).
        refractory_refresh: ``"all"`` or ``"kept"`` (see :class:`RefractoryFilter`).
        ba_duration_us: background-activity window, µs (None: filter off).
        fast_decay_us: fast-decay filter's counter half-life, µs (None: filter off).
        fast_decay_subdivision: its cell side, pixels.
        fast_decay_threshold: its counter threshold.
        knoise_us: k-noise filter's window, µs (None: filter off).

    """

    hot_pixels: bool = True
    hot_k: float = DEFAULT_HOT_K
    hot_top_n: int | None = None
    hot_per_polarity: bool = False
    hot_pixels_file: str | None = None
    bursts: bool = True
    burst_bin_us: int = DEFAULT_BIN_US
    burst_k: float | None = DEFAULT_BURST_K
    burst_active_fraction: float | None = None
    drop_first_us: int = 0
    refractory_us: int | None = None
    refractory_refresh: Refresh = "all"
    ba_duration_us: int | None = None
    fast_decay_us: int | None = None
    fast_decay_subdivision: int = DEFAULT_SUBDIVISION
    fast_decay_threshold: float = DEFAULT_NOISE_THRESHOLD
    knoise_us: int | None = None

    def __post_init__(self) -> None:
        if self.hot_pixels_file is not None:
            object.__setattr__(self, "hot_pixels_file", os.fspath(self.hot_pixels_file))
        check_number("hot_k", self.hot_k, unit="standard deviations", minimum=0.0,
                     strict=False)
        if self.hot_top_n is not None:
            check_number("hot_top_n", self.hot_top_n, unit="pixels", minimum=1, strict=False,
                         integer=True)
        if self.hot_pixels_file is not None and (self.hot_top_n is not None
                                                 or self.hot_per_polarity):
            raise CleaningError(
                "hot_pixels_file replaces detection; it cannot be combined with hot_top_n "
                "or hot_per_polarity"
            )
        if self.bursts:
            self.burst_rule  # noqa: B018 - validates the burst options
        check_number("drop_first_us", self.drop_first_us, unit="µs", minimum=0, strict=False,
                     integer=True)
        if self.refractory_us is not None:
            check_number("refractory_us", self.refractory_us, unit="µs", minimum=1,
                         strict=False, integer=True)
        if self.refractory_refresh not in ("all", "kept"):
            raise CleaningError(
                f"refractory_refresh={self.refractory_refresh!r} is unknown; use 'all' "
                "(every event restarts the period) or 'kept' (only kept events do)"
            )
        for name in ("ba_duration_us", "fast_decay_us", "knoise_us"):
            if getattr(self, name) is not None:
                check_number(name, getattr(self, name), unit="µs", minimum=1, strict=False,
                             integer=True)
        check_number("fast_decay_subdivision", self.fast_decay_subdivision, unit="pixels",
                     minimum=1, strict=False, integer=True)
        check_number("fast_decay_threshold", self.fast_decay_threshold, unit="events",
                     minimum=0.0, strict=False)

    @property
    def burst_rule(self) -> BurstRule:
        """The burst rule these options describe."""
        return BurstRule(self.burst_bin_us, self.burst_k, self.burst_active_fraction)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view."""
        return asdict(self)
