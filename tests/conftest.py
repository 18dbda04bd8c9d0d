"""Shared fixtures: paths to the optional real recordings in ../shared."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.events import EVENT_DTYPE, EventArray

SHARED = Path(__file__).resolve().parents[2] / "shared"
T0_US = 1_700_000_000_000_000


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--device", default=None, metavar="URL",
        help="run the tests marked 'hardware' against this camera (e.g. usb://)",
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--device"):
        return
    skip = pytest.mark.skip(reason="needs a real DAVIS346: run with pytest --device usb://")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _keep_the_allocator(monkeypatch: pytest.MonkeyPatch) -> None:
    """Commands under test tune glibc's allocator (``evpr_dataset.runtime``): not here.

    Without this, the first command a test ran would change malloc's settings for every
    test after it; tests/test_runtime.py checks the tuning itself, in a child process.
    """
    from evpr_dataset import runtime

    monkeypatch.setattr(runtime, "_mallopt", lambda: None)


@pytest.fixture
def shared_dir() -> Path:
    """The ../shared folder of the real recordings; skips the test when it is absent."""
    if not (SHARED / "event_data").is_dir():
        pytest.skip("../shared/event_data is not present (a plain clone has no ../shared)")
    return SHARED


def random_events(
    n: int,
    *,
    seed: int = 0,
    t0_us: int = T0_US,
    span_us: int = 1_000_000,
    sensor_size: tuple[int, int] = (346, 260),
) -> EventArray:
    """Sorted random events over ``span_us`` from ``t0_us``."""
    rng = np.random.default_rng(seed)
    out = np.empty(n, dtype=EVENT_DTYPE)
    out["t"] = np.sort(rng.integers(0, span_us, n)) + t0_us
    out["x"] = rng.integers(0, sensor_size[0], n)
    out["y"] = rng.integers(0, sensor_size[1], n)
    out["p"] = rng.integers(0, 2, n)
    return out
