"""Reconstruction and descriptor costs, and FireNet warm-up K against the full stream.

Usage::

    python benchmarks/reconstruct.py [--seconds 4] [--quick] [--firenet-only] [--rounds 5]
    # one thread for every engine, the fairest comparison on a busy machine:
    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/reconstruct.py --threads 1
    # the FireNet figures of the README (K and batching):
    python benchmarks/reconstruct.py --firenet-only --seconds 10 --rounds 3

Events come from a small ideal simulator (a textured scene panning across a 346×260
sensor, log-intensity events with contrast 0.2), so every window has a true frame to
compare with.  Figures, all measured in this one run:

* median ms per window of each reconstruction (FireNet's numpy and torch engines
  interleaved window by window, so both see the same load);
* median ms per image of each descriptor (NetVLAD with random VGG16 weights: cost only);
* FireNet's network time per window stepping 4 warm-up sequences one window at a time
  (torch channels-last and NCHW, numpy) and as one batch, in turns within the run, with
  the ratios and the largest difference of the outputs;
* FireNet warm-up over K = 5, 10, 20, 40 windows before each place against running the
  whole stream, at places at least 40 windows in: speed-up (wall time, and the ratio of
  network steps, which no machine load disturbs), the mean and lowest correlation of the
  warm-up images with the full-stream ones and their mean grey-level difference; then
  the default K end to end, batched and one sequence at a time;
* the correlation of each reconstruction with the true frame, and, where ../shared is
  present, on the real ECD ``slider_depth`` chunk with its APS frames.

FireNet needs the weights in ../shared/weights/firenet (skipped without them).  Torch
gets one thread per core this process may use (``--threads``).  The load average at the
start and end is printed: on a shared machine the times move with it, the ratios of
variants timed in turns much less.  The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from evpr_dataset.events import EVENT_DTYPE, EventArray, from_e2vid, join_events
from evpr_dataset.vpr._common import torch_available
from evpr_dataset.vpr.descriptors import make_descriptor
from evpr_dataset.vpr.firenet import FireNetConfig
from evpr_dataset.vpr.pipeline import to_uint8
from evpr_dataset.vpr.reconstruction import (
    Reconstruction,
    make_reconstruction,
    reconstruct_windows,
)
from evpr_dataset.vpr.windows import (
    ArraySource,
    WindowSpec,
    WindowTable,
    align_places,
    build_window_table,
    iter_windows,
)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
WEIGHTS = SHARED / "weights" / "firenet" / "firenet_1000_state_dict.npz"
SENSOR = (346, 260)
T0_US = 1_700_000_000_000_000


def panning_scene(seconds: float, *, speed_px_s: float = 80.0, step_us: int = 500,
                  contrast: float = 0.2, seed: int = 0) -> tuple[EventArray, Any]:
    """Events of a texture panning left, and a function giving the true frame at t (µs)."""
    rng = np.random.default_rng(seed)
    width, height = SENSOR
    span = width + int(speed_px_s * seconds) + 4
    tex: np.ndarray[Any, np.dtype[np.float64]] = sum(
        (ndimage.gaussian_filter(rng.standard_normal((height, span)), s) * s
         for s in (1.5, 4.0, 12.0)), start=np.zeros((height, span)))
    tex = (tex - tex.min()) / (tex.max() - tex.min())
    log_tex = np.log(0.05 + 0.95 * tex)

    def view(t_us: float) -> Any:
        off = speed_px_s * t_us * 1e-6
        i = int(off)
        f = off - i
        return (1 - f) * log_tex[:, i:i + width] + f * log_tex[:, i + 1:i + 1 + width]

    ref = view(0)
    parts = []
    pix_x = np.tile(np.arange(width), height)
    pix_y = np.repeat(np.arange(height), width)
    for k in range(1, int(seconds * 1e6 / step_us) + 1):
        cur = view(k * step_us)
        diff = (cur - ref).ravel()
        n = np.floor(np.abs(diff) / contrast).astype(np.int64)
        fired = np.flatnonzero(n)
        if fired.size:
            counts = n[fired]
            idx = np.repeat(fired, counts)
            rank = np.arange(idx.size) - np.repeat(np.cumsum(counts) - counts, counts)
            frac = (rank + 1) / (np.repeat(counts, counts) + 1)
            ev = np.empty(idx.size, dtype=EVENT_DTYPE)
            ev["t"] = T0_US + ((k - 1 + frac) * step_us).astype(np.int64)
            ev["x"] = pix_x[idx]
            ev["y"] = pix_y[idx]
            ev["p"] = diff[idx] > 0
            parts.append(ev[np.argsort(ev["t"], kind="stable")])
            ref = ref.ravel()
            ref[fired] += np.sign(diff[fired]) * counts * contrast
            ref = ref.reshape(height, width)
    events = join_events(parts)

    def frame(t_us: int) -> Any:
        return np.exp(view(t_us - T0_US))

    return events, frame


def corr(a: Any, b: Any) -> float:
    """Pearson correlation of two images."""
    return float(np.corrcoef(np.ravel(a).astype(np.float64), np.ravel(b).astype(np.float64))[0, 1])


def ms_per_window(method: Reconstruction, src: ArraySource, table: WindowTable,
                  windows: list[int]) -> float:
    """Median wall time per requested window (each window timed on its own)."""
    times = []
    for w in windows:
        t = time.perf_counter()
        for _ in reconstruct_windows(method, src, table, [w]):
            pass
        times.append(time.perf_counter() - t)
    return 1000 * float(np.median(times))


def firenet_ms(engines: list[str], src: ArraySource, table: WindowTable,
               n: int) -> dict[str, float]:
    """Median wall time of a FireNet step per engine, the engines interleaved window by
    window so that both see the same machine load; ``<engine>_color`` is colour mode (its
    5 passes) on the last engine."""
    options = {e: {"engine": e} for e in engines} | {
        f"{engines[-1]}_color": {"engine": engines[-1], "color": True}}
    methods = {e: make_reconstruction("firenet", {"weights": str(WEIGHTS), **o,
                                                  "warmup_windows": None}, sensor_size=SENSOR)
               for e, o in options.items()}
    states = {e: m.initial_state() for e, m in methods.items()}  # type: ignore[attr-defined]
    times: dict[str, list[float]] = {e: [] for e in methods}
    for i, (_, events) in enumerate(iter_windows(src, table, 0, n)):
        for e, m in methods.items():
            t = time.perf_counter()
            _img, states[e] = m.step(events, states[e])  # type: ignore[attr-defined]
            if i:  # the first step allocates
                times[e].append(time.perf_counter() - t)
    return {e: 1000 * float(np.median(v)) for e, v in times.items()}


def batched_vs_single(src: ArraySource, table: WindowTable, *, places: int, steps: int,
                      rounds: int) -> dict[str, Any]:
    """Per-window network time of FireNet stepped one window at a time and in batches.

    ``places`` warm-up sequences of ``steps`` windows each (fresh state each, as the
    warm-up runs them), stepped one sequence after the other (``forward``) and all
    together (``forward_batch``, one ``(places, 5, 272, 352)`` input per step).  The
    variants run in turn, the order rotated every round, so all see the same machine load;
    the figure is the median over rounds of each variant's time per window.  The voxel
    grids are made beforehand (both paths make the same ones).
    """
    from evpr_dataset.vpr.firenet import (
        FireNetReconstruction,
        NumpyFireNet,
        TorchFireNet,
        load_firenet_weights,
    )

    weights = load_firenet_weights(WEIGHTS)
    method = make_reconstruction("firenet", {"weights": str(WEIGHTS), "engine": "numpy"},
                                 sensor_size=SENSOR)
    assert isinstance(method, FireNetReconstruction)
    starts = np.linspace(0, len(table) - steps, places).astype(int)
    seqs = [[method.network_input(ev) for _w, ev in iter_windows(src, table, a, a + steps - 1)]
            for a in starts]
    engines: dict[str, Any] = {"numpy": NumpyFireNet(weights)}
    if torch_available():
        engines["torch"] = TorchFireNet(weights)
        engines["torch_nchw"] = TorchFireNet(weights, channels_last=False)

    def single(engine: Any) -> Any:
        outs = []
        for seq in seqs:
            state = None
            for v in seq:
                out, state = engine.forward(v, state)
            outs.append(out)
        return np.stack(outs)

    def batched(engine: Any) -> Any:
        state = None
        for k in range(steps):
            out, state = engine.forward_batch(np.stack([seq[k] for seq in seqs]), state)
        return out

    variants = {f"{e}_one_by_one": (single, eng) for e, eng in engines.items()}
    variants |= {f"{e}_batched": (batched, eng) for e, eng in engines.items()
                 if e != "torch_nchw"}
    last: dict[str, Any] = {}

    def timed(names: list[str]) -> dict[str, float]:
        times: dict[str, list[float]] = {n: [] for n in names}
        for r in range(rounds + 1):  # round 0 warms up allocators and oneDNN's kernels
            for name in names[r % len(names):] + names[:r % len(names)]:
                fn, eng = variants[name]
                t = time.perf_counter()
                last[name] = fn(eng)
                if r:
                    times[name].append((time.perf_counter() - t) / (places * steps))
        return {n: round(1000 * float(np.median(v)), 1) for n, v in times.items()}

    ms = timed(list(variants))
    out: dict[str, Any] = {"places": places, "steps": steps, "rounds": rounds,
                           "ms_per_window": ms}
    if torch_available():
        # The same torch variants on one thread: no thread waits for another, so what
        # remains is the work itself, which batching leaves about the same.
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            out["torch_1_thread_ms_per_window"] = timed(
                [n for n in variants if n.startswith("torch")])
        finally:
            torch.set_num_threads(threads)
    for e in engines:
        if f"{e}_batched" in last:
            out[f"{e}_max_abs_diff"] = float(np.abs(last[f"{e}_batched"]
                                                    - last[f"{e}_one_by_one"]).max())
    if "torch" in engines:
        base = ms["torch_nchw_one_by_one"]
        out["ratio_torch_batched_to_torch_one_by_one"] = round(
            ms["torch_batched"] / ms["torch_one_by_one"], 3)
        out["ratio_torch_batched_to_torch_nchw_one_by_one"] = round(ms["torch_batched"] / base, 3)
        out["torch_vs_numpy_max_abs_diff"] = float(np.abs(last["torch_batched"]
                                                          - last["numpy_batched"]).max())
    return out


def load_average() -> list[float]:
    """The 1, 5 and 15 min load averages (what else the machine was doing)."""
    return [round(x, 2) for x in os.getloadavg()]


def netvlad_weights(path: Path) -> None:
    """Random VGG16-NetVLAD weights in the Nanne layout (for timing only)."""
    import torch

    from evpr_dataset.vpr.netvlad import NANNE_ENCODER_INDICES, _vgg_shapes

    g = torch.Generator().manual_seed(0)
    state = {}
    for i, (o, c) in zip(NANNE_ENCODER_INDICES, _vgg_shapes(), strict=True):
        state[f"encoder.{i}.weight"] = torch.randn(o, c, 3, 3, generator=g) * (2 / (9 * c)) ** 0.5
        state[f"encoder.{i}.bias"] = torch.zeros(o)
    state["pool.centroids"] = torch.randn(64, 512, generator=g)
    state["pool.conv.weight"] = torch.randn(64, 512, 1, 1, generator=g)
    torch.save({"state_dict": state}, path)


def ecd_correlations() -> dict[str, float] | None:
    """Mean correlation with the APS frames on the real ECD slider_depth chunk."""
    import cv2

    root = SHARED / "event_data" / "ecd_slider_depth_chunk"
    if not (root / "events_chunk.txt").is_file():
        return None
    src = ArraySource(from_e2vid(np.loadtxt(root / "events_chunk.txt")), (240, 180))
    lines = [ln.split() for ln in (root / "images.txt").read_text().splitlines()][1:5]
    frames = [(round(float(a) * 1e6), cv2.imread(str(root / b), cv2.IMREAD_GRAYSCALE))
              for a, b in lines]
    table = build_window_table(src, WindowSpec("count", 0.1))
    sel = align_places(table, np.array([t for t, _ in frames])).tolist()
    methods: dict[str, dict[str, Any]] = {"event_count": {}, "polarity": {}, "highpass": {},
                                          "time_surface": {}}
    if WEIGHTS.is_file():
        methods["firenet"] = {"weights": str(WEIGHTS), "warmup_windows": None}
    out = {}
    for name, cfg in methods.items():
        images = dict(reconstruct_windows(make_reconstruction(name, cfg, sensor_size=(240, 180)),
                                          src, table, sel))
        out[name] = round(float(np.mean([corr(images[w], f)
                                         for w, (_, f) in zip(sel, frames, strict=True)])), 3)
    return out


def _set_threads(n: int) -> None:
    """Limit torch to ``n`` threads (numpy's BLAS reads OPENBLAS_NUM_THREADS at start-up)."""
    if torch_available():
        import torch

        torch.set_num_threads(n)


@dataclass
class _Run:
    """What every section of the benchmark measures on: the stream, its windows, the places."""

    args: argparse.Namespace
    src: ArraySource
    table: WindowTable
    sel: list[int]
    result: dict[str, Any]


def _parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="simulated stream length")
    parser.add_argument("--quick", action="store_true", help="fewer windows and K values")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: the cores this process may use; set "
                             "OPENBLAS_NUM_THREADS for numpy's)")
    parser.add_argument("--firenet-only", action="store_true",
                        help="skip the classical reconstructions and the descriptors")
    parser.add_argument("--rounds", type=int, default=5,
                        help="rounds of the batched vs one-by-one FireNet timing")
    return parser.parse_args()


