"""Predicting the reference time beyond the paired landmarks: from pairs, stops and GPS."""

from __future__ import annotations

import numpy as np

from evpr_dataset.annotation.predict import extrapolate, from_gps
from evpr_dataset.groundtruth import StationaryPeriod

S = 1_000_000


def test_nothing_paired_predicts_nothing() -> None:
    assert extrapolate(5 * S, [], (), ()) is None


def test_one_pair_extrapolates_at_the_same_speed_with_a_growing_uncertainty() -> None:
    near = extrapolate(12 * S, [("A", 10 * S, 100 * S)], (), ())
    far = extrapolate(40 * S, [("A", 10 * S, 100 * S)], (), ())
    assert near is not None and far is not None
    assert (near.reference_t_us, near.anchor_id, near.method) == (102 * S, "A", "pairs")
    assert far.reference_t_us == 130 * S
    assert far.uncertainty_us > near.uncertainty_us
    assert far.uncertainty_us == round(30 * S * 0.15)


def test_the_speed_ratio_of_the_pairs_is_used_beyond_the_last() -> None:
    pairs = [("A", 0, 0), ("B", 10 * S, 20 * S), ("C", 20 * S, 40 * S)]
    p = extrapolate(25 * S, pairs, (), ())
    assert p is not None and p.reference_t_us == 50 * S and p.anchor_id == "C"
    before = extrapolate(-5 * S, pairs, (), ())
    assert before is not None and before.reference_t_us == -10 * S and before.anchor_id == "A"


def test_stops_in_either_drive_are_left_out_of_the_extrapolation() -> None:
    # The query stands still 12..18 s, the reference 103..110 s: moving time continues.
    q_stop = [StationaryPeriod(12 * S, 18 * S)]
    r_stop = [StationaryPeriod(103 * S, 110 * S)]
    p = extrapolate(20 * S, [("A", 10 * S, 100 * S)], q_stop, r_stop)
    # 4 s of moving after A in the query → 4 s of moving in the reference: 3 s + a 7 s stop + 1 s.
    assert p is not None and p.reference_t_us == 111 * S


def track(t0: int, speed_mps: float, n: int = 60) -> np.ndarray:
    """A straight drive north, one fix a second."""
    t = t0 + np.arange(n) * S
    lat = 48.0 + np.arange(n) * speed_mps / 111_195.0
    return np.stack([t.astype(np.float64), lat, np.full(n, 11.0)], axis=1)


def test_gps_finds_the_reference_time_at_the_same_place() -> None:
    q = track(0, 10.0)
    r = track(500 * S, 5.0, n=120)  # half the speed: the place 100 m on is 20 s in
    p = from_gps(10 * S, q, r)
    assert p is not None and p.method == "gps"
    assert abs(p.reference_t_us - 520 * S) < 50_000
    assert p.uncertainty_us < 1_100_000  # 5 m at 5 m/s


def test_gps_far_from_the_reference_route_is_not_used() -> None:
    q = track(0, 10.0)
    r = track(500 * S, 10.0)
    r[:, 2] += 0.01  # some 740 m east
    assert from_gps(10 * S, q, r) is None
    assert from_gps(10 * S, q[:1], r) is None
