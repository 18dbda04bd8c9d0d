"""The live view in a real headless browser (Debian's Chromium driven by Playwright).

A mocked camera streams in real time into a recording with the view riding along; the
page must update, and keep updating when its tab is closed and another one opened.
Skipped where ``/usr/bin/chromium`` or the ``playwright`` package is missing (CI installs
both, see ``.ci/run``).
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("playwright.sync_api",
                    reason="the playwright package is missing (pip install playwright)")

from playwright.sync_api import BrowserContext, Page, expect

import evpr_dataset.mock  # noqa: F401 - registers mock://
from evpr_dataset.davis import CaptureResult, DeviceConfig, capture, open_device
from evpr_dataset.liveview import LiveView, LiveViewServer
from evpr_dataset.pictures import BACKGROUND_RGB, OFF_RGB, ON_RGB
from evpr_dataset.recording import RecordingReader, RecordingWriter
from tests.annotation.conftest import HANG_GUARD_MS, browser, playwright_driver

__all__ = ["browser", "playwright_driver"]  # the annotation tests' browser fixtures

URL = "mock://?scene=bars&seed=1&rate=1e5"  # the camera in a child process, as a real one is


@dataclass
class Live:
    view: LiveView
    server: LiveViewServer
    out: Path
    result: dict[str, CaptureResult]


@pytest.fixture
def live(tmp_path: Path) -> Iterator[Live]:
    """A real-time mocked capture with a served live view, stopped after the test."""
    out = tmp_path / "live.mcap"
    stop = threading.Event()
    result: dict[str, CaptureResult] = {}
    with open_device(URL, realtime=True) as cam:
        cam.configure(DeviceConfig())
        view = LiveView(cam.info.sensor_size, out)
        with RecordingWriter(out) as rec, LiveViewServer(view) as server:
            server.start()

            def run() -> None:
                result["capture"] = capture(cam, rec, observers=[view],
                                            on_status=view.on_status,
                                            stop_requested=stop.is_set)

            thread = threading.Thread(target=run, daemon=True)
            thread.start()
            try:
                yield Live(view, server, out, result)
            finally:
                stop.set()
                thread.join(timeout=HANG_GUARD_MS / 1000)
    assert not thread.is_alive()
    done = result["capture"]
    # Whether a real-time camera loses transfers depends on how busy the machine is (the
    # cost of the view at camera rate is what benchmarks/record_mock.py --view measures);
    # what must hold everywhere is that the file is complete and every drop is accounted
    # for in its stats.
    assert done.stop_reason == "interrupted"
    with RecordingReader(out) as r:
        assert r.summary().complete and r.summary().events == done.events > 0
        stats = list(r.iter_stats())
    assert sum(st.dropped_words for st in stats) == done.dropped_bytes // 2


def snapshot_of(page: Page) -> int:
    return int(page.evaluate("Number(document.body.dataset.snapshot || 0)"))


def updates(page: Page, live: Live) -> None:
    """The page shows new pictures and figures (each wait only guards against a hang)."""
    page.wait_for_selector("body[data-ready='1']")
    first = snapshot_of(page)
    # Polled from here: the page's policy forbids the string evaluation wait_for_function uses.
    deadline = time.monotonic() + HANG_GUARD_MS / 1000
    while snapshot_of(page) <= first + 3:
        assert time.monotonic() < deadline, "the page stopped updating"
        page.wait_for_timeout(50)
    # The event picture is coloured: the moving bars' ON and OFF pixels are there.
    colours = page.evaluate("""(() => {
        const c = document.getElementById('events');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        const seen = new Set();
        for (let i = 0; i < d.length; i += 4) { seen.add(`${d[i]},${d[i+1]},${d[i+2]}`); }
        return [c.width, c.height, [...seen].sort()];
    })()""")
    assert colours[0:2] == [346, 260]
    assert set(colours[2]) <= {",".join(map(str, c)) for c in (BACKGROUND_RGB, OFF_RGB, ON_RGB)}
    assert len(colours[2]) == 3  # background, and both polarities of the moving edges
    expect(page.locator("#frame")).to_have_attribute("data-index", re.compile(r"\d+"))
    expect(page.locator("#conn")).to_have_text("live")
    expect(page.locator("#rate")).to_contain_text("ev/s")
    expect(page.locator("#file")).to_contain_text(str(live.out))


@pytest.mark.slow  # a real-time capture and a browser: some 20 s on a loaded machine
def test_the_page_updates_and_survives_its_tab_being_closed(
        browser: BrowserContext, live: Live) -> None:
    errors: list[str] = []
    page = browser.new_page()
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(live.server.url)
    updates(page, live)
    expect(page.locator("#gps")).to_have_text("no fix")
    live.view.show_gps({"t": 1, "latitude_deg": -27.4698, "longitude_deg": 153.0251,
                        "altitude_m": 12.0})
    expect(page.locator("#gps")).to_have_text("-27.469800, 153.025100 · 12.0 m")
    page.close()
    again = browser.new_page()
    again.on("pageerror", lambda exc: errors.append(str(exc)))
    again.goto(live.server.url)
    updates(again, live)
    assert errors == []
    wrong: Any = browser.new_page()
    response = wrong.goto(live.server.url.replace("token=", "token=x"))
    assert response is not None and response.status == 403