def _reconstruction_cost(run: _Run) -> None:
    """Reconstruction cost per window, each method."""
    args, src, table, sel, result = run.args, run.src, run.table, run.sel, run.result
    recon_ms: dict[str, float] = {}
    for name in () if args.firenet_only else ("event_count", "polarity", "time_surface",
                                                 "highpass", "highpass_stream"):
        method = make_reconstruction(name, sensor_size=SENSOR)
        if name == "highpass_stream":  # a stream filter: one pass over the stream, per window
            t = time.perf_counter()
            for _ in reconstruct_windows(method, src, table, [len(table) - 1]):
                pass
            recon_ms[name] = round(1000 * (time.perf_counter() - t) / len(table), 2)
        else:
            recon_ms[name] = round(ms_per_window(method, src, table, sel), 2)
    n_fire = 6 if args.quick else 12
    if WEIGHTS.is_file():
        engines = ["numpy", "torch"] if torch_available() else ["numpy"]
        for e, ms in firenet_ms(engines, src, table, n_fire).items():
            recon_ms[f"firenet_{e}"] = round(ms, 1)
    result["windows"] = len(table)
    result["reconstruction_ms_per_window"] = recon_ms
    print("reconstruction ms/window:", recon_ms)


def _firenet_batched(run: _Run) -> None:
    """FireNet warm-up sequences stepped one by one and in batches."""
    batch = batched_vs_single(run.src, run.table, places=4, steps=3, rounds=run.args.rounds)
    run.result["firenet_batched"] = batch
    print("FireNet network ms/window, one by one and batched (4 sequences):",
          batch["ms_per_window"])
    if "torch_1_thread_ms_per_window" in batch:
        print("  torch on 1 thread:", batch["torch_1_thread_ms_per_window"])
    for key in sorted(batch):
        if key.startswith(("ratio", "torch_max", "numpy_max", "torch_vs")):
            print(f"  {key}: {batch[key]:.3g}")


