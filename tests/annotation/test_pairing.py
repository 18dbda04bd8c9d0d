"""Which landmark a mark pairs with: the page's pairing functions, run in Chromium.

``static/pairing.js`` is pure (no DOM, no server); these tests load it alone into a blank
page and call it.  Skipped, with the reason, where Chromium or Playwright is missing.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from importlib import resources
from typing import Any

import pytest

pytest.importorskip("playwright.sync_api",
                    reason="the playwright package is missing (pip install playwright)")

from tests.annotation.conftest import CHROMIUM, CHROMIUM_ARGS

S = 1_000_000
Q0 = 1_700_000_000_000_000
R0 = Q0 + 86_400 * S
PAIRING_JS = (resources.files("evpr_dataset.annotation") / "static" / "pairing.js").read_text()

Choose = Callable[..., dict[str, Any]]


def marks(start: int, *pairs: tuple[str, float]) -> list[dict[str, Any]]:
    return [{"id": i, "t_us": start + round(s * S), "label": "", "note": ""} for i, s in pairs]


@pytest.fixture(scope="module")
def js(playwright_driver: Any) -> Iterator[Any]:
    """One blank page holding pairing.js, for the whole module (the functions keep no state)."""
    browser = playwright_driver.chromium.launch(
        executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
    try:
        page = browser.new_page()
        page.set_content("<!doctype html><title>pairing</title>")
        page.add_script_tag(content=PAIRING_JS)
        yield page
    finally:
        browser.close()


@pytest.fixture
def choose(js: Any) -> Choose:
    def run(rows: dict[str, Any], role: str, t_us: int, *pick: str | None) -> dict[str, Any]:
        # No pick argument at all stands for `undefined`: no choice made.
        result: dict[str, Any] = js.evaluate(
            "([rows, role, t, pick]) => EvprPairing.choose(rows, role, t, ...pick)",
            [rows, role, t_us, list(pick)])
        return result
    return run


def describe(js: Any, choice: dict[str, Any]) -> dict[str, str]:
    out: dict[str, str] = js.evaluate(
        "(c) => EvprPairing.describe(c, {query: 'query', reference: 'reference'})", choice)
    return out


def test_a_landmark_left_out_is_skipped_not_taken(choose: Choose, js: Any) -> None:
    # L002 cannot be seen in the reference; the annotator marks L003 there next.
    rows = {"query": marks(Q0, ("L001", 0.5), ("L002", 1.5), ("L003", 2.5), ("L004", 3.5)),
            "reference": marks(R0, ("L001", 0.3))}
    c = choose(rows, "reference", R0 + round(2.3 * S))
    assert (c["id"], c["how"], c["isNew"], c["inOrder"]) == ("L003", "nearest in order",
                                                              False, True)
    assert [x["id"] for x in c["candidates"]] == ["L002", "L003", "L004"]
    assert describe(js, c) == {
        "text": "M in the reference will pair with L003 (nearest in order)", "warning": "",
        "hint": " · N: another choice, or click its row"}


def test_with_nothing_paired_the_first_candidate_is_suggested(choose: Choose) -> None:
    rows = {"query": marks(Q0, ("L001", 1.0), ("L002", 5.0)), "reference": []}
    for t in (R0, R0 + round(4.6 * S)):
        c = choose(rows, "reference", t)
        assert (c["id"], c["how"], c["estimate"]) == ("L001", "first in order", None)
    # Before the first pair, the distance to it places the mark.
    rows["reference"] = marks(R0, ("L002", 6.0))
    rows["query"] += marks(Q0, ("L000", 0.2))
    c = choose(rows, "reference", R0 + round(5.2 * S))
    assert (c["id"], c["how"], c["estimate"]) == ("L001", "nearest in order",
                                                  Q0 + round(4.2 * S))


def test_between_two_pairs_the_place_is_interpolated(choose: Choose) -> None:
    # The reference drove twice as slowly: its 9 s is the query's 4.5 s, nearer X than Y.
    rows = {"query": marks(Q0, ("A", 0), ("X", 2), ("Y", 8), ("B", 10)),
            "reference": marks(R0, ("A", 0), ("B", 20))}
    c = choose(rows, "reference", R0 + 9 * S)
    assert c["id"] == "X" and (c["prev"], c["next"]) == ("A", "B")
    assert c["estimate"] == Q0 + round(4.5 * S)


def test_no_candidate_in_order_starts_a_new_id(choose: Choose, js: Any) -> None:
    rows = {"query": marks(Q0, ("L001", 1), ("L002", 2), ("L003", 3)),
            "reference": marks(R0, ("L001", 1), ("L003", 3))}
    c = choose(rows, "reference", R0 + 4 * S)  # after L003: L002 would cross it
    assert (c["id"], c["isNew"], c["how"]) == ("L004", True, "new id")
    assert [(x["id"], x["inOrder"]) for x in c["candidates"]] == [("L002", False)]
    assert "no landmark of the query that the reference lacks is in order" in describe(
        js, c)["text"]


def test_the_annotators_choice_wins_and_an_out_of_order_one_is_flagged(
    choose: Choose, js: Any
) -> None:
    rows = {"query": marks(Q0, ("L001", 1), ("L002", 2), ("L003", 3)),
            "reference": marks(R0, ("L001", 1), ("L003", 3))}
    c = choose(rows, "reference", R0 + 4 * S, "L002")
    assert (c["id"], c["how"], c["isNew"], c["inOrder"]) == ("L002", "selected", False, False)
    text = describe(js, c)
    assert text["text"].startswith("M in the reference will pair with L002 (selected)")
    assert text["warning"] == ("out of order: in the query L002 is not after L003, as the "
                               "mark is in the reference; gt check will refuse the pair")
    new = choose(rows, "reference", R0 + 4 * S, None)
    assert (new["id"], new["isNew"], new["how"]) == ("L004", True, "chosen: new id")
    # A choice that is no candidate here (L001 is marked in both) is no choice.
    assert choose(rows, "reference", R0 + 4 * S, "L001")["how"] == "new id"
    # The same choice seen from the query, which has L002: no candidate there.
    assert choose(rows, "query", Q0 + 5 * S, "L002")["isNew"]


def test_cycling_goes_through_the_candidates_then_a_new_id(choose: Choose, js: Any) -> None:
    rows = {"query": marks(Q0, ("L001", 0.5), ("L002", 1.5), ("L003", 2.5), ("L004", 3.5)),
            "reference": marks(R0, ("L001", 0.3))}
    c = choose(rows, "reference", R0 + round(2.3 * S))

    def cycle(choice: dict[str, Any], step: int) -> str | None:
        out: str | None = js.evaluate("([c, s]) => EvprPairing.cycle(c, s)", [choice, step])
        return out

    assert cycle(c, 1) == "L004"
    assert cycle(choose(rows, "reference", R0 + round(2.3 * S), "L004"), 1) is None
    assert cycle(choose(rows, "reference", R0 + round(2.3 * S), None), 1) == "L002"
    assert cycle(c, -1) == "L002"
