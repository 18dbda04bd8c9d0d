"""Setting up one localisation run: the configuration, the reference, the place times.

Shared by ``evpr-dataset localize`` and ``benchmarks/localize.py``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError
from evpr_dataset.events import SensorSize
from evpr_dataset.localize.core import (
    Localizer,
    LocalizeSpec,
    PlaceClock,
    Reference,
    load_reference,
)
from evpr_dataset.localize.distance import DistanceClock, recording_place_times, valid_fixes
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import RecordingStats
from evpr_dataset.vpr.config import EvalConfig, TraversePair, load_config
from evpr_dataset.vpr.places import pair_place_times
from evpr_dataset.vpr.windows import regular_place_times


@dataclass(frozen=True)
class Plan:
    """What a run needs before the stream starts."""

    spec: LocalizeSpec
    reference: Reference
    query_times_us: npt.NDArray[np.int64] | None
    truth: npt.NDArray[np.int64] | None
    period_us: int
    every_m: float | None = None
    pipeline: bool = True
    """Describe each member as soon as its window has closed (see :class:`Localizer`)."""

    def localizer(self, sensor_size: SensorSize, *,
                  reconstruction_config: dict[str, Any] | None = None) -> Localizer:
        """Build a fresh :class:`Localizer` for a stream of ``sensor_size``."""
        places: PlaceClock | DistanceClock
        if self.every_m is not None and self.query_times_us is None:
            places = DistanceClock(self.every_m)  # live: the fixes come with the stream
        else:
            places = PlaceClock(self.query_times_us, period_us=self.period_us)
        return Localizer(self.spec, self.reference, sensor_size, places=places,
                         truth=self.truth, reconstruction_config=reconstruction_config,
                         pipeline=self.pipeline)


def plan(reference: Path, *, config_path: Path | None = None, gt: Path | None = None,
         query: Path | None = None, cache_dir: Path | None = None, mode: str = "full",
         rule: str = "mean", approximate_window: str | None = None,
         period_s: float = 1.0, overrides: Mapping[str, Any] | None = None,
         progress: bool = False, every_m: float | None = None) -> Plan:
    """Read the configuration, describe the reference once (cached) and fix the places.

    With ``gt`` (and the ``query`` recording it belongs to) the places are the ground
    truth's, as ``eval`` takes them; without, the reference is described every
    ``period_s`` along its recording and the query answered every ``period_s`` from its
    first event.  With ``every_m`` the places are every ``every_m`` metres travelled by
    the recordings' GNSS fixes (:mod:`evpr_dataset.localize.distance`): the query's
    (a ``query`` recording's, or live from the fixes as they come), the reference's
    where it holds fixes (else every ``period_s``).
    """
    if not period_s > 0:
        raise EvalError(f"place period {period_s} s must be positive")
    config: EvalConfig = load_config(config_path)
    if cache_dir is not None:
        config = dataclasses.replace(config, cache_dir=cache_dir)
    if approximate_window is not None:
        config = dataclasses.replace(config, approximate_window=approximate_window)
    if overrides:
        config = dataclasses.replace(config, **overrides)
    if approximate_window is not None and approximate_window not in config.windows:
        raise EvalError(f"approximate window {approximate_window} is not one of the window "
                        f"sets {list(config.windows)}")
    spec = LocalizeSpec(config, mode=mode, rule=rule)
    period_us = round(period_s * 1e6)
    if every_m is not None and gt is not None:
        raise EvalError("--every-m and --gt both choose the places; give one")
    if gt is not None:
        if query is None:
            raise EvalError("a ground truth needs the query recording it belongs to (--replay)")
        q_t, r_t = pair_place_times(TraversePair("localize", reference, query, gt, key="gt"))
        truth: npt.NDArray[np.int64] | None = np.arange(q_t.size, dtype=np.int64)
        query_times: npt.NDArray[np.int64] | None = q_t
    elif every_m is not None:
        truth = None
        query_times = (None if query is None
                       else recording_place_times(query, every_m, role="query"))
        with RecordingReader(reference) as reader:
            ref_has_gps = valid_fixes(reader.read_gps()).size > 0
        r_t = (recording_place_times(reference, every_m, role="reference") if ref_has_gps
               else _regular_reference_times(reference, period_us))
    else:
        r_t = _regular_reference_times(reference, period_us)
        truth, query_times = None, None
    ref = load_reference(config, reference, r_t, progress=progress)
    return Plan(spec, ref, query_times, truth, period_us, every_m)


def _regular_reference_times(reference: Path, period_us: int) -> npt.NDArray[np.int64]:
    """Return the reference places every ``period_us`` from its first event."""
    with RecordingReader(reference) as reader:
        s = reader.summary()
        first = next(reader.iter_events(batch_us=1000), None) if s.events else None
        if first is None or s.end_us is None:
            raise EvalError(f"reference {reference} has no events")
        # From the first event, as the live side counts its places.
        return regular_place_times(int(first["t"][0]), s.end_us, period_us=period_us)


class NullSink:
    """A capture sink that keeps nothing (localising without recording)."""

    def write_events(self, events: Any) -> None:
        """Drop events."""

    def write_frame(self, image: Any) -> None:
        """Drop a frame."""

    def write_imu(self, samples: Any) -> None:
        """Drop IMU samples."""

    def write_special(self, specials: Any) -> None:
        """Drop special events."""

    def write_stats(self, stats: RecordingStats) -> None:
        """Drop health records."""

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Drop metadata."""

    def write_nmea(self, t_us: int, sentence: str, *, frame_id: str | None = None) -> None:
        """Drop a GNSS sentence."""

    def write_gps(self, fixes: Any, **_: Any) -> None:
        """Drop GNSS fixes."""