def _descriptor_cost(run: _Run) -> None:
    """Descriptor cost per image (median), on high-pass images of the places."""
    args = run.args
    images = np.stack([to_uint8(img) for _, img in reconstruct_windows(
        make_reconstruction("highpass", sensor_size=SENSOR), run.src, run.table, run.sel)])
    desc_ms: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        descs: dict[str, dict[str, Any]] = {} if args.firenet_only else {
            "sad": {}, "hog": {}, "pixels": {}}
        if torch_available() and not args.firenet_only:
            netvlad_weights(Path(tmp) / "netvlad_random.pth")
            descs["netvlad"] = {"weights": str(Path(tmp) / "netvlad_random.pth")}
        for name, cfg in descs.items():
            d = make_descriptor(name, cfg, image_size=SENSOR)
            d.describe(images[:1])
            times = []
            for img in images:
                t = time.perf_counter()
                d.describe(img[None])
                times.append(time.perf_counter() - t)
            desc_ms[name] = round(1000 * float(np.median(times)), 2)
    run.result["descriptor_ms_per_image"] = desc_ms
    print("descriptor ms/image:", desc_ms)


def _true_frame_correlation(run: _Run, truth: dict[int, Any]) -> tuple[dict[int, Any], float]:
    """Correlation of each method with the true frame; FireNet's images and time, if run."""
    src, table, sel = run.src, run.table, run.sel
    true_corr = {}
    methods: dict[str, dict[str, Any]] = {} if run.args.firenet_only else {
        "event_count": {}, "polarity": {}, "time_surface": {}, "highpass": {},
        "highpass_stream": {}}
    if WEIGHTS.is_file():
        methods["firenet"] = {"weights": str(WEIGHTS), "warmup_windows": None}
    full_images: dict[int, Any] = {}
    full_s = 0.0
    for name, cfg in methods.items():
        t = time.perf_counter()
        imgs = dict(reconstruct_windows(make_reconstruction(name, cfg, sensor_size=SENSOR),
                                        src, table, sel))
        if name == "firenet":
            full_images, full_s = imgs, time.perf_counter() - t
        true_corr[name] = round(float(np.mean([corr(imgs[w], truth[w]) for w in sel])), 3)
    run.result["correlation_with_true_frame"] = true_corr
    print("mean correlation with the true frame:", true_corr)
    return full_images, full_s


