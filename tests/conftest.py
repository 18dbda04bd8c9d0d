"""Shared fixtures: paths to the optional real recordings in ../shared."""

from __future__ import annotations

import ctypes
import importlib
import platform
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import cast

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


@pytest.fixture(autouse=True, scope="session")
def _keep_the_allocators_defaults() -> Iterator[None]:
    """Commands run in this process leave glibc's allocator as it was.

    The command keeps freed memory for reuse (``tune_for_streaming``: blocks up to 32 MB
    from the heaps, 256 MB of free space kept), right for one streaming command and wrong
    for a test process that runs hundreds of them: every test's peak stays resident, and
    the suite's memory climbs past a gigabyte.  tests/test_runtime.py checks the tuning.
    """
    # (by import_module: the package's ``main`` names the entry point, not the module)
    main_module = importlib.import_module("evpr_dataset.cli.main")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(main_module, "tune_for_streaming", lambda: False)
        yield


def _glibc_malloc_trim() -> Callable[[int], int] | None:
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    trim = ctypes.CDLL(None).malloc_trim
    trim.argtypes, trim.restype = (ctypes.c_size_t,), ctypes.c_int
    return cast(Callable[[int], int], trim)


_MALLOC_TRIM = _glibc_malloc_trim()


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item: pytest.Item) -> None:
    """Give what the test freed back to the system (glibc).

    The whole suite runs in one process.  glibc keeps freed memory inside the process:
    in the arenas of the many threads the driver, the writer and the pipelines start,
    and below the top of each heap.  Left there, every test's peak stays resident and
    the suite's RSS climbs towards its total; trimmed, it stays near what is live.
    """
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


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
