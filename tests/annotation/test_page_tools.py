"""The page's tools for long drives, in Chromium: history over a reload, ids, notes, search,
file details and stops, the timeline's zoom and thumbnails, and the layout of a 1000-px
window.  Skipped where Chromium or Playwright is missing (see ``conftest.py``).
"""

from __future__ import annotations

import pytest

pytest.importorskip("playwright.sync_api",
                    reason="the playwright package is missing (pip install playwright)")

from playwright.sync_api import BrowserContext, Page, expect

from evpr_dataset.groundtruth import read_landmarks
from tests.annotation.conftest import Running
from tests.annotation.test_browser import open_page, reload, rows, saved


def marks(page: Page, n: int) -> None:
    for i in range(n):
        page.keyboard.press("Shift+ArrowRight")
        page.keyboard.press("m")
        saved(page, i + 1)


def test_undo_and_redo_survive_a_reload(browser: BrowserContext, running: Running) -> None:
    page = open_page(browser, running)
    marks(page, 3)
    page.keyboard.press("z")
    saved(page, 4)
    expect(rows(page)).to_have_count(2)
    reload(page)
    page.keyboard.press("y")  # redo, after the reload
    saved(page, 5)
    expect(rows(page)).to_have_count(3)
    page.keyboard.press("z")
    page.keyboard.press("z")
    saved(page, 7)
    reload(page)
    page.keyboard.press("z")
    saved(page, 8)
    expect(rows(page)).to_have_count(0)
    assert read_landmarks(running.pair.query_landmarks).landmarks == ()


def test_history_from_another_revision_is_not_replayed(
    browser: BrowserContext, running: Running
) -> None:
    page = open_page(browser, running)
    marks(page, 1)
    page.close()
    running.bench.update(1, {"query": [], "reference": []})  # another program's change
    page = open_page(browser, running)
    page.keyboard.press("z")
    expect(page.locator("#banner")).to_have_text("Nothing to undo.")


def test_rename_note_and_search(browser: BrowserContext, running: Running) -> None:
    page = open_page(browser, running)
    marks(page, 2)
    page.keyboard.press("r")  # rename the selected landmark (L002)
    field = page.locator("input[data-id-for='L002']")
    expect(field).to_be_focused()
    field.fill("gate")
    field.press("Enter")
    saved(page, 3)
    expect(page.locator("#landmark-rows tr[data-id='gate']")).to_have_count(1)
    page.keyboard.press("t")  # its note
    note = page.locator("input[data-note-for='gate']")
    expect(note).to_be_focused()
    note.type("behind a bus")
    note.press("Enter")
    saved(page, 4)
    lm = {x.id: x for x in read_landmarks(running.pair.query_landmarks).landmarks}
    assert set(lm) == {"L001", "gate"} and lm["gate"].note == "behind a bus"
    # Renaming onto a taken id is refused, in the annotator's words.
    page.keyboard.press("r")
    page.locator("input[data-id-for='gate']").fill("L001")
    page.locator("input[data-id-for='gate']").press("Enter")
    expect(page.locator("#banner")).to_contain_text("The id L001 is already taken")
    # Search: / then text filters the rows; Enter goes to the landmark found.
    page.keyboard.press("Home")
    page.keyboard.press("/")
    page.keyboard.type("bus")
    expect(rows(page).locator("visible=true")).to_have_count(1)
    page.keyboard.press("Enter")
    expect(page.locator("#viewer-query")).to_have_attribute("data-t-us", str(lm["gate"].t_us))


def test_file_details_and_stops_from_the_page(browser: BrowserContext, running: Running) -> None:
    page = open_page(browser, running)
    folder = str(running.pair.query_landmarks.parent.resolve())
    expect(page.locator("#folder-query")).to_have_text(f"{folder}/query.landmarks.csv")
    page.locator("#traverse-query").fill("sunset 1")
    page.locator("#traverse-query").press("Enter")
    saved(page, 1)
    page.locator("#annotator-query").fill("R. Roe")
    page.locator("#annotator-query").press("Enter")
    saved(page, 2)
    lf = read_landmarks(running.pair.query_landmarks)
    assert (lf.traverse, lf.annotator, lf.stationary) == ("sunset 1", "R. Roe", None)
    # K here, K one second on: a stop written to the file.
    frames = running.bench.traverse("query").frame_times
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("k")
    expect(page.locator("#stops-state-query")).to_contain_text("stop from")
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("k")
    saved(page, 3)
    stops = read_landmarks(running.pair.query_landmarks).stationary
    assert stops is not None
    assert [(p.start_us, p.end_us) for p in stops] == [(int(frames[10]), int(frames[30]))]
    expect(page.locator("#stops-state-query")).to_have_text("1 in the file")
    # The reference's detected stop, confirmed into its file.
    page.locator("#confirm-reference").click()
    saved(page, 4)
    detected = running.bench.detected_stationary("reference")
    written = read_landmarks(running.pair.reference_landmarks).stationary
    assert written is not None and detected
    assert [(p.start_us, p.end_us, p.source) for p in written] == [
        (p.start_us, p.end_us, "file") for p in detected]


