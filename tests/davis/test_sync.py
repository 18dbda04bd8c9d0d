"""Two mocked cameras on a sync cable: one clock, a measured offset of 0 µs."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from contextlib import ExitStack

import numpy as np
import pytest

import evpr_dataset.mock  # noqa: F401 - registers mock:// URLs
from evpr_dataset.davis import Davis346, DeviceConfig, open_device
from evpr_dataset.davis.sync import SyncState, check_lock, synchronise
from evpr_dataset.events import EventArray
from evpr_dataset.mock.sync import cable

_NAMES = itertools.count()


def _url(serial: str, sync: str | None) -> str:
    # The same scene and seed: two cameras side by side, watching the same edges.
    url = f"mock://?scene=bars&seed=5&rate=2e5&speed=0&serial={serial}"
    return url + (f"&sync={sync}" if sync else "")


@pytest.fixture
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[Davis346, Davis346, str | None]]:
    name = f"cable{next(_NAMES)}" if request.param else None
    with ExitStack() as stack:
        a = stack.enter_context(open_device(_url("A", name)))
        b = stack.enter_context(open_device(_url("B", name)))
        for cam in (a, b):
            cam.configure(DeviceConfig(aps=False, imu=False))
        yield a, b, name


def _events(cam: Davis346, batches: int = 20) -> EventArray:
    got = [b.events for _ in range(batches) if (b := cam.read(timeout_s=5)) is not None]
    return np.concatenate(got)


@pytest.mark.parametrize("pair", [True], indirect=True)
def test_a_slave_counts_the_masters_clock(pair: tuple[Davis346, Davis346, str | None]) -> None:
    a, b, _name = pair
    assert a.info.is_master and not b.info.is_master  # SYSINFO 2 over the cable
    state = synchronise([b, a])  # the master is found, whatever the order
    assert state.master is a and state.slaves == [b] and state.locked == {"B": True}
    ev_a, ev_b = _events(a), _events(b)
    # On one clock, two cameras watching the same scene see the same events at the same
    # microsecond wherever both recorded.
    lo, hi = max(ev_a["t"][0], ev_b["t"][0]), min(ev_a["t"][-1], ev_b["t"][-1])
    both_a = ev_a[(ev_a["t"] >= lo) & (ev_a["t"] < hi)]
    both_b = ev_b[(ev_b["t"] >= lo) & (ev_b["t"] < hi)]
    assert both_a.size > 20_000
    assert np.array_equal(both_a, both_b)
    check_lock(state)
    assert state.offsets_us == {"B": 0} and state.all_locked
    assert state.to_dict()["offsets_us"] == {"B": 0}


@pytest.mark.parametrize("pair", [False], indirect=True)
def test_without_the_cable_the_clocks_are_not_locked(
        pair: tuple[Davis346, Davis346, str | None]) -> None:
    a, b, _name = pair
    assert a.info.is_master and b.info.is_master  # two masters: nothing connects them
    state = synchronise([a, b], timeout_s=0.3)
    assert state.masters_seen == 2 and state.locked == {"B": False}
    _events(a, 3)
    _events(b, 3)
    check_lock(state, timeout_s=1.0)
    assert state.offsets_us == {"B": None} and not state.all_locked


@pytest.mark.parametrize("pair", [True], indirect=True)
def test_pulling_the_cable_is_detected(pair: tuple[Davis346, Davis346, str | None]) -> None:
    a, b, name = pair
    assert name is not None
    state: SyncState = synchronise([a, b])
    assert state.locked == {"B": True}
    _events(a, 3)
    _events(b, 3)
    cable(name).unplug()  # the slave becomes master on its own clock
    _events(a, 5)
    _events(b, 5)
    check_lock(state, timeout_s=1.0)
    assert state.offsets_us["B"] != 0 and not state.all_locked
