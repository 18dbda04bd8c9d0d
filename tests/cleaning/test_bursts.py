from __future__ import annotations

import numpy as np
import pytest

from evpr_dataset.cleaning import (
    BurstRemover,
    BurstRule,
    BurstStats,
    CleaningError,
    find_bursts,
    remove_bursts,
    scan_bursts,
)
from evpr_dataset.cleaning.bursts import BinCutter
from evpr_dataset.events import EventArray
from tests.cleaning.planted import BIN_US, SENSOR, background, planted
from tests.conftest import T0_US


def test_planted_bursts_are_found_exactly() -> None:
    data = planted(hot=())
    stats, bursts, mask = find_bursts(data.events, SENSOR)
    assert stats.origin_us == T0_US
    assert [(b.start_us, b.end_us, b.bins) for b in bursts] == [
        (T0_US + 1000 * BIN_US, T0_US + 1001 * BIN_US, 1),
        (T0_US + 2500 * BIN_US, T0_US + 2502 * BIN_US, 2),  # adjacent bins are one burst
    ]
    assert [b.events for b in bursts] == [int(data.in_burst[(data.events["t"] - T0_US)
                                                            // BIN_US == 1000].sum()),
                                          int(data.in_burst.sum()) - bursts[0].events]
    np.testing.assert_array_equal(mask, data.in_burst)
    np.testing.assert_array_equal(remove_bursts(data.events, SENSOR), data.events[~data.in_burst])


def test_statistics_cover_every_bin_including_empty_ones() -> None:
    events = background(1000, span_us=10_000)
    late = events[:10].copy()
    late["t"] = T0_US + 1_000_000 + np.arange(10)  # a long silent gap before it
    events = np.concatenate((events, late))
    stats = scan_bursts([events], SENSOR)
    assert stats.n_bins == 1_000_000 // BIN_US + 1
    bins = np.bincount((events["t"] - T0_US) // BIN_US)
    assert bins.size == stats.n_bins
    assert stats.mean == pytest.approx(bins.mean())
    assert stats.std == pytest.approx(bins.std())
    assert stats.count_threshold == pytest.approx(bins.mean() + 5 * bins.std())
    assert stats.max_bin_events == int(bins.max())


def test_steady_activity_has_no_bursts() -> None:
    events = background(400_000, seed=5, span_us=4_000_000)
    stats, bursts, mask = find_bursts(events, SENSOR)
    assert bursts == () and not mask.any()
    assert stats.max_bin_events < (stats.count_threshold or 0)


def _flicker(events: EventArray, bin_index: int, n: int) -> EventArray:
    """n events in one bin on just four pixels (many events, few active pixels)."""
    out = events[:n].copy()
    out["t"] = T0_US + bin_index * BIN_US + np.sort(np.arange(n) % BIN_US)
    out["x"] = np.arange(n) % 2
    out["y"] = (np.arange(n) // 2) % 2
    return out


def test_active_pixel_rule_tells_dense_bursts_from_busy_pixels() -> None:
    data = planted(hot=(), burst_bins=(1000,))
    events = np.concatenate((data.events, _flicker(data.events, 3000, 3000)))
    events = events[np.argsort(events["t"], kind="stable")]
    bins = (events["t"] - T0_US) // BIN_US
    by_count = find_bursts(events, SENSOR, BurstRule())[1]
    assert [b.start_us for b in by_count] == [T0_US + 1000 * BIN_US, T0_US + 3000 * BIN_US]
    stats, by_active, mask = find_bursts(events, SENSOR, BurstRule(k=None, active_fraction=0.3))
    assert [b.start_us for b in by_active] == [T0_US + 1000 * BIN_US]
    np.testing.assert_array_equal(mask, bins == 1000)
    active_1000 = len(set(zip(events["x"][bins == 1000].tolist(),
                              events["y"][bins == 1000].tolist(), strict=True)))
    assert stats.max_active_fraction == pytest.approx(active_1000 / (SENSOR[0] * SENSOR[1]))
    assert stats.active_bins.tolist() == [1000]
    either = find_bursts(events, SENSOR, BurstRule(k=5.0, active_fraction=0.3))[1]
    assert [b.start_us for b in either] == [b.start_us for b in by_count]


def test_active_fraction_is_strict() -> None:
    events = background(10, sensor=(2, 2))
    events["t"] = T0_US + np.arange(10)
    events["x"] = [0, 1, 0, 1, 0, 0, 0, 0, 0, 0]
    events["y"] = 0  # 2 of 4 pixels fire in bin 0
    assert find_bursts(events, (2, 2), BurstRule(k=None, active_fraction=0.5))[1] == ()
    assert len(find_bursts(events, (2, 2), BurstRule(k=None, active_fraction=0.49))[1]) == 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batches_cut_anywhere_give_the_same_result(seed: int) -> None:
    data = planted(hot=(), seed=seed)
    rule = BurstRule(k=5.0, active_fraction=0.5)
    whole_stats, whole_bursts, whole_mask = find_bursts(data.events, SENSOR, rule)
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.integers(0, data.events.size, 40))
    parts = np.split(data.events, cuts)
    stats = scan_bursts(parts, SENSOR, rule)
    assert (stats.n_bins, stats.mean, stats.std, stats.active_bins.tolist()) == (
        whole_stats.n_bins, whole_stats.mean, whole_stats.std, whole_stats.active_bins.tolist())
    remover = BurstRemover(stats)
    pieces, masks = [], []
    for flagged in [remover.push(part) for part in parts] + [remover.flush()]:
        for piece, mask in flagged:
            pieces.append(piece)
            masks.append(np.zeros(piece.size, dtype=bool) if mask is None else mask)
    np.testing.assert_array_equal(np.concatenate(pieces), data.events)
    np.testing.assert_array_equal(np.concatenate(masks), whole_mask)
    assert remover.bursts == whole_bursts


def test_cutter_releases_complete_bins_only() -> None:
    cutter = BinCutter(100)
    events = background(60)
    events["t"] = T0_US + np.arange(60) * 10  # bins of 10 events

    def sizes(pieces: list[EventArray]) -> list[int]:
        return [p.size for p in pieces]

    assert sizes(cutter.push(events[:25])) == [20]  # bins 0-1; bin 2 is held back
    assert sizes(cutter.push(events[25:28])) == []  # still bin 2
    assert sizes(cutter.push(events[28:45])) == [10, 10]  # bin 2 joined, then bin 3
    assert sizes(cutter.push(events[45:50])) == []
    assert sizes(cutter.push(events[50:])) == [10]  # bin 4 complete: the tail alone
    out = cutter.flush()
    assert sizes(out) == [10] and int(out[0]["t"][0]) == T0_US + 500
    assert cutter.flush() == []
    with pytest.raises(CleaningError, match="out of time order"):
        cutter.push(events[:5])


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"bin_us": 0}, "burst bin_us=0 is out of range"),
    ({"bin_us": 2.5}, "burst bin_us=2.5 is out of range: it must be an integer"),
    ({"k": -0.5}, "burst k=-0.5 is out of range"),
    ({"active_fraction": 0.0}, "burst active_fraction=0.0 is out of range"),
    ({"active_fraction": 1.5}, "burst active_fraction=1.5 is out of range"),
    ({"k": None}, "needs k .* or active_fraction"),
])
def test_bad_rules(kwargs: dict[str, float | None], needle: str) -> None:
    with pytest.raises(CleaningError, match=needle):
        BurstRule(**kwargs)  # type: ignore[arg-type]


