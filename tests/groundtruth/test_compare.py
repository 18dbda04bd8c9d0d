"""Landmark ground truth against GPS ground truth: agreement, and finding a bad landmark."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth import (
    GpsMatchParams,
    GroundTruth,
    Landmark,
    RecordingIdentity,
    compare_ground_truth,
    gps_ground_truth,
    interpolate_landmarks,
    parse_nmea,
    plot_comparison,
)
from evpr_dataset.groundtruth.compare import Comparison, comparison_figure
from tests.figures import inside, outside_the_figure
from tests.groundtruth.helpers import T0_US, drive, landmark_file, nmea_log

R0_US = T0_US + 86_400_000_000
Q = drive([("go", 400, 11), ("stop", 20, 0), ("go", 800, 14), ("go", 600, 9)])
R = drive([("go", 700, 8), ("go", 500, 15), ("stop", 12, 0), ("go", 600, 12)], start_us=R0_US)
POS = [0.0, 200.0, 400.0, 700.0, 900.0, 1200.0, 1400.0, 1600.0, 1790.0]


def tables(shift_us: int = 0) -> tuple[GroundTruth, GroundTruth, object]:
    ql = landmark_file(Q, POS, name="q.mcap", with_stops=True)
    rl = landmark_file(R, POS, name="r.mcap", with_stops=True)
    if shift_us:  # an annotation mistake: L003 marked late in the reference
        lms = list(rl.landmarks)
        lms[3] = Landmark("L003", lms[3].t_us + shift_us)
        rl = rl.replace(landmarks=tuple(lms))
    landmarks = interpolate_landmarks(ql, rl)
    q, _ = parse_nmea(nmea_log(Q, seed=1))
    r, _ = parse_nmea(nmea_log(R, seed=2, phase_s=0.6))
    gps = gps_ground_truth(q, r, params=GpsMatchParams(refine=True))
    return landmarks, gps, r


def test_landmark_and_gps_ground_truth_agree() -> None:
    landmarks, gps, _ = tables()
    cmp = compare_ground_truth(landmarks, gps)
    s = cmp.summary()
    assert s["compared"] > 0.9 * len(landmarks)
    # Seconds overstate where the reference stood still (any time of a stop is the same
    # place); metres do not.
    assert s["median_s"] < 0.1 and s["p95_s"] < 0.5 and s["worst_s"] < 12.0
    assert "median_m" in s and s["median_m"] < 0.5 and s["worst_m"] < 5.0  # GPS table positions


def test_a_misplaced_landmark_stands_out() -> None:
    landmarks, gps, r_track = tables(shift_us=4_000_000)
    cmp = compare_ground_truth(landmarks, gps, reference_track=r_track)  # type: ignore[arg-type]
    s = cmp.summary()
    assert 3.5 < s["worst_s"] < 4.5 and s["worst_m"] > 25.0
    # The two intervals touching the misplaced landmark disagree most.
    worst = {iv["interval"] for iv in s["worst_intervals"][:2]}
    assert worst == {"L002→L003", "L003→L004"}
    assert landmarks.from_landmark[s["worst_m_place"]] in {"L002", "L003"}


def test_tables_of_different_recordings_are_refused() -> None:
    landmarks, gps, _ = tables()
    other = GroundTruth(place=gps.place, query_t_us=gps.query_t_us,
                        reference_t_us=gps.reference_t_us,
                        query=RecordingIdentity(T0_US + 1, None, "other.mcap"))
    with pytest.raises(AnnotationError, match="different query recordings"):
        compare_ground_truth(landmarks, other)


def test_gaps_in_b_are_skipped() -> None:
    landmarks, gps, _ = tables()
    keep = np.ones(len(gps), dtype=bool)
    keep[40:60] = False  # a GPS outage of 20 fixes
    holed = GroundTruth(place=np.arange(int(keep.sum())), query_t_us=gps.query_t_us[keep],
                        reference_t_us=gps.reference_t_us[keep])
    full = compare_ground_truth(landmarks, gps)
    gapped = compare_ground_truth(landmarks, holed, max_gap_s=5.0)
    assert len(gapped) < len(full) - 8
    assert gapped.diff_m is None and "median_m" not in gapped.summary()


def test_plot(tmp_path: Path) -> None:
    landmarks, gps, _ = tables(shift_us=2_000_000)
    path = plot_comparison(compare_ground_truth(landmarks, gps), tmp_path / "cmp.png",
                           labels=("landmarks", "gps"))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def _comparison(diff_s: list[float], *, metres: bool) -> Comparison:
    n = len(diff_s)
    q = T0_US + np.arange(n, dtype=np.int64) * 1_000_000
    a = q + 5_000_000
    d = np.asarray(diff_s)
    return Comparison(
        place=np.arange(n, dtype=np.int64), query_t_us=q, reference_a_us=a,
        reference_b_us=a - np.round(d * 1e6).astype(np.int64), diff_s=d,
        diff_m=np.abs(d) * 12.0 if metres else None,
        from_landmark=np.array(["L000"] * n), to_landmark=np.array(["L001"] * n),
        places_a=n, places_b=n)


@pytest.mark.parametrize("worst", [0, 6, 12])
@pytest.mark.parametrize("metres", [False, True])
def test_plot_labels_lie_inside_the_figure(worst: int, metres: bool) -> None:
    diff = [0.05, 0.03, 0.01, 0.04, 0.02, 0.05, 0.16, 0.1, 0.13, 0.1, 0.09, 0.08, 0.06]
    diff[worst] = 0.4  # the worst place first, in the middle, last
    fig = comparison_figure(_comparison(diff, metres=metres),
                            labels=("landmarks", "simulator truth"))
    assert outside_the_figure(fig) == []
    renderer = fig.canvas.get_renderer()
    bottom = fig.axes[1]
    (label,) = bottom.texts
    assert label.get_text() == f"worst 0.40 s (place {worst})"
    # within its own axes: not across the frame into the plot above, nor off the side
    assert inside(label.get_window_extent(renderer), bottom.get_window_extent(renderer))
