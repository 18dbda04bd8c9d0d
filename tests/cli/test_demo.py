"""``evpr-dataset demo``: the whole pipeline end to end on the mocked camera (--quick)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner, Result

import evpr_dataset.cli.demo as demo_cli
from evpr_dataset.cli.main import cli
from evpr_dataset.demo import QUICK_ROUTE_M, DemoOptions, ground_truth_accuracy, simulated_traverse
from evpr_dataset.demo.report import FORMAT
from evpr_dataset.groundtruth import read_ground_truth, read_landmarks, recording_identity
from evpr_dataset.recording import RecordingReader
from evpr_dataset.vpr.report import validate_report

# The end-to-end checks share one quick demo (about a minute on two cores): they are marked
# slow and run apart from the default suite (pytest -m slow).  The checks below them stand
# in a fake for run_demo, or stop before it starts.


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Result, Path]:
    """One quick demo, shared by the end-to-end checks."""
    out = tmp_path_factory.mktemp("demo") / "out"
    result = CliRunner().invoke(cli, ["demo", "--quick", "--out", str(out)])
    return result, out


@pytest.mark.slow
def test_quick_demo_runs_every_stage(quick: tuple[Result, Path]) -> None:
    result, out = quick
    assert result.exit_code == 0, result.output
    for k in range(1, 7):
        assert f"[{k}/6]" in result.stderr
    assert "through the mocked DAVIS346 and the real driver (mock://?scene=route" in result.stderr
    stdout = result.stdout
    assert "sunset_vs_day:" in stdout and "P@100R 2020 (≤5)" in stdout
    for name in ("N0.1", "N0.3", "N0.6", "N0.8", "T44ms", "T66ms", "T88ms", "T120ms", "T140ms",
                 "ensemble_mean", "aps_frames"):
        assert f"\n{name} " in stdout
    assert "The mean ensemble of the window sets (the paper's method)" in stdout
    assert "best single window set" in stdout
    assert f"report: {out / 'demo.md'}" in stdout
    for name in ("day.mcap", "sunset.mcap", "day.landmarks.csv", "sunset.landmarks.csv",
                 "gt.csv", "gt_truth.csv", "eval.yaml", "eval/report.json", "eval/report.md",
                 "eval/plots/bars.png", "plots/gt_vs_truth.png", "cleaning/day/summary.json",
                 "cleaning/sunset/hot_pixels.txt", "demo.md", "demo.json"):
        assert (out / name).is_file(), name
    assert not list(out.glob("*.raw.mcap"))  # deleted once cleaned (no --keep-raw)


@pytest.mark.slow
def test_quick_demo_reports_what_the_benchmark_measured(quick: tuple[Result, Path]) -> None:
    _, out = quick
    report = json.loads((out / "eval" / "report.json").read_text())
    validate_report(report)
    demo = json.loads((out / "demo.json").read_text())
    assert demo["format"] == FORMAT
    assert demo["options"]["route_m"] == QUICK_ROUTE_M
    verdict = demo["ensemble_vs_best_window"]
    (pair,) = report["pairs"]
    scores = {m["name"]: m["metrics"]["p100r_2020"] for m in pair["methods"]}
    windows = [m["name"] for m in pair["methods"] if m["kind"] == "window"]
    assert len(windows) == 9
    best = max(windows, key=lambda w: scores[w])
    assert verdict["best_window"] == best
    assert verdict["best_window_score"] == scores[best]
    assert verdict["ensemble_score"] == scores["ensemble_mean"]
    expected = ("better" if scores["ensemble_mean"] > scores[best] else
                "equal" if scores["ensemble_mean"] == scores[best] else "worse")
    assert verdict["verdict"] == expected
    assert verdict["sentence"] in (out / "demo.md").read_text()
    assert demo["benchmark"]["methods"]["ensemble_mean"]["p100r_2020"] == scores["ensemble_mean"]


@pytest.mark.slow
def test_quick_demo_recordings(quick: tuple[Result, Path]) -> None:
    _, out = quick
    demo = json.loads((out / "demo.json").read_text())
    for t in demo["traverses"]:
        cap = t["capture"]
        assert cap["stop_reason"] == "duration" and cap["dropped_transfers"] == 0
        assert cap["events"] > 1_000_000 and cap["frames"] > 500
        path = out / t["recording"]
        traverse, origin = simulated_traverse(path)
        assert origin == t["scene_origin_unix_us"]
        assert traverse.condition.name == t["condition"] and traverse.seed == t["seed"]
        with RecordingReader(path) as rec:
            s = rec.summary()
            cleaning = rec.metadata["evpr.cleaning"]
            device = rec.metadata["evpr.device"]
            frames = list(rec.iter_frames())
        assert s.complete and s.events == t["cleaning"]["events_out"] == cleaning["events_out"]
        assert cleaning["events_in"] == cap["events"] > s.events
        assert device["url"] == t["url"]
        # the capture covered exactly the traverse, from its origin
        assert device["clock"]["device_zero_unix_us"] == origin
        assert s.start_us is not None and s.end_us is not None
        assert origin <= s.start_us and s.end_us <= origin + traverse.duration_us
        assert s.end_us > origin + traverse.duration_us - 50_000
        # frames follow the camera registers, which the demo set to the condition's exposure
        assert {f.exposure_us for f in frames} == {traverse.condition.exposure_us}
        lf = read_landmarks(out / t["landmarks_file"], recording=recording_identity(path))
        assert len(lf.landmarks) == t["landmarks"] >= 2


@pytest.mark.slow
def test_quick_demo_ground_truth_against_the_truth(quick: tuple[Result, Path]) -> None:
    # The whole chain (driver clock anchor, cleaning, landmark files, detected stops,
    # interpolation) against the simulator's exact truth, rebuilt from the recordings.
    _, out = quick
    gt = read_ground_truth(out / "gt.csv")
    query, q0 = simulated_traverse(out / "sunset.mcap")
    reference, r0 = simulated_traverse(out / "day.mcap")
    acc = ground_truth_accuracy(gt, query, reference, q0, r0)
    assert acc.places == len(gt) >= 10
    assert acc.median_s < 0.5 and acc.median_m < 3.0
    assert acc.worst_s < 3.0 and acc.worst_m < 15.0
    assert abs(acc.error_s[0]) < 0.6  # place 0 is the first landmark: annotator jitter only
    demo = json.loads((out / "demo.json").read_text())
    assert demo["ground_truth"]["accuracy"] == pytest.approx(acc.to_dict())
    truth = read_ground_truth(out / "gt_truth.csv")
    assert np.array_equal(truth.query_t_us, gt.query_t_us)
    assert np.median(np.abs(truth.reference_t_us - gt.reference_t_us)) / 1e6 == pytest.approx(
        acc.median_s, abs=0.05)


@pytest.mark.slow
def test_a_second_run_needs_overwrite(quick: tuple[Result, Path]) -> None:
    _, out = quick
    before = (out / "demo.json").read_bytes()
    result = CliRunner().invoke(cli, ["demo", "--quick", "--out", str(out)])
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines() == [
        f"error: {out} already holds demo output (gt.csv); choose another --out or pass "
        "--overwrite"]
    assert (out / "demo.json").read_bytes() == before


def test_existing_output_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "gt.csv").write_text("mine\n")
    result = CliRunner().invoke(cli, ["demo", "--quick", "--out", str(out)])
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines() == [
        f"error: {out} already holds demo output (gt.csv); choose another --out or pass "
        "--overwrite"]
    assert [p.name for p in out.iterdir()] == ["gt.csv"]
    assert (out / "gt.csv").read_text() == "mine\n"


@pytest.mark.parametrize(("args", "code", "message"), [
    (["--conditions", "day"], 2, "give two conditions, reference,query"),
    (["--conditions", "day,noon"], 1, "error: unknown condition 'noon'"),
    (["--route-m", "50"], 1, "error: route length 50.0 m is outside [100, 10000] m"),
    (["--seed", "-1"], 2, "-1 is not in the range x>=0"),
    (["--landmark-spacing-m", "0"], 2,
     "Invalid value for '--landmark-spacing-m': 0.0 is not in the range x>0."),
    (["--landmark-spacing-m", "-5"], 2, "-5.0 is not in the range x>0"),
    (["--landmark-spacing-m", "nan"], 2, "'--landmark-spacing-m': nan is not a finite number"),
    (["--stationary", "gps"], 2, "'gps' is not one of 'detect', 'file'"),
])
def test_bad_options(tmp_path: Path, args: list[str], code: int, message: str) -> None:
    result = CliRunner().invoke(cli, ["demo", "--out", str(tmp_path / "o"), *args])
    assert result.exit_code == code
    assert message in result.stderr
    assert "Traceback" not in result.output
    assert not (tmp_path / "o").exists()


class _Fake:
    """Stands in for run_demo: records the options, returns the report files in ``out``."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.calls: list[tuple[DemoOptions, bool, Any]] = []

    def __call__(self, options: DemoOptions, *, log: Any = None, progress: Any = None) -> Any:
        self.calls.append((options, log is not None, progress))
        if log is not None:
            log("[1/6] stage")
        acc = SimpleNamespace(median_s=0.1, median_m=0.2, worst_s=0.3, worst_m=0.4, places=5)
        return SimpleNamespace(
            report_json=self.out / "demo.json", report_md=self.out / "demo.md",
            table="TABLE", ensemble=SimpleNamespace(sentence="SENTENCE"), accuracy=acc,
            eval_report=SimpleNamespace(markdown=self.out / "eval" / "report.md"),
            timings_s={"total": 12.0})


