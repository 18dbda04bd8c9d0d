"""benchmarks/clean.py's options: a run without the filters' side-by-side table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_dv_events_0_skips_the_side_by_side_table(tmp_path: Path) -> None:
    # No streaming size, no profile, no in-memory part: only the table would run, and
    # with no events its rates divided by zero.
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "clean.py"), "--sizes", "--chains",
         "--skip-in-memory", "--profile-events", "0", "--dv-events", "0",
         "--workdir", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "filters_side_by_side" not in results
    assert "side by side" not in proc.stdout
    assert results["streaming"] == []


@pytest.mark.slow  # seven cleaning processes, each loading numba
def test_repeat_reports_the_median_run_and_every_rate(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "clean.py"), "--sizes", "2e5",
         "--chains", "ba_only", "--compressions", "lz4", "--repeat", "3",
         "--skip-in-memory", "--profile-events", "0", "--dv-events", "0",
         "--workdir", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    row = json.loads(proc.stdout.strip().splitlines()[-1])["streaming"][0]
    for key in ("ba_only", "ba_only_lz4"):
        rates = row[key]["rates"]
        assert len(rates) == 3 and rates == sorted(rates)
        assert row[key]["mev_s"] == rates[1]  # the median run's figures
    assert "median of 3 runs" in proc.stdout
    assert list(tmp_path.iterdir()) == []  # every output and the input removed


def test_repeat_must_be_positive(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "clean.py"), "--repeat", "0"],
        capture_output=True, text=True, cwd=ROOT, timeout=300, check=False)
    assert proc.returncode == 2 and "--repeat 0" in proc.stderr
