from __future__ import annotations

import datetime

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evpr_dataset.cleaning import (
    BackgroundActivityFilter,
    CleaningError,
    RefractoryFilter,
    background_activity_filter,
    refractory_filter,
)
from evpr_dataset.cleaning.filters import event_words, pixel_order
from evpr_dataset.events import EVENT_DTYPE, EventArray
from tests.conftest import T0_US, random_events


def loop_refractory(events: EventArray, period_us: int, refresh: str) -> npt.NDArray[np.bool_]:
    """The filter written event by event, straight from its docstring."""
    last: dict[tuple[int, int], int] = {}
    keep = []
    for t, x, y in zip(events["t"].tolist(), events["x"].tolist(), events["y"].tolist(),
                       strict=True):
        ref = last.get((x, y))
        kept = ref is None or t - ref >= period_us
        keep.append(kept)
        if refresh == "all" or kept:
            last[(x, y)] = t
    return np.array(keep, dtype=bool)


def loop_background_activity(events: EventArray, size: tuple[int, int],
                             duration_us: int) -> npt.NDArray[np.bool_]:
    """The filter written event by event, straight from its docstring."""
    width, height = size
    last: dict[tuple[int, int], int] = {}
    keep = []
    for t, x, y in zip(events["t"].tolist(), events["x"].tolist(), events["y"].tolist(),
                       strict=True):
        ok = False
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                qx, qy = x + dx, y + dy
                if (dx or dy) and 0 <= qx < width and 0 <= qy < height:
                    tn = last.get((qx, qy))
                    ok |= tn is not None and t - tn < duration_us
        keep.append(ok)
        last[(x, y)] = t
    return np.array(keep, dtype=bool)


def _split(events: EventArray, cuts: list[int]) -> list[EventArray]:
    return np.split(events, sorted(c % (events.size + 1) for c in cuts))


@st.composite
def event_streams(draw: st.DrawFn) -> tuple[EventArray, tuple[int, int], list[int]]:
    width = draw(st.integers(1, 6))
    height = draw(st.integers(1, 6))
    n = draw(st.integers(1, 300))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    events = np.empty(n, dtype=EVENT_DTYPE)
    # Small time steps with repeats: equal timestamps and bursts of one pixel occur.
    events["t"] = T0_US + np.cumsum(rng.integers(0, draw(st.integers(1, 400)), n))
    events["x"] = rng.integers(0, width, n)
    events["y"] = rng.integers(0, height, n)
    events["p"] = rng.integers(0, 2, n)
    cuts = draw(st.lists(st.integers(0, 10_000), max_size=6))
    return events, (width, height), cuts


@settings(max_examples=60, deadline=None)
@given(event_streams(), st.integers(1, 3000), st.sampled_from(["all", "kept"]),
       st.sampled_from(["compiled", "numpy"]))
def test_refractory_equals_the_event_loop_in_any_batches(
    stream: tuple[EventArray, tuple[int, int], list[int]], period: int, refresh: str,
    engine: str,
) -> None:
    events, size, cuts = stream
    expected = loop_refractory(events, period, refresh)
    filt = RefractoryFilter(size, period, refresh=refresh,  # type: ignore[arg-type]
                            engine=engine)  # type: ignore[arg-type]
    got = np.concatenate([filt.keep_mask(part) for part in _split(events, cuts)])
    np.testing.assert_array_equal(got, expected)


@settings(max_examples=60, deadline=None)
@given(event_streams(), st.integers(1, 3000), st.sampled_from(["compiled", "numpy"]))
def test_background_activity_equals_the_event_loop_in_any_batches(
    stream: tuple[EventArray, tuple[int, int], list[int]], duration: int, engine: str
) -> None:
    events, size, cuts = stream
    expected = loop_background_activity(events, size, duration)
    filt = BackgroundActivityFilter(size, duration, engine=engine)  # type: ignore[arg-type]
    got = np.concatenate([filt.keep_mask(part) for part in _split(events, cuts)])
    np.testing.assert_array_equal(got, expected)


def test_filters_on_a_davis346_sized_stream() -> None:
    size = (346, 260)
    events = random_events(30_000, seed=7, span_us=20_000, sensor_size=size)
    for refresh in ("all", "kept"):
        kept = refractory_filter(events, size, 1500, refresh=refresh)
        np.testing.assert_array_equal(kept, events[loop_refractory(events, 1500, refresh)])
    kept = background_activity_filter(events, size, 2000)
    np.testing.assert_array_equal(kept, events[loop_background_activity(events, size, 2000)])
    assert 0 < kept.size < events.size


def _pixel_train(period_us: int, n: int) -> EventArray:
    events = np.zeros(n, dtype=EVENT_DTYPE)
    events["t"] = T0_US + np.arange(n) * period_us
    events["x"], events["y"] = 3, 2
    return events


def test_refresh_semantics_on_a_fast_pixel() -> None:
    events = _pixel_train(100, 50)  # one pixel firing every 100 µs
    kept_all = refractory_filter(events, (8, 8), 1000, refresh="all")
    assert kept_all["t"].tolist() == [T0_US]  # suppressed events keep restarting the period
    kept_dead = refractory_filter(events, (8, 8), 1000, refresh="kept")
    assert kept_dead["t"].tolist() == [T0_US + i * 1000 for i in range(5)]  # one per period
    assert refractory_filter(events, (8, 8), 100)["t"].size == 50  # dt == period is kept


