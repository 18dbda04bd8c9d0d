"""``dataset prepare`` on the miniature Brisbane-Event-VPR, end to end through the CLI."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.datasets.brisbane_fixture import (
    BURST_US,
    Fixture,
    nmea_lines,
)
from evpr_dataset.datasets.brisbane_prepare import (
    PrepareError,
    pair_ground_truth,
    prepare_dataset,
)
from evpr_dataset.groundtruth.fischer_gps import fischer_ground_truth, read_fischer_gps
from evpr_dataset.groundtruth.table import read_ground_truth
from evpr_dataset.recording import RecordingReader
from tests.datasets.conftest import link_fixture

DATASET = "brisbane-event-vpr"
QUERIES = ("sunset2", "daytime", "morning", "sunrise")


def _run(*args: str | os.PathLike[str]) -> Any:
    return CliRunner().invoke(cli, ["--quiet", "dataset", "prepare", DATASET,
                                    *(str(a) for a in args)])


def _layout(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.fixture(scope="module")
def prepared(brisbane_fixture: Fixture, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fixture prepared once through the command line."""
    data = link_fixture(brisbane_fixture, tmp_path_factory.mktemp("prepared"))
    result = _run(data, "--catalog", brisbane_fixture.catalog_path)
    assert result.exit_code == 0, result.output
    assert "sunset1__daytime.csv" in result.output
    return data


def test_the_output_layout(prepared: Path) -> None:
    names = ["sunset1", "sunset2", "daytime", "morning", "sunrise", "night"]
    assert _layout(prepared / "prepared") == (
        {f"{n}.mcap" for n in names} | {"gt", "prepare_report.json"}
        | {f"gt/sunset1__{q}.csv" for q in QUERIES})


def test_the_recordings_are_imported_and_cleaned(prepared: Path,
                                                 brisbane_fixture: Fixture) -> None:
    report = json.loads((prepared / "prepared" / "prepare_report.json").read_text())
    for name in ("sunset1", "sunset2", "morning"):
        fx = brisbane_fixture.traverses[name]
        with RecordingReader(prepared / "prepared" / f"{name}.mcap") as rec:
            ev = rec.read_events()
            frames = list(rec.iter_frames())
            n_imu = rec.read_imu().size
        steps = {s["step"]: s for s in report["traverses"][name]["steps"]}
        assert all(s["source"] for s in steps.values())
        assert steps["import"]["events"] == fx.events  # the unsynchronised ones dropped
        assert steps["import"]["dropped"] == {k: v for k, v in {
            "events_before_min_time": fx.early_events, "frames_early_stamp": fx.early_frames,
            "frames_other_shape": fx.odd_frames}.items() if v}
        assert ev.size == fx.events - steps["hot_pixels"]["removed_events"] \
            - steps["bursts"]["removed_events"]
        assert ev["t"].min() >= fx.start_us
        hot = {(x, y) for x, y in fx.hot_pixel_list}
        assert not any((int(x), int(y)) in hot for x, y in zip(ev["x"], ev["y"], strict=True))
        for t0 in fx.burst_us:  # each injected burst is gone
            assert np.count_nonzero((ev["t"] >= t0) & (ev["t"] < t0 + BURST_US)) < 200
        assert steps["bursts"]["removed_events"] >= 0.9 * len(fx.burst_us) * 0.2 * 346 * 260
        assert len(frames) == fx.frames - fx.early_frames - fx.odd_frames
        assert {f.encoding for f in frames} == {"bgr8"}
        assert {f.image.shape for f in frames} == {(260, 346, 3)}
        assert all(fx.start_us - 100_000 <= f.t_us <= fx.end_us for f in frames)
        assert n_imu == fx.imu_samples


def test_the_report_names_inputs_offsets_and_sources(prepared: Path,
                                                     brisbane_fixture: Fixture) -> None:
    report = json.loads((prepared / "prepared" / "prepare_report.json").read_text())
    catalog = brisbane_fixture.catalog()
    assert report["offset_table"] == "ensemble-event-vpr"
    assert report["offset_table_source"] == catalog.offset_tables["ensemble-event-vpr"]
    for name, entry in catalog.traverses.items():
        inputs = report["traverses"][name]["inputs"]
        assert inputs["bag"]["md5"] == entry.bag.md5
        assert inputs["nmea"]["md5"] == entry.nmea.md5
        assert inputs["bag"]["size"] == (prepared / entry.bag.name).stat().st_size
        assert report["video_beginning_s"][name] == entry.offset_s("ensemble-event-vpr")
    assert set(report["ground_truth"]) == {f"sunset1__{q}" for q in QUERIES}


