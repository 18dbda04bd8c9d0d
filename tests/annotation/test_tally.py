"""The benchmark's press count: per landmark, and per kind of key."""

from __future__ import annotations

from benchmarks.annotate_browser import Tally, kind_of, spacing


def test_presses_are_counted_per_landmark_and_per_kind() -> None:
    t = Tally()
    for key, role in (("PageDown", "query"), ("Shift+ArrowRight", "query"), ("m", ""),
                      ("g", ""), ("ArrowLeft", "reference"), ("m", "")):
        t.add(key, role)
    t.charge("first", 6)
    t.add(" ")  # between landmarks (playing): no landmark's
    t.uncharged()
    t.add("a")
    t.charge("second", 1)
    assert t.presses == 8 and t.per_landmark == [6, 1]
    assert t.kinds_per_landmark() == {"a": 0.5, "g": 0.5, "m": 1.0, "query steps": 1.0,
                                      "reference steps": 0.5}
    assert t.kinds_per_landmark(1) == {"a": 1.0}
    assert kind_of("Control+ArrowLeft", "reference") == "reference steps"
    assert (kind_of("]", "query"), kind_of("End", "query"), kind_of("M", "")) == ("]", "End", "m")


def test_the_spacing_j_jumps_by_leaves_the_longest_gap_out() -> None:
    assert spacing([0, 100]) is None  # fewer than three landmarks
    assert spacing([0, 10, 100]) == 10
    assert spacing([100, 0, 30, 10]) == 15  # gaps 10, 20 (70 left out): their middle
    assert spacing([0, 10, 30, 60, 1000]) == 20
    assert kind_of("Shift+J", "query") == kind_of("j", "query") == "j"
    assert kind_of("3", "reference") == "reference thumbnails"
