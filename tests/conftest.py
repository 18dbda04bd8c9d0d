"""Shared fixtures: paths to the optional real recordings in ../shared."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from evpr_dataset.events import EVENT_DTYPE, EventArray

SHARED = Path(__file__).resolve().parents[2] / "shared"
T0_US = 1_700_000_000_000_000

# Property tests check what an example computes, never how fast: on a loaded machine
# hypothesis' 200 ms deadline and its too_slow health check fail examples that do nothing
# wrong.  Both are off for every test, over whichever profile is loaded (hypothesis loads
# its "ci" profile, which also turns them off, when CI is set).
settings.register_profile(
    "evpr", settings.get_profile(settings.get_current_profile_name()), deadline=None,
    suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("evpr")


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