def test_timeline_zoom_thumbnails_and_a_1000_px_window(
    browser: BrowserContext, running: Running
) -> None:
    page = open_page(browser, running)
    page.set_viewport_size({"width": 1280, "height": 1000})
    help_box = page.locator("#help dl").bounding_box()
    assert help_box is not None and help_box["y"] + help_box["height"] <= 1000
    assert page.evaluate("document.documentElement.scrollHeight") <= 1000
    page.keyboard.press("+")
    page.keyboard.press("+")
    expect(page.locator("#viewer-query .zoom")).to_have_text("timeline ×4.0")
    page.keyboard.press("0")
    expect(page.locator("#viewer-query .zoom")).to_have_text("")
    thumbs = page.locator("#viewer-query .thumbs img")
    expect(thumbs).to_have_count(4)  # one a second over the 4 s query
    thumbs.nth(2).click()
    frames = running.bench.traverse("query").frame_times
    expect(page.locator("#viewer-query")).to_have_attribute("data-t-us", str(int(frames[40])))


@pytest.mark.slow
def test_file_details_are_undone_and_redone_over_a_reload(
        browser: BrowserContext, running: Running) -> None:
    page = open_page(browser, running)
    path = running.pair.query_landmarks
    page.locator("#traverse-query").fill("sunset 1")
    page.locator("#traverse-query").press("Enter")
    saved(page, 1)
    page.locator("#annotator-query").fill("R. Roe")
    page.locator("#annotator-query").press("Enter")
    saved(page, 2)
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("m")  # a landmark between the details and the stop
    saved(page, 3)
    page.keyboard.press("k")
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("k")
    saved(page, 4)
    assert read_landmarks(path).stationary is not None
    page.keyboard.press("z")  # the stop
    saved(page, 5)
    lf = read_landmarks(path)
    assert (lf.stationary, len(lf.landmarks), lf.annotator) == (None, 1, "R. Roe")
    expect(page.locator("#stops-state-query")).to_contain_text("not in the file")
    page.keyboard.press("z")  # the landmark
    saved(page, 6)
    page.keyboard.press("z")  # the annotator
    saved(page, 7)
    lf = read_landmarks(path)
    assert (lf.traverse, lf.annotator, len(lf.landmarks)) == ("sunset 1", "", 0)
    expect(page.locator("#annotator-query")).to_have_value("")
    reload(page)
    expect(page.locator("#annotator-query")).to_have_value("")
    page.keyboard.press("y")  # the annotator again, after the reload
    saved(page, 8)
    assert read_landmarks(path).annotator == "R. Roe"
    expect(page.locator("#annotator-query")).to_have_value("R. Roe")
    page.keyboard.press("y")  # the landmark
    saved(page, 9)
    page.keyboard.press("y")  # the stop
    saved(page, 10)
    lf = read_landmarks(path)
    assert len(lf.landmarks) == 1 and lf.stationary is not None and len(lf.stationary) == 1
    reload(page)
    for revision in (11, 12, 13, 14):  # the last: the traverse name too
        page.keyboard.press("z")
        saved(page, revision)
    lf = read_landmarks(path)
    assert (lf.traverse, lf.annotator, lf.stationary, len(lf.landmarks)) == ("", "", None, 0)
    expect(page.locator("#traverse-query")).to_have_value("")


def test_a_accepts_the_match_shown_and_marks_both_in_one_step(
        browser: BrowserContext, running: Running) -> None:
    from tests.annotation.conftest import REFERENCE_OFFSET_US
    from tests.conftest import T0_US

    r0 = T0_US + REFERENCE_OFFSET_US
    running.bench.update(0, {
        "query": [{"id": "L001", "t_us": T0_US + 500_000, "label": "gate"},
                  {"id": "L002", "t_us": T0_US + 3_500_000}],
        "reference": [{"id": "L001", "t_us": r0 + 300_000, "label": "gate"},
                      {"id": "L002", "t_us": r0 + 4_800_000}],
    })
    page = open_page(browser, running)
    saved(page, 1)
    page.keyboard.press("]")  # to L001
    for _ in range(2):
        page.keyboard.press("Shift+ArrowRight")
    here = page.locator("#viewer-query").get_attribute("data-t-us")
    box = page.locator("#preview")
    expect(box).to_have_attribute("data-query-t-us", str(here))
    go = int(box.get_attribute("data-go-t-us") or 0)
    page.keyboard.press("a")
    saved(page, 2)
    expect(rows(page)).to_have_count(3)
    q = {lm.id: lm.t_us for lm in read_landmarks(running.pair.query_landmarks).landmarks}
    r = {lm.id: lm.t_us for lm in read_landmarks(running.pair.reference_landmarks).landmarks}
    assert q["L003"] == int(str(here)) and r["L003"] == go
    expect(page.locator("body")).to_have_attribute("data-active", "query")
    page.keyboard.press("a")  # already paired here: nothing changes
    expect(page.locator("#banner")).to_contain_text("marked in both traverses already")
    page.keyboard.press("z")  # one step takes back both marks
    saved(page, 3)
    for path in (running.pair.query_landmarks, running.pair.reference_landmarks):
        assert "L003" not in {lm.id for lm in read_landmarks(path).landmarks}