def test_refractory_chain_longer_than_a_batch_and_across_batches() -> None:
    events = _pixel_train(7, 20_000)
    filt = RefractoryFilter((8, 8), 50, refresh="kept")
    got = np.concatenate([filt(part) for part in np.array_split(events, 9)])
    np.testing.assert_array_equal(got, events[loop_refractory(events, 50, "kept")])
    filt.reset()
    assert filt(events[:1]).size == 1


def test_background_activity_neighbourhood_and_edges() -> None:
    size = (3, 3)
    events = np.zeros(4, dtype=EVENT_DTYPE)
    events["t"] = T0_US + np.array([0, 10, 20, 20])
    events["x"] = [0, 2, 1, 2]
    events["y"] = [0, 2, 1, 1]
    # (0,0): no earlier neighbour; (2,2): (0,0) is not a neighbour; (1,1) is supported by
    # both; (2,1) is supported by (2,2) and by (1,1) of the same microsecond, earlier.
    np.testing.assert_array_equal(BackgroundActivityFilter(size, 100).keep_mask(events),
                                  [False, False, True, True])
    np.testing.assert_array_equal(BackgroundActivityFilter(size, 10).keep_mask(events),
                                  [False, False, False, True])  # t - t_n < duration, strict
    same_pixel = events[[0, 0]]
    assert not BackgroundActivityFilter(size, 100).keep_mask(same_pixel).any()


def test_pixel_order_is_a_stable_sort() -> None:
    rng = np.random.default_rng(3)
    for n_pixels in (100, 346 * 260, 1 << 20):
        pix = rng.integers(0, n_pixels, 5000).astype(np.int64)
        np.testing.assert_array_equal(pixel_order(pix, n_pixels),
                                      np.argsort(pix, kind="stable"))


def _dv_background_activity(events: EventArray, size: tuple[int, int],
                            duration_us: int) -> EventArray:
    dv = pytest.importorskip("dv_processing")
    store = dv.EventStore()
    for t, x, y, p in zip(events["t"].tolist(), events["x"].tolist(), events["y"].tolist(),
                          events["p"].tolist(), strict=True):
        store.push_back(t, x, y, bool(p))
    filt = dv.noise.BackgroundActivityNoiseFilter(
        size, backgroundActivityDuration=datetime.timedelta(microseconds=duration_us))
    filt.accept(store)
    out: EventArray = filt.generateEvents().numpy()
    return out


def test_background_activity_agrees_with_dv_processing() -> None:
    size = (346, 260)
    events = random_events(60_000, seed=11, span_us=100_000, sensor_size=size)
    ours = background_activity_filter(events, size, 2000)
    theirs = _dv_background_activity(events, size, 2000)
    assert 0 < ours.size < events.size
    np.testing.assert_array_equal(ours["t"], theirs["timestamp"])
    np.testing.assert_array_equal(ours["x"], theirs["x"])
    np.testing.assert_array_equal(ours["y"], theirs["y"])


def test_dv_processing_counts_times_near_zero_as_supported() -> None:
    # The one documented difference: dv-processing's time surface starts at 0, ours at
    # "never fired", which only matters for timestamps below the window.
    events = np.zeros(2, dtype=EVENT_DTYPE)
    events["t"] = [100, 5000]
    events["x"] = [10, 200]
    events["y"] = [10, 200]
    theirs = _dv_background_activity(events, (346, 260), 2000)
    assert theirs["timestamp"].tolist() == [100]
    assert background_activity_filter(events, (346, 260), 2000).size == 0


@pytest.mark.parametrize(("make", "needle"), [
    (lambda: RefractoryFilter((8, 8), 0), "refractory period_us=0 is out of range"),
    (lambda: RefractoryFilter((8, 8), 10, refresh="some"),  # type: ignore[arg-type]
     "refresh='some' is unknown"),
    (lambda: BackgroundActivityFilter((8, 8), -5), "duration_us=-5 is out of range"),
    (lambda: BackgroundActivityFilter((0, 8), 5), "must be positive"),
    (lambda: BackgroundActivityFilter((8, 8), 5, engine="fast"),  # type: ignore[arg-type]
     "engine='fast' is unknown"),
])
def test_bad_filter_parameters(make: object, needle: str) -> None:
    with pytest.raises(CleaningError, match=needle):
        make()  # type: ignore[operator]


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
def test_filters_refuse_events_outside_the_sensor(engine: str) -> None:
    events = random_events(10, sensor_size=(20, 20))
    for filt in (RefractoryFilter((8, 8), 10, engine=engine),  # type: ignore[arg-type]
                 BackgroundActivityFilter((8, 8), 10, engine=engine)):  # type: ignore[arg-type]
        with pytest.raises(CleaningError, match="outside the 8x8 sensor"):
            filt.keep_mask(events)
        t, data = event_words(events)
        with pytest.raises(CleaningError, match="outside the 8x8 sensor"):
            filt.keep_mask_words(t, data)