def _warmup_vs_full(run: _Run, truth: dict[int, Any], full_images: dict[int, Any],
                    full_s: float) -> list[int]:
    """FireNet warm-up K against the full stream; returns the places far enough in."""
    src, table, sel = run.src, run.table, run.sel
    warm: dict[str, dict[str, float]] = {}
    ks = (5, 10) if run.args.quick else (5, 10, 20, 40)
    # Only places at least max(K) windows into the stream: nearer the start a warm-up
    # is the whole stream, which would flatter the larger K.
    far = [w for w in sel if w >= max(ks)]
    for k in ks:
        fn = make_reconstruction("firenet", {"weights": str(WEIGHTS), "warmup_windows": k},
                                 sensor_size=SENSOR)
        steps: list[int] = []
        t = time.perf_counter()
        imgs = dict(reconstruct_windows(fn, src, table, far, on_window=steps.append))
        warm_s = time.perf_counter() - t
        c_full = [corr(imgs[w], full_images[w]) for w in far]
        warm[str(k)] = {
            "speedup": round(full_s / warm_s, 2),
            "step_ratio": round((max(sel) + 1) / sum(steps), 2),
            "mean_corr_vs_full": round(float(np.mean(c_full)), 4),
            "min_corr_vs_full": round(float(np.min(c_full)), 4),
            "mean_abs_grey_vs_full": round(float(np.mean(
                [np.abs(to_uint8(imgs[w]).astype(int) - to_uint8(full_images[w])).mean()
                 for w in far])), 1),
            "mean_corr_vs_true": round(float(np.mean([corr(imgs[w], truth[w])
                                                      for w in far])), 3),
        }
        print(f"K={k}: {warm[str(k)]}")
    run.result["warmup"] = {
        "places": len(far), "full_stream_windows": max(sel) + 1,
        "full_stream_s": round(full_s, 2),
        "windows_per_place": round((max(sel) + 1) / len(sel), 1),
        "by_k": warm,
    }
    return far


