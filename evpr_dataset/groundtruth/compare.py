"""Comparing two ground-truth tables of the same traverse pair (e.g. landmarks vs GPS).

For every place of table A inside table B's query range, B's reference time at A's query
time is interpolated; the disagreement is the difference of the two reference times, in
seconds, and – given a reference GPS track, or when either table carries reference
positions – the haversine distance between the two reference positions, in metres.
Large disagreements point at annotation mistakes; the worst landmark intervals are listed.

Seconds overstate the disagreement where the reference vehicle stood still: every time of
a reference stop is the same place, and the two methods may pick different ones.  Metres
do not have that problem, so prefer them when a reference track is available.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth.geo import haversine_m
from evpr_dataset.groundtruth.identity import RecordingIdentity
from evpr_dataset.groundtruth.nmea import GpsTrack
from evpr_dataset.groundtruth.table import GroundTruth

DEFAULT_MAX_GAP_S = 5.0


@dataclass(frozen=True, eq=False)
class Comparison:
    """Per-place disagreement between tables A and B (A's places that B covers)."""

    place: npt.NDArray[np.int64]
    query_t_us: npt.NDArray[np.int64]
    reference_a_us: npt.NDArray[np.int64]
    reference_b_us: npt.NDArray[np.int64]
    diff_s: npt.NDArray[np.float64]
    """Signed ``(A - B)`` reference-time difference, seconds."""
    diff_m: npt.NDArray[np.float64] | None
    """Distance between the two reference positions, metres (None without positions)."""
    from_landmark: npt.NDArray[np.str_]
    to_landmark: npt.NDArray[np.str_]
    places_a: int
    places_b: int

    def __len__(self) -> int:
        return int(self.place.shape[0])

    def summary(self, *, worst_intervals: int = 5) -> dict[str, Any]:
        """Summarise: median, 95th percentile and worst |disagreement| (s, m), worst intervals."""
        out: dict[str, Any] = {"compared": len(self), "places_a": self.places_a,
                               "places_b": self.places_b}
        abs_s = np.abs(self.diff_s)
        if len(self) == 0:
            return out
        worst = int(np.argmax(abs_s))
        out.update({
            "median_s": float(np.median(abs_s)), "p95_s": float(np.percentile(abs_s, 95)),
            "worst_s": float(abs_s[worst]), "worst_s_place": int(self.place[worst]),
            "worst_s_query_t_us": int(self.query_t_us[worst]),
        })
        if self.diff_m is not None and np.isfinite(self.diff_m).any():
            m = self.diff_m
            wm = int(np.nanargmax(m))
            out.update({
                "median_m": float(np.nanmedian(m)), "p95_m": float(np.nanpercentile(m, 95)),
                "worst_m": float(m[wm]), "worst_m_place": int(self.place[wm]),
                "worst_m_query_t_us": int(self.query_t_us[wm]),
            })
        labels = np.char.add(np.char.add(self.from_landmark, "→"), self.to_landmark)
        has = self.from_landmark != ""
        intervals = []
        for name in np.unique(labels[has]).tolist():
            sel = labels == name
            intervals.append({"interval": name, "places": int(sel.sum()),
                              "median_s": float(np.median(abs_s[sel])),
                              "worst_s": float(abs_s[sel].max())})
        intervals.sort(key=lambda d: -float(d["median_s"]))
        out["worst_intervals"] = intervals[:worst_intervals]
        return out


def _same(a: RecordingIdentity | None, b: RecordingIdentity | None) -> bool:
    if a is None or b is None:
        return True
    if a.start_us != b.start_us:
        return False
    return a.serial is None or b.serial is None or a.serial == b.serial


def _track_from_table(gt: GroundTruth) -> GpsTrack | None:
    ok = np.isfinite(gt.reference_lat) & np.isfinite(gt.reference_lon)
    if not ok.any():
        return None
    t, lat, lon = gt.reference_t_us[ok], gt.reference_lat[ok], gt.reference_lon[ok]
    order = np.argsort(t, kind="stable")
    t, lat, lon = t[order], lat[order], lon[order]
    first = np.concatenate(([True], np.diff(t) > 0))
    return GpsTrack(t[first], lat[first], lon[first], np.full(int(first.sum()), np.nan), "table")


def compare_ground_truth(
    a: GroundTruth, b: GroundTruth, *, reference_track: GpsTrack | None = None,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
) -> Comparison:
    """Compare table ``a`` with table ``b`` (see the module notes).

    Args:
        a: the table whose places are compared (e.g. the landmark one).
        b: the table interpolated at A's query times (e.g. the GPS one).
        reference_track: the reference traverse's GPS track (recording clock), to express
            disagreements in metres; otherwise a table's own reference positions are used.
        max_gap_s: A's places farther than this from any B place are not compared (B has
            a gap there, e.g. GPS outage).

    Raises:
        AnnotationError: the tables belong to different recordings, or B is not ordered.

    """
    for what, x, y in (("query", a.query, b.query), ("reference", a.reference, b.reference)):
        if not _same(x, y):
            assert x is not None and y is not None
            raise AnnotationError(
                f"the tables are for different {what} recordings ({x.describe()} vs "
                f"{y.describe()}); compare tables of the same traverse pair")
    if len(b) < 2 or np.any(np.diff(b.query_t_us) <= 0):
        raise AnnotationError("table B needs at least two places with increasing query_t_us")
    qa, qb = a.query_t_us, b.query_t_us
    inside = (qa >= qb[0]) & (qa <= qb[-1])
    j = np.clip(np.searchsorted(qb, qa), 1, len(qb) - 1)
    gap = np.minimum(np.abs(qa - qb[j]), np.abs(qa - qb[j - 1]))
    sel = inside & (gap <= max_gap_s * 1e6)
    t0, r0 = qb[0], b.reference_t_us[0]
    ref_b = r0 + np.rint(np.interp((qa[sel] - t0).astype(np.float64),
                                   (qb - t0).astype(np.float64),
                                   (b.reference_t_us - r0).astype(np.float64))).astype(np.int64)
    ref_a = a.reference_t_us[sel]
    track = reference_track or _track_from_table(b) or _track_from_table(a)
    diff_m = None
    if track is not None:
        la, oa = track.positions_at(ref_a)
        lb, ob = track.positions_at(ref_b)
        diff_m = haversine_m(la, oa, lb, ob)
    return Comparison(
        place=a.place[sel], query_t_us=qa[sel], reference_a_us=ref_a, reference_b_us=ref_b,
        diff_s=(ref_a - ref_b) / 1e6, diff_m=diff_m, from_landmark=a.from_landmark[sel],
        to_landmark=a.to_landmark[sel], places_a=len(a), places_b=len(b),
    )


def comparison_figure(cmp: Comparison, *, labels: tuple[str, str] = ("A", "B")) -> Any:
    """Draw :func:`plot_comparison`'s figure (a matplotlib ``Figure`` on an Agg canvas)."""
    # The object-oriented API with an explicit Agg canvas leaves pyplot's global state alone.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if len(cmp) == 0:
        raise AnnotationError("nothing to plot: the tables share no query time range")
    fig = Figure(figsize=(9, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    top, bottom = fig.subplots(2, 1, sharex=True)
    tq = (cmp.query_t_us - cmp.query_t_us[0]) / 1e6
    r0 = min(int(cmp.reference_a_us.min()), int(cmp.reference_b_us.min()))
    top.plot(tq, (cmp.reference_a_us - r0) / 1e6, label=labels[0], lw=1.2)
    top.plot(tq, (cmp.reference_b_us - r0) / 1e6, label=labels[1], lw=1.0, ls="--")
    top.set_ylabel("reference time (s)")
    top.legend(loc="upper left")
    top.set_title("ground-truth comparison")
    abs_s = np.abs(cmp.diff_s)
    bottom.plot(tq, abs_s, color="C3", lw=1.0, label="|Δ| s")
    bottom.set_ylabel("disagreement (s)")
    bottom.set_xlabel("query time since first compared place (s)")
    worst = int(np.argmax(abs_s))
    bottom.plot(tq[worst], abs_s[worst], "o", color="C3", ms=4)
    # The label goes above the point, towards the middle of the plot, and the axes leave
    # room above the curve for it: placed to the right of a worst place at the end, it ran
    # across the frame and off the figure.
    left = bool(tq[worst] > (tq[0] + tq[-1]) / 2)
    bottom.annotate(f"worst {abs_s[worst]:.2f} s (place {int(cmp.place[worst])})",
                    (tq[worst], abs_s[worst]), textcoords="offset points",
                    xytext=(-6 if left else 6, 6), ha="right" if left else "left",
                    va="bottom", fontsize=8)
    bottom.set_ylim(0, float(abs_s[worst]) * 1.35 or 1.0)  # headroom under the label
    if cmp.diff_m is not None and np.isfinite(cmp.diff_m).any():
        twin = bottom.twinx()
        twin.plot(tq, cmp.diff_m, color="C2", lw=0.8, alpha=0.7, label="m")
        twin.set_ylabel("disagreement (m)", color="C2")
    return fig


def plot_comparison(cmp: Comparison, path: str | os.PathLike[str], *,
                    labels: tuple[str, str] = ("A", "B")) -> Path:
    """Save a PNG: both mappings over query time, and the disagreement (s, and m if known)."""
    fig = comparison_figure(cmp, labels=labels)
    p = Path(path)
    try:
        fig.savefig(p, dpi=110)
    except OSError as exc:
        raise AnnotationError(f"cannot write plot {p}: {exc.strerror or exc}") from exc
    return p
