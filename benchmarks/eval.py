"""Wall time and peak memory of the benchmark on a synthetic 10-minute traverse pair at 1 Hz.

    python benchmarks/eval.py [--minutes 10] [--rate-hz 30000] [--reconstruction highpass]

Writes a reference and a query traverse of one synthetic route (``synthetic_traverses.py``:
a DAVIS346-sized camera panning along a random texture, the query at 0.8× the reference
speed, 20 % background noise) with one place per second of query time, then runs the
paper's nine window sets (N0.1 … N0.8, T44ms … T140ms) through a classical reconstruction
(default ``highpass``) and the ``sad`` descriptor, every ensemble, the approximate and the
k² cross-window ensembles, the metrics and the report with its plots.

Every stage runs in a fresh child process so that its peak RSS and CPU time (user + system,
all threads) are its own; on a shared machine compare CPU seconds, wall time follows the load:

* ``generate`` — writing both recordings (not part of the benchmark proper);
* ``describe_reference`` / ``describe_query`` — ``describe_traverse`` per traverse;
* ``evaluate`` — distance matrices, ensembles and metrics (``evaluate_descriptors``), timed
  by sub-stage;
* ``report`` — ``report.json``, ``report.md`` and the plots.

Peers, side by side on the same 600 × 600 problem: the SAD matrix of the nine window sets
against ``scipy.spatial.distance.cdist(..., "cityblock")`` (on NaN-free copies: it cannot
skip NaN) and ``torch.cdist(p=1)`` when torch is installed; the cosine matrix (float32 GEMM)
against ``cdist(..., "cosine")`` (float64).

With ``--scheduler local:2`` (or any scheduler address) the benchmark instead runs the whole
evaluation twice in the same run, in-process and on the cluster, each in a fresh child
process: the describe stage's wall time of each, its speed-up, the peak RSS of the client
and of each worker, the machine's load average before and after, and whether the two
reports' numbers are identical.  The workers' start-up (imports) is timed apart, before
the run.  Each task's CPU seconds (``time.process_time`` around it, on its worker) are set
against the same tasks called in-process (``tasks_inprocess``: the cluster run's own
planning, the calls made here): a comparison that holds on a loaded machine.

The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SENSOR = (346, 260)
SPEED_PX_S = 40.0  # query speed: one place (40 px of route) per second


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu_s() -> float:
    """User + system CPU seconds of this process (all its threads) so far."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


# --- stages (each runs in its own process) ----------------------------------------------


def stage_generate(work: Path, args: argparse.Namespace) -> dict[str, Any]:
    from benchmarks.synthetic_traverses import write_traverse_pair

    n_places = round(args.minutes * 60)
    t0 = time.perf_counter()
    files = write_traverse_pair(work, n_places=n_places, sensor_size=SENSOR,
                                rate_hz=args.rate_hz, spacing_px=SPEED_PX_S, seed=0)
    return {"wall_s": time.perf_counter() - t0, "events": files.events, "places": n_places,
            "bytes": files.reference.stat().st_size + files.query.stat().st_size}


def stage_describe(work: Path, args: argparse.Namespace, role: str) -> dict[str, Any]:
    from evpr_dataset.groundtruth import read_ground_truth
    from evpr_dataset.vpr.pipeline import describe_traverse
    from evpr_dataset.vpr.windows import PAPER_WINDOWS

    gt = read_ground_truth(work / "query_vs_reference.csv")
    times = gt.reference_t_us if role == "reference" else gt.query_t_us
    t0 = time.perf_counter()
    out = describe_traverse(work / f"{role}.mcap", times, windows=PAPER_WINDOWS,
                            reconstruction=args.reconstruction, descriptor="sad",
                            progress=False)
    wall = time.perf_counter() - t0
    np.savez(work / f"{role}_descriptors.npz", **out)  # type: ignore[arg-type]
    dims = {k: int(v.shape[1]) for k, v in out.items()}
    return {"wall_s": wall, "windows": len(out), "dims": sorted(set(dims.values()))}


def _load(work: Path, role: str) -> dict[str, np.ndarray]:
    with np.load(work / f"{role}_descriptors.npz") as z:
        return {k: z[k] for k in z.files}


def _config() -> Any:
    from evpr_dataset.vpr.config import config_from_document

    return config_from_document({
        "windows": "paper", "descriptor": "sad",
        "ensembles": ["mean", "product", "median", "min", "max", "trimmed_mean",
                      "majority_vote", "weighted_alpha"],
        "approximate": {"query_window": "T66ms"}, "cross_window": True,
    })