def test_the_ground_truth_is_the_published_matching(prepared: Path,
                                                    brisbane_fixture: Fixture) -> None:
    catalog = brisbane_fixture.catalog()
    ref = brisbane_fixture.traverses["sunset1"]
    for q in QUERIES:
        gt = read_ground_truth(prepared / "prepared" / "gt" / f"sunset1__{q}.csv")
        fx = brisbane_fixture.traverses[q]
        expected = fischer_ground_truth(
            read_fischer_gps(ref.nmea), read_fischer_gps(fx.nmea),
            reference_offset_s=catalog.traverse("sunset1").offset_s("ensemble-event-vpr"),
            query_offset_s=catalog.traverse(q).offset_s("ensemble-event-vpr"))
        assert gt.method == "gps" and len(gt) >= 3
        assert gt.query_t_us.tolist() == expected.query_t_us.tolist()
        assert gt.reference_t_us.tolist() == expected.reference_t_us.tolist()
        assert gt.query is not None and gt.query.name == f"{q}.mcap"
        # The same simulated route from the same start: the first places lie metres apart.
        assert float(gt.dist_m[0]) < 10.0


def test_a_second_run_skips_what_is_prepared(prepared: Path,
                                             brisbane_fixture: Fixture) -> None:
    before = {p: p.stat().st_mtime_ns for p in (prepared / "prepared").glob("*.mcap")}
    result = _run(prepared, "--catalog", brisbane_fixture.catalog_path)
    assert result.exit_code == 0, result.output
    assert result.output.count("already prepared") == 6
    assert {p: p.stat().st_mtime_ns for p in before} == before


def test_an_interrupted_run_resumes(brisbane_fixture: Fixture, tmp_path: Path) -> None:
    data = link_fixture(brisbane_fixture, tmp_path / "data")
    sub = ["sunset1", "morning"]
    first = prepare_dataset(data, brisbane_fixture.catalog(), sub)
    assert set(first.traverses) == set(sub) and first.skipped == []
    assert list(first.ground_truth) == ["sunset1__morning"]
    (data / "prepared" / "morning.mcap").unlink()  # as if killed while writing it
    again = prepare_dataset(data, brisbane_fixture.catalog(), sub)
    assert again.skipped == ["sunset1"]
    assert (data / "prepared" / "morning.mcap").is_file()
    assert not [p for p in (data / "prepared").rglob("*") if p.name.startswith(".")]


def test_changed_inputs_need_overwrite(brisbane_fixture: Fixture, tmp_path: Path) -> None:
    data = link_fixture(brisbane_fixture, tmp_path / "data", leave_out=(
        brisbane_fixture.traverses["sunrise"].hot_pixels.name,))
    hot = data / brisbane_fixture.traverses["sunrise"].hot_pixels.name
    hot.write_text(brisbane_fixture.traverses["sunrise"].hot_pixels.read_text())
    assert _run(data, "--catalog", brisbane_fixture.catalog_path,
                "--traverse", "sunrise").exit_code == 0
    out = data / "prepared" / "sunrise.mcap"
    digest = hashlib.md5(out.read_bytes(), usedforsecurity=False).hexdigest()
    hot.write_text(hot.read_text() + "0, 0\n")
    result = _run(data, "--catalog", brisbane_fixture.catalog_path, "--traverse", "sunrise")
    assert result.exit_code == 1
    assert "sunrise.mcap exists" in result.output and "--overwrite" in result.output
    assert hashlib.md5(out.read_bytes(), usedforsecurity=False).hexdigest() == digest
    result = _run(data, "--catalog", brisbane_fixture.catalog_path, "--traverse", "sunrise",
                  "--overwrite")
    assert result.exit_code == 0, result.output


def test_the_other_offset_table_moves_the_ground_truth(prepared: Path,
                                                       brisbane_fixture: Fixture,
                                                       tmp_path: Path) -> None:
    # The fixture's traverses are shorter than the published tables' differences, so
    # this catalog's second table differs from the first by one second.
    doc = json.loads(brisbane_fixture.catalog_path.read_text())
    for entry in doc["traverses"].values():
        entry["video_beginning"]["sparse-event-vpr"] = \
            entry["video_beginning"]["ensemble-event-vpr"] + 1.0
    catalog = tmp_path / "catalog.json"
    catalog.write_text(json.dumps(doc))
    data = link_fixture(brisbane_fixture, tmp_path / "data")
    base = prepare_dataset(data, str(catalog), ["sunset1", "sunrise"])
    gt0 = read_ground_truth(data / base.ground_truth["sunset1__sunrise"]["path"])
    other = pair_ground_truth(data, str(catalog), "sunrise", "sunset1")
    assert other == data / "prepared" / "gt" / "sunrise__sunset1.csv"
    assert read_ground_truth(other).reference is not None
    assert read_ground_truth(other).reference.name == "sunrise.mcap"  # type: ignore[union-attr]
    result = _run(data, "--catalog", catalog, "--traverse", "sunset1", "--traverse",
                  "sunrise", "--offsets", "sparse-event-vpr")
    assert result.exit_code == 0, result.output
    gt1 = read_ground_truth(data / "prepared" / "gt" / "sunset1__sunrise.csv")
    n = min(len(gt0), len(gt1))
    assert (gt1.query_t_us[:n] - gt0.query_t_us[:n]).tolist() == [1_000_000] * n
    report = json.loads((data / "prepared" / "prepare_report.json").read_text())
    assert report["offset_table"] == "sparse-event-vpr" and report["skipped"] == [
        "sunset1", "sunrise"]
    assert not other.exists()  # made with the other table's offsets
    with pytest.raises(PrepareError, match="--offsets ensemble-event-vpr"):
        pair_ground_truth(data, str(catalog), "sunrise", "sunset1",
                          offset_table="ensemble-event-vpr")
    with pytest.raises(PrepareError, match="morning is not prepared"):
        pair_ground_truth(data, str(catalog), "sunset1", "morning",
                          offset_table="sparse-event-vpr")


