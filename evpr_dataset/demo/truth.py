"""The simulator's truth next to a ground-truth table made from landmarks.

A demo recording carries the record :data:`SIMULATION_METADATA` naming the route, the
condition and the seed of its traverse and the host time at which the scene started
(device time 0 of the camera, ``ClockAnchor.host_time_us``).  From it
:func:`simulated_traverse` rebuilds the exact :class:`evpr_dataset.sim.Traverse`, which
knows where the camera was at every instant; :func:`truth_table` turns that into the
exact ground truth at a table's query times and :func:`ground_truth_accuracy` measures how
far the landmark-made table is from it, in seconds and metres along the route.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import DemoError
from evpr_dataset.groundtruth import GroundTruth
from evpr_dataset.recording import RecordingReader
from evpr_dataset.sim import Traverse, make_route, place_errors

SIMULATION_METADATA = "evpr.simulation"
"""Metadata record of a demo recording: which simulated traverse it holds, and its origin."""

F64 = npt.NDArray[np.float64]


class TruthError(DemoError):
    """A recording carries no (or an unusable) simulation record."""


@dataclass(frozen=True, eq=False)
class GroundTruthAccuracy:
    """How far a ground-truth table is from the simulator's truth, place by place.

    ``error_s[i]``: the table's reference time minus the time the reference traverse truly
    reached the query's position at place ``i`` (s); ``error_m[i]``: the reference's true
    position at the table's reference time minus the query's true position (m, along the
    route).
    """

    places: int
    error_s: F64
    error_m: F64

    @property
    def median_s(self) -> float:
        """Median absolute error, seconds."""
        return float(np.median(np.abs(self.error_s))) if self.places else 0.0

    @property
    def worst_s(self) -> float:
        """Largest absolute error, seconds."""
        return float(np.max(np.abs(self.error_s))) if self.places else 0.0

    @property
    def median_m(self) -> float:
        """Median absolute error, metres."""
        return float(np.median(np.abs(self.error_m))) if self.places else 0.0

    @property
    def worst_m(self) -> float:
        """Largest absolute error, metres."""
        return float(np.max(np.abs(self.error_m))) if self.places else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no per-place arrays)."""
        return {"places": self.places, "median_s": self.median_s, "worst_s": self.worst_s,
                "median_m": self.median_m, "worst_m": self.worst_m}


def simulation_record(traverse: Traverse, *, route_m: float, route_seed: int, origin_us: int,
                      camera_seed: int = 0, url: str = "") -> dict[str, Any]:
    """Build the :data:`SIMULATION_METADATA` record of one recorded traverse.

    ``route_m`` is the length asked of :func:`~evpr_dataset.sim.make_route` (the route's
    own length is rounded to its grid), so the record rebuilds exactly the same route.
    """
    return {
        "simulator": "evpr_dataset.sim", "route_m": float(route_m), "route_seed": int(route_seed),
        "condition": traverse.condition.name, "seed": traverse.seed,
        "camera_seed": int(camera_seed), "url": url,
        "scene_origin_unix_us": int(origin_us), "duration_us": int(traverse.duration_us),
        "stops_us": [[int(s.start_us), int(s.end_us), s.reason] for s in traverse.stops],
        "note": "scene time 0 (all simulator times) = scene_origin_unix_us on the "
                "recording's clock",
    }


def simulated_traverse(path: str | os.PathLike[str]) -> tuple[Traverse, int]:
    """Rebuild the traverse a demo recording holds; returns it and its origin (µs, Unix).

    Raises :class:`TruthError` when the recording was not made by the demo.
    """
    p = Path(path)
    with RecordingReader(p) as reader:
        record = reader.metadata.get(SIMULATION_METADATA)
    if record is None:
        raise TruthError(f"{p} has no {SIMULATION_METADATA!r} metadata record; only recordings "
                         "made by `evpr-dataset demo` know their simulated truth")
    return traverse_from_record(record, source=str(p))


def traverse_from_record(record: Mapping[str, Any], *, source: str = "") -> tuple[Traverse, int]:
    """Rebuild the traverse of a :data:`SIMULATION_METADATA` record, with its origin (µs)."""
    try:
        route = make_route(float(record["route_m"]), int(record["route_seed"]))
        traverse = Traverse(route, str(record["condition"]), int(record["seed"]))
        origin = int(record["scene_origin_unix_us"])
    except (KeyError, TypeError, ValueError) as exc:
        raise TruthError(f"{source or 'recording'}: the {SIMULATION_METADATA!r} record is "
                         f"unusable ({exc!r}); record the traverse again with the demo") from exc
    if "duration_us" in record and int(record["duration_us"]) != traverse.duration_us:
        raise TruthError(
            f"{source or 'recording'}: the rebuilt traverse lasts {traverse.duration_us} µs but "
            f"the recording says {record['duration_us']} µs; the simulator changed since it "
            "was recorded, so its truth no longer applies")
    return traverse, origin


def truth_table(gt: GroundTruth, query: Traverse, reference: Traverse, query_origin_us: int,
                reference_origin_us: int) -> GroundTruth:
    """Return the exact ground truth at ``gt``'s query times: where the reference truly was.

    Each reference time is the first instant the reference traverse reached the query's
    true position (so a place where the reference waited at a red light maps to the
    moment it arrived there).
    """
    q = np.asarray(gt.query_t_us, dtype=np.int64)
    s = query.s_at(q - query_origin_us)
    ref = reference_origin_us + np.rint(reference.time_at_s(s)).astype(np.int64)
    return GroundTruth(
        place=np.asarray(gt.place), query_t_us=q, reference_t_us=ref, method="other",
        query=gt.query, reference=gt.reference, dt_s=gt.dt_s,
        params={"source": "simulator truth (evpr_dataset.sim)",
                "query_condition": query.condition.name, "query_seed": query.seed,
                "reference_condition": reference.condition.name,
                "reference_seed": reference.seed},
    )


def ground_truth_accuracy(gt: GroundTruth, query: Traverse, reference: Traverse,
                          query_origin_us: int, reference_origin_us: int) -> GroundTruthAccuracy:
    """Score ``gt`` (recording clocks) against the traverses' truth (see the class)."""
    errors = place_errors(query, reference, np.asarray(gt.query_t_us) - query_origin_us,
                          np.asarray(gt.reference_t_us) - reference_origin_us)
    return GroundTruthAccuracy(places=len(gt), error_s=errors.error_s, error_m=errors.error_m)
