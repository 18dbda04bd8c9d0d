"""Fixtures of the workbench tests: a pair of synthetic traverses, a running server, a browser."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from evpr_dataset.annotation import AnnotationServer, Traverse, Workbench
from tests.annotation.scenes import write_traverse

CHROMIUM = Path("/usr/bin/chromium")
STOP_S = (1.5, 3.8)
"""The reference stands still for these seconds after its start."""
REFERENCE_OFFSET_US = 7_000_000
"""The reference starts this long after the query (another clock)."""
HANG_GUARD_MS = 120_000
"""How long the browser tests wait for the page: a guard against a hang, not a speed check."""
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@dataclass
class Pair:
    """Paths of a query/reference pair and their landmark files."""

    query: Path
    reference: Path
    query_landmarks: Path
    reference_landmarks: Path


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A query with frames and events, and a reference with events only and a stop."""
    folder = tmp_path_factory.mktemp("recordings")
    query = write_traverse(folder / "query.mcap", duration_s=4.0, seed=0)
    reference = write_traverse(folder / "reference.mcap", frames=False, duration_s=5.0,
                               stop=STOP_S, speed_px_s=60.0, seed=1,
                               start_offset_us=REFERENCE_OFFSET_US)
    return query, reference


@pytest.fixture
def pair(recordings: tuple[Path, Path], tmp_path: Path) -> Pair:
    """Fresh copies of the recordings in ``tmp_path``, with landmark paths beside them."""
    query = Path(shutil.copy(recordings[0], tmp_path / "query.mcap"))
    reference = Path(shutil.copy(recordings[1], tmp_path / "reference.mcap"))
    return Pair(query, reference, tmp_path / "query.landmarks.csv",
                tmp_path / "reference.landmarks.csv")


@dataclass
class Running:
    """A started server and what it serves."""

    server: AnnotationServer
    bench: Workbench
    pair: Pair

    @property
    def url(self) -> str:
        return self.server.url


@pytest.fixture
def running(pair: Pair) -> Iterator[Running]:
    """A server on 127.0.0.1 serving ``pair``, stopped after the test."""
    with Traverse(pair.query, role="query") as q, Traverse(pair.reference, role="reference") as r:
        bench = Workbench(q, r, pair.query_landmarks, pair.reference_landmarks)
        with AnnotationServer(bench) as server:
            server.start()
            yield Running(server, bench, pair)


@pytest.fixture(scope="module")
def playwright_driver() -> Iterator[Any]:
    """Playwright's driver, for Debian's headless Chromium.

    Skips when ``/usr/bin/chromium`` or the ``playwright`` package is missing, so a plain
    ``pytest`` passes without them; CI installs both.
    """
    if not CHROMIUM.is_file():
        pytest.skip(f"{CHROMIUM} is missing (Debian: apt-get install chromium)")
    try:
        from playwright.sync_api import expect, sync_playwright
    except ImportError:
        pytest.skip("the playwright package is missing (pip install playwright)")
    # expect() polls for what a test waits to see; its 5 s default fails tests on a
    # loaded machine, so it only guards against a hang, as the actions' timeout does.
    expect.set_options(timeout=HANG_GUARD_MS)
    with sync_playwright() as pw:
        yield pw


@pytest.fixture
def browser(playwright_driver: Any) -> Iterator[Any]:
    """A fresh Chromium context (its own new profile folder), closed after the test."""
    profile = tempfile.mkdtemp(prefix="evpr-chromium-")
    ctx = playwright_driver.chromium.launch_persistent_context(
        profile, executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS,
        viewport={"width": 1400, "height": 900},
    )
    # Only a hang guard: on a loaded machine a page can take many seconds to get ready.
    ctx.set_default_timeout(HANG_GUARD_MS)
    try:
        yield ctx
    finally:
        ctx.close()
        shutil.rmtree(profile, ignore_errors=True)
