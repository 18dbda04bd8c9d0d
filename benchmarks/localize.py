"""Live localisation beside a real-time recording from the mock: latency and drops.

Runs what ``evpr-dataset localize --reference REF.mcap --device mock://?rate=2e6
--record Q.mcap`` runs, in this process:

1. a reference traverse is recorded from the mock as fast as it renders (``--ref-s``
   seconds of the moving-bars scene at ``--rate`` events/s) and described once;
2. the same scene streams on the wall clock for ``--seconds`` and is recorded into a
   query file while a :class:`~evpr_dataset.localize.live.LocalizeObserver` rides along,
   answering once a second.

Printed: events recorded and lost (host queue drops, the camera's own drop counter,
events the localiser was not handed), answers made, dropped and late (over
``--budget-ms``), the latency from place time to answer (p50/p90/p99/max), the compute
time per place, where the latency went (percentiles per stage: the wait for the last
member window to close, the capture and the hand-over to the worker, indexing, the
reconstruction and description of the members left after the last window closed, the
matching, and the trip of the answer back to the recording process; see
:data:`evpr_dataset.localize.answers.STAGES`), and the 1-minute load average before and
after, and the CPU seconds of the worker and the recording process; the last line is
one JSON object.  ``--no-pipeline`` describes all members once the last window has
closed, instead of each as soon as its own has.  ``--mode approximate`` describes one
query window set per place instead of every one (the approximate ensemble), ``--model
firenet`` uses FireNet members (warm-up sequences batched through the network) instead
of the high-pass filter; without the weights it says so and exits.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import evpr_dataset.mock  # noqa: F401 - registers the mock:// device URLs
from evpr_dataset.davis import DeviceConfig, capture, load_preset, open_device
from evpr_dataset.localize.answers import Tally
from evpr_dataset.localize.live import LocalizeObserver
from evpr_dataset.localize.session import plan
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.vpr.config import ModelSpec
from evpr_dataset.vpr.windows import PAPER_WINDOWS

# The checkout's ../shared folder, where the project keeps the weights it may use.
_FIRENET = Path(__file__).resolve().parents[2] / "shared/weights/firenet/" \
    "firenet_1000_state_dict.npz"


def _record(url: str, out: Path, seconds: float, *, realtime: bool,
            observers: list[Any] | None = None) -> Any:
    with open_device(url, realtime=realtime) as cam:
        cam.configure(DeviceConfig(biases=load_preset("libcaer"), aps=False, imu=False))
        with RecordingWriter(out, sensor_size=cam.info.sensor_size, overwrite=True) as rec:
            return capture(cam, rec, duration_s=seconds, observers=observers or [])


def _model(args: argparse.Namespace) -> ModelSpec:
    if args.model == "classical":
        return ModelSpec("highpass", {}, "sad", {})
    weights = Path(args.firenet_weights or _FIRENET)
    if not weights.is_file():
        raise SystemExit(f"FireNet weights {weights} not found; pass --firenet-weights")
    return ModelSpec("firenet", {"weights": str(weights), "warmup_windows": args.warmup},
                     "sad", {})


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Record the reference, then localise live beside a real-time recording."""
    load0 = os.getloadavg()[0]
    scene = f"mock://?scene=bars&rate={args.rate:.0f}&seed=1"
    windows = _windows(args)
    with tempfile.TemporaryDirectory(prefix="evpr-localize-") as tmp:
        folder = Path(tmp)
        ref = folder / "reference.mcap"
        _record(scene, ref, args.ref_s, realtime=False)
        baseline = None
        if args.baseline:  # the same live recording without the localiser: its own losses
            b = _record(scene, folder / "baseline.mcap", args.seconds, realtime=True)
            baseline = {"events": b.events,
                        "events_lost": b.dropped_events + b.device_dropped_events}
            (folder / "baseline.mcap").unlink()
        overrides: dict[str, Any] = {"windows": windows, "model": _model(args)}
        p = plan(ref, cache_dir=folder / "cache", mode=args.mode,
                 approximate_window=args.approximate_window or
                 (windows[0] if args.mode != "full" else None),
                 overrides=overrides)
        p = dataclasses.replace(p, pipeline=not args.no_pipeline)
        # Device times are host µs since the Unix epoch: the latency runs from them.
        observer = LocalizeObserver(p, (346, 260), tally=Tally(budget_ms=args.budget_ms),
                                    record=True, process=not args.thread)
        cpu0 = time.process_time()
        result = _record(scene, folder / "query.mcap", args.seconds, realtime=True,
                         observers=[observer])
        recording_cpu_s = time.process_time() - cpu0
        summary = observer.summary()
    lost = result.dropped_events + result.device_dropped_events
    return {
        "rate_hz": args.rate, "seconds": args.seconds, "mode": args.mode,
        "model": args.model, "windows": list(windows),
        "events": result.events, "events_lost": lost,
        "dropped_transfers": result.dropped_transfers,
        **summary, "recording_cpu_s": round(recording_cpu_s, 3),
        **({"baseline_without_localiser": baseline} if baseline else {}),
        "load_1min_before": round(load0, 2), "load_1min_after": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
    }


