"""The claim study (benchmarks/claim.py) end to end at its smallest size.

Two pairs of short simulated routes (8 places each) go through simulation, cleaning,
``eval``'s pipeline and the study's statistics; the test checks the table's structure and
recomputes figures from the pipeline's own distance matrices, so a table that did not come
from the results fails.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks import claim
from evpr_dataset.vpr.metrics import match_errors, precision_at_100_recall

ARGS = ["--pairs", "2", "--places", "8", "--spacing-m", "10", "--quiet",
        "--model-reconstructions", "event_count"]


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("claim")
    report = claim.run_study(claim.parse_args([*ARGS, "--out", str(out)]))
    return report, out


@pytest.mark.slow
def test_table_has_every_comparison_beside_the_paper(study: tuple[dict[str, Any], Path]) -> None:
    report, _ = study
    labels = [r["label"] for r in report["table"]]
    assert labels[:5] == [
        "mean ensemble vs best window (post hoc)", "mean ensemble vs best window (held out)",
        "mean ensemble vs the windows' mean", "approximate ensemble vs mean ensemble",
        "majority voting vs mean ensemble"]
    assert "model-based ensemble vs its members' mean" in labels
    paper = {r["label"]: r["paper"] for r in report["table"]}
    assert paper["mean ensemble vs best window (post hoc)"] == {"mean": 0.349, "std": 0.113}
    assert paper["mean ensemble vs the windows' mean"] == {"mean": 0.433, "std": 0.129}
    for row in report["table"]:
        assert row["ours"] is not None and row["ours"]["n"] == 2
        assert len(row["per_pair"]) == 2
    settings = report["settings"]
    assert settings["pairs"] == 2 and settings["places"] == 8
    assert settings["model_based_models"] == [settings["reconstruction"], "event_count"]
    assert report["wall_s"] > 0 and report["peak_rss_mb"] > 0
    md = claim.markdown({k: v for k, v in report.items() if k != "_result"})
    assert "| mean ensemble vs best window (post hoc) | +34.9 ± 11.3 % |" in md


@pytest.mark.slow
def test_gains_and_misses_are_recomputed_from_the_distance_matrices(
        study: tuple[dict[str, Any], Path]) -> None:
    report, _ = study
    result = report["_result"]
    rows = {r["label"]: r for r in report["table"]}
    over_best, over_mean, misses = [], [], 0
    for pair in result.pairs:
        tol = pair.method("ensemble_mean").metrics.tolerance
        ens = precision_at_100_recall(pair.method("ensemble_mean").distances, pair.gt, tol)
        windows = [precision_at_100_recall(pair.method(w).distances, pair.gt, tol)
                   for w in claim.WINDOWS]
        over_best.append((ens - max(windows)) / max(windows))
        over_mean.append((ens - np.mean(windows)) / np.mean(windows))
        wrong = np.stack([match_errors(pair.method(w).distances, pair.gt) > tol
                          for w in claim.WINDOWS])
        misses += int(wrong.all(axis=0).sum())
    np.testing.assert_allclose(rows["mean ensemble vs best window (post hoc)"]["per_pair"],
                               over_best)
    np.testing.assert_allclose(rows["mean ensemble vs the windows' mean"]["per_pair"],
                               over_mean)
    ours = rows["mean ensemble vs best window (post hoc)"]["ours"]
    assert ours["mean"] == pytest.approx(np.mean(over_best))
    assert ours["std"] == pytest.approx(np.std(over_best, ddof=1))
    assert report["summary"]["all_windows_miss"] == misses


@pytest.mark.slow
def test_aps_frames_are_a_member_recomputed_from_the_distance_matrices(
        study: tuple[dict[str, Any], Path]) -> None:
    report, _ = study
    result = report["_result"]
    rows = {r["label"]: r for r in report["table"]}
    gains = []
    for pair, figures in zip(result.pairs, report["pairs"], strict=True):
        tol = pair.method("ensemble_mean").metrics.tolerance
        aps = precision_at_100_recall(pair.method("aps_frames").distances, pair.gt, tol)
        with_aps = precision_at_100_recall(
            pair.method("ensemble_mean_with_aps").distances, pair.gt, tol)
        best = max([aps] + [precision_at_100_recall(pair.method(w).distances, pair.gt, tol)
                            for w in claim.WINDOWS])
        assert figures["aps_frames"] == pytest.approx(aps)
        assert figures["best_member_with_aps"] == pytest.approx(best)
        gains.append((with_aps - best) / best)
    np.testing.assert_allclose(
        rows["mean ensemble + APS frames vs best member (post hoc)"]["per_pair"], gains)
    prepared = report["prepared"]
    assert all(p[role]["frames"] > 0 for p in prepared
               for role in ("reference", "query"))


@pytest.mark.slow
def test_held_out_window_is_chosen_on_the_other_pair(study: tuple[dict[str, Any], Path]) -> None:
    report, _ = study
    first, second = report["pairs"]
    for this, other in ((first, second), (second, first)):
        best_elsewhere = max(other["windows"].values())
        assert other["windows"][this["held_out_window"]] == best_elsewhere
        assert this["held_out_score"] == this["windows"][this["held_out_window"]]


@pytest.mark.slow
def test_main_writes_the_report_and_ends_with_one_json_line(
        study: tuple[dict[str, Any], Path], capsys: pytest.CaptureFixture[str]) -> None:
    _, out = study
    assert claim.main([*ARGS, "--out", str(out)]) == 0  # recordings and cache reused
    last = capsys.readouterr().out.strip().splitlines()[-1]
    summary = json.loads(last)
    assert summary["benchmark"] == "claim"
    saved = json.loads((out / "claim.json").read_text(encoding="utf-8"))
    assert all(p["reused"] is True for p in saved["prepared"])
    assert saved["table"] == summary["table"]
    assert "## Per pair" in (out / "claim.md").read_text(encoding="utf-8")


def test_held_out_best_needs_another_pair() -> None:
    assert claim.held_out_best({"a": dict.fromkeys(claim.WINDOWS, 0.5)}) == {"a": None}
    scores = {"a": dict.fromkeys(claim.WINDOWS, 0.1), "b": dict.fromkeys(claim.WINDOWS, 0.2)}
    scores["b"]["T88ms"] = 0.9
    scores["a"]["N0.3"] = 0.8
    assert claim.held_out_best(scores) == {"a": "T88ms", "b": "N0.3"}


def test_bad_arguments_are_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        claim.parse_args(["--places", "0"])
    assert exc.value.code == 2
    assert "--places must be at least 1" in capsys.readouterr().err
