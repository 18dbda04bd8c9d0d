from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evpr_dataset.events import EVENT_DTYPE, join_events
from evpr_dataset.importers import EventOrderer, ImporterError, parse_sensor_size
from evpr_dataset.importers.common import staged_output


def _events(t: list[int]) -> np.ndarray[Any, Any]:
    ev = np.zeros(len(t), dtype=EVENT_DTYPE)
    ev["t"] = t
    ev["x"] = np.arange(len(t)) % 346  # identifies each event
    return ev


@settings(max_examples=150, deadline=None)
@given(
    base=st.lists(st.integers(0, 10_000), min_size=1, max_size=200),
    jitter=st.lists(st.integers(0, 50), min_size=200, max_size=200),
    cuts=st.lists(st.integers(0, 200), max_size=6),
)
def test_sort_policy_places_late_events_and_keeps_every_event(
    base: list[int], jitter: list[int], cuts: list[int]
) -> None:
    # Times shifted back and arrival order shifted forward by up to 50 µs each: no event
    # arrives more than 100 µs late, the window.
    sorted_t = np.sort(np.array(base, dtype=np.int64)) + 1_000_000
    arrived = sorted_t - np.array(jitter[: sorted_t.size])
    order = np.argsort(sorted_t + np.array(jitter[: sorted_t.size]), kind="stable")
    stream = _events(list(arrived[order]))
    orderer = EventOrderer("sort", window_us=100)
    bounds = sorted({0, stream.size, *(c for c in cuts if c < stream.size)})
    out = [orderer.push(stream[lo:hi]) for lo, hi in itertools.pairwise(bounds)]
    out.append(orderer.flush())
    got = join_events([o for o in out if o.size] or [stream[:0]])
    assert got.size == stream.size == orderer.count
    assert np.all(np.diff(got["t"]) >= 0)
    assert got.tobytes() == stream[np.argsort(stream["t"], kind="stable")].tobytes()
    behind = np.maximum.accumulate(stream["t"]) > stream["t"]
    assert orderer.reordered == int(behind.sum())


def test_error_policy_names_the_event() -> None:
    orderer = EventOrderer("error", source="cam.bag", hint="--unsorted sort")
    assert orderer.push(_events([1, 2, 3])).size == 3
    with pytest.raises(ImporterError, match=r"cam.bag: timestamps go back.*t=2 µs.*t=3 µs"):
        orderer.push(_events([2, 4]), "message 1")
    inside = EventOrderer("error")
    with pytest.raises(ImporterError, match=r"event 2 at t=5 µs follows one at t=9 µs"):
        inside.push(_events([1, 9, 5]))


def test_check_takes_sorted_times_in_place_of_events() -> None:
    orderer = EventOrderer("error", source="cam.bag")
    orderer.check(np.array([1, 2, 3], dtype=np.int64), "message 0")
    assert orderer.count == 3
    with pytest.raises(ImporterError, match=r"cam.bag: timestamps go back.*t=2 µs.*t=3 µs"):
        orderer.check(np.array([2, 4], dtype=np.int64), "message 1")
    with pytest.raises(ImporterError, match="for the 'error' policy; use push"):
        EventOrderer("sort").check(np.array([1], dtype=np.int64))


def test_sort_policy_refuses_an_event_it_can_no_longer_place() -> None:
    orderer = EventOrderer("sort", window_us=10)
    released = orderer.push(_events([0, 100, 200]))
    assert released["t"].tolist() == [0, 100]
    with pytest.raises(ImporterError, match=r"it is 50 µs late.*raise the window above 50"):
        orderer.push(_events([50]))
    with pytest.raises(ImporterError, match="positive"):
        EventOrderer("sort", window_us=0)


def test_staged_output_moves_into_place_only_on_success(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    with staged_output(target, overwrite=False) as path:
        path.write_bytes(b"done")
        assert not target.exists()
    assert target.read_bytes() == b"done"
    with pytest.raises(RuntimeError), staged_output(target, overwrite=True) as path:
        path.write_bytes(b"half")
        raise RuntimeError("boom")
    assert target.read_bytes() == b"done"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]
    with pytest.raises(ImporterError, match="already exists"), staged_output(
            target, overwrite=False):
        pass
    with pytest.raises(ImporterError, match="does not exist"), staged_output(
            tmp_path / "missing" / "x", overwrite=False):
        pass


def test_staged_output_never_replaces_a_folder_with_a_file(tmp_path: Path) -> None:
    folder = tmp_path / "out.mcap"
    folder.mkdir()
    (folder / "kept.txt").write_bytes(b"keep me")
    with pytest.raises(ImporterError, match=r"out\.mcap is a folder; remove it"), \
            staged_output(folder, overwrite=True) as path:
        path.write_bytes(b"a recording")
    assert [p.name for p in folder.iterdir()] == ["kept.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out.mcap"]


@pytest.mark.parametrize(("text", "size"), [("346x260", (346, 260)), ("240,180", (240, 180)),
                                            ("640X480", (640, 480))])
def test_sensor_sizes_parse(text: str, size: tuple[int, int]) -> None:
    assert parse_sensor_size(text) == size


@pytest.mark.parametrize("text", ["346", "axb", "0x10", "40000x2", "1x2x3"])
def test_bad_sensor_sizes_are_refused(text: str) -> None:
    with pytest.raises(ImporterError, match="sensor size"):
        parse_sensor_size(text)
