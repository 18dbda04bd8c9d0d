from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evpr_dataset.errors import EvalConfigError, EvalError
from evpr_dataset.events import EVENT_DTYPE, EventArray, join_events
from evpr_dataset.vpr.windows import (
    PAPER_WINDOWS,
    ArraySource,
    WindowSpec,
    WindowTable,
    align_places,
    build_window_table,
    build_window_tables,
    iter_windows,
    parse_windows,
    regular_place_times,
)
from tests.conftest import T0_US, random_events

SENSOR = (10, 10)  # 100 pixels: N = 100·Ñ


def events_at(times: list[int] | np.ndarray) -> EventArray:
    t = np.asarray(times, dtype=np.int64)
    ev = np.zeros(t.size, dtype=EVENT_DTYPE)
    ev["t"] = t + T0_US
    ev["x"] = np.arange(t.size) % SENSOR[0]
    ev["y"] = (np.arange(t.size) // SENSOR[0]) % SENSOR[1]
    ev["p"] = np.arange(t.size) % 2
    return ev


def reference_count(n_events: int, n: int) -> list[tuple[int, int]]:
    """FixedSizeEventReader: N events per window, the final partial window kept."""
    return [(i, min(i + n, n_events)) for i in range(0, n_events, n)]


def reference_duration(t: list[int], tau: int) -> list[tuple[int, int]]:
    """FixedDurationEventReader, transcribed event by event."""
    out, first, last = [], 0, None
    for i, ti in enumerate(t):
        if last is None:
            last = ti
        if ti > last + tau:
            out.append((first, i + 1))
            last = ti
            first = i + 1
    return out


def as_pairs(table: WindowTable) -> list[tuple[int, int]]:
    return list(zip(table.start.tolist(), table.stop.tolist(), strict=True))


# --- specs ---------------------------------------------------------------------------------


def test_paper_windows_are_the_nine_sets() -> None:
    assert [w.name for w in PAPER_WINDOWS] == [
        "N0.1", "N0.3", "N0.6", "N0.8", "T44ms", "T66ms", "T88ms", "T120ms", "T140ms"]
    assert WindowSpec("count", 0.1).events_per_window((346, 260)) == 8996
    # int() truncates, as rpg_e2vid does: 0.35·346·260 = 31486.000000000004 → 31486
    assert WindowSpec("count", 0.35).events_per_window((240, 180)) == 15119
    assert WindowSpec("duration", 44).duration_us == 44_000


@pytest.mark.parametrize("name", ["N0.1", "T44ms", "T33.33ms", "N0.35", "T120ms"])
def test_names_round_trip(name: str) -> None:
    assert WindowSpec.from_name(name).name == name


def test_bad_specs_are_refused() -> None:
    with pytest.raises(EvalError, match="must be positive"):
        WindowSpec("duration", 0)
    with pytest.raises(EvalError, match="not understood"):
        WindowSpec.from_name("44ms")
    with pytest.raises(EvalError, match="unknown"):
        WindowSpec("size", 3)  # type: ignore[arg-type]
    with pytest.raises(EvalError, match="listed twice"):
        parse_windows(["N0.1", "N0.1"])
    with pytest.raises(EvalError, match="larger events-per-pixel"):
        WindowSpec("count", 0.001).events_per_window(SENSOR)
    assert WindowSpec.from_name("T66").name == "T66ms"


# --- count windows -------------------------------------------------------------------------


def test_count_windows_keep_the_partial_last_window() -> None:
    ev = events_at(list(range(25)))
    table = build_window_table(ArraySource(ev, SENSOR), WindowSpec("count", 0.1))  # N = 10
    assert as_pairs(table) == [(0, 10), (10, 20), (20, 25)]
    assert table.t_first_us.tolist() == [T0_US + 0, T0_US + 10, T0_US + 20]
    assert table.t_last_us.tolist() == [T0_US + 9, T0_US + 19, T0_US + 24]
    assert table.last_is_partial


def test_count_window_lead_counts_events_sharing_the_first_time() -> None:
    # events 8..13 share one timestamp: window 1 starts at event 10, two events after
    # the first event with that time
    times = [0, 1, 2, 3, 4, 5, 6, 7, 50, 50, 50, 50, 50, 50, 60, 61, 62, 63, 64, 65]
    table = build_window_table(ArraySource(events_at(times), SENSOR), WindowSpec("count", 0.1))
    assert table.lead.tolist() == [0, 2]
    assert not table.last_is_partial


def test_recording_shorter_than_a_window_is_refused() -> None:
    src = ArraySource(events_at(list(range(9))), SENSOR)
    with pytest.raises(EvalError, match=r"9 events, fewer than one N0.1 window of N = 10"):
        build_window_table(src, WindowSpec("count", 0.1))
    with pytest.raises(EvalError, match="shorter than one T44ms window"):
        build_window_table(ArraySource(events_at([0, 10_000, 44_000]), SENSOR),
                           WindowSpec("duration", 44))


# --- duration windows ----------------------------------------------------------------------


def test_duration_windows_close_on_the_first_event_past_the_threshold() -> None:
    # τ = 10 ms. Window 0 measures from t=0: 10_000 is not > 10_000, 10_001 closes it.
    # Window 1 measures from 10_001 (the closing event), not from its own first event.
    times = [0, 5_000, 10_000, 10_001, 15_000, 20_001, 20_002, 40_000, 41_000]
    table = build_window_table(ArraySource(events_at(times), SENSOR), WindowSpec("duration", 10))
    assert as_pairs(table) == [(0, 4), (4, 7), (7, 8)]
    assert table.t_last_us.tolist() == [T0_US + 10_001, T0_US + 20_002, T0_US + 40_000]
    # window 2 holds one event: after a gap, its first event already crosses the threshold
    assert table.events_in(2) == 1
    assert table.dropped_events == 1  # 41_000 never crosses 40_000 + τ
    assert as_pairs(table) == reference_duration(times, 10_000)


@settings(max_examples=60, deadline=None)
@given(
    gaps=st.lists(st.integers(0, 3000), min_size=1, max_size=300),
    tau_ms=st.sampled_from([0.5, 1.0, 2.5, 7.0]),
    n_per_px=st.sampled_from([0.01, 0.05, 0.1, 0.37]),
    batch_us=st.sampled_from([1, 700, 5_000, 1 << 40]),
)
def test_tables_match_the_reference_readers(
    gaps: list[int], tau_ms: float, n_per_px: float, batch_us: int
) -> None:
    times = np.cumsum(gaps).tolist()
    src = ArraySource(events_at(times), SENSOR)
    count, duration = WindowSpec("count", n_per_px), WindowSpec("duration", tau_ms)
    n = count.events_per_window(SENSOR)
    ref_d = reference_duration(times, round(tau_ms * 1000))
    if len(times) < n or not ref_d:
        with pytest.raises(EvalError):
            build_window_tables(src, [count, duration], batch_us=batch_us)
        return
    tables = build_window_tables(src, [count, duration], batch_us=batch_us)
    assert as_pairs(tables[count.name]) == reference_count(len(times), n)
    assert as_pairs(tables[duration.name]) == ref_d
    for table in tables.values():
        t = np.asarray(times) + T0_US
        assert np.array_equal(table.t_first_us, t[table.start])
        assert np.array_equal(table.t_last_us, t[table.stop - 1])
        assert np.array_equal(table.lead, table.start - np.searchsorted(t, t[table.start]))


# --- reading windows back ------------------------------------------------------------------


@pytest.mark.parametrize("spec", [WindowSpec("count", 0.3), WindowSpec("duration", 2)])
@pytest.mark.parametrize("batch_us", [1, 333, 100_000])
def test_iter_windows_returns_exactly_each_windows_events(spec: WindowSpec, batch_us: int) -> None:
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.integers(0, 120, 2000))  # many repeated timestamps
    ev = events_at(times)
    src = ArraySource(ev, SENSOR)
    table = build_window_table(src, spec)
    got = list(iter_windows(src, table, batch_us=batch_us))
    assert [w for w, _ in got] == list(range(len(table)))
    for w, events in got:
        assert events.tobytes() == ev[table.start[w]:table.stop[w]].tobytes()
    # seeking into the middle gives the same windows
    mid = len(table) // 2
    part = list(iter_windows(src, table, mid, mid + 2, batch_us=batch_us))
    assert [w for w, _ in part] == [mid, mid + 1, mid + 2]
    assert join_events([e for _, e in part]).tobytes() == \
        ev[table.start[mid]:table.stop[mid + 2]].tobytes()