# -- bad input: one line, exit 1, nothing written ---------------------------------------------

def _refused(result: Any, data: Path, *needles: str) -> None:
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[0]
    assert not (data / "prepared").exists()


def test_a_missing_bag_is_named_with_the_fetch_command(brisbane_fixture: Fixture,
                                                       tmp_path: Path) -> None:
    bag = brisbane_fixture.traverses["morning"].bag.name
    data = link_fixture(brisbane_fixture, tmp_path / "data", leave_out=(bag,))
    _refused(_run(data, "--catalog", brisbane_fixture.catalog_path), data, bag,
             "dataset fetch")


def test_an_nmea_log_that_does_not_cover_its_bag(brisbane_fixture: Fixture,
                                                 tmp_path: Path) -> None:
    fx = brisbane_fixture.traverses["daytime"]
    data = link_fixture(brisbane_fixture, tmp_path / "data", leave_out=(fx.nmea.name,))
    lines = []
    for i in range(200):  # a log far longer than the bag
        lines += nmea_lines(1_600_000_000 + i, -27.47 + i * 2e-4, 153.02 + i * 2e-4, 8.0,
                            extra=False)
    (data / fx.nmea.name).write_text("\n".join(lines) + "\n")
    doc = json.loads(brisbane_fixture.catalog_path.read_text())
    doc["traverses"]["daytime"]["nmea"]["md5"] = None  # a log with no published md5
    catalog = tmp_path / "catalog.json"
    catalog.write_text(json.dumps(doc))
    _refused(_run(data, "--catalog", catalog), data, fx.nmea.name,
             "does not cover", fx.bag.name, "but the bag spans")


def test_a_file_that_does_not_match_its_md5(brisbane_fixture: Fixture, tmp_path: Path) -> None:
    fx = brisbane_fixture.traverses["sunrise"]
    data = link_fixture(brisbane_fixture, tmp_path / "data", leave_out=(fx.nmea.name,))
    (data / fx.nmea.name).write_bytes(fx.nmea.read_bytes() + b"\r\n")
    _refused(_run(data, "--catalog", brisbane_fixture.catalog_path), data, fx.nmea.name,
             "does not match its published md5", "dataset fetch")


def test_a_traverse_not_in_the_dataset(brisbane_fixture: Fixture, tmp_path: Path) -> None:
    data = link_fixture(brisbane_fixture, tmp_path / "data")
    _refused(_run(data, "--catalog", brisbane_fixture.catalog_path, "--traverse", "sunset3"),
             data, "sunset3", "sunset1")


def test_an_offset_table_not_in_the_catalog(brisbane_fixture: Fixture,
                                            tmp_path: Path) -> None:
    data = link_fixture(brisbane_fixture, tmp_path / "data")
    _refused(_run(data, "--catalog", brisbane_fixture.catalog_path, "--offsets", "mine"),
             data, "mine", "ensemble-event-vpr")
    _refused(_run(data, "--catalog", brisbane_fixture.catalog_path, "--offsets",
                  "sparse-event-vpr", "--traverse", "night"), data, "night")



def test_a_folder_that_cannot_be_written(brisbane_fixture: Fixture, tmp_path: Path) -> None:
    from tests.folders import unwritable_folder

    with unwritable_folder(tmp_path) as locked:
        locked.chmod(0o700)
        link_fixture(brisbane_fixture, locked)
        locked.chmod(0o500)
        result = _run(locked, "--catalog", brisbane_fixture.catalog_path,
                      "--traverse", "morning")
        assert result.exit_code == 1, result.output
        assert result.output.startswith("error: cannot write") and "Permission" in result.output
        assert len(result.output.strip().splitlines()) == 1


def test_an_output_folder_that_is_a_file(brisbane_fixture: Fixture, tmp_path: Path) -> None:
    data = link_fixture(brisbane_fixture, tmp_path / "data")
    (data / "prepared").write_text("not a folder")
    result = _run(data, "--catalog", brisbane_fixture.catalog_path, "--traverse", "morning")
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot write")
    assert "is a file, not a folder" in lines[0]
    assert (data / "prepared").read_text() == "not a folder"