def test_options_reach_the_library(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = _Fake(tmp_path)
    monkeypatch.setattr(demo_cli, "run_demo", fake)
    runner = CliRunner()
    assert runner.invoke(cli, ["demo"]).exit_code == 0
    assert runner.invoke(cli, ["demo", "--quick"]).exit_code == 0
    assert runner.invoke(cli, ["demo", "--quick", "--route-m", "150", "--seed", "4",
                               "--conditions", "night, morning", "--landmark-spacing-m", "12.5",
                               "--stationary", "file", "--keep-raw", "--no-plots",
                               "--overwrite", "--out", "x"]).exit_code == 0
    (default, _, _), (quick_opts, _, _), (custom, _, _) = fake.calls
    assert default == DemoOptions() and default.route_m == 600.0
    assert quick_opts == DemoOptions(route_m=QUICK_ROUTE_M)
    assert custom == DemoOptions(out_dir=Path("x"), route_m=150.0, seed=4,
                                 conditions=("night", "morning"), landmark_spacing_m=12.5,
                                 stationary="file", keep_raw=True, plots=False, overwrite=True)


def test_json_and_quiet(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # --json prints demo.json as run_demo left it (its content is the slow checks' to test)
    out = tmp_path
    (out / "demo.json").write_text(json.dumps({"format": FORMAT, "places": 5}, indent=2) + "\n")
    fake = _Fake(out)
    monkeypatch.setattr(demo_cli, "run_demo", fake)
    runner = CliRunner()
    as_json = runner.invoke(cli, ["demo", "--json", "--quiet"])
    assert as_json.exit_code == 0
    assert json.loads(as_json.stdout)["format"] == "evpr-demo-report"
    assert as_json.stdout == (out / "demo.json").read_text()
    assert as_json.stderr == ""
    assert fake.calls[-1][1:] == (False, False)  # no log lines, no progress bars
    plain = runner.invoke(cli, ["demo"])
    assert plain.stderr == "[1/6] stage\n"
    assert plain.stdout.splitlines()[1:4] == [
        "TABLE", "", "SENTENCE"]
    assert ("ground truth vs the simulator's truth: median 0.10 s / 0.20 m, worst 0.30 s / "
            "0.40 m over 5 places") in plain.stdout


def test_help() -> None:
    runner = CliRunner()
    assert "The whole pipeline on two simulated traverses." in runner.invoke(cli, ["--help"]).output
    text = runner.invoke(cli, ["demo", "--help"]).output
    for option in ("--out", "--route-m", "--seed", "--quick", "--conditions", "--overwrite",
                   "--keep-raw", "--stationary", "--json"):
        assert option in text
