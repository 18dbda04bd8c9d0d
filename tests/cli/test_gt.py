"""``evpr-dataset gt ...``: every command through click's runner, good and bad input."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from evpr_dataset.cli import cli
from evpr_dataset.groundtruth import read_ground_truth, read_landmarks, write_landmarks
from tests.groundtruth.helpers import T0_US, drive, landmark_file, nmea_log, write_recording

R0_US = T0_US + 86_400_000_000
Q = drive([("go", 200, 10), ("stop", 10, 0), ("go", 300, 12)], lead_s=1.0, tail_s=1.0)
R = drive([("go", 300, 9), ("go", 200, 14)], start_us=R0_US, lead_s=1.0, tail_s=1.0)
POS = [5.0, 120.0, 250.0, 380.0, 495.0]


def run(*args: str) -> Result:
    return CliRunner().invoke(cli, list(args))


def assert_one_line_error(result: Result, *needles: str) -> None:
    assert result.exit_code == 1, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("gt_cli")
    write_recording(d / "q.mcap", Q, seed=1)
    write_recording(d / "r.mcap", R, seed=2)
    (d / "q.nmea").write_text(nmea_log(Q, gps_minus_rec_s=2.0, seed=1))
    (d / "r.nmea").write_text(nmea_log(R, gps_minus_rec_s=-1.5, seed=2, phase_s=0.6))
    for name, drv in (("q", Q), ("r", R)):
        assert run("gt", "template", str(d / f"{name}.mcap"), "-o",
                   str(d / f"{name}.landmarks.csv")).exit_code == 0
        made = read_landmarks(d / f"{name}.landmarks.csv")
        filled = landmark_file(drv, POS, name=f"{name}.mcap").replace(recording=made.recording)
        write_landmarks(filled, d / f"{name}.landmarks.csv")
    return d


def test_template(work: Path, tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    result = run("gt", "template", str(work / "q.mcap"), "-o", str(out), "--traverse", "sunset1",
                 "--hash")
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and "serial 00000391" in result.output
    lf = read_landmarks(out)
    assert lf.traverse == "sunset1" and lf.recording.start_us == Q.start_us
    assert lf.recording.sha256 is not None
    assert_one_line_error(run("gt", "template", str(work / "q.mcap"), "-o", str(out)),
                          "already exists", "--overwrite")
    assert run("gt", "template", str(work / "q.mcap"), "-o", str(out), "--overwrite").exit_code == 0
    (tmp_path / "bad.mcap").write_text("nope")
    assert_one_line_error(run("gt", "template", str(tmp_path / "bad.mcap"), "-o",
                              str(tmp_path / "x.csv")), "cannot read recording")


def test_interpolate_with_recordings(work: Path, tmp_path: Path) -> None:
    out = tmp_path / "gt.csv"
    result = run("gt", "interpolate", "--query", str(work / "q.landmarks.csv"),
                 "--reference", str(work / "r.landmarks.csv"),
                 "--query-recording", str(work / "q.mcap"),
                 "--reference-recording", str(work / "r.mcap"), "-o", str(out))
    assert result.exit_code == 0, result.output
    assert "stationary (detected) 1 period(s)" in result.output
    assert "matched   5 landmarks" in result.output and "wrote" in result.output
    gt = read_ground_truth(out)
    t = read_landmarks(work / "q.landmarks.csv").times_us
    moving_us = int(t[-1] - t[0]) - 10_000_000  # the 10 s stop, detected to within a bin
    assert gt.method == "landmarks" and abs(len(gt) - (moving_us // 1_000_000 + 1)) <= 1
    assert gt.params["query_stationary_source"] == "detected"


def test_interpolate_json_and_options(work: Path, tmp_path: Path) -> None:
    out = tmp_path / "gt.json"
    result = run("gt", "interpolate", "--query", str(work / "q.landmarks.csv"),
                 "--reference", str(work / "r.landmarks.csv"), "--dt-s", "2", "--stationary",
                 "none", "-o", str(out), "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["places"] == len(read_ground_truth(out)) and data["query_stationary_us"] == []
    assert read_ground_truth(out).dt_s == 2.0


def test_interpolate_bad_inputs(work: Path, tmp_path: Path) -> None:
    text = (work / "q.landmarks.csv").read_text().splitlines()
    rows = [i for i, ln in enumerate(text) if ln.startswith("L00")]
    text[rows[1]], text[rows[2]] = text[rows[2]], text[rows[1]]  # out of order
    (tmp_path / "swapped.csv").write_text("\n".join(text) + "\n")
    args = ["--reference", str(work / "r.landmarks.csv"), "-o", str(tmp_path / "gt.csv")]
    assert_one_line_error(run("gt", "interpolate", "--query", str(tmp_path / "swapped.csv"), *args),
                          f"line {rows[2] + 1}", "not after")
    assert not (tmp_path / "gt.csv").exists()
    # Applied to the wrong recording.
    assert_one_line_error(run("gt", "interpolate", "--query", str(work / "q.landmarks.csv"),
                              "--query-recording", str(work / "r.mcap"), *args),
                          "another recording")
    # A landmark only in the query.
    extra = (work / "q.landmarks.csv").read_text() + "X9,3.0,,\n"
    (tmp_path / "extra.csv").write_text(extra.replace("L001,", "L001,", 1))
    lines = (work / "q.landmarks.csv").read_text().splitlines()
    lines.insert(rows[0] + 1, "X9,3.0,,")
    (tmp_path / "extra.csv").write_text("\n".join(lines) + "\n")
    assert_one_line_error(run("gt", "interpolate", "--query", str(tmp_path / "extra.csv"), *args),
                          "'X9'", "--allow-unmatched")
    ok = run("gt", "interpolate", "--query", str(tmp_path / "extra.csv"), "--allow-unmatched",
             *args)
    assert ok.exit_code == 0 and "ignored   unmatched query: X9" in ok.output
    assert_one_line_error(run("gt", "interpolate", "--query", str(work / "q.landmarks.csv"), *args),
                          "already exists")


def test_from_gps(work: Path, tmp_path: Path) -> None:
    out = tmp_path / "gps.csv"
    result = run("gt", "from-gps", "--query", str(work / "q.nmea"), "--reference",
                 str(work / "r.nmea"), "--query-offset-s", "-2", "--reference-offset-s", "1.5",
                 "--query-recording", str(work / "q.mcap"), "--reference-recording",
                 str(work / "r.mcap"), "--refine", "-o", str(out))
    assert result.exit_code == 0, result.output
    assert "valid fixes" in result.output and "matched" in result.output
    gt = read_ground_truth(out)
    assert gt.method == "gps" and gt.query is not None and gt.query.start_us == Q.start_us
    assert gt.has_positions and float(gt.dist_m.max()) < 3.0
    js = run("gt", "from-gps", "--query", str(work / "q.nmea"), "--reference", str(work / "r.nmea"),
             "--query-offset-s", "-2", "--reference-offset-s", "1.5", "-o",
             str(tmp_path / "g2.csv"), "--json")
    assert js.exit_code == 0 and json.loads(js.output)["query_nmea"]["void"] == 2
    assert_one_line_error(
        run("gt", "from-gps", "--query", str(work / "q.nmea"), "--reference", str(work / "r.nmea"),
            "--query-offset-s", "-5000", "--query-recording", str(work / "q.mcap"), "-o",
            str(tmp_path / "g3.csv")), "set the clock offset")


def test_check(work: Path, tmp_path: Path) -> None:
    ok = run("gt", "check", str(work / "q.landmarks.csv"), str(work / "r.landmarks.csv"),
             "--recording", str(work / "q.mcap"), "--recording", str(work / "r.mcap"))
    assert ok.exit_code == 0, ok.output
    assert "landmark pair: 0 error(s)" in ok.output and "ok" in ok.output
    wrong = run("gt", "check", str(work / "q.landmarks.csv"), "--recording", str(work / "r.mcap"))
    assert wrong.exit_code == 1 and "error: " in wrong.output and "line 4" in wrong.output
    data = json.loads(run("gt", "check", str(work / "q.landmarks.csv"), "--recording",
                          str(work / "r.mcap"), "--json").output)
    assert data["ok"] is False and data["problems"][0]["line"] == 4
    sparse = tmp_path / "sparse.csv"
    lf = read_landmarks(work / "q.landmarks.csv")
    write_landmarks(lf.replace(landmarks=lf.landmarks[:1]), sparse)
    assert run("gt", "check", str(sparse)).exit_code == 0           # a warning only ...
    assert run("gt", "check", str(sparse), "--strict").exit_code == 1  # ... fails with --strict
    run("gt", "interpolate", "--query", str(work / "q.landmarks.csv"), "--reference",
        str(work / "r.landmarks.csv"), "-o", str(tmp_path / "gt.csv"))
    table = run("gt", "check", str(tmp_path / "gt.csv"))
    assert table.exit_code == 0 and "ground-truth: 0 error(s)" in table.output


def test_compare(work: Path, tmp_path: Path) -> None:
    lm, gps = tmp_path / "lm.csv", tmp_path / "gps.csv"
    assert run("gt", "interpolate", "--query", str(work / "q.landmarks.csv"), "--reference",
               str(work / "r.landmarks.csv"), "--query-recording", str(work / "q.mcap"),
               "--reference-recording", str(work / "r.mcap"), "-o", str(lm)).exit_code == 0
    assert run("gt", "from-gps", "--query", str(work / "q.nmea"), "--reference",
               str(work / "r.nmea"), "--query-offset-s", "-2", "--reference-offset-s", "1.5",
               "--query-recording", str(work / "q.mcap"), "--reference-recording",
               str(work / "r.mcap"), "--refine", "-o", str(gps)).exit_code == 0
    result = run("gt", "compare", str(lm), str(gps), "--plot", str(tmp_path / "cmp.png"))
    assert result.exit_code == 0, result.output
    assert "seconds   median" in result.output and "metres    median" in result.output
    assert (tmp_path / "cmp.png").read_bytes()[:4] == b"\x89PNG"
    data = json.loads(run("gt", "compare", str(lm), str(gps), "--json").output)
    assert data["median_m"] < 5.0 and data["compared"] > 10
    with_track = json.loads(run("gt", "compare", str(lm), str(lm), "--reference-nmea",
                                str(work / "r.nmea"), "--reference-offset-s", "1.5",
                                "--json").output)
    assert with_track["worst_s"] == 0.0 and with_track["worst_m"] == 0.0
    assert_one_line_error(run("gt", "compare", str(lm), str(work / "q.landmarks.csv")),
                          f"{work / 'q.landmarks.csv'} is a landmark file, not a ground-truth "
                          "table")


def test_stationary(work: Path) -> None:
    result = run("gt", "stationary", str(work / "q.mcap"))
    assert result.exit_code == 0, result.output
    assert "stopped" in result.output and "total     1 period(s)" in result.output
    data = json.loads(run("gt", "stationary", str(work / "q.mcap"), "--nmea", str(work / "q.nmea"),
                          "--gps-offset-s", "-2", "--json").output)
    assert data["signals"] == ["events", "imu", "gps"] and len(data["periods"]) == 1
    assert abs(data["periods"][0]["start_us"] - Q.stops[0][0]) <= 1_000_000
    assert_one_line_error(run("gt", "stationary", str(work / "q.mcap"), "--signals", "sonar"),
                          "unknown stationary signal")


def test_help_lists_the_commands() -> None:
    result = run("gt", "--help")
    for name in ("template", "interpolate", "from-gps", "check", "compare", "stationary"):
        assert name in result.output


def test_the_guide_example_pair(tmp_path: Path) -> None:
    folder = Path(__file__).resolve().parents[2] / "annotation" / "templates"
    q, r = folder / "example-query.landmarks.csv", folder / "example-reference.landmarks.csv"
    out = tmp_path / "gt.csv"
    # L006 is marked in the query only (hidden by a truck in the reference).
    assert_one_line_error(run("gt", "interpolate", "--query", str(q), "--reference", str(r),
                              "-o", str(out)), "line 17 (landmark 'L006')")
    result = run("gt", "interpolate", "--query", str(q), "--reference", str(r),
                 "--allow-unmatched", "-o", str(out))
    assert result.exit_code == 0, result.output
    assert "stationary (file) 1 period(s), 22.0 s" in result.output
    gt = read_ground_truth(out)
    assert len(gt) == 162 and gt.from_landmark[0] == "L000" and gt.to_landmark[-1] == "L008"
    check = run("gt", "check", str(q), str(r), "--allow-unmatched")
    assert check.exit_code == 0 and "0 error(s)" in check.output


@pytest.mark.parametrize("suffix", [".csv", ".json"])
def test_a_table_and_a_landmark_file_are_told_apart(work: Path, tmp_path: Path,
                                                    suffix: str) -> None:
    table = tmp_path / f"gt{suffix}"
    made = run("gt", "interpolate", "--query", str(work / "q.landmarks.csv"),
               "--reference", str(work / "r.landmarks.csv"), "-o", str(table))
    assert made.exit_code == 0, made.output
    landmarks = tmp_path / f"q.landmarks{suffix}"
    write_landmarks(read_landmarks(work / "q.landmarks.csv"), landmarks)
    # A table where landmarks are expected ...
    assert_one_line_error(
        run("gt", "interpolate", "--query", str(table), "--reference",
            str(work / "r.landmarks.csv"), "-o", str(tmp_path / "out.csv")),
        f"error: {table}: this is a ground-truth table, not a landmark file; make a landmark "
        "file with `evpr-dataset gt template RECORDING.mcap -o FILE`")
    # ... and a landmark file where a table is expected.
    assert_one_line_error(
        run("gt", "compare", str(landmarks), str(table)),
        f"error: {landmarks} is a landmark file, not a ground-truth table; make one with "
        "`evpr-dataset gt interpolate --query Q.landmarks.csv --reference R.landmarks.csv "
        "-o gt.csv`")


@pytest.mark.parametrize(("args", "option"), [
    (["interpolate", "--query", "{q}", "--reference", "{r}", "-o", "{out}", "--dt-s", "0"],
     "--dt-s"),
    (["from-gps", "--query", "{qn}", "--reference", "{rn}", "-o", "{out}", "--window-fixes",
      "0"], "--window-fixes"),
    (["from-gps", "--query", "{qn}", "--reference", "{rn}", "-o", "{out}",
      "--initial-fraction", "3"], "--initial-fraction"),
    (["from-gps", "--query", "{qn}", "--reference", "{rn}", "-o", "{out}", "--max-dist-m",
      "-1"], "--max-dist-m"),
    (["stationary", "{qm}", "--bin-s", "0"], "--bin-s"),
    (["stationary", "{qm}", "--min-duration-s", "-1"], "--min-duration-s"),
    (["check", "{q}", "{r}", "--max-speed-ratio", "0.5"], "--max-speed-ratio"),
    (["compare", "{q}", "{r}", "--max-gap-s", "-1"], "--max-gap-s"),
    (["compare", "{q}", "{r}", "--plot", "{out}.out"], "--plot"),
])
def test_out_of_range_options_are_named_as_options(work: Path, tmp_path: Path,
                                                   args: list[str], option: str) -> None:
    names = {"q": work / "q.landmarks.csv", "r": work / "r.landmarks.csv",
             "qn": work / "q.nmea", "rn": work / "r.nmea", "qm": work / "q.mcap",
             "out": tmp_path / "gt.csv"}
    result = run("gt", *(a.format(**names) for a in args))
    assert result.exit_code == 2, result.output  # a usage error, like other bad option values
    assert f"Invalid value for '{option}'" in result.output
    assert "Traceback" not in result.output
    assert not re.search(r"\b[a-z]+_[a-z_]+ ?=", result.output), result.output  # no dt_s=
    assert not (tmp_path / "gt.csv").exists()
