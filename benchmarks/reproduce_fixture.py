"""The Brisbane-Event-VPR recipe end to end on its miniature copy: stage times and peak RSS.

    python benchmarks/reproduce_fixture.py [--seconds 14] [--places 3] [--warmup 0]
        [--traverse sunset2] [--grey] [--firenet-weights PATH] [--out DIR]

Builds the miniature dataset (:func:`evpr_dataset.datasets.brisbane_fixture.build_fixture`:
six ROS 1 bags in the published layout, hot-pixel lists, NMEA logs along the simulated
route, a catalog with their md5 sums), serves it on 127.0.0.1 with Python's own HTTP
server, and runs the three commands a user runs, each in its own process so that its time
and peak memory are its own:

* ``fetch``   — ``evpr-dataset dataset fetch CATALOG DIR --base-url http://127.0.0.1:…``
  (the real download code: md5 while downloading, rename after the check);
* ``prepare`` — ``evpr-dataset dataset prepare CATALOG DIR`` (import, hot pixels, bursts,
  the published GPS rules, ground truth per pair);
* ``eval``    — ``evpr-dataset eval --preset fischer2020 --data DIR`` on ``--traverse``
  (and the notebook pair), FireNet in colour unless ``--grey``.

FireNet weights: ``--firenet-weights``, else the shared ``firenet_1000`` weights when
``../shared`` is there, else random weights (the timing is the same; the figures are not
meaningful either way on a fixture this small, which the preset's report says).

The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import json
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evpr_dataset.datasets.brisbane_fixture import build_fixture
from evpr_dataset.vpr.firenet import FIRENET_SHAPES, save_firenet_npz

SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL_BAG = SHARED / "event_data" / "derived" / "davis346_emlb_demo-01_first200ms_dvs_msgs.bag"
SHARED_WEIGHTS = SHARED / "weights" / "firenet" / "firenet_1000_state_dict.npz"


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: Any) -> None:
        """Keep the benchmark's output to its figures."""


def _serve(folder: Path) -> tuple[http.server.ThreadingHTTPServer, str]:
    handler = functools.partial(_QuietHandler, directory=str(folder))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, f"http://127.0.0.1:{httpd.server_address[1]}/"


def _stage(name: str, argv: list[str]) -> dict[str, Any]:
    """Run one command in a child process: wall s, CPU s and peak RSS of the child."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", "from evpr_dataset.cli import main; main()",
                           "--quiet", *argv],
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"{name} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    # ru_maxrss of children is the largest child so far; stages grow in size, so it is this one's.
    return {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
            "peak_rss_mb": round(after.ru_maxrss / 1024.0, 1), "stdout": proc.stdout}


def _weights(args: argparse.Namespace, work: Path) -> tuple[Path, str]:
    if args.firenet_weights is not None:
        return args.firenet_weights, "given"
    if SHARED_WEIGHTS.is_file():
        return SHARED_WEIGHTS, "shared firenet_1000"
    rng = np.random.default_rng(0)
    path = work / "random_firenet.npz"
    save_firenet_npz({k: (rng.standard_normal(s) * 0.2).astype(np.float32)
                      for k, s in FIRENET_SHAPES.items()}, path)
    return path, "random"


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (see the module docstring)."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seconds", type=float, default=14.0, help="length of each traverse")
    ap.add_argument("--places", type=int, default=3, help="places per pair in the eval")
    ap.add_argument("--warmup", type=int, default=0, help="FireNet warm-up windows")
    ap.add_argument("--traverse", default="sunset2", help="query traverse of the eval")
    ap.add_argument("--grey", action="store_true", help="FireNet in grey, not colour")
    ap.add_argument("--firenet-weights", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None, help="keep the files here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="evpr-reproduce-") as tmp:
        work = args.out or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        fixture_dir, data, out = work / "fixture", work / "data", work / "eval"
        t0 = time.perf_counter()
        build_fixture(fixture_dir, seconds=args.seconds,
                      real_bag=REAL_BAG if REAL_BAG.is_file() else None)
        stages: dict[str, Any] = {"build_fixture": {"wall_s": round(time.perf_counter() - t0, 2)}}
        catalog = str(fixture_dir / "catalog.json")
        httpd, url = _serve(fixture_dir)
        try:
            stages["fetch"] = _stage("fetch", ["dataset", "fetch", catalog, str(data),
                                               "--base-url", url])
        finally:
            httpd.shutdown()
        stages["prepare"] = _stage("prepare", ["dataset", "prepare", catalog, str(data)])
        weights, kind = _weights(args, work)
        stages["eval"] = _stage("eval", [
            "eval", "--preset", "fischer2020", "--data", str(data), "--catalog", catalog,
            "--firenet-weights", str(weights), "--traverse", args.traverse,
            "--places", str(args.places), "--firenet-warmup", str(args.warmup),
            *(["--grey"] if args.grey else []), "--no-plots", "--out", str(out)])
        size = sum(p.stat().st_size for p in fixture_dir.iterdir() if p.is_file())
    for name, s in stages.items():
        extra = "" if "cpu_s" not in s else f", {s['cpu_s']:.1f} s CPU, {s['peak_rss_mb']:.0f} MB"
        print(f"{name:14s} {s['wall_s']:7.1f} s wall{extra}")
    total = sum(s["wall_s"] for s in stages.values())
    print(f"{'total':14s} {total:7.1f} s wall (fixture {size / 1e6:.0f} MB, FireNet {kind})")
    summary = {"benchmark": "reproduce_fixture", "seconds": args.seconds, "places": args.places,
               "warmup": args.warmup, "color": not args.grey, "fixture_mb": round(size / 1e6, 1),
               "weights": kind, "total_wall_s": round(total, 2),
               "stages": {k: {kk: vv for kk, vv in v.items() if kk != "stdout"}
                          for k, v in stages.items()}}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
