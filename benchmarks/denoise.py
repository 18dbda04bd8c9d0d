"""Benchmark of the noise filters against labelled noise, on a simulated drive.

    python benchmarks/denoise.py                         # 20 s of a day drive
    python benchmarks/denoise.py --condition night --seconds 10
    python benchmarks/denoise.py --vpr                   # also the VPR effect (slow)

What it does:

1. simulates a drive (``--condition``, ``--seconds``; route seed 0, traverse seed 1) with
   every noise source of the simulator switched on — background activity, hot pixels,
   bursts (``--burst-rate-hz``) and a flickering lamp (``--flicker-pixels`` at 100 Hz) —
   and writes it with the label of every event (``drive.mcap`` + ``drive.labels.npy``);
2. cleans it with each chain of :data:`CHAINS` — the default rules (hot pixels and
   bursts), each noise filter on its own, each after the default rules, and everything —
   and prints, per chain, precision / recall / F1 per noise kind for each stage and the
   whole chain, and the share of the signal lost (``evpr-dataset clean --score`` prints
   the same table);
3. with ``--vpr``: runs the demo's two simulated traverses (reference and query, through
   the mocked camera) for ``--vpr-pairs`` drive pairs (300 m each; the places depend on
   each route's landmarks: seeds 0, 10, 20, 30 give 33, 24, 22 and 52), cleans both raw
   recordings of each with each chain of ``--vpr-chains`` and runs the benchmark on them
   and on the raw recordings ("no cleaning"): the nine
   window sets, highpass reconstruction, SAD; it prints the P@100R of the mean ensemble
   per chain and pair and, pooling the queries of all pairs (every chain is scored on
   the same queries), the paired difference from "no cleaning": a 95 % bootstrap
   interval (queries resampled, the same resamples for both) and the exact McNemar test
   on the queries one gets right and the other wrong.  Minutes per chain and pair.

The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import numpy.typing as npt

from evpr_dataset.cleaning import CleanOptions, clean_events, clean_recording
from evpr_dataset.cleaning.scoring import format_scores
from evpr_dataset.demo.labelled import write_labelled_recording
from evpr_dataset.labels import labels_path, read_labels
from evpr_dataset.recording import RecordingReader
from evpr_dataset.sim import DvsConfig, SensorConfig, Traverse, TraverseScene, make_route
from evpr_dataset.vpr.statistics import bootstrap_shares, query_hits

_OFF: dict[str, Any] = {"hot_pixels": False, "bursts": False}
_FILTERS: dict[str, dict[str, Any]] = {
    "refractory 1 ms": {"refractory_us": 1000},
    "background activity 2 ms": {"ba_duration_us": 2000},
    "fast decay 10 ms": {"fast_decay_us": 10_000},
    "k-noise 1 ms": {"knoise_us": 1000},
}
CHAINS: dict[str, CleanOptions] = {
    "default (hot pixels, bursts)": CleanOptions(),
    **{f"{name} alone": CleanOptions(**_OFF, **kw) for name, kw in _FILTERS.items()},
    **{f"default + {name}": CleanOptions(**kw) for name, kw in _FILTERS.items()},
    "default + all four": CleanOptions(**{k: v for kw in _FILTERS.values()
                                          for k, v in kw.items()}),
}
"""The cleaning chains scored, by name."""


def simulate(path: Path, args: argparse.Namespace) -> dict[str, int]:
    dvs = DvsConfig(burst_rate_hz=args.burst_rate_hz, flicker_pixels=args.flicker_pixels)
    scene = TraverseScene(Traverse(make_route(args.route_m, 0), args.condition, 1),
                          SensorConfig(dvs=dvs))
    return write_labelled_recording(scene, path, seconds=args.seconds, overwrite=True)


def score_chains(path: Path) -> dict[str, Any]:
    with RecordingReader(path) as rec:
        events, size = rec.read_events(), rec.sensor_size
    labels = read_labels(labels_path(path), events.size)
    out: dict[str, Any] = {}
    for name, opts in CHAINS.items():
        start = time.perf_counter()
        _kept, result = clean_events(events, size, opts, labels=labels)
        seconds = time.perf_counter() - start
        assert result.scores is not None
        out[name] = {"options": opts.to_dict(), "seconds": seconds, "scores": result.scores}
        print(f"\n== {name}: {result.events_removed:,} of {result.events_in:,} events removed "
              f"({seconds:.1f} s)", flush=True)
        for line in format_scores(result.scores):
            print(f"  {line}")
    return out


def vpr_effect(work: Path, args: argparse.Namespace) -> dict[str, Any]:
    """P@100R of the demo's mean ensemble with each chain cleaning both recordings.

    ``--vpr-pairs`` drive pairs (demo seeds 0, 10, 20, ...: each its own route and
    drives), one after the other; the queries of all pairs are pooled for the paired
    comparison with "no cleaning", printed again after every pair (a run stopped early
    still reports the pairs it finished).
    """
    from evpr_dataset.demo.pipeline import (
        DemoOptions,
        run_benchmark,
        run_demo,
        write_eval_config,
    )
    from evpr_dataset.demo.report import compare_ensemble

    names = ["no cleaning", *args.vpr_chains]
    results: dict[str, Any] = {"pairs": [], "pooled": {}}
    hits: dict[str, list[npt.NDArray[np.bool_]]] = {name: [] for name in names}
    for k in range(args.vpr_pairs):
        out = work / f"demo_{k}"
        demo = run_demo(DemoOptions(out_dir=out, route_m=args.vpr_route_m, seed=10 * k,
                                    keep_raw=True, plots=False), progress=False)
        row: dict[str, Any] = {"seed": 10 * k}
        for name in names:
            start = time.perf_counter()
            tag = "".join(c if c.isalnum() else "_" for c in name)
            cleaned = []
            for t in (demo.reference, demo.query):
                assert t.raw_path is not None
                if name == "no cleaning":  # the recordings as the camera gave them
                    cleaned.append(dataclasses.replace(t, path=t.raw_path))
                    continue
                dst = out / f"{t.spec.name}.{tag}.mcap"
                clean_recording(t.raw_path, dst, CHAINS[name], overwrite=True, progress=False)
                cleaned.append(dataclasses.replace(t, path=dst))
            config = write_eval_config(out / f"eval_{tag}.yaml", cleaned[0], cleaned[1],
                                       demo.gt_path)
            result, _files = run_benchmark(config, out / f"eval_{tag}", plots=False,
                                           progress=False)
            pair = result.pairs[0]
            ens = compare_ensemble(pair, result.config.tolerance_places)
            hits[name].append(query_hits(pair.method(ens.ensemble).metrics.best_match,
                                         pair.gt, result.config.tolerance_places))
            row[name] = {"ensemble_p_at_100r": ens.ensemble_score,
                         "best_window": ens.best_window,
                         "best_window_p_at_100r": ens.best_window_score,
                         "places": ens.places, "seconds": time.perf_counter() - start}
            print(f"  pair {k} VPR {name:<36} ensemble P@100R {ens.ensemble_score:.3f} "
                  f"(best window {ens.best_window} {ens.best_window_score:.3f}, "
                  f"{ens.places} places)", flush=True)
        results["pairs"].append(row)
        shutil.rmtree(out, ignore_errors=True)  # a few GB per pair
        base = np.concatenate(hits["no cleaning"])
        print(f"  pooled over {k + 1} pair(s), {base.size} queries: no cleaning "
              f"P@100R {base.mean():.3f}", flush=True)
        for name in args.vpr_chains:
            mine = np.concatenate(hits[name])
            d = paired_difference(mine, base)
            results["pooled"][name] = {"p_at_100r": float(mine.mean()), **d}
            print(f"  {name:<40} {mine.mean():.3f}, minus no cleaning {d['difference']:+.3f} "
                  f"(95 % CI {d['ci_low']:+.3f} to {d['ci_high']:+.3f}; {d['only_this']} "
                  f"queries right only with it, {d['only_other']} only without; McNemar "
                  f"p = {d['mcnemar_p']:.3f})", flush=True)
        results["pooled"]["no cleaning"] = {"p_at_100r": float(base.mean()),
                                            "queries": int(base.size)}
    return results


def paired_difference(a: npt.NDArray[np.bool_], b: npt.NDArray[np.bool_], *,
                      n_resamples: int = 10_000, seed: int = 0) -> dict[str, Any]:
    """P@100R of ``a`` minus that of ``b`` on the same queries, with its uncertainty.

    The interval resamples the queries (the same resamples for both, so the pairing is
    kept); the exact McNemar test looks only at the discordant queries, right with one
    and wrong with the other, which under "no difference" split evenly.
    """
    from scipy.stats import binomtest

    shares = bootstrap_shares(np.stack([a, b]), n_resamples=n_resamples, seed=seed)
    diff = shares[:, 0] - shares[:, 1]
    low, high = np.quantile(diff, [0.025, 0.975])
    only_a, only_b = int(np.count_nonzero(a & ~b)), int(np.count_nonzero(b & ~a))
    p = 1.0 if only_a + only_b == 0 else float(binomtest(only_a, only_a + only_b).pvalue)
    return {"difference": float(a.mean() - b.mean()), "ci_low": float(low),
            "ci_high": float(high), "only_this": only_a, "only_other": only_b,
            "mcnemar_p": p, "queries": int(a.size)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--condition", default="day")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--route-m", type=float, default=600.0)
    parser.add_argument("--burst-rate-hz", type=float, default=0.5)
    parser.add_argument("--flicker-pixels", type=int, default=36)
    parser.add_argument("--vpr", action="store_true",
                        help="also the P@100R of the demo's ensemble per chain (slow)")
    parser.add_argument("--only-vpr", action="store_true", help="skip the scoring part")
    parser.add_argument("--vpr-route-m", type=float, default=300.0,
                        help="route of each drive pair of the VPR part (m; 300 m: 33 places)")
    parser.add_argument("--vpr-pairs", type=int, default=5,
                        help="drive pairs of the VPR part, pooled (22-52 places each at 300 m)")
    parser.add_argument("--vpr-chains", nargs="+", choices=list(CHAINS), default=[
        "default (hot pixels, bursts)", "default + background activity 2 ms",
        "default + fast decay 10 ms", "default + k-noise 1 ms"],
        help="the chains whose VPR effect is measured (each costs a benchmark run)")
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    results: dict[str, Any] = {
        "benchmark": "denoise", "python": platform.python_version(), "cpus": os.cpu_count(),
        "load_average_at_start": os.getloadavg()[0], "args": {
            k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
    }
    with tempfile.TemporaryDirectory(prefix="evpr_denoise_", dir=args.workdir) as tmp:
        work = Path(tmp)
        path = work / "drive.mcap"
        start = time.perf_counter()
        if not args.only_vpr:
            counts = simulate(path, args)
            results["labelled_events"] = counts
            print(f"simulated {args.seconds:g} s of a {args.condition} drive in "
                  f"{time.perf_counter() - start:.0f} s: "
                  + ", ".join(f"{k.replace('_', ' ')} {v:,}" for k, v in counts.items()),
                  flush=True)
        if not args.only_vpr:
            results["chains"] = score_chains(path)
        if args.vpr:
            print("\nVPR effect (the demo's two traverses, each chain on both):", flush=True)
            results["vpr"] = vpr_effect(work, args)
    results["load_average_at_end"] = os.getloadavg()[0]
    print(json.dumps(results))


if __name__ == "__main__":
    main()
