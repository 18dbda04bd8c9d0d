"""``eval --preset fischer2020``: the whole recipe on the miniature Brisbane-Event-VPR.

The end-to-end test serves the fixture's files on 127.0.0.1, fetches them with the real
download code, prepares them and runs the preset (FireNet with random weights, so it needs
nothing from ``../shared``); the others check the command line's errors.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cli import cli
from evpr_dataset.datasets.brisbane_fixture import Fixture
from evpr_dataset.datasets.fischer2020 import PAPER_FIGURES
from evpr_dataset.vpr.firenet import FIRENET_SHAPES, save_firenet_npz
from tests.datasets.http_server import FileServer


def _weights(path: Path) -> Path:
    rng = np.random.default_rng(0)
    save_firenet_npz({k: (rng.standard_normal(s) * 0.2).astype(np.float32)
                      for k, s in FIRENET_SHAPES.items()}, path)
    return path


@pytest.mark.slow
def test_fetch_prepare_and_the_preset_end_to_end(brisbane_fixture: Fixture,
                                                tmp_path: Path) -> None:
    files = {p.name: p.read_bytes() for p in brisbane_fixture.directory.iterdir()
             if p.is_file() and p.name != "catalog.json"}
    catalog = brisbane_fixture.directory / "catalog.json"
    data, out = tmp_path / "data", tmp_path / "out"
    runner = CliRunner()
    with FileServer(files) as server:
        fetched = runner.invoke(cli, ["--quiet", "dataset", "fetch", str(catalog), str(data),
                                      "--base-url", server.base_url])
    assert fetched.exit_code == 0, fetched.output
    result = runner.invoke(cli, [
        "--quiet", "eval", "--preset", "fischer2020", "--data", str(data), "--catalog",
        str(catalog), "--firenet-weights", str(_weights(tmp_path / "w.npz")),
        "--traverse", "sunset2", "--places", "3", "--firenet-warmup", "0", "--no-plots",
        "--quiet", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "beside the paper (fischer2020):" in result.output
    doc = json.loads((out / "reproduction.json").read_text(encoding="utf-8"))
    assert doc["settings"]["pairs"] == [["sunset1", "sunset2"], ["sunset2", "sunset1"]]
    assert doc["settings"]["descriptor"] == "sad" and doc["settings"]["color"] is True
    assert any("no NetVLAD weights" in n for n in doc["notes"])
    assert any("no match can miss" in n for n in doc["notes"])
    # Every step of the preparation names its source.
    steps = [s for t in doc["preparation"]["traverses"].values() for s in t["steps"]]
    assert steps and all(s.get("source") for s in steps)
    rows = {r["key"]: r for r in doc["beside_the_paper"]}
    assert rows["mean_over_best"]["paper"] == PAPER_FIGURES["mean_over_best"][0]
    # The run's own figures are the eval report's.
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    notebook = next(p for p in report["pairs"] if p["name"] == "sunset1_vs_sunset2")
    ens = next(m for m in notebook["methods"] if m["name"] == "ensemble_mean")
    assert rows["notebook_ensemble"]["ours"] == pytest.approx(ens["metrics"]["p100r_2020"])
    assert (data / "prepared" / "sunset2.mcap").is_file()
    assert (data / "prepared" / "gt" / "sunset2__sunset1.csv").is_file()


def test_the_preset_needs_data_and_keeps_to_its_own_pairs(tmp_path: Path) -> None:
    runner = CliRunner()
    no_data = runner.invoke(cli, ["eval", "--preset", "fischer2020", "--out", str(tmp_path)])
    assert no_data.exit_code == 2 and "--preset needs --data DIR" in no_data.output
    gt = tmp_path / "gt.csv"
    gt.write_text("x")
    mixed = runner.invoke(cli, ["eval", "--preset", "fischer2020", "--data", str(tmp_path),
                                "--config", str(gt), "--out", str(tmp_path / "o")])
    assert mixed.exit_code == 2 and "--preset builds its own pairs" in mixed.output
    stray = runner.invoke(cli, ["eval", "--data", str(tmp_path), "--out", str(tmp_path / "o")])
    assert stray.exit_code == 2 and "--data go with --preset" in stray.output


def test_the_preset_without_weights_or_data_says_what_to_give(tmp_path: Path) -> None:
    runner = CliRunner()
    no_weights = runner.invoke(cli, ["eval", "--preset", "fischer2020", "--data",
                                     str(tmp_path), "--out", str(tmp_path / "o")])
    assert no_weights.exit_code == 1
    assert "give --firenet-weights PATH" in no_weights.output
    empty = runner.invoke(cli, ["eval", "--preset", "fischer2020", "--data", str(tmp_path),
                                "--firenet-weights", str(_weights(tmp_path / "w.npz")),
                                "--out", str(tmp_path / "o")])
    assert empty.exit_code == 1
    assert "dataset fetch" in empty.output and "Traceback" not in empty.output
    assert not (tmp_path / "o").exists()
    unknown = runner.invoke(cli, ["eval", "--preset", "fischer2020", "--data", str(tmp_path),
                                  "--firenet-weights", str(tmp_path / "w.npz"),
                                  "--traverse", "sunset9", "--out", str(tmp_path / "o")])
    assert unknown.exit_code == 1 and "'sunset9' is not in" in unknown.output
