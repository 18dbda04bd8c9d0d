"""The keys that save presses per landmark, in Chromium: ↑ ↓ (5 frames), 1-9 (the
thumbnails of the strip), Enter (M then G in one, and on to the next unpaired landmark),
and the keyboard annotator's model of where every key goes.  Skipped where Chromium or
Playwright is missing (see ``conftest.py``).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("playwright.sync_api",
                    reason="the playwright package is missing (pip install playwright)")

from playwright.sync_api import BrowserContext, expect

from benchmarks.annotate_browser import KeyboardAnnotator, Side
from evpr_dataset.annotation.traverse import DEFAULT_STEP_US
from evpr_dataset.groundtruth import read_landmarks
from tests.annotation.conftest import HANG_GUARD_MS, REFERENCE_OFFSET_US, Running
from tests.annotation.test_browser import open_page, rows, saved
from tests.conftest import T0_US

R0_US = T0_US + REFERENCE_OFFSET_US
TWO_PAIRS = {
    "query": [{"id": "L001", "t_us": T0_US + 500_000}, {"id": "L002", "t_us": T0_US + 3_500_000}],
    "reference": [{"id": "L001", "t_us": R0_US + 300_000},
                  {"id": "L002", "t_us": R0_US + 4_800_000}],
}

THREE_PAIRS = {  # J's spacing: 1 s in both (the longest gap left out)
    "query": [*TWO_PAIRS["query"][:1], {"id": "L003", "t_us": T0_US + 1_500_000},
              *TWO_PAIRS["query"][1:]],
    "reference": [*TWO_PAIRS["reference"][:1], {"id": "L003", "t_us": R0_US + 1_300_000},
                  *TWO_PAIRS["reference"][1:]],
}
KEYS = ("End", "PageUp", "1", "9", "ArrowUp", "ArrowDown", "Home", "ArrowDown", "ArrowUp",
        "Shift+ArrowRight", "5", "Control+ArrowLeft", "]", "]", "[", "ArrowRight", "2", "8",
        "j", "Shift+J", "j")


def test_every_moving_key_goes_where_the_keyboard_annotator_expects(
        browser: BrowserContext, running: Running) -> None:
    """The benchmark's count is only right if its model of each key is the page's."""
    running.bench.update(0, THREE_PAIRS)
    page = open_page(browser, running)
    saved(page, 1)
    help_text = page.locator("#help").inner_text()
    assert "↑ ↓ 5" in help_text and "to that thumbnail of the strip" in help_text
    assert "M then G in one" in help_text and "spacing" in help_text
    q, r = running.bench.traverse("query"), running.bench.traverse("reference")
    step_us = DEFAULT_STEP_US  # what the page steps without frames (the server's default)
    sides = [Side(t.start_us, t.end_us, np.asarray(t.frame_times), step_us) for t in (q, r)]
    bot = KeyboardAnnotator(page, *sides, wait_ms=HANG_GUARD_MS)
    assert bot.side["query"].thumbs.size == 4  # one a second over the 4 s query
    for role in ("query", "reference"):  # with frames, and without (events only)
        seen = set()
        for key in KEYS:
            now = bot.now(role)  # a key with nowhere to go (a 9th thumbnail) stays
            want = dict(bot.side[role].moves(now, bot.marks(role))).get(key, now)
            page.keyboard.press(key)
            bot.wait_time(role, want)
            seen.add(want)
        assert len(seen) >= 7  # the keys went to many places, not one
        page.keyboard.press("Tab")
    frames = q.frame_times
    page.keyboard.press("Home")
    page.keyboard.press("3")  # the third thumbnail: 2 s in, as a click on it
    bot.wait_time("query", int(frames[40]))
    page.keyboard.press("ArrowUp")
    bot.wait_time("query", int(frames[45]))
    page.keyboard.press("j")  # on by the 1 s spacing of the query's landmarks
    bot.wait_time("query", int(frames[65]))


def test_enter_marks_goes_to_the_match_pairs_and_goes_on(
        browser: BrowserContext, running: Running) -> None:
    running.bench.update(0, TWO_PAIRS)
    page = open_page(browser, running)
    saved(page, 1)
    page.keyboard.press("]")  # to L001
    for _ in range(2):
        page.keyboard.press("Shift+ArrowRight")
    here = page.locator("#viewer-query").get_attribute("data-t-us")
    box = page.locator("#preview")
    expect(box).to_have_attribute("data-query-t-us", str(here))
    go = box.get_attribute("data-go-t-us")
    page.keyboard.press("Enter")  # M and G in one
    saved(page, 2)
    expect(page.locator("body")).to_have_attribute("data-active", "reference")
    expect(page.locator("#viewer-reference")).to_have_attribute("data-t-us", str(go))
    expect(page.locator("#pairing")).to_have_attribute("data-id", "L003")
    q = {lm.id: lm.t_us for lm in read_landmarks(running.pair.query_landmarks).landmarks}
    assert q["L003"] == int(str(here))
    page.keyboard.press("ArrowRight")
    there = page.locator("#viewer-reference").get_attribute("data-t-us")
    page.keyboard.press("Enter")  # in the reference: M, which pairs and comes back
    saved(page, 3)
    expect(page.locator("body")).to_have_attribute("data-active", "query")
    r = {lm.id: lm.t_us for lm in read_landmarks(running.pair.reference_landmarks).landmarks}
    assert r["L003"] == int(str(there))
    expect(page.locator("#counts")).to_have_text("3 · 3 paired")
    page.keyboard.press("Enter")  # on a paired landmark, nothing left unpaired
    expect(page.locator("#banner")).to_contain_text("Every landmark of the query is paired")
    expect(page.locator("body")).to_have_attribute("data-active", "query")
    # A landmark marked in the query only (as while playing): Enter from a paired one
    # goes to it, and on to its match.
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("m")
    saved(page, 4)
    unpaired = page.locator("#viewer-query").get_attribute("data-t-us")
    page.keyboard.press("[")  # back to L003, paired
    expect(page.locator("#viewer-query")).to_have_attribute("data-t-us", str(here))
    page.keyboard.press("Enter")
    expect(page.locator("#viewer-query")).to_have_attribute("data-t-us", str(unpaired))
    expect(page.locator("body")).to_have_attribute("data-active", "reference")
    expect(page.locator("#pairing")).to_have_attribute("data-id", "L004")
    page.keyboard.press("Enter")
    saved(page, 5)
    expect(rows(page)).to_have_count(4)
    expect(page.locator("#counts")).to_have_text("4 · 4 paired")
