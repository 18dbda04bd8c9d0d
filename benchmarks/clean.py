"""Benchmark of `evpr-dataset clean`: MCAP to MCAP throughput, peak memory, in-memory peers.

    python benchmarks/clean.py                       # 10 M and 100 M events
    python benchmarks/clean.py --sizes 1e6 1e7       # quicker
    python benchmarks/clean.py --in-memory 3e6       # size of the in-memory comparison
    python benchmarks/clean.py --baseline /tmp/base  # also another checkout's code, same run

What it does:

1. writes synthetic recordings of N events (DAVIS346, ~2 Mev/s with the drifting edges and
   rate swings of ``benchmarks/synthetic.py``) with **planted** hot pixels (30 fixed pixels
   firing at ``--hot-rate-hz``, 10 kHz by default — libcaer's own hot-pixel bar — all
   along) and **planted** bursts (``--burst-events``
   events on random pixels within 1 ms, once a second);
2. for each N, in a fresh process each (so that peak RSS is that run's): a read-only
   pass over the stored words (the floor of pass 1), a read+write copy of them (the
   floor of pass 2) and ``clean_recording`` with the default rules — wall time, Mev/s,
   peak RSS (VmHWM).  Each process starts as the ``evpr-dataset`` command does
   (``evpr_dataset.runtime``: its environment defaults, glibc's allocator tuned);
   ``--compare-allocator`` also cleans with glibc's default allocator settings;
   ``--chains`` also cleans with noise filters (``ba``: the background-activity filter
   after the default rules; ``ba_only``: the background-activity filter alone,
   ``--no-hot-pixels --no-bursts --ba-us 2000``, which needs no pass 1 and so runs in one
   pass; ``all``: refractory, background activity, fast decay and k-noise after the
   default rules); ``--baseline CHECKOUT`` runs each cleaning mode a second time
   with that checkout's code, right after, on the same input (a change measured against
   the code before it on the same, possibly busy, machine);
3. on one in-memory array: our hot-pixel and burst detection and noise filters next to
   tonic's ``DropPixel``/``RefractoryPeriod`` and dv-processing's ``EventMaskFilter`` /
   ``BackgroundActivityNoiseFilter``, with the agreement of their outputs;
   ``--compressions`` cleans with each chain once more per output compression
   (``clean --compression``; default ``zstd:1`` and ``lz4``), with the output's size, and
   says for each whether the chain reached the 20 Mev/s aimed at;
   ``--profile-events N`` first times each stage of one clean per ``--profile-chains``
   (``ba`` and ``ba_only``) of an N-event recording (``benchmarks/clean_stages.py``: read,
   decompress, decode, pass 1's counts or the one pass's tally, hot pixels and bursts,
   the filter's kernel, packing, MCAP framing, compression, writing; the CPU seconds of
   the threads that ran each, and the cores busy on average);
4. the noise filters side by side on the same events (``--dv-events`` of them): our
   compiled kernel, our numpy reference (BA and refractory) and dv-processing's
   ``BackgroundActivityNoiseFilter`` / ``FastDecayNoiseFilter`` / ``KNoiseFilter``,
   Mev/s each and whether the kept events are identical.  The kernels are compiled (or
   loaded from numba's cache) once before timing; that first call is reported apart.

``--preloaded`` cleans with each chain and compression once more with numba and the kernels
loaded before the timer starts: not an end-to-end figure (every run pays that start-up
once, and the target counts it), but how much of a run's time the start-up is.

Before the JSON, one line per size says plainly which rows (chain and output compression)
reach the 20 Mev/s aimed at for the background-activity filter end to end.

The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.synthetic import T0_US, synthetic_blocks
from evpr_dataset.cleaning import (
    BackgroundActivityFilter,
    CleanOptions,
    FastDecayFilter,
    KNoiseFilter,
    RefractoryFilter,
    clean_events,
    clean_recording,
    find_bursts,
    find_hot_pixels,
    remove_hot_pixels,
    write_report,
)
from evpr_dataset.cleaning.filters import event_words
from evpr_dataset.events import (
    EVENT_DTYPE,
    EventArray,
    join_events,
    to_tonic,
)
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.runtime import PROCESS_ENV, tune_for_streaming

SENSOR = (346, 260)
BASE_EVENTS = 2_000_000  # one synthetic tile (~1 s), repeated with a time offset
N_HOT = 30


def _peak_rss_mb() -> float:
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _cpu_s() -> float:
    """CPU seconds this process has used, all threads (what a busy machine inflates least)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _rss_mb() -> float:
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


# --- the planted recording ---------------------------------------------------------------


