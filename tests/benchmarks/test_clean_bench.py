"""benchmarks/clean.py's options: a run without the filters' side-by-side table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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
