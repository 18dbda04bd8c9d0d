"""The compiled filter kernels against the numpy reference, on random and real events."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.cleaning import BackgroundActivityFilter, RefractoryFilter
from evpr_dataset.events import EventArray
from tests.cleaning.test_real_data import DAVIS346_SIZE, ECD_SIZE, load_davis346_bag, load_ecd
from tests.conftest import random_events


def _both(make: object, events: EventArray, cuts: tuple[int, ...] = ()) -> None:
    """The two engines, fed the same batches, keep the same events and end in one state."""
    masks = []
    filters = []
    for engine in ("compiled", "numpy"):
        filt = make(engine)  # type: ignore[operator]
        parts = np.split(events, list(cuts))
        masks.append(np.concatenate([filt.keep_mask(p) for p in parts]))
        filters.append(filt)
    np.testing.assert_array_equal(masks[0], masks[1])
    np.testing.assert_array_equal(filters[0].time_surface(), filters[1].time_surface())
    assert 0 < masks[0].sum() < events.size


@pytest.mark.parametrize("seed", [0, 1])
def test_engines_agree_on_random_davis346_streams(seed: int) -> None:
    size = (346, 260)
    events = random_events(40_000, seed=seed, span_us=30_000, sensor_size=size)
    cuts = (7_000, 7_001, 25_000)
    _both(lambda e: BackgroundActivityFilter(size, 2000, engine=e), events, cuts)
    for refresh in ("all", "kept"):
        _both(lambda e, r=refresh: RefractoryFilter(size, 1500, refresh=r, engine=e),
              events, cuts)


@pytest.fixture(params=["davis346", "ecd"])
def real(request: pytest.FixtureRequest, shared_dir: Path) -> tuple[EventArray, tuple[int, int]]:
    if request.param == "davis346":
        return load_davis346_bag(shared_dir), DAVIS346_SIZE
    return load_ecd(shared_dir), ECD_SIZE


def test_engines_agree_on_real_recordings(real: tuple[EventArray, tuple[int, int]]) -> None:
    events, size = real
    cuts = (events.size // 3, 2 * events.size // 3)
    for duration in (1000, 10_000):
        _both(lambda e, d=duration: BackgroundActivityFilter(size, d, engine=e), events, cuts)
    for refresh in ("all", "kept"):
        _both(lambda e, r=refresh: RefractoryFilter(size, 1000, refresh=r, engine=e),
              events, cuts)


def test_importing_the_package_loads_no_compiler() -> None:
    # numba (and its compile cost) is paid by the first filter call, not by an import.
    code = ("import sys, evpr_dataset.cleaning, evpr_dataset.cli.clean; "
            "sys.exit('numba' in sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True,
                   cwd=Path(__file__).resolve().parents[2])


def _ba_then_drop(events: EventArray, size: tuple[int, int], cuts: tuple[int, ...],
                  fused: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                        np.ndarray]:
    """Run the filter batch by batch: one fused pass, or the mask and then the drop."""
    from evpr_dataset.cleaning import _kernels
    from evpr_dataset.cleaning.filters import event_words

    width, height = size
    filt = BackgroundActivityFilter(size, 2000)
    counts = np.full(2 * width * height, 1000, dtype=np.int64)
    timeline = np.zeros(64, dtype=np.int64)
    origin, bin_us = int(events["t"][0]), 1000
    kept_t, kept_data = [], []
    for part in np.split(events, list(cuts)):
        t, data = event_words(part)
        t_out, data_out = np.empty_like(t), np.empty_like(data)
        if fused:
            n = filt.drop_checked(t, data, counts, timeline, origin, bin_us, t_out, data_out)
        else:
            keep = filt.keep_mask_checked(t, data)
            n = _kernels.drop_rejected(t, data, keep, counts, timeline, origin, bin_us,
                                       width, width * height, t_out, data_out)
        assert n is not None
        kept_t.append(t_out[:n])
        kept_data.append(data_out[:n])
    return (np.concatenate(kept_t), np.concatenate(kept_data), counts, timeline,
            filt.time_surface())


@pytest.mark.parametrize("seed", [0, 1])
def test_fused_background_activity_drop_equals_mask_then_drop(seed: int) -> None:
    """One pass that decides and drops: the same events, counts, timeline and state."""
    size = (346, 260)
    events = random_events(40_000, seed=seed, span_us=30_000, sensor_size=size)
    cuts = (7_000, 7_001, 25_000)
    fused = _ba_then_drop(events, size, cuts, fused=True)
    apart = _ba_then_drop(events, size, cuts, fused=False)
    for a, b in zip(fused, apart, strict=True):
        np.testing.assert_array_equal(a, b)
    assert 0 < fused[0].size < events.size and fused[3].sum() == events.size - fused[0].size


def test_fused_drop_is_refused_by_the_numpy_engine() -> None:
    filt = BackgroundActivityFilter((8, 8), 2000, engine="numpy")
    t, data = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.uint32)
    assert filt.drop_checked(t, data, t, t, 0, 1, t, data) is None


def test_fused_drop_refuses_counts_of_another_sensor() -> None:
    # The kernel indexes the count images without checks: a wrong size is refused first.
    filt = BackgroundActivityFilter((8, 8), 2000)
    t, data = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.uint32)
    small = np.zeros(2 * 8 * 7, dtype=np.int64)
    with pytest.raises(ValueError, match="not the sensor's"):
        filt.drop_checked(t, data, small, t, 0, 1, t, data)
    with pytest.raises(ValueError, match="not the sensor's"):
        filt.drop_checked(t, data, np.zeros(128, dtype=np.int64), t, 0, 1, t, data, small)


def _ba_drop_reference(events: EventArray, size: tuple[int, int], cuts: tuple[int, ...],
                       bin_us: int) -> tuple[np.ndarray, ...]:
    """What the fused kernel must give, from the numpy engine's mask and numpy accounting."""
    from evpr_dataset.cleaning.filters import event_words
    from evpr_dataset.cleaning.hotpixels import plane_index_of_words

    width, height = size
    filt = BackgroundActivityFilter(size, 2000, engine="numpy")
    keep = np.concatenate([filt.keep_mask(p) for p in np.split(events, list(cuts))])
    t, data = event_words(events)
    origin = int(t[0])
    cells = 2 * width * height
    counts = np.full(cells, 1000, dtype=np.int64)
    counts -= np.bincount(plane_index_of_words(data[~keep], size), minlength=cells)
    timeline = np.bincount((t[~keep] - origin) // bin_us,
                           minlength=(int(t[-1]) - origin) // bin_us + 1)
    before = np.bincount(plane_index_of_words(data, size), minlength=cells)
    return t[keep], data[keep], counts, timeline, before, filt.time_surface()


def _ba_drop_fused(events: EventArray, size: tuple[int, int], cuts: tuple[int, ...],
                   bin_us: int) -> tuple[np.ndarray, ...]:
    """The fused kernel, batch by batch, counting every event into ``before`` too."""
    from evpr_dataset.cleaning.filters import event_words

    width, height = size
    filt = BackgroundActivityFilter(size, 2000)
    counts = np.full(2 * width * height, 1000, dtype=np.int64)
    before = np.zeros(2 * width * height, dtype=np.int64)
    origin = int(events["t"][0])
    timeline = np.zeros((int(events["t"][-1]) - origin) // bin_us + 1, dtype=np.int64)
    kept_t, kept_data = [], []
    for part in np.split(events, list(cuts)):
        t, data = event_words(part)
        t_out, data_out = np.empty_like(t), np.empty_like(data)
        n = filt.drop_checked(t, data, counts, timeline, origin, bin_us, t_out, data_out,
                              before)
        assert n is not None
        kept_t.append(t_out[:n])
        kept_data.append(data_out[:n])
    return (np.concatenate(kept_t), np.concatenate(kept_data), counts, timeline, before,
            filt.time_surface())


@pytest.mark.parametrize("bin_us", [1, 7, 1000, 10**9])
def test_fused_drop_equals_the_numpy_reference_on_random_events(bin_us: int) -> None:
    """The branch-free fused kernel: the same events, counts, timeline, tally and state.

    Bins of 1 µs and 7 µs change with nearly every event (the kernel follows its bin
    instead of dividing each time); one bin of 10^9 µs holds them all.
    """
    size = (346, 260)
    events = random_events(40_000, seed=3, span_us=30_000, sensor_size=size)
    cuts = (1, 7_000, 7_001, 25_000)
    fused = _ba_drop_fused(events, size, cuts, bin_us)
    ref = _ba_drop_reference(events, size, cuts, bin_us)
    for a, b in zip(fused, ref, strict=True):
        np.testing.assert_array_equal(a, b)
    assert 0 < fused[0].size < events.size


def test_fused_drop_equals_the_numpy_reference_with_batches_larger_than_the_sensor() -> None:
    # Batches of at least an eighth as many events as count cells take the kernel's other
    # way of adding its scratch to the counts (cell by cell rather than event by event).
    size = (16, 12)
    events = random_events(20_000, seed=8, span_us=200_000, sensor_size=size)
    cuts = (20, 9_000, 9_300)  # 20 events: event by event; the others cell by cell
    fused = _ba_drop_fused(events, size, cuts, 1000)
    ref = _ba_drop_reference(events, size, cuts, 1000)
    for a, b in zip(fused, ref, strict=True):
        np.testing.assert_array_equal(a, b)
    assert 0 < fused[0].size < events.size


def test_fused_drop_equals_the_numpy_reference_on_real_recordings(
        real: tuple[EventArray, tuple[int, int]]) -> None:
    events, size = real
    cuts = (events.size // 3, 2 * events.size // 3)
    for bin_us in (3, 500_000):
        fused = _ba_drop_fused(events, size, cuts, bin_us)
        ref = _ba_drop_reference(events, size, cuts, bin_us)
        for a, b in zip(fused, ref, strict=True):
            np.testing.assert_array_equal(a, b)
