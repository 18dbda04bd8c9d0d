"""What the live view costs the recorder: CPU time of its capture-thread and server work.

Feeds one second of a ``--rate`` event stream (uniformly random pixels, the worst case
for the picture's compression) to :meth:`LiveView.on_batch` in ``--batch-ms`` batches,
then times ``--pictures`` snapshots, each after 50 ms of events.  Prints CPU seconds of
``on_batch`` per second of stream, CPU ms per picture and per second at 20 pictures a
second, and the last line as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from evpr_dataset.events import make_events
from evpr_dataset.liveview import LiveView


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=12e6, help="events per second")
    ap.add_argument("--batch-ms", type=float, default=1.0, help="ms of events per batch")
    ap.add_argument("--pictures", type=int, default=200, help="snapshots to time")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = int(args.rate)
    ev = make_events(np.arange(n, dtype=np.int64), rng.integers(0, 346, n),
                     rng.integers(0, 260, n), rng.integers(0, 2, n))
    view = LiveView((346, 260))
    imu = np.zeros(0)
    batch = max(1, round(args.rate * args.batch_ms / 1000))
    c0 = time.process_time()
    for i in range(0, n, batch):
        view.on_batch(None, ev[i:i + batch], (), imu)  # type: ignore[arg-type]
    on_batch_s = time.process_time() - c0
    view.min_interval_s = 0.0
    per_picture = round(args.rate * 0.05)
    spent = 0.0
    for _ in range(args.pictures):
        for i in range(0, per_picture, batch):
            view.on_batch(None, ev[i:min(i + batch, per_picture)], (), imu)  # type: ignore[arg-type]
        c0 = time.process_time()
        view.snapshot()
        spent += time.process_time() - c0
    picture_ms = spent / args.pictures * 1e3
    figures = {"benchmark": "live_view_cost", "rate": args.rate, "batch_ms": args.batch_ms,
               "on_batch_cpu_s_per_s": round(on_batch_s, 4),
               "picture_cpu_ms": round(picture_ms, 3),
               "pictures_cpu_s_per_s_at_20hz": round(picture_ms * 20 / 1e3, 4)}
    print(f"on_batch: {on_batch_s:.3f} CPU s per second of {args.rate / 1e6:g} Mev/s in "
          f"{args.batch_ms:g} ms batches; a picture: {picture_ms:.2f} ms CPU "
          f"({picture_ms * 20 / 1e3:.3f} CPU s per second at 20 Hz)")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
