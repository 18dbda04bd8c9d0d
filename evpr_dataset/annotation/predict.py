"""Where a query time lies in the reference, beyond the landmarks paired so far.

Between two paired landmarks the workbench uses the ground-truth map itself
(:class:`~evpr_dataset.groundtruth.LandmarkMap`).  Outside them, while an annotator marks
front to back, it predicts instead, with an uncertainty the page shows around the mark:

* **pairs and stops**: the drive is extrapolated from the nearest paired landmark in
  *moving* time (clock time less the stops:
  :class:`~evpr_dataset.groundtruth.interpolate.MovingClock`, from the stationary periods
  of both recordings), at the reference/query speed ratio of
  the pairs so far (1 with one pair).  The uncertainty grows with the distance from that
  pair, by how much the ratio varies between the pairs (at least 5 %, 15 % with one pair).
* **GPS**, when both recordings hold fixes: the reference time of the fix nearest to the
  query's position at that time, searched around the pairs' prediction when there is one
  (a route may pass a place twice).  Used when it is within :data:`GPS_MATCH_M`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from evpr_dataset.groundtruth import StationaryPeriod
from evpr_dataset.groundtruth.interpolate import MovingClock

GPS_MATCH_M = 25.0
"""A GPS match farther than this from the query's position is not trusted."""

_EARTH_M = 6_371_000.0
_MIN_SIGMA_US = 200_000
_ONE_PAIR_SPREAD = 0.15
_MIN_SPREAD = 0.05


@dataclass(frozen=True)
class Prediction:
    """A predicted reference time, its uncertainty (one standard deviation) and its basis."""

    reference_t_us: int
    uncertainty_us: int
    method: str
    anchor_id: str | None = None


def _ratio_and_spread(qm: npt.NDArray[np.int64], rm: npt.NDArray[np.int64]) -> tuple[float, float]:
    if qm.size < 2 or qm[-1] <= qm[0]:
        return 1.0, _ONE_PAIR_SPREAD
    ratio = float(rm[-1] - rm[0]) / float(qm[-1] - qm[0])
    dq, dr = np.diff(qm).astype(np.float64), np.diff(rm).astype(np.float64)
    ok = dq > 0
    spread = float(np.std(dr[ok] / dq[ok]) / max(ratio, 1e-6)) if ok.sum() > 1 else 0.0
    return ratio, max(spread, _MIN_SPREAD)


def extrapolate(
    query_t_us: int,
    pairs: Sequence[tuple[str, int, int]],
    query_stationary: Sequence[StationaryPeriod],
    reference_stationary: Sequence[StationaryPeriod],
) -> Prediction | None:
    """Predict from ``pairs`` (``(id, query_t_us, reference_t_us)``, in route order).

    Returns None without pairs.  The pair nearest to ``query_t_us`` in moving time anchors
    the prediction.
    """
    if not pairs:
        return None
    qc, rc = MovingClock(query_stationary), MovingClock(reference_stationary)
    ids = [p[0] for p in pairs]
    qm = qc.moving_us(np.array([p[1] for p in pairs], dtype=np.int64))
    rm = rc.moving_us(np.array([p[2] for p in pairs], dtype=np.int64))
    order = np.argsort(qm, kind="stable")
    qm, rm = qm[order], rm[order]
    ratio, spread = _ratio_and_spread(qm, rm)
    m = int(qc.moving_us(np.int64(query_t_us)))
    k = int(np.argmin(np.abs(qm - m)))
    dm = m - int(qm[k])
    r_m = int(rm[k]) + round(dm * ratio)
    t = int(rc.first_clock_us(np.int64(r_m))) if dm >= 0 else int(rc.last_clock_us(np.int64(r_m)))
    sigma = max(_MIN_SIGMA_US, round(abs(dm) * ratio * spread))
    return Prediction(t, sigma, "pairs", ids[int(order[k])])


def _xy(lat: npt.NDArray[np.float64], lon: npt.NDArray[np.float64], lat0: float
        ) -> npt.NDArray[np.float64]:
    # Equirectangular: exact enough over the few hundred metres a match is searched in.
    k = np.pi / 180.0 * _EARTH_M
    return np.stack([lon * k * np.cos(np.radians(lat0)), lat * k], axis=-1)


def from_gps(
    query_t_us: int,
    query_gps: npt.NDArray[np.float64],
    reference_gps: npt.NDArray[np.float64],
    around: Prediction | None = None,
) -> Prediction | None:
    """Predict from GPS fixes (``(n, 3)``: time µs, latitude, longitude); None if it cannot."""
    if query_gps.shape[0] < 2 or reference_gps.shape[0] < 2:
        return None
    qt = query_gps[:, 0]
    if not qt[0] <= query_t_us <= qt[-1]:
        return None
    lat = float(np.interp(query_t_us, qt, query_gps[:, 1]))
    lon = float(np.interp(query_t_us, qt, query_gps[:, 2]))
    ref = reference_gps
    if around is not None:
        window = max(3 * around.uncertainty_us, 10_000_000)
        near = np.abs(ref[:, 0] - around.reference_t_us) <= window
        if near.sum() >= 2:
            ref = ref[near]
    pts = _xy(ref[:, 1], ref[:, 2], lat)
    here = _xy(np.array([lat]), np.array([lon]), lat)[0]
    # Nearest point on each segment between consecutive fixes, not just the nearest fix.
    a, b = pts[:-1], pts[1:]
    ab = b - a
    denom = np.maximum((ab * ab).sum(axis=1), 1e-9)
    u = np.clip(((here - a) * ab).sum(axis=1) / denom, 0.0, 1.0)
    d = np.hypot(*(a + ab * u[:, None] - here).T)
    j = int(np.argmin(d))
    if d[j] > GPS_MATCH_M:
        return None
    t = float(ref[j, 0] + u[j] * (ref[j + 1, 0] - ref[j, 0]))
    seg_m = float(np.sqrt(denom[j]))
    seg_us = float(ref[j + 1, 0] - ref[j, 0])
    speed = seg_m / seg_us if seg_us > 0 else 0.0
    # A fix is good to a few metres: that many metres of driving, in time.
    sigma = round(min(5.0 / speed, 5e6)) if speed > 0 else 1_000_000
    return Prediction(round(t), max(_MIN_SIGMA_US, sigma), "gps")
