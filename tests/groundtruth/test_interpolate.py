"""Interpolation: properties (hypothesis), synthetic traverses with known truth, bad pairs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth import (
    Landmark,
    LandmarkFile,
    LandmarkFileError,
    LandmarkMap,
    MovingClock,
    RecordingIdentity,
    StationaryPeriod,
    interpolate_landmarks,
    match_problems,
    preview_reference_time,
)
from tests.groundtruth.helpers import T0_US, drive, landmark_file

R0_US = T0_US + 86_400_000_000  # the reference was driven a day later


def make_file(start_us: int, times: list[int], ids: list[str] | None = None,
              stops: list[tuple[int, int]] | None = None, name: str = "") -> LandmarkFile:
    ids = ids or [f"L{i}" for i in range(len(times))]
    return LandmarkFile(
        recording=RecordingIdentity(start_us, None, name),
        landmarks=tuple(Landmark(i, t) for i, t in zip(ids, times, strict=True)),
        stationary=None if stops is None else tuple(StationaryPeriod(a, b) for a, b in stops),
        source=name,
    )


@st.composite
def traverse(draw: st.DrawFn, start_us: int, n: int) -> tuple[list[int], list[tuple[int, int]]]:
    """Landmark times (µs) and stops for one traverse with ``n`` landmarks."""
    gaps = draw(st.lists(st.integers(1, 40_000_000), min_size=n - 1, max_size=n - 1))
    first = start_us + 3_000_000 + draw(st.integers(0, 5_000_000))
    times = [first]
    for g in gaps:
        times.append(times[-1] + g)
    span = times[-1] - times[0]
    stops = []
    for _ in range(draw(st.integers(0, 4))):
        a = times[0] - 2_000_000 + draw(st.integers(0, span + 4_000_000))
        stops.append((a, a + draw(st.integers(1, 20_000_000))))
    merged: list[tuple[int, int]] = []  # files list stops sorted and disjoint
    for a, b in sorted(stops):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(b, merged[-1][1]))
        else:
            merged.append((a, b))
    return times, merged


@st.composite
def pair(draw: st.DrawFn) -> tuple[LandmarkFile, LandmarkFile]:
    n = draw(st.integers(2, 9))
    qt, qs = draw(traverse(T0_US, n))
    rt, rs = draw(traverse(R0_US, n))
    return make_file(T0_US, qt, stops=qs, name="q"), make_file(R0_US, rt, stops=rs, name="r")


def build(q: LandmarkFile, r: LandmarkFile) -> LandmarkMap:
    try:
        return LandmarkMap.build(q, r)
    except LandmarkFileError as exc:
        # All query landmarks inside one stop: rejected on purpose, not a property failure.
        assume("does not move" not in str(exc))
        raise


@settings(max_examples=300, deadline=None, derandomize=True)
@given(pair())
def test_matched_landmarks_map_exactly_onto_each_other(
    p: tuple[LandmarkFile, LandmarkFile]
) -> None:
    q, r = p
    lmap = build(q, r)
    assert lmap.reference_time(q.times_us).tolist() == r.times_us.tolist()


@settings(max_examples=300, deadline=None, derandomize=True)
@given(pair(), st.lists(st.floats(0, 1), min_size=2, max_size=50))
def test_map_is_monotonic(p: tuple[LandmarkFile, LandmarkFile], fractions: list[float]) -> None:
    q, r = p
    lmap = build(q, r)
    lo, hi = lmap.query_range_us
    t = np.sort(np.array([lo + round(f * (hi - lo)) for f in fractions], dtype=np.int64))
    ref = lmap.reference_time(t)
    assert np.all(np.diff(ref) >= 0)
    assert ref.min() >= r.times_us[0] and ref.max() <= r.times_us[-1]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(pair(), st.sampled_from([0.25, 1.0, 2.5]))
def test_samples_are_dt_apart_in_moving_time_and_stops_give_no_places(
    p: tuple[LandmarkFile, LandmarkFile], dt_s: float
) -> None:
    q, r = p
    lmap = build(q, r)
    gt = lmap.sample(dt_s)
    dt_us = round(dt_s * 1e6)
    clock = MovingClock(q.stationary or ())
    moving = clock.moving_us(gt.query_t_us)
    assert np.all(np.diff(moving) == dt_us)
    m_first, m_last = clock.moving_us(q.times_us[[0, -1]]).tolist()
    assert len(gt) == (m_last - m_first) // dt_us + 1
    assert moving[0] == m_first
    assert not clock.strictly_inside_stop(gt.query_t_us).any()
    assert np.all(np.diff(gt.query_t_us) > 0) and np.all(np.diff(gt.reference_t_us) >= 0)
    assert gt.query_t_us[0] >= q.times_us[0] and gt.query_t_us[-1] <= q.times_us[-1]
    assert gt.place.tolist() == list(range(len(gt)))
    # Every place is labelled with the matched interval its query time lies in.
    ids = list(q.ids)
    for t, a, b in zip(gt.query_t_us.tolist(), gt.from_landmark.tolist(),
                       gt.to_landmark.tolist(), strict=True):
        assert ids.index(b) == ids.index(a) + 1
        assert q.times_us[ids.index(a)] <= t <= q.times_us[ids.index(b)]


@settings(max_examples=200, deadline=None, derandomize=True)
@given(pair(), st.floats(0.01, 0.99), st.integers(1, 60_000_000))
def test_inserting_a_stop_changes_no_reference_time(
    p: tuple[LandmarkFile, LandmarkFile], where: float, stop_us: int
) -> None:
    q, r = p
    q = q.replace(stationary=())  # a query without stops ...
    base = build(q, r).sample()
    lo, hi = int(q.times_us[0]), int(q.times_us[-1])
    at = lo + round(where * (hi - lo))
    shifted = [t + stop_us if t > at else t for t in q.times_us.tolist()]
    assume(len(set(shifted)) == len(shifted))
    stopped = make_file(T0_US, shifted, list(q.ids), [(at, at + stop_us)], "q")
    with_stop = build(stopped, r).sample()  # ... and the same drive with a stop inserted
    assert with_stop.reference_t_us.tolist() == base.reference_t_us.tolist()
    delta = with_stop.query_t_us - base.query_t_us
    assert set(delta.tolist()) <= {0, stop_us}
    assert np.all((delta == 0) == (base.query_t_us <= at))


# --- synthetic traverses with known truth ----------------------------------------------

# Landmarks every ~200 m; speed changes only at landmarks, stops anywhere.
POSITIONS = [0.0, 200.0, 420.0, 610.0, 800.0, 1010.0, 1200.0]


def _truth_error_m(q_drive: object, r_drive: object, gt: object) -> float:
    from tests.groundtruth.helpers import Drive

    assert isinstance(q_drive, Drive) and isinstance(r_drive, Drive)
    from evpr_dataset.groundtruth import GroundTruth

    assert isinstance(gt, GroundTruth)
    diff = q_drive.position(gt.query_t_us) - r_drive.position(gt.reference_t_us)
    return float(np.max(np.abs(diff)))


def test_known_truth_with_different_speeds_and_stops_is_exact() -> None:
    q = drive([("go", 200, 10), ("go", 100, 14), ("stop", 25, 0), ("go", 120, 14),
               ("go", 190, 8), ("go", 190, 12), ("stop", 7, 0), ("go", 210, 12), ("go", 190, 9)])
    r = drive([("go", 120, 7), ("stop", 12, 0), ("go", 80, 7), ("go", 220, 11),
               ("go", 190, 13), ("go", 190, 10), ("go", 210, 6), ("go", 40, 15),
               ("stop", 30, 0), ("go", 150, 15)], start_us=R0_US)
    ql = landmark_file(q, POSITIONS, name="q.mcap", with_stops=True)
    rl = landmark_file(r, POSITIONS, name="r.mcap", with_stops=True)
    gt = interpolate_landmarks(ql, rl)
    # Speed constant within each landmark interval and stops known: exact up to µs rounding.
    assert _truth_error_m(q, r, gt) < 0.001
    moving_s = (q.end_us - q.start_us) / 1e6 - 4 - 25 - 7  # lead/tail and stops excluded
    assert len(gt) == int(moving_s) + 1
    # Ignoring the stops puts places up to tens of metres off.
    naive = interpolate_landmarks(ql.replace(stationary=()), rl.replace(stationary=()))
    assert _truth_error_m(q, r, naive) > 50
    assert len(naive) > len(gt) + 25


def test_known_truth_with_speed_changes_inside_intervals_is_close() -> None:
    q = drive([("go", 300, 9), ("go", 300, 14), ("stop", 10, 0), ("go", 600, 11)])
    r = drive([("go", 500, 12), ("go", 350, 8), ("go", 350, 13)], start_us=R0_US)
    ql = landmark_file(q, POSITIONS, name="q.mcap", with_stops=True)
    rl = landmark_file(r, POSITIONS, name="r.mcap", with_stops=True)
    gt = interpolate_landmarks(ql, rl)
    # Linear interpolation over a ~200 m interval with one speed change stays within metres.
    assert 0.001 < _truth_error_m(q, r, gt) < 25.0
    err = np.abs(q.position(gt.query_t_us) - r.position(gt.reference_t_us))
    assert np.median(err) < 10.0


def test_dt_is_configurable() -> None:
    q = make_file(T0_US, [T0_US + 1_000_000, T0_US + 11_000_000])
    r = make_file(R0_US, [R0_US + 1_000_000, R0_US + 21_000_000])
    gt = interpolate_landmarks(q, r, dt_s=2.5)
    assert (gt.query_t_us - T0_US).tolist() == [1_000_000, 3_500_000, 6_000_000, 8_500_000,
                                                 11_000_000]
    assert (gt.reference_t_us - R0_US).tolist() == [1_000_000, 6_000_000, 11_000_000,
                                                     16_000_000, 21_000_000]
    assert gt.dt_s == 2.5 and gt.method == "landmarks"
    with pytest.raises(AnnotationError, match="dt_s"):
        interpolate_landmarks(q, r, dt_s=0)


def test_reference_stop_maps_to_its_start() -> None:
    q = make_file(T0_US, [T0_US, T0_US + 10_000_000])
    r = make_file(R0_US, [R0_US, R0_US + 40_000_000],
                  stops=[(R0_US + 5_000_000, R0_US + 35_000_000)])
    lmap = LandmarkMap.build(q, r)
    ref = lmap.reference_time([T0_US + 4_000_000, T0_US + 5_000_000, T0_US + 6_000_000])
    assert (ref - R0_US).tolist() == [4_000_000, 5_000_000, 36_000_000]


def test_landmark_inside_a_stop() -> None:
    # The query stopped at the second landmark (traffic lights) for 20 s.
    q = make_file(T0_US, [T0_US, T0_US + 15_000_000, T0_US + 40_000_000],
                  stops=[(T0_US + 10_000_000, T0_US + 30_000_000)])
    r = make_file(R0_US, [R0_US, R0_US + 10_000_000, R0_US + 30_000_000])
    lmap = LandmarkMap.build(q, r)
    inside = lmap.reference_time(np.arange(T0_US + 10_000_000, T0_US + 30_000_001, 1_000_000))
    assert set(inside.tolist()) == {R0_US + 10_000_000}
    gt = lmap.sample()
    assert len(gt) == 21  # 10 s + 10 s of moving time
    # The place at the landmark's moving time sits at the stop's end, not inside the stop.
    assert T0_US + 30_000_000 in gt.query_t_us.tolist()
    assert not ((gt.query_t_us > T0_US + 10_000_000) & (gt.query_t_us < T0_US + 30_000_000)).any()


# --- bad pairs ------------------------------------------------------------------------


def test_fewer_than_two_matched_landmarks() -> None:
    q = make_file(T0_US, [T0_US + 1, T0_US + 2], ["A", "B"], name="q.csv")
    r = make_file(R0_US, [R0_US + 1, R0_US + 2], ["A", "C"], name="r.csv")
    with pytest.raises(LandmarkFileError, match="only 1 landmark id") as info:
        LandmarkMap.build(q, r, allow_unmatched=True)
    assert "'A'" in str(info.value)


def test_unmatched_landmarks_are_errors_naming_the_row_unless_allowed() -> None:
    q = make_file(T0_US, [T0_US + 1, T0_US + 2, T0_US + 3], ["A", "X", "B"], name="q.csv")
    r = make_file(R0_US, [R0_US + 1, R0_US + 2], ["A", "B"], name="r.csv")
    with pytest.raises(LandmarkFileError) as info:
        LandmarkMap.build(q, r)
    assert info.value.landmark_id == "X" and info.value.index == 1
    assert "not in the reference file r.csv" in str(info.value)
    assert "--allow-unmatched" in str(info.value)
    lmap = LandmarkMap.build(q, r, allow_unmatched=True)
    assert lmap.matched == ("A", "B") and lmap.unmatched_query == ("X",)


def test_crossing_order_names_the_reference_row() -> None:
    q = make_file(T0_US, [T0_US + 1, T0_US + 2, T0_US + 3], ["A", "B", "C"], name="q.csv")
    r = make_file(R0_US, [R0_US + 1, R0_US + 2, R0_US + 3], ["A", "C", "B"], name="r.csv")
    with pytest.raises(LandmarkFileError) as info:
        LandmarkMap.build(q, r)
    assert info.value.problem.source == "r.csv" and info.value.landmark_id == "C"
    assert "same order" in str(info.value)


def test_crossing_names_the_landmark_it_crosses() -> None:
    q = make_file(T0_US, [T0_US + 1, T0_US + 2, T0_US + 3], ["A", "B", "C"], name="q.csv")
    r = make_file(R0_US, [R0_US + 1, R0_US + 2, R0_US + 3], ["A", "C", "B"], name="r.csv")
    [crossing] = [p for p in match_problems(q, r) if p.severity == "error"]
    # Reported on C's reference row; B, the landmark it crosses, is named for editors.
    assert crossing.landmark_id == "C" and crossing.related_ids == ("B",)
    assert "'C' comes before 'B'" in crossing.message


def test_a_pair_in_progress_may_have_fewer_than_two_matches() -> None:
    q = make_file(T0_US, [T0_US + 1, T0_US + 2], ["A", "B"], name="q.csv")
    r = make_file(R0_US, [R0_US + 1], ["A"], name="r.csv")
    assert any("only 1 landmark id" in p.message
               for p in match_problems(q, r, allow_unmatched=True))
    found = match_problems(q, r, allow_unmatched=True, require_matched=False)
    assert [(p.severity, p.landmark_id) for p in found] == [("warning", "B")]


def test_bad_file_in_pair_is_named() -> None:
    q = make_file(T0_US, [T0_US + 5, T0_US + 2], ["A", "B"], name="q.csv")
    r = make_file(R0_US, [R0_US + 1, R0_US + 2], ["A", "B"], name="r.csv")
    with pytest.raises(LandmarkFileError, match=r"q.csv landmarks\[1\] \(landmark 'B'\)"):
        interpolate_landmarks(q, r)


def test_query_that_never_moves_is_refused() -> None:
    q = make_file(T0_US, [T0_US + 2, T0_US + 5], stops=[(T0_US, T0_US + 10)])
    r = make_file(R0_US, [R0_US + 1, R0_US + 2])
    with pytest.raises(LandmarkFileError, match="does not move"):
        LandmarkMap.build(q, r)


def test_reference_time_outside_range_raises() -> None:
    q = make_file(T0_US, [T0_US + 10, T0_US + 20])
    r = make_file(R0_US, [R0_US + 10, R0_US + 20])
    with pytest.raises(AnnotationError, match="outside the annotated stretch"):
        LandmarkMap.build(q, r).reference_time(T0_US + 21)


def test_speed_ratio_warnings() -> None:
    q = make_file(T0_US, [T0_US, T0_US + 10_000_000, T0_US + 20_000_000], name="q.csv")
    r = make_file(R0_US, [R0_US, R0_US + 10_000_000, R0_US + 50_000_000], name="r.csv")
    problems = LandmarkMap.build(q, r).problems(max_speed_ratio=3.0)
    assert len(problems) == 1 and problems[0].landmark_id == "L2"
    assert "speed ratio 4.00" in problems[0].message
    assert LandmarkMap.build(q, r).problems(max_speed_ratio=5.0) == []


def test_preview_for_annotation_tools() -> None:
    q = make_file(T0_US, [T0_US, T0_US + 10_000_000, T0_US + 20_000_000], ["A", "B", "X"])
    r = make_file(R0_US, [R0_US, R0_US + 20_000_000], ["A", "B"])
    assert preview_reference_time(q, r, T0_US + 5_000_000) == R0_US + 10_000_000
    assert preview_reference_time(q, r, T0_US + 15_000_000) is None  # past the last match
    only_one = make_file(R0_US, [R0_US], ["A"])
    assert preview_reference_time(q, only_one, T0_US) is None
    bad = make_file(T0_US, [T0_US + 5, T0_US], ["A", "B"], name="draft.csv")
    with pytest.raises(LandmarkFileError, match=r"draft\.csv"):
        preview_reference_time(bad, r, T0_US)


def test_moving_clock_merges_overlapping_stops() -> None:
    clock = MovingClock([StationaryPeriod(10, 20), StationaryPeriod(15, 30),
                         StationaryPeriod(30, 35), StationaryPeriod(50, 50)])
    assert clock.periods == ((10, 35),)
    assert clock.moving_us([0, 10, 20, 35, 40]).tolist() == [0, 10, 10, 10, 15]
    assert clock.first_clock_us([10, 15]).tolist() == [10, 40]
    assert clock.last_clock_us([10, 15]).tolist() == [35, 40]
