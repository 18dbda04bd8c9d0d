"""The interpolated match preview and the stationary periods the timelines show.

Both come from :mod:`evpr_dataset.groundtruth`: the query→reference map is its
:class:`~evpr_dataset.groundtruth.interpolate.LandmarkMap` over the landmarks marked so
far (landmarks marked in one traverse only are ignored until they are paired), and the
stationary periods are those the landmark file lists (marked by hand) or, when it lists
none, those detected in the recording.
"""

from __future__ import annotations

from typing import Any

from evpr_dataset.annotation import predict as predict_mod
from evpr_dataset.annotation import snap as snap_mod
from evpr_dataset.annotation.workbench import Workbench
from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth import LandmarkMap, StationaryPeriod


def stationary_of(bench: Workbench, role: str) -> tuple[StationaryPeriod, ...]:
    """Return the stationary periods used for ``role``: the file's own, else the detected."""
    lf = bench.landmark_file(role)
    if lf.stationary is not None:
        return tuple(lf.stationary)
    return bench.detected_stationary(role)


def stationary_periods(bench: Workbench, role: str) -> list[dict[str, Any]]:
    """JSON rows ``{start_us, end_us, source, note}`` of the periods :func:`stationary_of` gives."""
    return [
        {"start_us": p.start_us, "end_us": p.end_us, "source": p.source, "note": p.note}
        for p in stationary_of(bench, role)
    ]


def _pairs(bench: Workbench) -> list[tuple[str, int, int]]:
    query = bench.landmark_file("query")
    ref = {lm.id: lm.t_us for lm in bench.landmark_file("reference").landmarks}
    return [(lm.id, lm.t_us, ref[lm.id]) for lm in query.landmarks if lm.id in ref]


def predict(bench: Workbench, query_t_us: int) -> dict[str, Any]:
    """Return the predicted reference time at ``query_t_us`` beyond the paired stretch.

    ``{"predicted_t_us", "uncertainty_us", "method", "anchor_id"}``; ``predicted_t_us``
    is None when nothing is paired and there is no GPS (:mod:`.predict`).
    """
    stops = {role: stationary_of(bench, role) for role in ("query", "reference")}
    by_pairs = predict_mod.extrapolate(int(query_t_us), _pairs(bench), stops["query"],
                                       stops["reference"])
    by_gps = predict_mod.from_gps(int(query_t_us), bench.traverse("query").gps_fixes(),
                                  bench.traverse("reference").gps_fixes(), by_pairs)
    best = by_gps if by_gps is not None and (
        by_pairs is None or by_gps.uncertainty_us < by_pairs.uncertainty_us) else by_pairs
    if best is None:
        return {"predicted_t_us": None, "uncertainty_us": None, "method": "", "anchor_id": None}
    t = bench.traverse("reference").clamp(best.reference_t_us)
    return {"predicted_t_us": t, "uncertainty_us": best.uncertainty_us,
            "method": best.method, "anchor_id": best.anchor_id}


def preview(bench: Workbench, query_t_us: int) -> dict[str, Any]:
    """Where the landmarks marked so far put the reference at query time ``query_t_us``.

    Returns ``{"query_t_us", "reference_t_us", "from_id", "to_id", "matched", "reason"}``
    and the prediction of :func:`predict`; ``reference_t_us`` (the interpolated match) is
    None (and ``reason`` says why) while fewer than two landmarks are paired, outside the
    paired stretch, or while the pairs contradict each other — the prediction is then
    where G goes.
    """
    out = _preview(bench, query_t_us)
    if out["reference_t_us"] is None:
        out |= predict(bench, query_t_us)
    else:
        # Between two pairs the error grows with the distance from the nearer one, as it
        # does beyond them: the same estimate, from the speed ratios' spread.
        near = predict(bench, query_t_us)
        out |= {"predicted_t_us": out["reference_t_us"],
                "uncertainty_us": near["uncertainty_us"] or 0,
                "method": "interpolated", "anchor_id": near["anchor_id"]}
    return out | look_alike(bench, query_t_us, out["predicted_t_us"], out["uncertainty_us"])


def look_alike(bench: Workbench, query_t_us: int, predicted_t_us: int | None,
               uncertainty_us: int | None) -> dict[str, Any]:
    """Where G goes: the reference frame most like the query's near the prediction.

    ``{"go_t_us", "snapped"}``: the frame :func:`.snap.snap` finds, or the prediction itself
    (``snapped`` False) when there is none to compare or no frame stands out.
    """
    if predicted_t_us is None:
        return {"go_t_us": None, "snapped": False}
    found = snap_mod.snap(bench.traverse("query"), bench.traverse("reference"),
                          int(query_t_us), int(predicted_t_us), int(uncertainty_us or 0))
    if found is None:
        return {"go_t_us": int(predicted_t_us), "snapped": False}
    return {"go_t_us": found.t_us, "snapped": True}


def _preview(bench: Workbench, query_t_us: int) -> dict[str, Any]:
    query = bench.landmark_file("query")
    reference = bench.landmark_file("reference")
    rids = set(reference.ids)
    matched = [i for i in query.ids if i in rids]
    out: dict[str, Any] = {"query_t_us": int(query_t_us), "reference_t_us": None,
                           "from_id": None, "to_id": None, "matched": len(matched),
                           "reason": ""}
    if len(matched) < 2:
        out["reason"] = (f"{len(matched)} landmark(s) paired so far; the match needs two "
                         "landmarks marked in both traverses")
        return out
    try:
        lmap = LandmarkMap.build(
            query, reference, query_stationary=stationary_of(bench, "query"),
            reference_stationary=stationary_of(bench, "reference"), allow_unmatched=True,
        )
    except AnnotationError as exc:
        out["reason"] = str(exc)
        return out
    if not lmap.covers(int(query_t_us)):
        lo, _hi = lmap.query_range_us
        side = "before the first" if query_t_us < lo else "after the last"
        out["reason"] = f"the query is {side} paired landmark"
        return out
    out["reference_t_us"] = int(lmap.reference_time(int(query_t_us))[0])
    for iv in lmap.intervals:
        if iv.query_start_us <= query_t_us <= iv.query_end_us:
            out["from_id"], out["to_id"] = iv.from_id, iv.to_id
            break
    return out