def _windows(args: argparse.Namespace) -> tuple[str, ...]:
    """The window sets asked for (``--windows``), the paper's nine by default."""
    return tuple(args.windows.split(",")) if args.windows else \
        tuple(s.name for s in PAPER_WINDOWS)


@contextlib.contextmanager
def _recorded_pair(args: argparse.Namespace) -> Iterator[tuple[Path, Path, Path]]:
    """A reference and a query recorded from the mock as fast as it goes, in a scratch folder.

    Yields the folder, the reference and the query; the comparisons replay the query.
    """
    scene = f"mock://?scene=bars&rate={args.rate:.0f}&seed=1"
    with tempfile.TemporaryDirectory(prefix="evpr-localize-") as tmp:
        folder = Path(tmp)
        ref, qry = folder / "reference.mcap", folder / "query.mcap"
        _record(scene, ref, args.ref_s, realtime=False)
        _record(scene.replace("seed=1", "seed=2"), qry, args.seconds, realtime=False)
        yield folder, ref, qry


def compare_modes(args: argparse.Namespace) -> dict[str, Any]:
    """Compute per place of the full and the approximate ensemble on one replayed stream.

    Both replay the same query recording as fast as possible (no capture beside it), one
    after the other in this process, so the figures compare the two modes on equal terms.
    """
    from evpr_dataset.localize.live import replay

    windows = _windows(args)
    out: dict[str, Any] = {"load_1min_before": round(os.getloadavg()[0], 2)}
    with _recorded_pair(args) as (folder, ref, qry):
        approx = args.approximate_window or windows[0]
        for mode in ("full", "approximate"):
            p = plan(ref, cache_dir=folder / "cache", mode=mode, approximate_window=approx,
                     overrides={"windows": windows, "model": _model(args)})
            tally = replay(p.localizer((346, 260)), qry, speed=0)
            out[mode] = {"places": tally.answered, "compute_ms": tally.summary(
                dropped=0)["compute_ms"]}
    out["approximate_window"] = approx
    out["load_1min_after"] = round(os.getloadavg()[0], 2)
    return out


def compare_pipeline(args: argparse.Namespace) -> dict[str, Any]:
    """CPU per place and the work left after the last window closes, pipelined or not.

    Replays one recorded stream as fast as possible (no capture beside it), describing
    each place's members all together once the last window has closed, then each as soon
    as its own has; run it with the worker's environment
    (:data:`evpr_dataset.localize.live.WORKER_ENV`) to measure what the worker does.
    """
    from evpr_dataset.localize.live import replay

    windows = _windows(args)
    out: dict[str, Any] = {"load_1min_before": round(os.getloadavg()[0], 2)}
    with _recorded_pair(args) as (folder, ref, qry):
        p = plan(ref, cache_dir=folder / "cache", mode=args.mode,
                 approximate_window=args.approximate_window or
                 (windows[0] if args.mode != "full" else None),
                 overrides={"windows": windows, "model": _model(args)})
        for name, pipeline in (("all_at_once", False), ("pipelined", True)):
            loc = dataclasses.replace(p, pipeline=pipeline).localizer((346, 260))
            cpu0 = time.process_time()
            tally = replay(loc, qry, speed=0)
            cpu_s = time.process_time() - cpu0
            summary = tally.summary(dropped=0)
            out[name] = {"places": tally.answered,
                         "cpu_ms_per_place": round(cpu_s * 1e3 / max(1, tally.answered), 1),
                         "compute_ms": summary["compute_ms"],
                         "after_last_close_ms": summary.get("stages_ms", {})}
    out["load_1min_after"] = round(os.getloadavg()[0], 2)
    return out


