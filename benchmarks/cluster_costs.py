"""Per-task cost and worker memory of FireNet describe tasks on a Dask cluster.

    python benchmarks/cluster_costs.py --weights firenet_1000_state_dict.npz [--places 4]
        [--workers 1] [--warmup 20] [--window T66ms]

Writes a short synthetic DAVIS346-sized traverse pair (``synthetic_traverses.py``), runs
``eval`` on a ``LocalCluster`` with FireNet (grey, K warm-up windows) and ``sad`` over one
window set, and prints what docs/scale.md projects from: the describe tasks' compute time
on the workers (the scheduler's task stream), the time per FireNet step (a task's time /
its places × (K + 1)), and each worker's peak RSS.  The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from distributed import get_task_stream

    from benchmarks.eval import _task_costs, _worker_peak_rss_mb
    from benchmarks.synthetic_traverses import write_traverse_pair
    from evpr_dataset.vpr.cluster import ClusterOptions, connect, evaluate_with_client
    from evpr_dataset.vpr.config import ModelSpec, load_config

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", type=Path, required=True)
    parser.add_argument("--places", type=int, default=4)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--window", default="T66ms")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="evpr-cluster-costs-") as tmp:
        f = write_traverse_pair(Path(tmp), n_places=args.places, sensor_size=(346, 260),
                                rate_hz=30_000.0, spacing_px=40.0)
        cfg = load_config(None, extra_pairs=[(f.reference, f.query, f.gt)])
        model = ModelSpec("firenet", {"weights": str(args.weights),
                                      "warmup_windows": args.warmup})
        cfg = dataclasses.replace(cfg, windows=(args.window,), ensembles=(), model=model,
                                  tolerance_places=1)
        options = ClusterOptions(scheduler=f"local:{args.workers}")
        with connect(options) as client:
            client.wait_for_workers(args.workers)
            with get_task_stream(client) as stream:
                t0 = time.perf_counter()
                evaluate_with_client(client, cfg, options, progress=False)
                wall = time.perf_counter() - t0
            rss = client.run(_worker_peak_rss_mb)
    tasks = _task_costs(stream.data)
    steps = 2 * args.places * (args.warmup + 1)  # both traverses
    describe = tasks.get("describe_task", {"total_s": float("nan"), "n": 0})
    out: dict[str, Any] = {
        "places": args.places, "workers": args.workers, "warmup": args.warmup,
        "wall_s": wall, "tasks": tasks, "steps": steps,
        "s_per_step": describe["total_s"] / steps,
        "worker_peak_rss_mb": sorted(rss.values()),
        "loadavg": Path("/proc/loadavg").read_text().split()[:3],
    }
    for kind, t in tasks.items():
        print(f"{kind:16s} {t['n']:.0f} tasks, {t['mean_s']:.2f} s each")
    print(f"FireNet step {out['s_per_step'] * 1e3:.0f} ms (grey, 346x260); worker peak RSS "
          + ", ".join(f"{m:.0f}" for m in out["worker_peak_rss_mb"]) + " MB; load "
          + " ".join(out["loadavg"]))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
