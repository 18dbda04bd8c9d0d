"""Workbench: autosave, revisions, conflicts, loading and refusing landmark files."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from evpr_dataset.annotation import ConflictError, Traverse, Workbench
from evpr_dataset.annotation.match import preview, stationary_periods
from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth import (
    Landmark,
    StationaryPeriod,
    check_files,
    landmark_template,
    read_landmarks,
    recording_identity,
    write_landmarks,
)
from tests.annotation.conftest import REFERENCE_OFFSET_US, Pair
from tests.conftest import T0_US

Q0 = T0_US
R0 = T0_US + REFERENCE_OFFSET_US


def row(lid: str, t_us: int, label: str = "") -> dict[str, Any]:
    return {"id": lid, "t_us": t_us, "label": label, "note": ""}


@pytest.fixture
def traverses(pair: Pair) -> Iterator[tuple[Traverse, Traverse]]:
    with Traverse(pair.query, role="query") as q, Traverse(pair.reference, role="reference") as r:
        yield q, r


def bench_of(traverses: tuple[Traverse, Traverse], pair: Pair) -> Workbench:
    return Workbench(traverses[0], traverses[1], pair.query_landmarks,
                             pair.reference_landmarks)


def test_every_change_is_saved_at_once(traverses: tuple[Traverse, Traverse], pair: Pair) -> None:
    s = bench_of(traverses, pair)
    assert s.snapshot()["revision"] == 0 and s.snapshot()["query"] == []
    assert not pair.query_landmarks.exists()  # nothing written before the first mark
    snap = s.update(0, {"query": [row("L001", Q0 + 500_000, "stop sign")], "reference": []})
    assert snap["revision"] == 1
    on_disk = read_landmarks(pair.query_landmarks)
    assert [(lm.id, lm.t_us, lm.label) for lm in on_disk.landmarks] == [
        ("L001", Q0 + 500_000, "stop sign")]
    assert on_disk.recording == recording_identity(pair.query)
    assert not pair.reference_landmarks.exists()  # unchanged side is not rewritten
    snap = s.update(1, {
        "query": [row("L002", Q0 + 900_000), row("L001", Q0 + 500_000, "stop sign")],
        "reference": [row("L001", R0 + 700_000, "stop sign")],
    })
    assert snap["revision"] == 2
    assert read_landmarks(pair.query_landmarks).ids == ("L001", "L002")  # sorted by time
    assert read_landmarks(pair.reference_landmarks).ids == ("L001",)
    # A change that changes nothing keeps the revision.
    assert s.update(2, {"query": snap["query"], "reference": snap["reference"]})["revision"] == 2


def test_a_stale_revision_is_a_conflict_and_loses_nothing(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    s = bench_of(traverses, pair)
    s.update(0, {"query": [row("L001", Q0 + 500_000)], "reference": []})  # tab A
    before = pair.query_landmarks.read_bytes()
    with pytest.raises(ConflictError, match="another tab") as info:  # tab B, still on rev 0
        s.update(0, {"query": [row("L009", Q0 + 800_000)], "reference": []})
    assert info.value.current["revision"] == 1
    assert [r["id"] for r in info.value.current["query"]] == ["L001"]
    assert pair.query_landmarks.read_bytes() == before


def test_a_file_changed_on_disk_is_not_overwritten(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    s = bench_of(traverses, pair)
    s.update(0, {"query": [row("L001", Q0 + 500_000)], "reference": []})
    edited = pair.query_landmarks.read_text() + "L777,1.5,added by hand,\n"
    pair.query_landmarks.write_text(edited)
    with pytest.raises(ConflictError, match="changed on disk"):
        s.update(1, {"query": [row("L001", Q0 + 600_000)], "reference": []})
    assert pair.query_landmarks.read_text() == edited


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ({"query": [row("L001", Q0 + 5), row("L001", Q0 + 9)], "reference": []},
         r"query landmarks: .*landmark 'L001'.*duplicated"),
        ({"query": [row("L001", Q0 + 60_000_000)], "reference": []},
         r"query landmarks: .*landmark 'L001'.*outside"),
        ({"query": [row("L001", Q0 + 5), row("L002", Q0 + 5)], "reference": []},
         r"not after the previous landmark"),
        ({"query": [{"id": "L001", "t_us": "12.5"}], "reference": []},
         r"query row 0 \(landmark 'L001'\): t_us must be an integer"),
        ({"query": [{"id": "L001", "t_us": True}], "reference": []}, r"t_us must be an integer"),
        ({"query": [{"id": "", "t_us": Q0}], "reference": []}, r"query row 0: id must be"),
        ({"query": [{"id": "a b", "t_us": Q0}], "reference": []}, r"landmark id 'a b' is not"),
        ({"query": [{"id": "L1", "t_us": Q0, "x": 1}], "reference": []}, r"unknown keys \['x'\]"),
        ({"query": "L001", "reference": []}, r"must be a list of rows"),
        ({"query": []}, r"lacks the rows of reference"),
    ],
)
def test_bad_rows_are_refused_and_nothing_is_written(
    traverses: tuple[Traverse, Traverse], pair: Pair, rows: dict[str, Any], message: str
) -> None:
    s = bench_of(traverses, pair)
    s.update(0, {"query": [row("L001", Q0 + 100_000)], "reference": [row("L001", R0 + 100_000)]})
    before = (pair.query_landmarks.read_bytes(), pair.reference_landmarks.read_bytes())
    with pytest.raises(AnnotationError, match=message):
        s.update(1, rows)
    assert (pair.query_landmarks.read_bytes(), pair.reference_landmarks.read_bytes()) == before
    assert s.snapshot()["revision"] == 1


def test_a_bad_reference_row_saves_no_half_change(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    s = bench_of(traverses, pair)
    with pytest.raises(AnnotationError, match="reference landmarks"):
        s.update(0, {"query": [row("L001", Q0 + 1)], "reference": [row("L001", R0 - 10**6)]})
    assert not pair.query_landmarks.exists()


def test_existing_files_are_loaded_with_everything_they_hold(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    ident = recording_identity(pair.reference)
    stop = StationaryPeriod(R0 + 1_500_000, R0 + 3_800_000, "red light")
    lf = landmark_template(ident, traverse="sunset2", annotator="kim").replace(
        stationary=(stop,))
    write_landmarks(lf, pair.reference_landmarks)
    s = bench_of(traverses, pair)
    assert s.existed("reference") and not s.existed("query")
    assert stationary_periods(s, "reference") == [
        {"start_us": stop.start_us, "end_us": stop.end_us, "source": "file", "note": "red light"}]
    s.update(0, {"query": [], "reference": [row("L001", R0 + 400_000, "gate")]})
    saved = read_landmarks(pair.reference_landmarks)
    assert (saved.traverse, saved.annotator, saved.stationary) == ("sunset2", "kim", (stop,))
    again = bench_of(traverses, pair)
    assert again.snapshot()["reference"] == [row("L001", R0 + 400_000, "gate")]


def test_stationary_periods_are_detected_where_the_file_lists_none(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    s = bench_of(traverses, pair)
    periods = stationary_periods(s, "reference")
    assert len(periods) == 1 and periods[0]["source"] == "detected"
    # The scene stops from 1.5 s to 3.8 s; detection works in 0.5 s bins.
    assert R0 + 1_000_000 <= periods[0]["start_us"] <= R0 + 2_000_000
    assert R0 + 3_000_000 <= periods[0]["end_us"] <= R0 + 4_000_000
    assert stationary_periods(s, "query") == []


def test_a_file_made_for_another_recording_is_refused(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    write_landmarks(landmark_template(recording_identity(pair.reference)), pair.query_landmarks)
    before = pair.query_landmarks.read_bytes()
    with pytest.raises(AnnotationError, match=r"query landmark file: .*another recording"):
        bench_of(traverses, pair)
    assert pair.query_landmarks.read_bytes() == before


def test_a_corrupt_file_is_refused_naming_the_row_and_left_alone(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    ident = recording_identity(pair.query)
    pair.query_landmarks.write_text(
        f"# recording_start_us: {ident.start_us}\nlandmark_id,t_s,label,note\n"
        "L001,0.5,sign,\nL002,zero point six,light,\n")
    before = pair.query_landmarks.read_bytes()
    with pytest.raises(AnnotationError, match=r"line 4 .*'L002'.*t_s='zero point six'"):
        bench_of(traverses, pair)
    assert pair.query_landmarks.read_bytes() == before
    pair.query_landmarks.write_bytes(b"\xff\xfe binary")
    with pytest.raises(AnnotationError, match="not UTF-8"):
        bench_of(traverses, pair)


def test_both_traverses_need_their_own_file(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    with pytest.raises(AnnotationError, match="a landmark file each"):
        Workbench(traverses[0], traverses[1], pair.query_landmarks, pair.query_landmarks)


def test_preview_follows_the_paired_landmarks(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    s = bench_of(traverses, pair)
    assert preview(s, Q0 + 100)["reference_t_us"] is None
    s.update(0, {
        "query": [row("L001", Q0 + 1_000_000), row("L002", Q0 + 3_000_000),
                  row("L003", Q0 + 3_500_000)],
        "reference": [row("L001", R0 + 500_000), row("L002", R0 + 4_500_000)],
    })
    first = preview(s, Q0 + 1_000_000)
    assert first["reference_t_us"] == R0 + 500_000  # a pair maps exactly onto itself
    assert (first["from_id"], first["to_id"], first["matched"]) == ("L001", "L002", 2)
    assert preview(s, Q0 + 3_000_000)["reference_t_us"] == R0 + 4_500_000
    mid = preview(s, Q0 + 2_000_000)["reference_t_us"]
    assert R0 + 500_000 < mid < R0 + 4_500_000
    outside = preview(s, Q0 + 3_200_000)  # past L002: L003 is marked in the query only
    assert outside["reference_t_us"] is None and "after the last" in outside["reason"]
    # ...but predicted from the last pair, a little after it, with an uncertainty.
    assert outside["method"] == "pairs" and outside["anchor_id"] == "L002"
    assert R0 + 4_500_000 < outside["predicted_t_us"] <= R0 + 4_500_000 + 2 * 200_000
    assert outside["uncertainty_us"] > 0


def gt_check_lines(pair: Pair) -> list[str]:
    """What `evpr-dataset gt check Q R` prints for each problem of the saved pair."""
    result = check_files([pair.query_landmarks, pair.reference_landmarks],
                         allow_unmatched=True)
    return [f"{p.severity}: {p}" for p in result.problems]


def test_a_crossing_pair_is_saved_and_flagged_as_gt_check_words_it(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    s = bench_of(traverses, pair)
    query = [row("L001", Q0 + 500_000), row("L002", Q0 + 1_500_000), row("L003", Q0 + 2_500_000)]
    snap = s.update(0, {"query": query, "reference": [row("L001", R0 + 400_000),
                                                      row("L003", R0 + 2_000_000)]})
    assert [p for p in snap["problems"] if p["severity"] == "error"] == []
    # L002 marked in the reference before L001: the pair crosses.  It is saved...
    snap = s.update(1, {"query": query, "reference": [
        row("L002", R0 + 200_000), row("L001", R0 + 400_000), row("L003", R0 + 2_000_000)]})
    assert snap["revision"] == 2
    assert read_landmarks(pair.reference_landmarks).ids == ("L002", "L001", "L003")
    # ...and flagged on both rows it concerns, with the text `gt check` prints.
    [err] = [p for p in snap["problems"] if p["severity"] == "error"]
    assert (err["traverse"], err["landmark_id"], err["related_ids"]) == (
        "reference", "L002", ["L001"])
    assert f"error: {err['text']}" in gt_check_lines(pair)
    assert err["text"].startswith(f"{pair.reference_landmarks} line ")
    assert "'L002' comes before 'L001' here but after it in the query file" in err["message"]
    assert s.problems() == snap["problems"] == s.snapshot()["problems"]
    # Giving the mark its right id mends it.
    snap = s.update(2, {"query": query, "reference": [
        row("L001", R0 + 400_000), row("L002", R0 + 900_000), row("L003", R0 + 2_000_000)]})
    assert [p for p in snap["problems"] if p["severity"] == "error"] == []


def test_crossing_files_on_disk_are_flagged_when_loaded(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    for path, rec, marks in (
        (pair.query_landmarks, pair.query, [("A", Q0 + 500_000), ("B", Q0 + 900_000)]),
        (pair.reference_landmarks, pair.reference, [("B", R0 + 300_000), ("A", R0 + 800_000)]),
    ):
        lf = landmark_template(recording_identity(rec))
        write_landmarks(lf.replace(landmarks=tuple(Landmark(i, t) for i, t in marks)), path)
    s = bench_of(traverses, pair)
    [err] = s.snapshot()["problems"]
    assert err["severity"] == "error" and (err["landmark_id"], err["related_ids"]) == ("B", ["A"])
    assert [f"error: {err['text']}"] == gt_check_lines(pair)


def test_work_in_progress_is_no_error(traverses: tuple[Traverse, Traverse], pair: Pair) -> None:
    s = bench_of(traverses, pair)
    assert s.snapshot()["problems"] == []
    # One pair and a landmark marked in the query only: a warning, as --allow-unmatched.
    snap = s.update(0, {"query": [row("L001", Q0 + 500_000), row("L002", Q0 + 900_000)],
                        "reference": [row("L001", R0 + 400_000)]})
    assert [(p["severity"], p["landmark_id"], p["traverse"]) for p in snap["problems"]] == [
        ("warning", "L002", "query")]
    assert "not in the reference file" in snap["problems"][0]["message"]


def test_implausible_speed_ratios_are_shown_as_gt_check_shows_them(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    s = bench_of(traverses, pair)
    snap = s.update(0, {
        "query": [row("A", Q0 + 100_000), row("B", Q0 + 200_000), row("C", Q0 + 3_000_000)],
        "reference": [row("A", R0 + 100_000), row("B", R0 + 4_000_000), row("C", R0 + 4_500_000)],
    })
    warned = [p for p in snap["problems"] if "implied speed ratio" in p["message"]]
    assert [p["landmark_id"] for p in warned] == ["B", "C"]
    assert {f"warning: {p['text']}" for p in warned} <= set(gt_check_lines(pair))


def test_traverse_annotator_and_stationary_periods_are_saved_from_the_page(
    traverses: tuple[Traverse, Traverse], pair: Pair
) -> None:
    s = bench_of(traverses, pair)
    snap = s.update(0, {"query": [row("L001", Q0 + 500_000)], "reference": []}, {
        "query": {"traverse": "sunset 2026-06-01", "annotator": "A. Annotator",
                  "stationary": [{"start_us": Q0 + 1_000_000, "end_us": Q0 + 2_000_000,
                                  "note": "red light"}]},
    })
    assert snap["query_meta"]["traverse"] == "sunset 2026-06-01"
    assert snap["query_folder"] == str(pair.query_landmarks.parent.resolve())
    lf = read_landmarks(pair.query_landmarks)
    assert (lf.traverse, lf.annotator) == ("sunset 2026-06-01", "A. Annotator")
    assert lf.stationary is not None
    assert [(p.start_us, p.end_us, p.note) for p in lf.stationary] == [
        (Q0 + 1_000_000, Q0 + 2_000_000, "red light")]
    # A change of the header alone is a change; None goes back to detected periods.
    snap = s.update(1, {"query": [row("L001", Q0 + 500_000)], "reference": []},
                    {"query": {"stationary": None}})
    assert snap["revision"] == 2 and read_landmarks(pair.query_landmarks).stationary is None
    with pytest.raises(AnnotationError, match="query annotator must be one line"):
        s.update(2, {"query": [], "reference": []}, {"query": {"annotator": "a\nb"}})
    with pytest.raises(AnnotationError, match="unknown keys"):
        s.update(2, {"query": [], "reference": []}, {"query": {"serial": "x"}})