def test_scanning_times_alone_equals_scanning_events_and_checks_order() -> None:
    from evpr_dataset.cleaning.bursts import BurstScanner

    data = planted()
    whole = BurstScanner(SENSOR)
    whole.add(data.events)
    parts = BurstScanner(SENSOR)
    for part in np.array_split(data.events["t"], 37):
        parts.add_times(part)
    assert parts.finish().to_dict() == whole.finish().to_dict()
    late = BurstScanner(SENSOR)
    late.add_times(data.events["t"][100:])
    with pytest.raises(CleaningError, match="out of time order"):
        late.add_times(data.events["t"][:100])
    with pytest.raises(CleaningError, match="needs the events"):
        BurstScanner(SENSOR, BurstRule(active_fraction=0.5)).add_times(data.events["t"])


def test_bin_maxima_keep_each_blocks_largest_count(monkeypatch: pytest.MonkeyPatch) -> None:
    from evpr_dataset.cleaning import bursts

    rng = np.random.default_rng(5)
    counts = rng.integers(0, 1000, 5000).astype(np.int64)
    for max_blocks in (1 << 15, 4):  # the second forces blocks to merge several times
        monkeypatch.setattr(bursts, "MAX_BLOCKS", max_blocks)
        maxima = bursts.BinMaxima()
        cuts = np.sort(rng.integers(0, counts.size, 30))
        starts = np.concatenate(([0], cuts))
        for lo, hi in zip(starts, np.concatenate((cuts, [counts.size])), strict=True):
            maxima.add(int(lo), counts[lo:hi])
        block = maxima.block_bins
        assert block == bursts.BLOCK_BINS or max_blocks == 4
        padded = np.zeros(-(-counts.size // block) * block, dtype=np.int64)
        padded[: counts.size] = counts
        np.testing.assert_array_equal(maxima.maxima, padded.reshape(-1, block).max(axis=1))
        assert maxima.maxima.size <= max_blocks


@pytest.mark.parametrize("seed", [0, 1])
def test_may_flag_is_false_only_where_no_bin_is_a_burst(seed: int) -> None:
    data = planted(hot=(), seed=seed)
    stats = scan_bursts([data.events], SENSOR)
    assert stats.block_bins > 0 and stats.count_threshold is not None
    bins = np.bincount((data.events["t"] - T0_US) // BIN_US, minlength=stats.n_bins)
    flagged = bins > stats.count_threshold
    assert flagged.sum() == len(data.burst_bins)
    rng = np.random.default_rng(seed)
    free = 0
    for first in rng.integers(0, stats.n_bins, 300).tolist():
        last = first + int(rng.integers(0, 200))
        if not stats.may_flag(first, last):
            free += 1
            assert not flagged[first : last + 1].any()
    assert free > 100  # most ranges hold no burst and are told so
    assert all(stats.may_flag(b, b) for b in data.burst_bins)
    unknown = BurstStats(stats.rule, stats.origin_us, stats.n_bins, stats.events, stats.mean,
                         stats.std, stats.count_threshold, stats.max_bin_events)
    assert unknown.may_flag(0, 0)  # without maxima, every range may hold a burst


def test_bin_counts_made_elsewhere_equal_scanning_times_and_check_order() -> None:
    from evpr_dataset.cleaning.bursts import BurstScanner, bin_counts

    data = planted(hot=(), seed=4)
    t = np.ascontiguousarray(data.events["t"])
    whole = BurstScanner(SENSOR)
    whole.add_times(t)
    parts = BurstScanner(SENSOR, origin_us=int(t[0]))
    for part in np.array_split(t, 17):
        parts.add_bin_counts(*bin_counts(part, int(t[0]), BIN_US))
    assert parts.finish().to_dict() == whole.finish().to_dict()
    late = BurstScanner(SENSOR, origin_us=int(t[0]))
    late.add_bin_counts(*bin_counts(t[5000:], int(t[0]), BIN_US))
    with pytest.raises(CleaningError, match="bin counts are out of time order"):
        late.add_bin_counts(*bin_counts(t[:100], int(t[0]), BIN_US))