def stage_evaluate(work: Path, args: argparse.Namespace) -> dict[str, Any]:
    import pickle

    from evpr_dataset.vpr.config import TraversePair
    from evpr_dataset.vpr.scoring import StageTimer, evaluate_descriptors

    ref, qry = _load(work, "reference"), _load(work, "query")
    cfg = _config()
    pair = TraversePair("synthetic", work / "reference.mcap", work / "query.mcap",
                        work / "query_vs_reference.csv")
    timer = StageTimer()
    t0 = time.perf_counter()
    result = evaluate_descriptors(cfg, pair, ref, qry, timer=timer)
    wall = time.perf_counter() - t0
    with open(work / "pair_result.pkl", "wb") as fh:
        pickle.dump(result, fh)
    scores = {m.name: round(m.score, 4) for m in result.methods}
    return {"wall_s": wall, "stages_s": dict(timer.totals), "methods": len(result.methods),
            "p100r_2020": scores}


def stage_report(work: Path, args: argparse.Namespace) -> dict[str, Any]:
    import pickle

    from evpr_dataset.vpr.report import write_report
    from evpr_dataset.vpr.results import EvalResult, summarise

    with open(work / "pair_result.pkl", "rb") as fh:
        pair = pickle.load(fh)
    result = EvalResult(_config(), (pair,), summarise([pair]), {})
    t0 = time.perf_counter()
    files = write_report(result, work / "report")
    return {"wall_s": time.perf_counter() - t0, "plots": len(files.plots),
            "json_bytes": files.json.stat().st_size}