def test_iter_windows_detects_a_changed_stream() -> None:
    ev = events_at(list(range(40)))
    table = build_window_table(ArraySource(ev, SENSOR), WindowSpec("count", 0.1))
    with pytest.raises(EvalError, match="changed since"):
        list(iter_windows(ArraySource(ev[:35], SENSOR), table))
    with pytest.raises(EvalError, match="outside"):
        list(iter_windows(ArraySource(ev, SENSOR), table, 2, 9))


# --- alignment -----------------------------------------------------------------------------


def brute_force_alignment(table: WindowTable, times_abs: np.ndarray, place: int) -> int:
    """The window of the windowed event closest to ``place``.

    Among windows holding an equally close event: the first whose span contains the place,
    else the first.
    """
    windowed = np.concatenate([np.arange(a, b) for a, b in as_pairs(table)])
    dist = np.abs(times_abs[windowed] - place)
    best = windowed[dist == dist.min()]
    candidates = np.unique(np.searchsorted(table.stop, best, side="right"))
    spanning = [w for w in candidates.tolist()
                if table.t_first_us[w] <= place <= table.t_last_us[w]]
    return int(spanning[0] if spanning else candidates[0])


def test_alignment_rule_on_hand_cases() -> None:
    times = [0, 5_000, 10_000, 10_001, 15_000, 20_001, 20_002, 40_000, 41_000]
    table = build_window_table(ArraySource(events_at(times), SENSOR), WindowSpec("duration", 10))
    # windows: [0..10_001], [15_000..20_002], [40_000]; tail 41_000 dropped
    cases = {
        -1_000_000: 0,   # before the first event (and before the first full window closes)
        3_000: 0,        # inside window 0
        10_001: 0,       # on window 0's last event
        12_000: 0,       # gap: 10_001 is 1_999 away, 15_000 is 3_000 away
        13_000: 1,       # gap: 15_000 closer
        12_500: 0,       # equidistant (2_499 vs 2_500) → 10_001 is closer
        30_001: 1,       # equidistant between 20_002 and 40_000: earlier window
        41_000: 2,       # on a dropped tail event: the last complete window
        9_000_000: 2,    # after the last event
    }
    places = np.array(list(cases), dtype=np.int64) + T0_US
    assert align_places(table, places).tolist() == list(cases.values())