def hot_pixel_set(seed: int) -> list[tuple[int, int]]:
    rng = np.random.default_rng(seed + 77)
    flat = rng.choice(SENSOR[0] * SENSOR[1], N_HOT, replace=False)
    return [(int(f % SENSOR[0]), int(f // SENSOR[0])) for f in flat]


def planted_blocks(
    n_total: int, *, seed: int, hot_rate_hz: float, burst_events: int
) -> Iterator[tuple[EventArray, list[tuple[int, int]]]]:
    """Yield sorted blocks (and the planted burst windows they hold) until n_total events."""
    rng = np.random.default_rng(seed)
    base_blocks = list(synthetic_blocks(BASE_EVENTS, seed=seed))
    tile_us = int(base_blocks[-1]["t"][-1]) - T0_US + 1000
    hot = np.array(hot_pixel_set(seed), dtype=np.int64)
    produced = 0
    tile = 0
    while produced < n_total:
        offset = tile * tile_us
        burst_at = T0_US + offset + int(rng.integers(100_000, max(tile_us - 100_000, 100_001)))
        for block in base_blocks:
            t_lo = int(block["t"][0]) + offset
            t_hi = int(block["t"][-1]) + offset + 1
            parts = [block.copy()]
            parts[0]["t"] += offset
            span_s = (t_hi - t_lo) / 1e6
            n_hot = rng.poisson(hot_rate_hz * span_s, N_HOT)
            if n_hot.sum():
                h = np.empty(int(n_hot.sum()), dtype=EVENT_DTYPE)
                h["t"] = rng.integers(t_lo, t_hi, h.size)
                h["x"] = np.repeat(hot[:, 0], n_hot)
                h["y"] = np.repeat(hot[:, 1], n_hot)
                h["p"] = rng.integers(0, 2, h.size)
                parts.append(h)
            windows = []
            if t_lo <= burst_at < t_hi:
                b = np.empty(burst_events, dtype=EVENT_DTYPE)
                # Kept inside the block, so that blocks stay in time order.
                end = min(burst_at + 1000, t_hi)
                b["t"] = rng.integers(burst_at, end, burst_events)
                b["x"] = rng.integers(0, SENSOR[0], burst_events)
                b["y"] = rng.integers(0, SENSOR[1], burst_events)
                b["p"] = rng.integers(0, 2, burst_events)
                parts.append(b)
                windows.append((burst_at, end))
            out = join_events(parts)
            out = out[np.argsort(out["t"], kind="stable")]
            out = out[: n_total - produced]
            produced += out.size
            yield out, windows
            if produced >= n_total:
                return
        tile += 1


def write_planted(path: Path, n_total: int, args: argparse.Namespace) -> dict[str, Any]:
    windows: list[tuple[int, int]] = []
    start = time.perf_counter()
    with RecordingWriter(path, sensor_size=SENSOR, overwrite=True) as rec:
        for block, wins in planted_blocks(n_total, seed=args.seed, hot_rate_hz=args.hot_rate_hz,
                                          burst_events=args.burst_events):
            rec.write_events(block)
            windows.extend(wins)
    return {"path": str(path), "events": n_total, "bytes": path.stat().st_size,
            "write_s": time.perf_counter() - start, "planted_bursts": windows}


# --- the streaming runs, one process each ------------------------------------------------

CHAINS = {
    "clean": CleanOptions(),
    "ba": CleanOptions(ba_duration_us=2000),
    # The background-activity filter alone (`clean --no-hot-pixels --no-bursts --ba-us
    # 2000`): no stage needs statistics over the whole recording, so it takes one pass.
    "ba_only": CleanOptions(hot_pixels=False, bursts=False, ba_duration_us=2000),
    "all": CleanOptions(refractory_us=1000, ba_duration_us=2000, fast_decay_us=10_000,
                        knoise_us=1000),
}
"""The cleaning runs of the streaming part: the default rules, and with noise filters."""


def child(mode: str, src: Path, dst: Path, tune: bool,
          compression: str = "zstd") -> dict[str, Any]:
    # As the `evpr-dataset` command does at start (see evpr_dataset.runtime).
    tuned = tune_for_streaming() if tune else False
    profiled = mode.startswith("profile")
    if profiled:  # a chain's run, each stage's CPU time taken (benchmarks/clean_stages.py)
        from benchmarks import clean_stages

        clean_stages.install()
        mode = mode.partition(":")[2] or "ba"
    preloaded = mode.endswith("+preloaded")
    if preloaded:  # numba and the kernels loaded before the timer starts
        from evpr_dataset.cleaning.chain import warm_up

        mode = mode.removesuffix("+preloaded")
        with RecordingReader(src) as rec:
            size = rec.sensor_size
        loading = warm_up(CHAINS[mode], size, count_cells=True)
        if loading is not None:
            loading.join()
    rss_start = _rss_mb()
    cpu_start = _cpu_s()
    start = time.perf_counter()
    n = 0
    out: dict[str, Any] = {"mode": mode, "allocator_tuned": tuned, "preloaded": preloaded}
    if mode == "read":  # the floor of pass 1: every stored event read once
        with RecordingReader(src) as rec:
            for t, _data in rec.map_event_chunks(lambda t, data: (t, data)):
                n += t.size
    elif mode == "copy":  # the floor of pass 2: every stored event read and written
        with RecordingReader(src) as rec, RecordingWriter(dst, sensor_size=rec.sensor_size,
                                                          overwrite=True,
                                                          warm_messages=False) as w:
            for t, data in rec.map_event_chunks(lambda t, data: (t, data)):
                w.write_event_words(t, data)
                n += t.size
    elif mode in CHAINS:
        result = clean_recording(src, dst, CHAINS[mode], overwrite=True, progress=False,
                                 compression=compression)
        n = result.events_in
        elapsed = time.perf_counter() - start
        cpu = _cpu_s() - cpu_start
        if profiled:
            out["stages"] = {"mode": mode, **clean_stages.breakdown(n, cpu, elapsed)}
        peak = _peak_rss_mb()  # before the report, which loads matplotlib
        report_start = time.perf_counter()
        write_report(result, dst.parent / f"{dst.stem}_report")
        out.update(
            report_s=time.perf_counter() - report_start, events_out=result.events_out,
            removed=result.removed, hot_pixels=sorted(result.hot_pixels.pixels()),
            bursts=[(b.start_us, b.end_us) for b in result.bursts],
            peak_rss_with_report_mb=_peak_rss_mb(), output_bytes=dst.stat().st_size,
        )
        out.update(events=n, wall_s=elapsed, mev_s=n / elapsed / 1e6, cpu_s=cpu,
                   peak_rss_mb=peak, rss_at_start_mb=rss_start)
        return out
    else:
        raise SystemExit(f"unknown mode {mode}")
    elapsed = time.perf_counter() - start
    out.update(events=n, wall_s=elapsed, mev_s=n / elapsed / 1e6, cpu_s=_cpu_s() - cpu_start,
               peak_rss_mb=_peak_rss_mb(), rss_at_start_mb=rss_start)
    return out


def run_child(mode: str, src: Path, dst: Path, tune: bool = True,
              checkout: Path | None = None, compression: str = "zstd") -> dict[str, Any]:
    """Run one streaming mode in a fresh process (``checkout``: with that copy's code)."""
    script = __file__ if checkout is None else str(checkout / "benchmarks" / "clean.py")
    proc = subprocess.run(
        [sys.executable, script, "--child", mode, str(src), str(dst)]
        + ([] if tune else ["--default-allocator"])
        + ([] if compression == "zstd" else ["--compression", compression]),
        check=True, capture_output=True, text=True,
        env={**PROCESS_ENV, **os.environ},  # as the command starts (a user's values win)
    )
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def run_repeated(mode: str, src: Path, dst: Path, n: int,
                 compression: str = "zstd") -> dict[str, Any]:
    """Run ``mode`` ``n`` times, each in a fresh process and into a fresh ``dst``.

    Returns the run of median rate (the lower one of an even count) with ``rates``, every
    run's rate in ascending order: on a machine shared with other work one run says
    little, and the median is what the verdicts use.
    """
    runs = []
    for _ in range(n):
        dst.unlink(missing_ok=True)
        runs.append(run_child(mode, src, dst, compression=compression))
    runs.sort(key=lambda r: float(r["mev_s"]))
    median = dict(runs[(n - 1) // 2])
    median["rates"] = [float(r["mev_s"]) for r in runs]
    return median


def spread(r: dict[str, Any]) -> str:
    """`` (median of N runs, A–B Mev/s)`` for a repeated run; empty for a single one."""
    rates = r.get("rates", [])
    if len(rates) < 2:
        return ""
    return f"  (median of {len(rates)} runs, {rates[0]:.1f}–{rates[-1]:.1f} Mev/s)"


def check_planted(clean: dict[str, Any], planted: dict[str, Any], seed: int) -> dict[str, Any]:
    hot = {tuple(p) for p in clean["hot_pixels"]}
    truth = set(hot_pixel_set(seed))
    found = [tuple(b) for b in clean["bursts"]]
    windows = [tuple(w) for w in planted["planted_bursts"]]
    hit = [any(s < we and e > ws for s, e in found) for ws, we in windows]
    extra = [b for b in found if not any(b[0] < we and b[1] > ws for ws, we in windows)]
    return {"hot_planted": len(truth), "hot_found": len(hot), "hot_exact": hot == truth,
            "bursts_planted": len(windows), "bursts_planted_found": int(sum(hit)),
            "bursts_other_flagged": len(extra)}


# --- in-memory comparison ----------------------------------------------------------------


def _timed(func: Callable[[], Any], repeat: int = 1) -> tuple[float, Any]:
    best, value = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        value = func()
        best = min(best, time.perf_counter() - start)
    return best, value


def _key(t: npt.NDArray[np.int64], x: npt.NDArray[Any], y: npt.NDArray[Any]
         ) -> npt.NDArray[np.int64]:
    key: npt.NDArray[np.int64] = (t.astype(np.int64) - T0_US) * (1 << 20) + (
        y.astype(np.int64) * SENSOR[0] + x.astype(np.int64))
    return key


def _with_occurrence(key: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Make keys unique by appending each one's occurrence number (identical events)."""
    order = np.argsort(key, kind="stable")
    ordered = key[order]
    starts = np.ones(key.size, dtype=bool)
    starts[1:] = ordered[1:] != ordered[:-1]
    idx = np.arange(key.size)
    occurrence = idx - np.maximum.accumulate(np.where(starts, idx, 0))
    out = np.empty_like(key)
    out[order] = key[order] * 64 + np.minimum(occurrence, 63)
    return out


def kept_flags(events: EventArray, kept_t: npt.NDArray[Any], kept_x: npt.NDArray[Any],
               kept_y: npt.NDArray[Any]) -> npt.NDArray[np.bool_]:
    """Per input event, whether a filter's output holds it (outputs are subsequences).

    Identical events (same t, x, y) are told apart by their occurrence number; a filter
    that sees only t, x, y and the neighbourhood decides them alike.
    """
    everything = _with_occurrence(_key(events["t"], events["x"], events["y"]))
    kept = _with_occurrence(_key(kept_t, kept_x, kept_y))
    flags: npt.NDArray[np.bool_] = np.isin(everything, kept)
    return flags


def in_memory(events: EventArray, args: argparse.Namespace) -> dict[str, Any]:
    n = events.size
    res: dict[str, Any] = {"events": n}

    def mev(seconds: float, count: int = n) -> float:
        return count / seconds / 1e6

    t_hot, hot = _timed(lambda: find_hot_pixels(events, SENSOR), 3)
    t_drop, kept = _timed(lambda: remove_hot_pixels(events, hot, SENSOR), 3)
    res["ours_hot_detect_mev_s"] = mev(t_hot)
    res["ours_hot_remove_mev_s"] = mev(t_drop)
    res["ours_hot_detect_and_remove_mev_s"] = mev(t_hot + t_drop)
    res["ours_hot_pixels"] = len(hot)
    t_burst, _ = _timed(lambda: find_bursts(events, SENSOR), 3)
    res["ours_burst_detect_and_mask_mev_s"] = mev(t_burst)
    t_clean, (out, _r) = _timed(lambda: clean_events(events, SENSOR), 3)
    res["ours_clean_events_mev_s"] = mev(t_clean)
    t_ra, _ = _timed(lambda: RefractoryFilter(SENSOR, 1000, refresh="all").keep_mask(events))
    t_rk, _ = _timed(lambda: RefractoryFilter(SENSOR, 1000, refresh="kept").keep_mask(events))
    t_ba, ba_mask = _timed(lambda: BackgroundActivityFilter(SENSOR, 2000).keep_mask(events))
    res["ours_refractory_all_mev_s"] = mev(t_ra)
    res["ours_refractory_kept_mev_s"] = mev(t_rk)
    res["ours_background_activity_mev_s"] = mev(t_ba)

    # tonic: DropPixel with the frequency that puts its threshold on ours, so the two
    # rules must drop the same pixels.
    try:
        import tonic
        from tonic.transforms import DropPixel, RefractoryPeriod
    except ImportError:
        res["tonic"] = "not installed (pip install tonic)"
    else:
        threshold = hot.planes[0].threshold
        duration_s = (int(events["t"][-1]) - int(events["t"][0])) / 1e6
        tev = to_tonic(events)
        t_tonic, tonic_kept = _timed(
            lambda: DropPixel(hot_pixel_frequency=threshold / duration_s)(tev))
        same = np.array_equal(_key(tonic_kept["t"], tonic_kept["x"], tonic_kept["y"]),
                              _key(kept["t"], kept["x"], kept["y"]))
        res["tonic_version"] = tonic.__version__
        res["tonic_drop_pixel_mev_s"] = mev(t_tonic)
        res["tonic_drop_pixel_same_events_as_ours"] = bool(same)
        part = events[: args.tonic_refractory_events]
        t_tr, tr_kept = _timed(lambda: RefractoryPeriod(delta=999)(to_tonic(part)))
        ours_r = part[RefractoryFilter(SENSOR, 1000, refresh="all").keep_mask(part)]
        res["tonic_refractory_events"] = part.size
        res["tonic_refractory_mev_s"] = mev(t_tr, part.size)
        res["tonic_refractory_same_events_as_ours"] = bool(np.array_equal(
            _key(tr_kept["t"], tr_kept["x"], tr_kept["y"]),
            _key(ours_r["t"], ours_r["x"], ours_r["y"])))

    try:
        import dv_processing as dv
    except ImportError:
        res["dv_processing"] = "not installed (pip install dv-processing)"
    else:
        part = events[: args.dv_events]

        def to_store() -> Any:
            store = dv.EventStore()
            for t, x, y, p in zip(part["t"].tolist(), part["x"].tolist(), part["y"].tolist(),
                                  part["p"].tolist(), strict=True):
                store.push_back(t, x, y, bool(p))
            return store

        t_conv, store = _timed(to_store)
        res["dv_events"] = part.size
        res["dv_numpy_to_eventstore_mev_s"] = mev(t_conv, part.size)
        mask = (~hot.mask(SENSOR).any(axis=0)).astype(np.uint8)

        def dv_mask() -> Any:
            f = dv.EventMaskFilter(mask)
            f.accept(store)
            return f.generateEvents().numpy()

        t_mask, dv_kept = _timed(dv_mask, 3)
        ours_kept = remove_hot_pixels(part, hot, SENSOR)
        res["dv_mask_filter_mev_s"] = mev(t_mask, part.size)
        res["dv_mask_filter_same_events_as_ours"] = bool(np.array_equal(
            _key(dv_kept["timestamp"], dv_kept["x"], dv_kept["y"]),
            _key(ours_kept["t"], ours_kept["x"], ours_kept["y"])))

        def dv_ba() -> Any:
            f = dv.noise.BackgroundActivityNoiseFilter(
                SENSOR, backgroundActivityDuration=datetime.timedelta(microseconds=2000))
            f.accept(store)
            return f.generateEvents().numpy()

        t_dvba, dv_ba_kept = _timed(dv_ba, 3)
        ours_mask = BackgroundActivityFilter(SENSOR, 2000).keep_mask(part)
        theirs_mask = kept_flags(part, dv_ba_kept["timestamp"], dv_ba_kept["x"],
                                 dv_ba_kept["y"])
        res["dv_background_activity_mev_s"] = mev(t_dvba, part.size)
        res["dv_background_activity_agreement"] = float(np.mean(ours_mask == theirs_mask))
        res["dv_background_activity_kept"] = int(dv_ba_kept.size)
        res["ours_background_activity_kept"] = int(ours_mask.sum())
        res["dv_background_activity_same_events_as_ours"] = bool(np.array_equal(
            _key(dv_ba_kept["timestamp"], dv_ba_kept["x"], dv_ba_kept["y"]),
            _key(part["t"][ours_mask], part["x"][ours_mask], part["y"][ours_mask])))
    del out, ba_mask
    return res


def _dv_store(part: EventArray) -> Any:
    import dv_processing as dv

    store = dv.EventStore()
    for t, x, y, p in zip(part["t"].tolist(), part["x"].tolist(), part["y"].tolist(),
                          part["p"].tolist(), strict=True):
        store.push_back(t, x, y, bool(p))
    return store


def _run_ours(make: Callable[[str], Any], engine: str,
              events: EventArray | tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32]]
              ) -> Any:
    """A fresh filter of ``make`` on an event array or on (times, words)."""
    if isinstance(events, tuple):
        return make(engine).keep_mask_words(*events)
    return make(engine).keep_mask(events)


def filters_side_by_side(events: EventArray) -> list[dict[str, Any]]:
    """Each noise filter: ours (compiled, numpy reference) and dv-processing's, same events."""
    n = events.size
    us = datetime.timedelta(microseconds=1)
    try:
        import dv_processing as dv
    except ImportError:
        dv = None
    store = None if dv is None else _dv_store(events)
    t, data = event_words(events)
    specs: list[tuple[str, Callable[[str], Any], Callable[[], Any] | None]] = [
        ("background activity 2 ms",
         lambda e: BackgroundActivityFilter(SENSOR, 2000, engine=e),  # type: ignore[arg-type]
         None if dv is None else lambda: dv.noise.BackgroundActivityNoiseFilter(
             SENSOR, backgroundActivityDuration=2000 * us)),
        ("refractory 1 ms (all)",
         lambda e: RefractoryFilter(SENSOR, 1000, engine=e),  # type: ignore[arg-type]
         None),
        ("refractory 1 ms (kept)",
         lambda e: RefractoryFilter(SENSOR, 1000, refresh="kept",
                                    engine=e),  # type: ignore[arg-type]
         None),
        ("fast decay 10 ms", lambda e: FastDecayFilter(SENSOR, 10_000),
         None if dv is None else lambda: dv.noise.FastDecayNoiseFilter(SENSOR, 10_000 * us)),
        ("k-noise 1 ms", lambda e: KNoiseFilter(SENSOR, 1000),
         None if dv is None else lambda: dv.noise.KNoiseFilter(SENSOR, 1000 * us)),
    ]
    rows = []
    for name, ours, theirs in specs:
        first_s, _ = _timed(functools.partial(_run_ours, ours, "compiled", events[:1000]))
        t_c, mask = _timed(functools.partial(_run_ours, ours, "compiled", events), 3)
        t_w, mask_w = _timed(functools.partial(_run_ours, ours, "compiled", (t, data)), 3)
        row: dict[str, Any] = {
            "filter": name, "events": n, "kept": int(mask.sum()),
            "ours_first_call_s": first_s, "ours_compiled_mev_s": n / t_c / 1e6,
            "ours_compiled_words_mev_s": n / t_w / 1e6,
            "words_same_as_events": bool(np.array_equal(mask, mask_w)),
        }
        if name.startswith(("background", "refractory")):
            t_np, mask_np = _timed(functools.partial(_run_ours, ours, "numpy", events), 3)
            row["ours_numpy_mev_s"] = n / t_np / 1e6
            row["compiled_same_as_numpy"] = bool(np.array_equal(mask, mask_np))
        if theirs is not None and store is not None:
            def run_dv(make: Callable[[], Any] = theirs) -> Any:
                f = make()
                f.accept(store)
                return f.generateEvents().numpy()

            t_dv, kept = _timed(run_dv, 3)
            row["dv_mev_s"] = n / t_dv / 1e6
            row["same_as_dv"] = bool(np.array_equal(
                _key(kept["timestamp"], kept["x"], kept["y"]),
                _key(events["t"][mask], events["x"][mask], events["y"][mask])))
            row["ours_over_dv"] = row["ours_compiled_mev_s"] / row["dv_mev_s"]
        rows.append(row)
    return rows


def print_side_by_side(rows: list[dict[str, Any]]) -> None:
    def f(v: float | None) -> str:
        return "     -" if v is None else f"{v:6.1f}"

    print(f"    {'filter':<26} {'ours':>6} {'words':>6} {'numpy':>6} {'dv':>6}  "
          f"{'ours/dv':>7}  identical (numpy, dv)   Mev/s on {rows[0]['events']:,} events")
    for r in rows:
        same = (f"{r.get('compiled_same_as_numpy', '-')!s:>5}, "
                f"{r.get('same_as_dv', '-')!s:>5}")
        ratio = f"{r['ours_over_dv']:6.2f}x" if "ours_over_dv" in r else "     - "
        print(f"    {r['filter']:<26} {f(r['ours_compiled_mev_s'])} "
              f"{f(r['ours_compiled_words_mev_s'])} {f(r.get('ours_numpy_mev_s'))} "
              f"{f(r.get('dv_mev_s'))}  {ratio}  {same}", flush=True)


def profile(work: Path, n: int, args: argparse.Namespace) -> dict[str, Any]:
    """Time each stage of one clean per ``--profile-chains`` of a planted recording."""
    src = work / f"profile_{n}.mcap"
    write_planted(src, n, args)
    dst = work / "profile_out.mcap"
    from benchmarks.clean_stages import print_breakdown

    out: dict[str, Any] = {}
    try:
        for mode in args.profile_chains:
            r = run_child(f"profile:{mode}", src, dst)
            dst.unlink(missing_ok=True)
            print_breakdown(r["stages"])
            print(f"      (load average {os.getloadavg()[0]:.2f}: other work on the machine "
                  "adds to every stage's CPU time and to the wall time)", flush=True)
            out[mode] = r["stages"]
    finally:
        src.unlink(missing_ok=True)
        dst.unlink(missing_ok=True)
    return out


def compressed(row: dict[str, Any], mode: str, comp: str, src: Path, work: Path, size: int,
               args: argparse.Namespace) -> None:
    """Clean with ``mode`` into an output of compression ``comp``; add and print the row.

    The rate of the default (zstd) output is the row ``mode`` itself; the events are the
    same whatever the compression (checked here by their counts).
    """
    dst = work / f"{mode}_{comp.replace(':', '')}_{size}.mcap"
    r = run_repeated(mode, src, dst, args.repeat, compression=comp)
    base = row[mode]
    key = f"{mode}_{comp}"
    row[key] = {k: r[k] for k in ("wall_s", "mev_s", "cpu_s", "peak_rss_mb", "output_bytes")}
    row[key]["rates"] = r["rates"]
    row[key]["same_counts"] = (r["events_out"] == base["events_out"]
                               and r["removed"] == base["removed"])
    size_ratio = r["output_bytes"] / base["output_bytes"]
    row[key]["size_vs_zstd"] = size_ratio
    print(f"    {mode:7s} {r['wall_s']:7.1f} s  {r['mev_s']:6.2f} Mev/s  CPU {r['cpu_s']:6.1f} s  "
          f"peak RSS {r['peak_rss_mb']:7.1f} MB  --compression {comp}: "
          f"{r['output_bytes'] / 1e6:,.0f} MB ({size_ratio:.2f}x the zstd output)" + spread(r),
          flush=True)
    dst.unlink(missing_ok=True)


def compression_rows(row: dict[str, Any], src: Path, work: Path, size: int,
                     args: argparse.Namespace) -> None:
    """The chains into each ``--compressions`` output, ``--preloaded``, and the verdicts."""
    for comp in args.compressions:
        for mode in args.chains:
            compressed(row, mode, comp, src, work, size, args)
    if args.preloaded:
        for comp in ["zstd", *args.compressions]:
            for mode in args.chains:
                preloaded_row(row, mode, comp, src, work, size)
    for mode in args.chains:
        verdict(row, mode, args.compressions)


def preloaded_row(row: dict[str, Any], mode: str, comp: str, src: Path, work: Path,
                  size: int) -> None:
    """Clean with ``mode`` once more, numba and its kernels loaded before the timer starts.

    Not an end-to-end figure (a run pays that start-up once, and the target counts it):
    it says how much of a run's time the start-up is.
    """
    dst = work / f"{mode}_preloaded_{size}.mcap"
    r = run_child(f"{mode}+preloaded", src, dst, compression=comp)
    row[f"{mode}_{comp}_preloaded"] = {k: r[k] for k in ("wall_s", "mev_s", "cpu_s",
                                                         "peak_rss_mb", "events_out")}
    print(f"    {mode:7s} {r['wall_s']:7.1f} s  {r['mev_s']:6.2f} Mev/s  CPU {r['cpu_s']:6.1f} s  "
          f"--compression {comp}, numba and the kernels loaded before the timer (not end "
          "to end: the start-up every run pays once is left out)", flush=True)
    dst.unlink(missing_ok=True)


TARGET_MEV_S = 20.0
"""The rate aimed at for cleaning with the background-activity filter, end to end."""


def verdict(row: dict[str, Any], mode: str, compressions: list[str]) -> None:
    """Print, per output compression, the rate and size and whether the target is met."""
    runs = [("zstd", row[mode])] + [(c, row[f"{mode}_{c}"]) for c in compressions]
    parts = [f"--compression {c}: {r['mev_s']:.1f} Mev/s, {r['output_bytes'] / 1e6:,.0f} MB "
             f"({'met' if r['mev_s'] >= TARGET_MEV_S else 'not met'})" for c, r in runs]
    row[f"{mode}_target_met"] = {c: r["mev_s"] >= TARGET_MEV_S for c, r in runs}
    print(f"    {mode} against {TARGET_MEV_S:g} Mev/s on {row['events']:,} events at load "
          f"{os.getloadavg()[0]:.1f}: " + "; ".join(parts), flush=True)


def target_summary(rows: list[dict[str, Any]], chains: list[str]) -> list[str]:
    """Say plainly, per size, which rows reach the 20 Mev/s aimed at and which do not.

    The lines are printed and returned.
    """
    lines = []
    for row in rows:
        runs = [(mode, comp, ok) for mode in chains
                for comp, ok in row.get(f"{mode}_target_met", {}).items()]
        met = [f"{m} --compression {c}" for m, c, ok in runs if ok]
        missed = [f"{m} --compression {c}" for m, c, ok in runs if not ok]
        lines.append(f"{TARGET_MEV_S:g} Mev/s end to end on {row['events']:,} events: met by "
                     f"{', '.join(met) or 'no row'}; not met by {', '.join(missed) or 'any row'}")
    for line in lines:
        print(line, flush=True)
    return lines


def in_memory_parts(results: dict[str, Any], args: argparse.Namespace) -> None:
    """The filters side by side and the in-memory comparison, into ``results``.

    ``--dv-events 0`` skips the side-by-side table (a rate of no events is no rate).
    """
    n_mem = max(0 if args.skip_in_memory else int(args.in_memory), args.dv_events)
    if n_mem <= 0:
        return
    events = join_events([b for b, _w in planted_blocks(
        n_mem, seed=args.seed, hot_rate_hz=args.hot_rate_hz,
        burst_events=args.burst_events)])
    if args.dv_events > 0:
        print("noise filters side by side (Mev/s; ours: events in, words: the stored "
              "form pass 2 hands them over in):", flush=True)
        side = filters_side_by_side(events[: args.dv_events])
        print_side_by_side(side)
        results["filters_side_by_side"] = side
    if not args.skip_in_memory:
        mem = in_memory(events[: int(args.in_memory)], args)
        results["in_memory"] = mem
        for key, value in mem.items():
            print(f"    {key}: {value}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="*", type=float, default=[1e7, 1e8])
    parser.add_argument("--in-memory", type=float, default=3e6)
    parser.add_argument("--dv-events", type=int, default=1_000_000,
                        help="events of the filters' side-by-side table (0: skip it)")
    parser.add_argument("--tonic-refractory-events", type=int, default=200_000)
    parser.add_argument("--hot-rate-hz", type=float, default=10_000.0)
    parser.add_argument("--burst-events", type=int, default=40_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--chains", nargs="*", choices=sorted(set(CHAINS) - {"clean"}),
                        default=["ba", "ba_only"],
                        help="also clean MCAP to MCAP with these noise-filter chains "
                             "(ba_only: the background-activity filter alone, one pass)")
    parser.add_argument("--skip-in-memory", action="store_true",
                        help="only the streaming runs and the filters side by side")
    parser.add_argument("--compare-allocator", action="store_true",
                        help="also clean with glibc's default allocator settings")
    parser.add_argument("--baseline", type=Path, default=None, metavar="CHECKOUT",
                        help="also run the cleaning modes with the code of another checkout "
                             "(e.g. `git worktree add /tmp/base main`), side by side")
    parser.add_argument("--child", nargs=3, metavar=("MODE", "SRC", "DST"))
    parser.add_argument("--compressions", nargs="*", default=["zstd:1", "lz4"],
                        metavar="CODEC",
                        help="also clean with the noise-filter chains into outputs of these "
                             "compressions (`clean --compression`): rate and file size each")
    parser.add_argument("--profile-events", type=float, default=2e7, metavar="N",
                        help="time each stage of one ba clean of a recording of N events "
                             "(0: skip)")
    parser.add_argument("--profile-chains", nargs="*", choices=sorted(set(CHAINS) - {"clean"}),
                        default=["ba", "ba_only"],
                        help="the chains --profile-events times stage by stage")
    parser.add_argument("--preloaded", action="store_true",
                        help="also clean with each chain and compression with numba and the "
                             "kernels loaded before the timer (how much of a run the "
                             "start-up is; not an end-to-end figure)")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="clean with each noise-filter chain and compression N times and "
                             "report the median run (the machine's other work varies)")
    parser.add_argument("--compression", default="zstd", help=argparse.SUPPRESS)
    parser.add_argument("--default-allocator", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error(f"--repeat {args.repeat}: give 1 or more runs")
    if args.child:
        mode, src, dst = args.child
        print(json.dumps(child(mode, Path(src), Path(dst), not args.default_allocator,
                               args.compression)))
        return

    work = Path(tempfile.mkdtemp(prefix="evpr_clean_bench_", dir=args.workdir))
    results: dict[str, Any] = {
        "benchmark": "clean", "python": platform.python_version(), "numpy": np.__version__,
        "cpus": os.cpu_count(), "machine": platform.machine(),
        # Other work on the machine slows every figure; the load average says how much.
        "load_average_at_start": os.getloadavg()[0], "streaming": [],
    }
    try:
        if args.profile_events:
            results["stage_breakdown"] = profile(work, int(args.profile_events), args)
        for size in (int(s) for s in args.sizes):
            src = work / f"in_{size}.mcap"
            planted = write_planted(src, size, args)
            print(f"{size:>11,} events: wrote {planted['bytes'] / 1e6:,.0f} MB in "
                  f"{planted['write_s']:.1f} s", flush=True)
            row: dict[str, Any] = {"events": size, "input_bytes": planted["bytes"]}
            for mode in ("read", "copy", "clean", *args.chains):
                dst = work / f"{mode}_{size}.mcap"
                r = (run_repeated(mode, src, dst, args.repeat) if mode in args.chains
                     else run_child(mode, src, dst))
                row[mode] = {k: r[k] for k in ("wall_s", "mev_s", "cpu_s", "peak_rss_mb",
                                               "rss_at_start_mb")}
                if mode in args.chains:
                    row[mode].update(events_out=r["events_out"], removed=r["removed"],
                                     output_bytes=r["output_bytes"], rates=r["rates"])
                    print(f"    {mode:7s} output {r['output_bytes'] / 1e6:,.0f} MB "
                          "(--compression zstd, the default)", flush=True)
                if mode == "clean":
                    row["clean"].update(events_out=r["events_out"], removed=r["removed"],
                                        report_s=r["report_s"],
                                        peak_rss_with_report_mb=r["peak_rss_with_report_mb"],
                                        output_bytes=dst.stat().st_size)
                    # What cleaning holds beyond reading and writing the recording.
                    row["clean_minus_copy_peak_rss_mb"] = (r["peak_rss_mb"]
                                                           - row["copy"]["peak_rss_mb"])
                    row["planted"] = check_planted(r, planted, args.seed)
                print(f"    {mode:7s} {r['wall_s']:7.1f} s  {r['mev_s']:6.2f} Mev/s  "
                      f"CPU {r['cpu_s']:6.1f} s  peak RSS {r['peak_rss_mb']:7.1f} MB" + spread(r),
                      flush=True)
                if dst.exists():
                    dst.unlink()
                if args.baseline is not None and mode not in ("read", "copy"):
                    # The same mode with another checkout's code, in the same run.
                    b = run_child(mode, src, dst, checkout=args.baseline)
                    row[f"{mode}_baseline"] = {k: b.get(k) for k in (
                        "wall_s", "mev_s", "cpu_s", "peak_rss_mb", "events_out", "removed")}
                    row[f"{mode}_baseline"]["same_counts"] = (
                        b["events_out"] == r["events_out"] and b["removed"] == r["removed"])
                    cpu_b = "     -" if b.get("cpu_s") is None else f"{b['cpu_s']:6.1f}"
                    print(f"    {mode:7s} {b['wall_s']:7.1f} s  {b['mev_s']:6.2f} Mev/s  "
                          f"CPU {cpu_b} s  peak RSS {b['peak_rss_mb']:7.1f} MB  (baseline: "
                          f"{args.baseline})", flush=True)
                    dst.unlink(missing_ok=True)
            compression_rows(row, src, work, size, args)
            row["allocator_tuned"] = r["allocator_tuned"]
            if args.compare_allocator:
                dst = work / f"clean_default_{size}.mcap"
                r = run_child("clean", src, dst, tune=False)
                row["clean_default_allocator"] = {k: r[k] for k in (
                    "wall_s", "mev_s", "peak_rss_mb", "rss_at_start_mb")}
                print(f"    clean {r['wall_s']:7.1f} s  {r['mev_s']:6.2f} Mev/s  "
                      f"peak RSS {r['peak_rss_mb']:7.1f} MB  (glibc's default allocator)",
                      flush=True)
                dst.unlink(missing_ok=True)
            print(f"    planted: {row['planted']}", flush=True)
            results["streaming"].append(row)
            src.unlink()
        in_memory_parts(results, args)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    results["load_average_at_end"] = os.getloadavg()[0]
    results["target"] = target_summary(results["streaming"], args.chains)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
