"""Decoder throughput on one core for a realistic DAVIS346 word mix.

The stream is what a DAVIS346 sends while driving: DVS traffic in row runs (each row
transaction of 1-8 events shares a timestamp and a row word, as the chip's AER readout
produces them), global-shutter APS frames at 25 fps (346 x 260, 180 k words each), a
1 kHz IMU, and timestamp wraps.  It is built once with the project's encoder, then
decoded in pieces of ``--chunk-kib`` (the driver decodes whatever transfers have queued),
``--repeat`` times; the best pass counts.

Figures: Mev/s (events out per CPU second of decoding) and Mwords/s, for pieces of
``--chunk-kib`` (how the driver decodes) and for single 8 KiB transfers (libcaer's
transfer size, a worst case for per-call overhead).  Target: at least 50 Mev/s, four times
the DAVIS346's 12 Mev/s maximum.  No other Python decoder of the raw USB stream exists to
compare with (libcaer is C and dv-processing exposes no raw-stream decoder), so the peer
measured side by side is a plain word-by-word Python loop doing the DVS and timestamp
part only, on a slice of the same stream.  The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from evpr_dataset.davis.decoder import Decoder
from evpr_dataset.davis.encoder import Encoder, FrameToEncode, ImuEncoding
from evpr_dataset.events import EVENT_DTYPE
from evpr_dataset.samples import IMU_DTYPE


def build_stream(seconds: float, rate_hz: float, seed: int = 0) -> tuple[np.ndarray, int]:
    """Word stream of ``seconds`` of driving data; returns (words, n_events)."""
    rng = np.random.default_rng(seed)
    enc = Encoder()
    parts = [enc.reset()]
    n_events = 0
    step_us = 10_000
    img = (rng.integers(0, 1024, (260, 346)) << 6).astype(np.uint16)
    for t0 in range(0, int(seconds * 1e6), step_us):
        n = rng.poisson(rate_hz * step_us / 1e6)
        sizes = rng.integers(1, 9, n // 4 + 1)
        sizes = sizes[: np.searchsorted(np.cumsum(sizes), n) + 1]
        g = sizes.size
        gt = np.sort(rng.integers(t0, t0 + step_us, g))
        gx = rng.integers(0, 346, g)
        ev = np.empty(int(sizes.sum()), dtype=EVENT_DTYPE)
        ev["t"] = np.repeat(gt, sizes)
        ev["x"] = np.repeat(gx, sizes)
        start_y = rng.integers(0, 250, g)
        within = np.arange(ev.size) - np.repeat(np.cumsum(sizes) - sizes, sizes)
        ev["y"] = np.repeat(start_y, sizes) + within
        ev["p"] = np.repeat(rng.integers(0, 2, g), sizes)
        frames = []
        if (t0 // step_us) % 4 == 0:  # one frame every 40 ms
            frames.append(FrameToEncode(img, t0 + 100, t0 + 2000, t0 + 6000, t0 + 9000, 4000))
        imu = np.zeros(step_us // 1000, dtype=IMU_DTYPE)
        imu["t"] = t0 + np.arange(imu.size) * 1000 + 500
        imu["az"] = 9.81
        imu["gx"] = rng.normal(0, 0.1, imu.size)
        imu["temperature_c"] = 31.0
        parts.append(enc.encode(ev, frames=frames, imu=imu, imu_encoding=ImuEncoding()))
        n_events += ev.size
    return np.concatenate(parts), n_events


def python_loop(words: np.ndarray) -> int:
    """Word-by-word decoding of timestamps, wraps and DVS events (the naive peer)."""
    wrap = current = 0
    row = -1
    n = 0
    out = []
    for w in words.tolist():
        if w & 0x8000:
            current = wrap + (w & 0x7FFF)
        else:
            code = w >> 12
            if code == 7:
                wrap += (w & 0xFFF) << 15
                current = wrap
            elif code == 1:
                row = w & 0xFFF
            elif code in (2, 3) and row >= 0:
                out.append((current, row, w & 0xFFF, code & 1))
                n += 1
            elif w == 1:
                wrap = current = 0
                row = -1
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="device seconds of data")
    ap.add_argument("--rate", type=float, default=12e6, help="DVS event rate, ev/s")
    ap.add_argument("--chunk-kib", type=int, default=256, help="bytes per decode call, KiB")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    words, n_events = build_stream(args.seconds, args.rate)
    raw = words.tobytes()
    chunk = args.chunk_kib * 1024
    pieces = [raw[i: i + chunk] for i in range(0, len(raw), chunk)]
    results = {}
    for label, ps in (("chunked", pieces), ("transfer_8KiB",
                                            [raw[i: i + 8192] for i in range(0, len(raw), 8192)])):
        best = float("inf")
        for _ in range(args.repeat):
            dec = Decoder(wait_for_reset=True)
            t0 = time.process_time()  # CPU time of this one-threaded process, pinned to a core
            out = 0
            frames = imu = 0
            for p in ps:
                d = dec.decode(p)
                out += d.events.size
                frames += len(d.frames)
                imu += d.imu.size
            best = min(best, time.process_time() - t0)
        assert out == n_events, (out, n_events)
        results[label] = {"cpu_seconds": round(best, 4), "mev_per_s": round(out / best / 1e6, 1),
                          "mwords_per_s": round(words.size / best / 1e6, 1),
                          "frames": frames, "imu_samples": imu,
                          "garbled_words": dec.stats.garbled_words}
        print(f"{label:14s} {out / best / 1e6:7.1f} Mev/s  {words.size / best / 1e6:7.1f} "
              f"Mwords/s  ({out:,} events, {frames} frames, {imu} IMU samples in {best:.3f} s)")
    loop_words = words[: min(words.size, 2_000_000)]
    t0 = time.process_time()
    loop_events = python_loop(loop_words)
    loop_s = time.process_time() - t0
    results["python_loop_peer"] = {"cpu_seconds": round(loop_s, 4),
                                   "mev_per_s": round(loop_events / loop_s / 1e6, 2),
                                   "mwords_per_s": round(loop_words.size / loop_s / 1e6, 2),
                                   "words": int(loop_words.size)}
    print(f"{'python loop':14s} {loop_events / loop_s / 1e6:7.2f} Mev/s  "
          f"{loop_words.size / loop_s / 1e6:7.2f} Mwords/s  (DVS only, "
          f"{loop_words.size:,} words)")
    print(json.dumps({
        "benchmark": "decode", "device_seconds": args.seconds, "event_rate_hz": args.rate,
        "words": int(words.size), "events": int(n_events),
        "words_per_event": round(words.size / n_events, 3), "chunk_kib": args.chunk_kib,
        "target_mev_per_s": 50, **results,
    }))


if __name__ == "__main__":
    main()