def _warmup_end_to_end(run: _Run, far: list[int]) -> None:
    """The warm-up as the pipeline runs it, batched and one sequence at a time (4 places)."""
    k = FireNetConfig().warmup_windows or 0
    far = far[:4]
    walls: dict[str, list[float]] = {"batched": [], "one_by_one": []}
    for _ in range(2):
        for mode, batch_places in (("batched", None), ("one_by_one", 1)):
            fn = make_reconstruction("firenet", {"weights": str(WEIGHTS), "warmup_windows": k,
                                                 "batch_places": batch_places},
                                     sensor_size=SENSOR)
            t = time.perf_counter()
            for _ in reconstruct_windows(fn, run.src, run.table, far):
                pass
            walls[mode].append((time.perf_counter() - t) / (len(far) * (k + 1)))
    run.result["warmup_end_to_end_ms_per_window"] = {
        "k": k, **{m: round(1000 * min(v), 1) for m, v in walls.items()}}
    print("warm-up end to end, ms/window (min of 2):",
          run.result["warmup_end_to_end_ms_per_window"])


def main() -> None:
    args = _parse_args()
    # One torch thread per core this process may run on (torch's own default counts the
    # machine's cores, which overcommits a process limited to fewer).
    args.threads = args.threads or len(os.sched_getaffinity(0))
    _set_threads(args.threads)
    load_start = load_average()
    t_gen = time.perf_counter()
    events, frame = panning_scene(args.seconds)
    src = ArraySource(events, SENSOR)
    rate = events.size / args.seconds
    print(f"simulated {events.size} events over {args.seconds} s ({rate / 1e6:.2f} Mev/s) in "
          f"{time.perf_counter() - t_gen:.1f} s")
    result: dict[str, Any] = {"sensor": list(SENSOR), "events": int(events.size),
                              "event_rate_hz": round(rate), "torch": torch_available(),
                              "threads": args.threads, "cpu_count": os.cpu_count()}
    spec = WindowSpec("count", 0.3)
    table = build_window_table(src, spec)
    # places at 1 Hz from 0.5 s, as the paper samples a traverse
    places = np.arange(int(events["t"][0]) + 500_000, int(events["t"][-1]), 1_000_000)
    sel = align_places(table, places).tolist()
    result["window_set"] = spec.name
    run = _Run(args, src, table, sel, result)

    _reconstruction_cost(run)
    if WEIGHTS.is_file():
        _firenet_batched(run)
    _descriptor_cost(run)
    truth = {w: frame(int(table.t_last_us[w])) for w in sel}
    full_images, full_s = _true_frame_correlation(run, truth)
    if full_images:
        far = _warmup_vs_full(run, truth, full_images, full_s)
        _warmup_end_to_end(run, far)

    ecd = None if args.firenet_only else ecd_correlations()
    if ecd is not None:
        result["ecd_slider_depth_corr_with_aps"] = ecd
        print("ECD slider_depth, mean correlation with the APS frames:", ecd)
    result["load_average"] = {"start": load_start, "end": load_average()}
    print(f"load average (1, 5, 15 min) at the start {load_start}, at the end "
          f"{result['load_average']['end']} on {os.cpu_count()} cores")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
