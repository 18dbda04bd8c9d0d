"""Fast-decay and k-noise filters: event for event against dv-processing and a plain loop."""

from __future__ import annotations

import datetime
import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from evpr_dataset.cleaning import (
    CleaningError,
    CleanOptions,
    FastDecayFilter,
    KNoiseFilter,
    clean_events,
    fast_decay_filter,
    knoise_filter,
)
from evpr_dataset.events import EVENT_DTYPE, EventArray
from tests.cleaning.test_real_data import DAVIS346_SIZE, load_davis346_bag
from tests.conftest import T0_US, random_events


def loop_knoise(events: EventArray, size: tuple[int, int], delta: int
                ) -> npt.NDArray[np.bool_]:
    """The k-noise rule event by event, straight from the docstring."""
    width, height = size
    cols: dict[int, tuple[int, int, int]] = {}  # x -> (t, y, p)
    rows: dict[int, tuple[int, int, int]] = {}  # y -> (t, x, p)
    keep = []
    for t, x, y, p in zip(events["t"].tolist(), events["x"].tolist(), events["y"].tolist(),
                          events["p"].tolist(), strict=True):
        ok = False
        for mem, here, other in ((cols, x, y), (rows, y, x)):
            for q in (here - 1, here, here + 1):
                if q in mem:
                    tm, om, pm = mem[q]
                    ok |= t - tm <= delta and pm == p and abs(om - other) <= 1
        keep.append(ok)
        cols[x] = (t, y, p)
        rows[y] = (t, x, p)
    assert all(0 <= x < width for x in cols) and all(0 <= y < height for y in rows)
    return np.array(keep, dtype=bool)


def _dv_mask(filt: Any, events: EventArray) -> npt.NDArray[np.bool_]:
    dv = pytest.importorskip("dv_processing")
    return np.array([filt.retain(dv.Event(t, x, y, bool(p))) for t, x, y, p in zip(
        events["t"].tolist(), events["x"].tolist(), events["y"].tolist(),
        events["p"].tolist(), strict=True)], dtype=bool)


def _dv_filters(size: tuple[int, int], **kw: Any) -> dict[str, Any]:
    dv = pytest.importorskip("dv_processing")
    us = datetime.timedelta(microseconds=1)
    return {
        "fast_decay": dv.noise.FastDecayNoiseFilter(
            size, halfLife=kw.get("half_life", 10_000) * us,
            subdivisionFactor=kw.get("subdivision", 4),
            noiseThreshold=kw.get("threshold", 6.0)),
        "knoise": dv.noise.KNoiseFilter(size, timeDelta=kw.get("delta", 1000) * us),
    }


def _ours(size: tuple[int, int], **kw: Any) -> dict[str, FastDecayFilter | KNoiseFilter]:
    return {
        "fast_decay": FastDecayFilter(size, kw.get("half_life", 10_000),
                                      subdivision=kw.get("subdivision", 4),
                                      threshold=kw.get("threshold", 6.0)),
        "knoise": KNoiseFilter(size, kw.get("delta", 1000)),
    }


def _dense(n: int, size: tuple[int, int], step: int, seed: int) -> EventArray:
    rng = np.random.default_rng(seed)
    events = np.empty(n, dtype=EVENT_DTYPE)
    events["t"] = T0_US + np.cumsum(rng.integers(0, step, n))
    events["x"] = rng.integers(0, size[0], n)
    events["y"] = rng.integers(0, size[1], n)
    events["p"] = rng.integers(0, 2, n)
    return events


@pytest.mark.parametrize(("size", "n", "step", "kw"), [
    ((6, 5), 6000, 300, {}),
    ((20, 15), 6000, 40, {"half_life": 3000, "subdivision": 3, "threshold": 2.5,
                          "delta": 400}),
    ((346, 260), 20_000, 2, {}),
    ((9, 7), 6000, 900, {"half_life": 50_000, "subdivision": 1, "threshold": 1.2,
                         "delta": 5000}),
])
def test_equal_to_dv_processing_on_random_streams(
    size: tuple[int, int], n: int, step: int, kw: dict[str, Any]
) -> None:
    events = _dense(n, size, step, seed=len(kw) + step)
    theirs = _dv_filters(size, **kw)
    for name, filt in _ours(size, **kw).items():
        # Three batches: the state carries over as in one call.
        ours = np.concatenate([filt.keep_mask(p) for p in np.split(events, [1000, 1001])])
        expected = _dv_mask(theirs[name], events)
        np.testing.assert_array_equal(ours, expected, err_msg=name)
        assert 0 < ours.sum() < events.size, name


def test_knoise_equals_the_event_loop() -> None:
    size = (12, 10)
    events = _dense(3000, size, 200, seed=5)
    np.testing.assert_array_equal(KNoiseFilter(size, 700).keep_mask(events),
                                  loop_knoise(events, size, 700))


def test_fast_decay_threshold_counts_a_cell_waking_up() -> None:
    # A cell's counter after k events close together is about k: with the default
    # threshold 6, the first six are removed and the seventh kept.
    events = np.zeros(8, dtype=EVENT_DTYPE)
    events["t"] = T0_US + np.arange(8)
    events["x"], events["y"] = np.arange(8) % 4, 1  # one 4x4 cell
    assert fast_decay_filter(events, (16, 16))["t"].tolist() == (T0_US + np.arange(6, 8)).tolist()
    assert math.isclose(FastDecayFilter((16, 16)).threshold, 6.0)


def test_equal_to_dv_processing_on_the_real_davis346_recording(shared_dir: Path) -> None:
    events = load_davis346_bag(shared_dir)
    for kw in ({}, {"half_life": 2000, "threshold": 2.0, "delta": 3000}):
        theirs = _dv_filters(DAVIS346_SIZE, **kw)
        for name, filt in _ours(DAVIS346_SIZE, **kw).items():
            ours = filt.keep_mask(events)
            np.testing.assert_array_equal(ours, _dv_mask(theirs[name], events), err_msg=name)
            assert 0 < ours.sum() < events.size


def test_in_the_cleaning_chain() -> None:
    size = (40, 30)
    events = random_events(20_000, seed=3, span_us=200_000, sensor_size=size)
    opts = CleanOptions(hot_pixels=False, bursts=False, fast_decay_us=5000, knoise_us=2000)
    out, result = clean_events(events, size, opts)
    after_fd = fast_decay_filter(events, size, 5000)
    np.testing.assert_array_equal(out, knoise_filter(after_fd, size, 2000))
    assert result.removed["fast_decay"] == events.size - after_fd.size
    assert result.removed["knoise"] == after_fd.size - out.size > 0


@pytest.mark.parametrize(("make", "needle"), [
    (lambda: FastDecayFilter((8, 8), 0), "half_life_us=0 is out of range"),
    (lambda: FastDecayFilter((8, 8), subdivision=0), "subdivision=0 is out of range"),
    (lambda: KNoiseFilter((8, 8), -1), "delta_us=-1 is out of range"),
    (lambda: CleanOptions(knoise_us=0), "knoise_us=0 is out of range"),
])
def test_bad_parameters(make: object, needle: str) -> None:
    with pytest.raises(CleaningError, match=needle):
        make()  # type: ignore[operator]


def test_refuse_events_outside_the_sensor() -> None:
    events = random_events(10, sensor_size=(20, 20))
    for filt in (FastDecayFilter((8, 8)), KNoiseFilter((8, 8))):
        with pytest.raises(CleaningError, match="outside the 8x8 sensor"):
            filt.keep_mask(events)
