"""Marking a whole pair of (short) drives through the keyboard only, in Chromium.

The keyboard annotator of ``benchmarks/annotate.py`` (:mod:`benchmarks.annotate_browser`)
marks five landmarks whose true times are known in two drives of one street: the query at
60 px/s, the reference at 45 px/s with a 2 s stop, each with APS frames.  The guide's
order (first, last, then front to back) and G (the match or the prediction) bring the
reference to within a few frames of each landmark.  Skipped where Chromium or Playwright
is missing (see ``conftest.py``).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("playwright.sync_api",
                    reason="the playwright package is missing (pip install playwright)")

from playwright.sync_api import BrowserContext, Page, expect

from benchmarks.annotate_browser import KeyboardAnnotator, Side, guide_order
from evpr_dataset.annotation import AnnotationServer, Traverse, Workbench
from evpr_dataset.groundtruth import check_files, read_landmarks
from tests.annotation.conftest import HANG_GUARD_MS
from tests.annotation.scenes import write_traverse

Q_SPEED, R_SPEED = 60.0, 45.0
R_STOP = (3.0, 5.0)
R_OFFSET_US = 30_000_000
PLACES_PX = (60.0, 180.0, 300.0, 420.0, 600.0)


def _query_s(px: float) -> float:
    return px / Q_SPEED


def _reference_s(px: float) -> float:
    t = px / R_SPEED
    return t if t < R_STOP[0] else t + (R_STOP[1] - R_STOP[0])


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("drives")
    q = write_traverse(folder / "q.mcap", duration_s=11.0, speed_px_s=Q_SPEED, rate_hz=20_000,
                       seed=4)
    r = write_traverse(folder / "r.mcap", duration_s=16.0, speed_px_s=R_SPEED, stop=R_STOP,
                       rate_hz=20_000, seed=5, start_offset_us=R_OFFSET_US)
    return q, r


@pytest.fixture
def served(drives: tuple[Path, Path], tmp_path: Path) -> Iterator[tuple[Workbench, str]]:
    with Traverse(drives[0], role="query") as q, Traverse(drives[1], role="reference") as r:
        bench = Workbench(q, r, tmp_path / "q.landmarks.csv", tmp_path / "r.landmarks.csv")
        with AnnotationServer(bench) as server:
            server.start()
            yield bench, server.url


def side(t: Traverse, step_us: int = 50_000) -> Side:
    return Side(t.start_us, t.end_us, np.asarray(t.frame_times), step_us)


def open_page(browser: BrowserContext, url: str) -> Page:
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(url)
    page.wait_for_selector("body[data-ready='1']")
    assert errors == []
    return page


def test_five_landmarks_marked_by_keyboard_in_two_drives(
    browser: BrowserContext, served: tuple[Workbench, str]
) -> None:
    bench, url = served
    page = open_page(browser, url)
    q, r = bench.traverse("query"), bench.traverse("reference")
    truth = [(f"P{i}", q.start_us + round(_query_s(px) * 1e6),
              r.start_us + round(_reference_s(px) * 1e6)) for i, px in enumerate(PLACES_PX)]
    bot = KeyboardAnnotator(page, side(q), side(r), wait_ms=HANG_GUARD_MS)
    order = guide_order(truth)
    for name, q_t, r_t in order:
        bot.pair(name, q_t, r_t)

    ids = [bot.ids[name] for name, _q, _r in order]
    assert ids == [f"L{i + 1:03d}" for i in range(len(order))]  # numbered as marked
    pairs = list(zip(ids, order, strict=True))
    want_q = {lid: bot.side["query"].target(qt) for lid, (_n, qt, _r) in pairs}
    want_r = {lid: bot.side["reference"].target(rt) for lid, (_n, _q, rt) in pairs}
    got_q = {lm.id: lm.t_us for lm in read_landmarks(bench.landmarks_path("query")).landmarks}
    got_r = {lm.id: lm.t_us for lm in read_landmarks(bench.landmarks_path("reference")).landmarks}
    assert got_q == want_q
    assert got_r == want_r
    result = check_files([bench.landmarks_path("query"), bench.landmarks_path("reference")])
    assert [p for p in result.problems if p.severity == "error"] == []
    # Between the first and the last pair G lands within a few frames of each landmark
    # (interpolated in moving time, the reference's stop left out).
    assert all(n <= 3 for n in bot.tally.reference_steps[2:]), bot.tally.reference_steps
    expect(page.locator("#counts")).to_have_text("5 · 5 paired")


def test_past_the_last_pair_g_goes_to_the_prediction_and_says_so(
    browser: BrowserContext, served: tuple[Workbench, str]
) -> None:
    bench, url = served
    q, r = bench.traverse("query"), bench.traverse("reference")
    q0, r0 = int(q.frame_times[20]), int(r.frame_times[26])
    bench.update(0, {"query": [{"id": "A", "t_us": q0}], "reference": [{"id": "A", "t_us": r0}]})
    page = open_page(browser, url)
    page.keyboard.press("]")  # to A
    expect(page.locator("#viewer-query")).to_have_attribute("data-t-us", str(q0))
    for _ in range(3):
        page.keyboard.press("Shift+ArrowRight")  # 30 frames past A in the query
    text = page.locator("#preview-text")
    expect(text).to_contain_text("± ")
    expect(text).to_contain_text("extrapolated from A")
    page.keyboard.press("g")
    expect(page.locator("body")).to_have_attribute("data-active", "reference")
    predicted = int(page.locator("#preview-text").get_attribute("data-predicted") or 0)
    shown = side(r).target(predicted)  # G goes to the frame nearest the prediction
    expect(page.locator("#viewer-reference")).to_have_attribute("data-t-us", str(shown))
    # One pair: the same speed is assumed, 1.5 s on from A.
    assert abs(predicted - (r0 + 1_500_000)) <= 50_000


@pytest.mark.slow
def test_marked_while_playing_then_paired_with_enter(
    browser: BrowserContext, served: tuple[Workbench, str]
) -> None:
    """M as the playing query passes each landmark, then Enter goes from one to the next."""
    bench, url = served
    page = open_page(browser, url)
    q, r = bench.traverse("query"), bench.traverse("reference")
    truth = [(f"P{i}", q.start_us + round(_query_s(px) * 1e6),
              r.start_us + round(_reference_s(px) * 1e6)) for i, px in enumerate(PLACES_PX)]
    bot = KeyboardAnnotator(page, side(q), side(r), wait_ms=HANG_GUARD_MS)
    marked = bot.mark_query_by_playing(truth, 1)
    for name, q_t, r_t in guide_order(truth):
        bot.pair(name, q_t, r_t, marked=marked)
    got_q = {lm.id: lm.t_us for lm in read_landmarks(bench.landmarks_path("query")).landmarks}
    got_r = {lm.id: lm.t_us for lm in read_landmarks(bench.landmarks_path("reference")).landmarks}
    assert got_q == {bot.ids[name]: marked[name] for name, _q, _r in truth}
    assert got_r == {bot.ids[name]: bot.side["reference"].target(rt) for name, _q, rt in truth}
    # From a paired landmark Enter went on to the next one to pair, and to its match.
    assert bot.tally.keys.get("Enter", 0) >= 2 and "g" not in bot.tally.keys
    expect(page.locator("#counts")).to_have_text("5 · 5 paired")
