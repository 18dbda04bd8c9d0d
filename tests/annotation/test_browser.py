"""End to end in a real headless browser: Debian's Chromium driven by Playwright.

Skipped, with the reason, where ``/usr/bin/chromium`` or the ``playwright`` package is
missing; CI installs both (see ``.ci/run``).
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pytest

pytest.importorskip("playwright.sync_api",
                    reason="the playwright package is missing (pip install playwright)")

from playwright.sync_api import BrowserContext, Page, expect

from evpr_dataset.annotation.match import preview
from evpr_dataset.groundtruth import check_files, read_landmarks
from tests.annotation.conftest import REFERENCE_OFFSET_US, Running
from tests.conftest import T0_US

STEP_US = 50_000  # ServerOptions' default arrow-key step without frames


def open_page(browser: BrowserContext, running: Running) -> Page:
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(running.url)
    page.wait_for_selector("body[data-ready='1']")
    page.evaluate("1")  # let the first images be requested
    assert errors == []
    return page


def saved(page: Page, revision: int) -> None:
    expect(page.locator("#save-status")).to_have_text(f"saved · revision {revision}")


def shows(page: Page, role: str, t_us: int) -> None:
    expect(page.locator(f"#viewer-{role} .frame img")).to_have_attribute("data-t-us", str(t_us))


def frame_at(running: Running, t_us: int) -> int:
    frames = running.bench.traverse("query").frame_times
    return int(frames[max(int(np.searchsorted(frames, t_us, side="right")) - 1, 0)])


def rows(page: Page) -> Any:
    """The landmark rows (an error shown under a row is a row of its own, without an id)."""
    return page.locator("#landmark-rows tr[data-id]")


def row_of(page: Page, lid: str) -> Any:
    return page.locator(f"#landmark-rows tr[data-id='{lid}']")


def one_second(page: Page) -> None:
    """Shift+→ steps 10 frames (10 steps without frames): twice is 1 s in these drives."""
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("Shift+ArrowRight")


def reload(page: Page) -> None:
    page.reload()
    page.wait_for_selector("body[data-ready='1']")


def test_open_step_mark_both_reload_and_find_them_saved(
    browser: BrowserContext, running: Running
) -> None:
    page = open_page(browser, running)
    frames = running.bench.traverse("query").frame_times
    ref = running.bench.traverse("reference")
    saved(page, 0)
    shows(page, "query", int(frames[0]))
    expect(page.locator("#viewer-query")).to_have_class("viewer active")

    for _ in range(5):
        page.keyboard.press("ArrowRight")
    shows(page, "query", int(frames[5]))
    expect(page.locator("#viewer-query .status .detail")).to_have_text("frame 6 / 80")
    page.keyboard.press("m")
    expect(rows(page)).to_have_count(1)
    expect(rows(page).first).to_have_class("pending selected")
    saved(page, 1)

    page.keyboard.press("Tab")
    expect(page.locator("#viewer-reference")).to_have_class("viewer active")
    for _ in range(4):
        page.keyboard.press("ArrowRight")
    shows(page, "reference", ref.start_us + 4 * STEP_US)
    expect(page.locator("#viewer-reference .frame img")).to_have_attribute("data-source", "events")
    expect(page.locator("#viewer-reference .status .detail")).to_contain_text("events in 30 ms")
    page.keyboard.press("m")  # pairs with the query's L001
    expect(rows(page)).to_have_count(1)
    expect(rows(page).first).to_have_class("paired selected")
    saved(page, 2)

    one_second(page)
    shows(page, "reference", ref.start_us + 4 * STEP_US + 1_000_000)
    page.keyboard.press("Tab")
    one_second(page)
    one_second(page)
    q2 = frame_at(running, int(frames[5]) + 2_000_000)
    shows(page, "query", q2)
    page.keyboard.press("p")  # one landmark in both traverses, here
    expect(rows(page)).to_have_count(2)
    saved(page, 3)

    label = page.locator("input[data-label-for='L001']")
    label.click()
    label.type("stop sign")
    label.press("Enter")
    saved(page, 4)

    q = read_landmarks(running.pair.query_landmarks)
    r = read_landmarks(running.pair.reference_landmarks)
    assert [(lm.id, lm.t_us, lm.label) for lm in q.landmarks] == [
        ("L001", int(frames[5]), "stop sign"), ("L002", q2, "")]
    assert [(lm.id, lm.t_us, lm.label) for lm in r.landmarks] == [
        ("L001", ref.start_us + 4 * STEP_US, "stop sign"),
        ("L002", ref.start_us + 4 * STEP_US + 1_000_000, "")]

    page.reload()
    page.wait_for_selector("body[data-ready='1']")
    saved(page, 4)
    expect(rows(page)).to_have_count(2)
    expect(rows(page).nth(0)).to_contain_text("L001")
    expect(rows(page).nth(0)).to_contain_text(f"{(frames[5] - frames[0]) / 1e6:.3f} s")
    expect(rows(page).nth(1)).to_contain_text("L002")
    expect(page.locator("input[data-label-for='L001']")).to_have_value("stop sign")
    # The position is kept too: the query is where it was marked last.
    shows(page, "query", q2)


def test_undo_takes_back_the_last_change(browser: BrowserContext, running: Running) -> None:
    page = open_page(browser, running)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("m")
    saved(page, 1)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("m")
    saved(page, 2)
    assert len(read_landmarks(running.pair.query_landmarks).landmarks) == 2
    page.keyboard.press("z")
    saved(page, 3)
    expect(rows(page)).to_have_count(1)
    page.keyboard.press("Control+z")
    saved(page, 4)
    expect(rows(page)).to_have_count(0)
    assert read_landmarks(running.pair.query_landmarks).landmarks == ()


def test_an_invalid_change_is_refused_and_shown(browser: BrowserContext, running: Running) -> None:
    page = open_page(browser, running)
    page.keyboard.press("m")
    saved(page, 1)
    before = running.pair.query_landmarks.read_bytes()
    page.keyboard.press("m")  # a second landmark on the same frame: not after the first
    # Said in the annotator's words; the format's own message stays in the tooltip.
    expect(page.locator("#banner")).to_contain_text("a landmark (L001) is already on this frame")
    expect(page.locator("#banner")).to_have_attribute(
        "title", re.compile("not after the previous landmark"))
    expect(page.locator("#save-status")).to_have_attribute("data-state", "error")
    expect(rows(page)).to_have_count(1)
    assert running.pair.query_landmarks.read_bytes() == before


def test_two_tabs_writing_get_a_conflict_not_a_silent_loss(
    browser: BrowserContext, running: Running
) -> None:
    first = open_page(browser, running)
    second = open_page(browser, running)
    saved(second, 0)
    first.keyboard.press("ArrowRight")
    first.keyboard.press("m")
    saved(first, 1)
    saved(second, 0)  # the second tab has not seen it yet
    second.keyboard.press("ArrowRight")
    second.keyboard.press("ArrowRight")
    second.keyboard.press("m")
    expect(second.locator("#banner")).to_contain_text("changed in another tab")
    expect(second.locator("#save-status")).to_have_attribute("data-state", "conflict")
    # It now shows the first tab's landmark, and the file still holds it.
    expect(rows(second)).to_have_count(1)
    frames = running.bench.traverse("query").frame_times
    expect(rows(second).first).to_contain_text(f"{(frames[1] - frames[0]) / 1e6:.3f} s")
    q = read_landmarks(running.pair.query_landmarks)
    assert [(lm.id, lm.t_us) for lm in q.landmarks] == [("L001", int(frames[1]))]
    # Marking again now works, on top of the first tab's work.
    second.keyboard.press("m")
    saved(second, 2)
    q = read_landmarks(running.pair.query_landmarks)
    assert [lm.t_us for lm in q.landmarks] == [int(frames[1]), int(frames[2])]


def test_timeline_preview_go_and_sync(browser: BrowserContext, running: Running) -> None:
    r0 = T0_US + REFERENCE_OFFSET_US
    running.bench.update(0, {
        "query": [{"id": "L001", "t_us": T0_US + 500_000, "label": "gate"},
                  {"id": "L002", "t_us": T0_US + 3_500_000, "label": "lamp"}],
        "reference": [{"id": "L001", "t_us": r0 + 300_000, "label": "gate"},
                      {"id": "L002", "t_us": r0 + 4_800_000, "label": "lamp"}],
    })
    page = open_page(browser, running)
    saved(page, 1)
    expect(rows(page)).to_have_count(2)
    expect(page.locator("#preview-text")).to_contain_text("paired landmark")  # before L001

    box = page.locator("#viewer-query canvas.timeline").bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] / 2)
    q_info = running.bench.traverse("query")
    t_click = q_info.start_us + (q_info.end_us - q_info.start_us) * 0.5
    frames = q_info.frame_times
    near = int(frames[np.argmin(np.abs(frames - t_click))])
    image = page.locator("#viewer-query .frame img")
    expect(image).not_to_have_attribute("data-t-us", str(int(frames[0])))
    shown = int(page.locator("#viewer-query .frame img").get_attribute("data-t-us") or 0)
    # The click lands on the frame under the mouse (within a frame of the timeline's middle).
    assert abs(shown - near) <= 50_000
    shows(page, "query", shown)
    match = preview(running.bench, shown)
    assert match["reference_t_us"] is not None
    expect(page.locator("#preview-text")).to_contain_text("between L001 and L002")
    expect(page.locator("#preview-img")).to_have_attribute("data-t-us",
                                                           str(match["reference_t_us"]))
    page.keyboard.press("g")
    shows(page, "reference", match["reference_t_us"])
    # G makes the reference the active traverse (M there would pair and come back).
    expect(page.locator("#viewer-reference")).to_have_class("viewer active")
    page.keyboard.press("Tab")

    page.keyboard.press("s")
    expect(page.locator("#sync")).to_be_checked()
    one_second(page)
    later = frame_at(running, shown + 1_000_000)
    shows(page, "query", later)
    shows(page, "reference", int(preview(running.bench, later)["reference_t_us"]))


def test_typing_a_label_after_a_reload_runs_no_command(
    browser: BrowserContext, running: Running
) -> None:
    r0 = T0_US + REFERENCE_OFFSET_US
    running.bench.update(0, {
        "query": [{"id": "L001", "t_us": T0_US + 500_000},
                  {"id": "L002", "t_us": T0_US + 2_500_000}],
        "reference": [{"id": "L001", "t_us": r0 + 300_000},
                      {"id": "L002", "t_us": r0 + 4_000_000}],
    })
    page = open_page(browser, running)
    reload(page)
    saved(page, 1)
    # Nothing is selected after a reload: L opens the label of the landmark nearest the
    # cursor, and what is typed goes there — p, s, m, z and spaces included.
    page.keyboard.press("l")
    label = page.locator("input[data-label-for='L001']")
    expect(label).to_be_focused()
    page.keyboard.type("stop sign p s m z")
    page.keyboard.press("Enter")
    saved(page, 2)
    expect(label).to_have_value("stop sign p s m z")
    expect(page.locator("#sync")).not_to_be_checked()
    expect(rows(page)).to_have_count(2)
    for path in (running.pair.query_landmarks, running.pair.reference_landmarks):
        assert [(lm.id, lm.label) for lm in read_landmarks(path).landmarks] == [
            ("L001", "stop sign p s m z"), ("L002", "")]

    # A selected landmark stays selected over a reload, and L labels it.
    row_of(page, "L002").locator("td.id").click()
    expect(row_of(page, "L002")).to_contain_class("selected")
    reload(page)
    expect(row_of(page, "L002")).to_contain_class("selected")
    page.keyboard.press("l")
    expect(page.locator("input[data-label-for='L002']")).to_be_focused()
    page.keyboard.type("lamp p")
    page.keyboard.press("Enter")
    saved(page, 3)
    assert read_landmarks(running.pair.query_landmarks).landmarks[1].label == "lamp p"

    # Nor does anything editable run commands.
    page.evaluate("""() => {
        const d = document.createElement("div");
        d.contentEditable = "true"; d.id = "scratch"; document.body.append(d); d.focus();
    }""")
    page.keyboard.type("mpsz ")
    expect(page.locator("#scratch")).to_have_text("mpsz")
    page.wait_for_timeout(300)
    saved(page, 3)
    expect(rows(page)).to_have_count(2)
    expect(page.locator("#sync")).not_to_be_checked()


def test_a_pair_in_the_wrong_order_shows_the_gt_check_error_on_its_rows(
    browser: BrowserContext, running: Running
) -> None:
    r0 = T0_US + REFERENCE_OFFSET_US
    running.bench.update(0, {
        "query": [{"id": "L001", "t_us": T0_US + 500_000},
                  {"id": "L002", "t_us": T0_US + 1_500_000}],
        "reference": [{"id": "L001", "t_us": r0 + 800_000}],
    })
    page = open_page(browser, running)
    saved(page, 1)
    page.keyboard.press("Tab")
    page.keyboard.press("ArrowRight")  # the reference before its L001
    pairing = page.locator("#pairing")
    expect(pairing).to_contain_text("M in the reference starts a new landmark L003 (new id)")
    # Choosing L002 anyway says, before the mark, that gt check will refuse it...
    row_of(page, "L002").locator("td.id").click()
    expect(pairing).to_contain_text("will pair with L002 (selected) — out of order")
    expect(pairing).to_contain_text("gt check will refuse the pair")
    page.keyboard.press("m")
    # ...and once saved, the rows concerned show the error gt check gives, in red.
    expect(page.locator("#save-status")).to_have_text(
        "saved · revision 2 · 1 error: gt check refuses these files")
    expect(page.locator("#save-status")).to_have_attribute("data-state", "invalid")
    result = check_files([running.pair.query_landmarks, running.pair.reference_landmarks])
    [err] = result.errors
    assert "same order in both traverses" in err.message
    for lid in ("L001", "L002"):
        expect(row_of(page, lid)).to_contain_class("error")
        expect(page.locator(f"tr.problem[data-problem-for='{lid}']")).to_have_text(
            f"error: {err}")
    color = page.locator("tr.problem[data-problem-for='L002'] td").evaluate(
        "(td) => getComputedStyle(td).color")
    assert color == "rgb(255, 107, 107)"
    assert read_landmarks(running.pair.reference_landmarks).ids == ("L002", "L001")

    page.keyboard.press("z")
    saved(page, 3)
    expect(page.locator("tr.problem")).to_have_count(0)
    expect(row_of(page, "L002")).not_to_contain_class("error")


def test_leaving_a_landmark_out_pairs_the_next_mark_with_the_chosen_id(
    browser: BrowserContext, running: Running
) -> None:
    r0 = T0_US + REFERENCE_OFFSET_US
    running.bench.update(0, {
        "query": [{"id": f"L00{i + 1}", "t_us": T0_US + 500_000 + i * 1_000_000}
                  for i in range(4)],
        "reference": [{"id": "L001", "t_us": r0 + 300_000}],
    })
    page = open_page(browser, running)
    saved(page, 1)
    page.keyboard.press("Tab")
    one_second(page)
    one_second(page)
    for _ in range(6):
        page.keyboard.press("ArrowRight")
    start = running.bench.traverse("reference").start_us
    shows(page, "reference", start + 2_300_000)
    # L002 cannot be seen in the reference; at L003's place the mark pairs with L003.
    pairing = page.locator("#pairing")
    expect(pairing).to_contain_text("M in the reference will pair with L003 (nearest in order)")
    expect(row_of(page, "L003")).to_contain_class("next-pair")
    page.keyboard.press("m")
    saved(page, 2)
    ref = read_landmarks(running.pair.reference_landmarks)
    assert [(lm.id, lm.t_us) for lm in ref.landmarks] == [
        ("L001", r0 + 300_000), ("L003", start + 2_300_000)]

    # Further on, the choice can be changed before marking: N cycles, Escape goes back.
    for _ in range(10):
        page.keyboard.press("ArrowRight")
    shows(page, "reference", start + 2_800_000)
    expect(pairing).to_contain_text("will pair with L004 (nearest in order)")
    page.keyboard.press("n")
    expect(pairing).to_contain_text("starts a new landmark L005 (chosen: new id)")
    page.keyboard.press("n")
    expect(pairing).to_contain_text("will pair with L002 (selected) — out of order")
    page.keyboard.press("Escape")
    expect(pairing).to_contain_text("will pair with L004 (nearest in order)")
    page.keyboard.press("Shift+n")  # back round: the one before L004
    expect(pairing).to_contain_text("will pair with L002 (selected)")
    page.keyboard.press("n")
    expect(pairing).to_contain_text("will pair with L004 (selected)")
    page.keyboard.press("n")
    expect(pairing).to_contain_text("starts a new landmark L005 (chosen: new id)")
    page.keyboard.press("m")
    saved(page, 3)
    assert read_landmarks(running.pair.reference_landmarks).ids == ("L001", "L003", "L005")
    expect(pairing).to_contain_text("will pair with L004 (nearest in order)")
    assert check_files([running.pair.query_landmarks, running.pair.reference_landmarks],
                       allow_unmatched=True).errors == []