def stage_peers(work: Path, args: argparse.Namespace) -> dict[str, Any]:
    from scipy.spatial.distance import cdist

    from evpr_dataset.vpr.distances import cosine_distance_matrix, sad_distance_matrix

    ref, qry = _load(work, "reference"), _load(work, "query")
    out: dict[str, Any] = {"shape": list(next(iter(ref.values())).shape)}

    def timed(fn: Any) -> float:
        t0 = time.perf_counter()
        for w in ref:
            fn(ref[w], qry[w])
        return time.perf_counter() - t0

    filled_r = {w: np.nan_to_num(v) for w, v in ref.items()}
    filled_q = {w: np.nan_to_num(v) for w, v in qry.items()}
    out["sad_ours_nan_skipping_s"] = timed(sad_distance_matrix)
    t0 = time.perf_counter()
    for w in ref:
        sad_distance_matrix(filled_r[w], filled_q[w])
    out["sad_ours_no_nan_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for w in ref:
        cdist(filled_r[w], filled_q[w], "cityblock")
    out["sad_scipy_cdist_s"] = time.perf_counter() - t0
    try:
        import torch

        torch.set_num_threads(os.cpu_count() or 1)
        t0 = time.perf_counter()
        for w in ref:
            torch.cdist(torch.from_numpy(filled_r[w]), torch.from_numpy(filled_q[w]), p=1)
        out["sad_torch_cdist_s"] = time.perf_counter() - t0
    except ImportError:
        out["sad_torch_cdist_s"] = None
    t0 = time.perf_counter()
    for w in ref:
        cosine_distance_matrix(filled_r[w], filled_q[w])
    out["cosine_ours_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for w in ref:
        cdist(filled_q[w], filled_r[w], "cosine")
    out["cosine_scipy_cdist_s"] = time.perf_counter() - t0
    out["windows"] = len(ref)
    return out


def _pair_config(work: Path) -> Any:
    import dataclasses

    from evpr_dataset.vpr.config import TraversePair

    pair = TraversePair("synthetic", work / "reference.mcap", work / "query.mcap",
                        work / "query_vs_reference.csv")
    return dataclasses.replace(_config(), pairs=(pair,))


def _numbers_digest(result: Any) -> str:
    """The report's numbers (timings left out) as a hash: equal hashes, equal bits."""
    import hashlib

    from evpr_dataset.vpr.report import build_report

    doc = build_report(result)
    doc.pop("timings_s")
    for p in doc["pairs"]:
        p.pop("timings_s", None)
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _as_the_command() -> None:
    """Set glibc's allocator as the ``evpr-dataset`` command does (``PROCESS_ENV``: _child)."""
    from evpr_dataset.runtime import tune_for_streaming

    tune_for_streaming()


def stage_eval_inprocess(work: Path, args: argparse.Namespace) -> dict[str, Any]:
    from evpr_dataset.vpr.evaluate import evaluate

    _as_the_command()  # the baseline is what `evpr-dataset eval` does in-process

    t0 = time.perf_counter()
    result = evaluate(_pair_config(work), progress=False)
    return {"wall_s": time.perf_counter() - t0, "timings_s": dict(result.timings_s),
            "numbers": _numbers_digest(result)}


def _worker_peak_rss_mb() -> float:
    import resource as res

    return res.getrusage(res.RUSAGE_SELF).ru_maxrss / 1024.0


def _warm_worker() -> float:
    """Import what the tasks run (a fresh worker process has imported none of it)."""
    t0 = time.perf_counter()
    import evpr_dataset.vpr.cluster_tasks
    import evpr_dataset.vpr.highpass
    import evpr_dataset.vpr.scoring  # noqa: F401

    return time.perf_counter() - t0


def _metered(fn: Any) -> Any:
    """``fn`` as a task that adds its process CPU seconds to its worker's tally by name.

    A worker runs one task at a time (one thread), so the process's CPU time during a task
    is the task's, its helper threads (decompression) and the worker's own upkeep included:
    what the same call costs in-process, where ``tasks_inprocess`` measures it alike.
    """
    def task(*args: Any) -> Any:
        from distributed import get_worker

        c0 = time.process_time()
        value = fn(*args)
        tally = get_worker().__dict__.setdefault("evpr_task_cpu", {})
        n, cpu = tally.get(fn.__name__, (0, 0.0))
        tally[fn.__name__] = (n + 1, cpu + time.process_time() - c0)
        return value

    task.__name__ = fn.__name__  # the tasks' keys (and the task stream) keep its name
    return task


def _task_cpu(dask_worker: Any) -> dict[str, tuple[int, float]]:
    """Tasks run and their CPU seconds, by kind, on this worker (``_metered``)."""
    return dict(dask_worker.__dict__.get("evpr_task_cpu", {}))


def stage_eval_cluster(work: Path, args: argparse.Namespace) -> dict[str, Any]:
    from distributed import get_task_stream

    from evpr_dataset.vpr import cluster
    from evpr_dataset.vpr.cluster import ClusterOptions, connect, evaluate_with_client

    for name in ("inspect_task", "index_task", "describe_task", "score_task"):
        setattr(cluster, name, _metered(getattr(cluster, name)))
    options = ClusterOptions(scheduler=args.scheduler)
    with connect(options) as client:
        want = int(args.scheduler.removeprefix("local:")) \
            if args.scheduler.startswith("local:") else 1
        client.wait_for_workers(want)
        workers = len(client.scheduler_info()["workers"])
        # a worker's start (its imports) is timed apart: once per worker, not per run
        t0 = time.perf_counter()
        warm = client.run(_warm_worker)
        warm_wall = time.perf_counter() - t0
        cpu0 = client.run(_cpu_s)
        with get_task_stream(client) as stream:
            t0 = time.perf_counter()
            result = evaluate_with_client(client, _pair_config(work), options, progress=False)
            wall = time.perf_counter() - t0
        rss = client.run(_worker_peak_rss_mb)
        cpu = {k: v - cpu0.get(k, 0.0) for k, v in client.run(_cpu_s).items()}
        task_cpu: dict[str, float] = {}
        for kinds in client.run(_task_cpu).values():
            for kind, (_, v) in kinds.items():
                task_cpu[kind] = task_cpu.get(kind, 0.0) + v
    tasks = _task_costs(stream.data)
    for kind, t in tasks.items():
        if kind in task_cpu:
            t["cpu_s"] = task_cpu[kind]
    return {"wall_s": wall, "timings_s": dict(result.timings_s), "workers": workers,
            "warmup_wall_s": warm_wall, "warmup_import_s": sorted(warm.values()),
            "worker_cpu_s": sorted(cpu.values()),
            "worker_peak_rss_mb": sorted(rss.values()), "numbers": _numbers_digest(result),
            "tasks": tasks}


def stage_tasks_inprocess(work: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The cluster's inspect, index and describe tasks, run here: CPU seconds of each."""
    from evpr_dataset.vpr.cache import FeatureCache
    from evpr_dataset.vpr.cluster import ClusterOptions, _Run
    from evpr_dataset.vpr.cluster_tasks import index_task, inspect_task
    from evpr_dataset.vpr.evaluate import request_descriptors
    from evpr_dataset.vpr.places import pair_place_times
    from evpr_dataset.vpr.traverse_descriptors import TraverseDescriptors

    _as_the_command()
    cfg = _pair_config(work)
    gts = {p.name: pair_place_times(p) for p in cfg.pairs}
    store = TraverseDescriptors(lambda *a, **k: {}, cache_dir=None, progress=False)
    request_descriptors(cfg, gts, store)
    out: dict[str, dict[str, float]] = {}

    def timed(fn: Any, *a: Any) -> Any:
        c0 = time.process_time()
        value = fn(*a)
        o = out.setdefault(fn.__name__, {"n": 0, "cpu_s": 0.0})
        o["n"] += 1
        o["cpu_s"] += time.process_time() - c0
        return value

    # the cluster run's own planning, its tasks called here instead of submitted
    run = _Run(None, cfg, ClusterOptions(), False)
    run.submit = timed  # type: ignore[method-assign]
    for i, job in enumerate(store.jobs()):
        facts = run.submit(inspect_task, *run.ref(job.path), job.model)
        tables = run.submit(index_task, *run.ref(job.path), sorted(job.windows))
        caches: dict[tuple[str, str], FeatureCache] = {}
        rows = {(i, w): run.rows(caches, job, facts, tables[w]) for w in job.windows}
        run.describe_tasks(i, job, facts, tables, rows, {})
    return {"wall_s": 0.0, "tasks": out}


def _task_costs(records: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per kind of task (``describe_task``...): count, total and mean compute seconds."""
    out: dict[str, dict[str, float]] = {}
    for r in records:
        kind = str(r["key"]).split("-")[0].strip("('")
        compute = sum(s["stop"] - s["start"] for s in r["startstops"]
                      if s["action"] == "compute")
        o = out.setdefault(kind, {"n": 0, "total_s": 0.0})
        o["n"] += 1
        o["total_s"] += compute
    for o in out.values():
        o["mean_s"] = o["total_s"] / o["n"]
    return out


STAGES = {
    "generate": stage_generate,
    "describe_reference": lambda w, a: stage_describe(w, a, "reference"),
    "describe_query": lambda w, a: stage_describe(w, a, "query"),
    "evaluate": stage_evaluate,
    "report": stage_report,
    "peers": stage_peers,
    "eval_inprocess": stage_eval_inprocess,
    "eval_cluster": stage_eval_cluster,
    "tasks_inprocess": stage_tasks_inprocess,
}


def _child(stage: str, work: Path, args: argparse.Namespace) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--stage", stage, "--work", str(work),
           "--minutes", str(args.minutes), "--rate-hz", str(args.rate_hz),
           "--reconstruction", args.reconstruction]
    if args.scheduler:
        cmd += ["--scheduler", args.scheduler]
    from evpr_dataset.runtime import PROCESS_ENV

    env = {**PROCESS_ENV, **os.environ}  # as the command sets them (a user's own win)
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise SystemExit(f"stage {stage} failed with exit code {proc.returncode}")
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0,
                        help="query traverse length (one place per second)")
    parser.add_argument("--rate-hz", type=float, default=30_000.0,
                        help="mean event rate of the synthetic camera")
    parser.add_argument("--reconstruction", default="highpass")
    parser.add_argument("--scheduler", default=None,
                        help="also run on this Dask cluster (local:N or an address) and "
                             "compare the describe stage with the in-process run")
    parser.add_argument("--stage", choices=sorted(STAGES), help=argparse.SUPPRESS)
    parser.add_argument("--work", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.stage:
        own = STAGES[args.stage](args.work, args)
        own["peak_rss_mb"] = _peak_rss_mb()
        own["cpu_s"] = _cpu_s()  # whole child, imports included: comparable on a loaded machine
        print(json.dumps(own))
        return
    with tempfile.TemporaryDirectory(prefix="evpr-eval-bench-") as tmp:
        work = Path(tmp)
        figures: dict[str, Any] = {
            "minutes": args.minutes, "rate_hz": args.rate_hz, "sensor": list(SENSOR),
            "reconstruction": args.reconstruction, "descriptor": "sad",
            "cpu_count": os.cpu_count(),
        }
        if args.scheduler:
            print(json.dumps(_versus_cluster(work, args, figures)))
            return
        for stage in ("generate", "describe_reference", "describe_query", "evaluate",
                      "report", "peers"):
            f = _child(stage, work, args)
            figures[stage] = f
            extra = ""
            if stage == "generate":
                extra = f"  {f['events'] / 1e6:.1f} M events, {f['places']} places"
            elif stage == "evaluate":
                extra = "  " + ", ".join(f"{k} {v:.2f} s" for k, v in f["stages_s"].items())
            if stage == "peers":
                torch_s = f["sad_torch_cdist_s"]
                print(f"{'peers':20s} SAD x{f['windows']}: ours "
                      f"{f['sad_ours_nan_skipping_s']:.2f} s (NaN-free "
                      f"{f['sad_ours_no_nan_s']:.2f} s), scipy {f['sad_scipy_cdist_s']:.2f} s, "
                      f"torch {'-' if torch_s is None else f'{torch_s:.2f}'} s; cosine ours "
                      f"{f['cosine_ours_s']:.3f} s, scipy {f['cosine_scipy_cdist_s']:.3f} s",
                      flush=True)
            else:
                print(f"{stage:20s} {f['wall_s']:8.2f} s  CPU {f['cpu_s']:8.2f} s  peak RSS "
                      f"{f['peak_rss_mb']:7.0f} MB" + extra, flush=True)
        eval_total = sum(figures[s]["wall_s"] for s in
                         ("describe_reference", "describe_query", "evaluate", "report"))
        figures["eval_wall_s"] = eval_total
        figures["eval_cpu_s"] = sum(figures[s]["cpu_s"] for s in
                                    ("describe_reference", "describe_query", "evaluate",
                                     "report"))
        figures["eval_peak_rss_mb"] = max(figures[s]["peak_rss_mb"] for s in
                                          ("describe_reference", "describe_query", "evaluate",
                                           "report"))
        mean = figures["evaluate"]["p100r_2020"]
        best = max(v for k, v in mean.items() if k[0] in "NT" and k[1].isdigit())
        figures["p100r_best_window"] = best
        figures["p100r_ensemble_mean"] = mean.get("ensemble_mean")
    print(json.dumps(figures))


def _versus_cluster(work: Path, args: argparse.Namespace,
                    figures: dict[str, Any]) -> dict[str, Any]:
    """In-process vs the cluster, one after the other in the same run."""
    figures["scheduler"] = args.scheduler
    figures["loadavg_before"] = Path("/proc/loadavg").read_text().split()[:3] \
        if Path("/proc/loadavg").exists() else None
    for stage in ("generate", "eval_inprocess", "eval_cluster", "tasks_inprocess"):
        figures[stage] = f = _child(stage, work, args)
        if stage == "tasks_inprocess":
            line = "the same tasks in-process, CPU: " + "; ".join(
                f"{k} {t['n']:.0f} x {t['cpu_s'] / t['n']:.2f} s" for k, t in f["tasks"].items())
            print(line, flush=True)
            continue
        line = f"{stage:16s} {f['wall_s']:8.2f} s  CPU {f['cpu_s']:8.2f} s  client peak RSS " \
               f"{f['peak_rss_mb']:6.0f} MB"
        if "timings_s" in f:
            line += f"  describe {f['timings_s']['describe']:.2f} s"
        if "warmup_wall_s" in f:
            line += f"\n{'':16s} worker start-up (imports, before the run) " \
                    f"{f['warmup_wall_s']:.2f} s"
        for kind, t in f.get("tasks", {}).items():
            line += f"\n{'':16s} {kind}: {t['n']:.0f} tasks, {t['mean_s']:.3f} s each " \
                    f"(wall, on the worker)"
            if "cpu_s" in t:
                line += f", CPU {t['cpu_s'] / t['n']:.3f} s each"
        if "worker_cpu_s" in f:
            line += "\n" + " " * 17 + "worker CPU during the run " + ", ".join(
                f"{c:.1f}" for c in f["worker_cpu_s"]) + " s"
        if "worker_peak_rss_mb" in f:
            line += "  worker peak RSS " + ", ".join(f"{m:.0f}" for m in
                                                     f["worker_peak_rss_mb"]) + " MB"
        print(line, flush=True)
    figures["loadavg_after"] = Path("/proc/loadavg").read_text().split()[:3] \
        if Path("/proc/loadavg").exists() else None
    ours, theirs = figures["eval_inprocess"], figures["eval_cluster"]
    figures["describe_speedup"] = ours["timings_s"]["describe"] / \
        theirs["timings_s"]["describe"]
    figures["identical_numbers"] = ours["numbers"] == theirs["numbers"]
    # CPU per describe task in a worker over the same task in-process: load-independent
    here = figures["tasks_inprocess"]["tasks"].get("describe_task")
    there = theirs["tasks"].get("describe_task")
    if here and there and "cpu_s" in there:
        figures["describe_task_cpu_ratio"] = there["cpu_s"] / here["cpu_s"]
        print(f"describe task CPU, worker / in-process: "
              f"{figures['describe_task_cpu_ratio']:.2f}", flush=True)
    print(f"describe speed-up on {theirs['workers']} workers: "
          f"{figures['describe_speedup']:.2f}x; identical report numbers: "
          f"{figures['identical_numbers']}; load average before "
          f"{figures['loadavg_before']}, after {figures['loadavg_after']}", flush=True)
    return figures


if __name__ == "__main__":
    main()
