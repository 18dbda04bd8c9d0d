"""Overlapping windows read together; the high-pass filter sorts their events once.

Each window of a group must be exactly the events it has read alone, and each high-pass
image of a group bit-identical to ``reconstruct`` of that window alone.
"""

from __future__ import annotations

import numpy as np
import pytest

from evpr_dataset.events import EVENT_DTYPE, EventArray
from evpr_dataset.vpr import highpass
from evpr_dataset.vpr.reconstruction import (
    WindowReconstruction,
    make_reconstruction,
    window_images,
)
from evpr_dataset.vpr.window_groups import iter_window_groups
from evpr_dataset.vpr.windows import (
    ArraySource,
    WindowSpec,
    WindowTable,
    align_places,
    build_window_tables,
    iter_windows,
)

Setup = tuple[ArraySource, list[tuple[WindowTable, int, tuple[str, int]]]]

SENSOR = (40, 30)
SPECS = [WindowSpec("count", 0.5), WindowSpec("count", 2.0), WindowSpec("duration", 4.0),
         WindowSpec("duration", 9.0)]


def stream(n: int = 20_000, seed: int = 5) -> EventArray:
    rng = np.random.default_rng(seed)
    ev = np.zeros(n, dtype=EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(0, 8_000, n)) * 10  # runs of equal timestamps
    ev["x"] = rng.integers(0, SENSOR[0], n)  # x = 0 and y = 0: border events
    ev["y"] = rng.integers(0, SENSOR[1], n)
    ev["p"] = rng.integers(0, 2, n)
    return ev


@pytest.fixture(scope="module")
def setup() -> Setup:
    src = ArraySource(stream(), SENSOR)
    tables = build_window_tables(src, SPECS)
    places = np.arange(5_000, 75_000, 10_000, dtype=np.int64)
    targets = [(t, w, (name, w)) for name, t in tables.items()
               for w in sorted(set(align_places(t, places).tolist()))]
    return src, targets


@pytest.mark.parametrize("max_group_events", [1 << 22, 3_000])
def test_each_window_of_a_group_is_its_events_read_alone(setup: Setup, max_group_events: int
                                                        ) -> None:
    src, targets = setup
    seen = {}
    groups = list(iter_window_groups(src, targets, batch_us=3_000,
                                     max_group_events=max_group_events))
    for events, members in groups:
        assert events.size <= max(max_group_events, max(hi - lo for _k, lo, hi in members))
        assert [hi for _k, _lo, hi in members] == sorted(hi for _k, _lo, hi in members)
        for key, lo, hi in members:
            seen[key] = events[lo:hi]
    assert len(groups) < len(targets)  # the windows of a place overlap
    assert sorted(seen) == sorted(key for _t, _w, key in targets)
    for table, w, key in targets:
        [(_w, alone)] = list(iter_windows(src, table, w, w))
        assert seen[key].tobytes() == alone.tobytes(), key


def test_highpass_spans_equal_windows_reconstructed_alone() -> None:
    ev = stream(6_000, seed=9)
    method = make_reconstruction("highpass", sensor_size=SENSOR)
    assert isinstance(method, WindowReconstruction)
    spans = [(0, 6_000), (100, 2_500), (2_000, 6_000), (2_000, 2_000), (5_999, 6_000),
             (3_000, 3_200)]
    got = method.reconstruct_spans(ev, spans)
    for (lo, hi), image in zip(spans, got, strict=True):
        expected = method.reconstruct(np.ascontiguousarray(ev[lo:hi]))
        assert image.dtype == expected.dtype and np.array_equal(image, expected), (lo, hi)


def test_window_images_sort_each_group_of_highpass_windows_once(
        setup: Setup, monkeypatch: pytest.MonkeyPatch) -> None:
    src, targets = setup
    method = make_reconstruction("highpass", sensor_size=SENSOR)
    assert isinstance(method, WindowReconstruction)
    sorts = 0
    real = highpass._stable_argsort

    def counting(idx: np.ndarray) -> np.ndarray:
        nonlocal sorts
        sorts += 1
        return real(idx)

    monkeypatch.setattr(highpass, "_stable_argsort", counting)
    got = dict(window_images(method, src, targets))
    groups = len(list(iter_window_groups(src, targets)))
    assert sorts == groups < len(targets)
    monkeypatch.setattr(highpass, "_stable_argsort", real)
    for table, w, key in targets:
        [(_w, alone)] = list(iter_windows(src, table, w, w))
        assert np.array_equal(got[key], method.reconstruct(alone)), key