def test_alignment_ties_on_a_shared_timestamp_go_to_the_earlier_window() -> None:
    times = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 15, 16, 17, 18, 19]
    table = build_window_table(ArraySource(events_at(times), SENSOR), WindowSpec("count", 0.1))
    assert align_places(table, np.array([T0_US + 9])).tolist() == [0]
    assert align_places(table, np.array([T0_US + 11])).tolist() == [1]  # 12 is closer than 9


@settings(max_examples=60, deadline=None)
@given(
    gaps=st.lists(st.integers(0, 2000), min_size=30, max_size=200),
    places=st.lists(st.integers(-5000, 400_000), min_size=1, max_size=20),
    duration=st.booleans(),
)
def test_alignment_matches_brute_force(gaps: list[int], places: list[int], duration: bool) -> None:
    times = np.cumsum(gaps)
    spec = WindowSpec("duration", 1.5) if duration else WindowSpec("count", 0.07)
    try:
        table = build_window_table(ArraySource(events_at(times), SENSOR), spec)
    except EvalError:
        return
    got = align_places(table, np.asarray(places) + T0_US)
    want = [brute_force_alignment(table, times + T0_US, p + T0_US) for p in places]
    assert got.tolist() == want


def test_alignment_refuses_bad_place_times_and_far_places() -> None:
    table = build_window_table(ArraySource(random_events(500, seed=1), (346, 260)),
                               WindowSpec("duration", 44))
    with pytest.raises(EvalError, match="integer µs"):
        align_places(table, np.array([1.5]))
    far = np.array([T0_US + 5_000_000])
    assert align_places(table, far).tolist() == [len(table) - 1]
    with pytest.raises(EvalError, match=r"place 0 .* outside the recording"):
        align_places(table, far, max_offset_us=1_000_000)


def test_regular_place_times() -> None:
    assert regular_place_times(0, 3_000_000).tolist() == [0, 1_000_000, 2_000_000, 3_000_000]
    with pytest.raises(EvalError):
        regular_place_times(5, 0)


class SplittingSource(ArraySource):
    """Yields fixed-size batches, so equal timestamps straddle batch boundaries."""

    def iter_events(self, *, start_us: int | None = None, end_us: int | None = None,
                    batch_us: int = 0) -> Iterator[EventArray]:
        whole = join_events(list(super().iter_events(start_us=start_us, end_us=end_us)))
        for i in range(0, whole.size, 3):
            yield whole[i:i + 3]


def test_tables_are_right_when_equal_times_straddle_batches() -> None:
    times = [0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 2, 3, 3, 3, 3]
    src = SplittingSource(events_at(times), SENSOR)
    table = build_window_table(src, WindowSpec("count", 0.04))  # N = 4
    t = np.asarray(times) + T0_US
    assert np.array_equal(table.lead, table.start - np.searchsorted(t, t[table.start]))
    assert table.lead.tolist() == [0, 4, 1, 5, 1, 5, 3]


@pytest.mark.parametrize("call", [
    lambda: WindowSpec.from_name("X44"),
    lambda: WindowSpec.from_name("N1.2.3"),
    lambda: WindowSpec("count", -1.0),
    lambda: WindowSpec("speed", 1.0),  # type: ignore[arg-type]
    lambda: parse_windows(["N0.1", "N0.1"]),
    lambda: parse_windows([]),
    lambda: WindowSpec("count", 0.001).events_per_window((10, 10)),
])
def test_bad_window_sets_are_configuration_errors(call: Any) -> None:
    with pytest.raises(EvalConfigError) as err:
        call()
    assert isinstance(err.value, ValueError) and isinstance(err.value, EvalError)