def main() -> None:
    """Parse the options, run, print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="live recording length")
    ap.add_argument("--ref-s", type=float, default=6.0, help="reference recording length")
    ap.add_argument("--rate", type=float, default=2e6, help="events per second")
    ap.add_argument("--mode", choices=("full", "approximate", "both"), default="full")
    ap.add_argument("--approximate-window", default=None)
    ap.add_argument("--windows", default="", help="comma-separated (default: the paper's 9)")
    ap.add_argument("--model", choices=("classical", "firenet"), default="classical")
    ap.add_argument("--firenet-weights", default=None)
    ap.add_argument("--warmup", type=int, default=20, help="FireNet warm-up windows")
    ap.add_argument("--budget-ms", type=float, default=250.0)
    ap.add_argument("--thread", action="store_true",
                    help="run the localiser in a thread of the recording process instead "
                         "of a child process")
    ap.add_argument("--no-pipeline", action="store_true",
                    help="describe a place's members all together once the last window "
                         "has closed, instead of each as soon as its own has")
    ap.add_argument("--baseline", action="store_true",
                    help="first record the same stream without the localiser (its losses)")
    ap.add_argument("--compare-modes", action="store_true",
                    help="only the compute per place of the full and the approximate "
                         "ensemble, replaying a recorded stream as fast as possible")
    ap.add_argument("--compare-pipeline", action="store_true",
                    help="only the CPU per place and the work left after the last window "
                         "closes, all members at once against pipelined, replaying a "
                         "recorded stream as fast as possible")
    args = ap.parse_args()
    if args.compare_pipeline:
        cmp = compare_pipeline(args)
        for name in ("all_at_once", "pipelined"):
            c = cmp[name]
            after = ", ".join(f"{k} {q['p50']}/{q['p90']}"
                              for k, q in c["after_last_close_ms"].items())
            print(f"{name}: {c['places']} places, CPU {c['cpu_ms_per_place']} ms per place "
                  f"(reading included); after the last window closed, ms p50/p90: {after}")
        print(f"load average (1 min): {cmp['load_1min_before']} before, "
              f"{cmp['load_1min_after']} after")
        print(json.dumps(cmp))
        return
    if args.compare_modes:
        cmp = compare_modes(args)
        for mode in ("full", "approximate"):
            c = cmp[mode]["compute_ms"]
            print(f"{mode}: {cmp[mode]['places']} places, compute ms p50 {c['p50']} "
                  f"p90 {c['p90']} max {c['max']}")
        print(f"load average (1 min): {cmp['load_1min_before']} before, "
              f"{cmp['load_1min_after']} after")
        print(json.dumps(cmp))
        return
    out = run(args)
    lat, comp = out["latency_ms"], out["compute_ms"]
    print(f"{out['events']:,} events recorded at {args.rate:g}/s, {out['events_lost']} lost, "
          f"{out['skipped_events']} not handed to the localiser")
    print(f"answers: {out['answered']} made, {out['dropped']} dropped, {out['late']} later "
          f"than {args.budget_ms:g} ms")
    print(f"latency ms: p50 {lat['p50']} p90 {lat['p90']} p99 {lat['p99']} max {lat['max']}")
    print(f"compute ms per place: p50 {comp['p50']} p90 {comp['p90']} max {comp['max']}")
    if out.get("worker_cpu_s") is not None:
        print(f"CPU s: worker process {out['worker_cpu_s']}, recording process "
              f"{out['recording_cpu_s']}")
    print("where the latency went (see evpr_dataset.localize.answers.STAGES):")
    for name, q in out.get("stages_ms", {}).items():
        print(f"  {name:>12} ms: p50 {q['p50']} p90 {q['p90']} max {q['max']}")
    if "baseline_without_localiser" in out:
        b = out["baseline_without_localiser"]
        print(f"without the localiser: {b['events']:,} events, {b['events_lost']} lost")
    print(f"load average (1 min): {out['load_1min_before']} before, "
          f"{out['load_1min_after']} after, {out['cpus']} CPUs")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
