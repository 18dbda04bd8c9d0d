"""CPU time per place of the high-pass images of the nine paper windows: grouped or alone.

Records ``--seconds`` of the mock's moving bars at ``--rate`` events/s (as fast as it
renders), then, at a place every 0.5 s, makes the nine windows' ``highpass`` images two
ways, alternating: ``window_images`` (the windows of a place read together and their
events sorted by pixel once) and each window read and reconstructed alone.  Every image
pair is checked to be bit-identical.  Printed: median and mean CPU ms per place
(``time.process_time``, less sensitive to the load than wall time) and the load average;
the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import evpr_dataset.mock  # noqa: F401 - registers the mock:// device URLs
from evpr_dataset.davis import DeviceConfig, capture, load_preset, open_device
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.vpr.reconstruction import WindowReconstruction, make_reconstruction, window_images
from evpr_dataset.vpr.windows import (
    PAPER_WINDOWS,
    ArraySource,
    align_places,
    build_window_tables,
    iter_window_events,
)


def main() -> None:
    """Run the comparison and print it."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="stream length")
    ap.add_argument("--rate", type=float, default=2e6, help="events per second")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="evpr-highpass-") as tmp:
        out = Path(tmp) / "stream.mcap"
        with open_device(f"mock://?scene=bars&rate={args.rate:.0f}&seed=1",
                         realtime=False) as cam:
            cam.configure(DeviceConfig(biases=load_preset("libcaer"), aps=False, imu=False))
            with RecordingWriter(out, sensor_size=cam.info.sensor_size) as rec:
                capture(cam, rec, duration_s=args.seconds)
        with RecordingReader(out) as r:
            events, sensor = r.read_events(), r.sensor_size
    src = ArraySource(events, sensor)
    tables = build_window_tables(src, PAPER_WINDOWS)
    t = events["t"]
    places = np.arange(int(t[0]) + 500_000, int(t[-1]) - 200_000, 500_000)
    method = make_reconstruction("highpass", sensor_size=sensor)
    assert isinstance(method, WindowReconstruction)
    ms: dict[str, list[float]] = {"grouped": [], "alone": []}
    for rep in range(args.repeats):
        for i, p in enumerate(places):
            targets = [(tb, int(align_places(tb, np.array([p]))[0]), name)
                       for name, tb in tables.items()]
            got = {}
            for way in (("grouped", "alone") if (i + rep) % 2 == 0 else ("alone", "grouped")):
                c0 = time.process_time()
                if way == "grouped":
                    got[way] = dict(window_images(method, src, targets))
                else:
                    got[way] = {k: method.reconstruct(e)
                                for k, e in iter_window_events(src, targets)}
                ms[way].append((time.process_time() - c0) * 1e3)
            assert all(got["grouped"][k].tobytes() == got["alone"][k].tobytes()
                       for k in got["alone"]), "grouped images differ from windows alone"
    result: dict[str, Any] = {way: {"median_ms": round(float(np.median(v)), 1),
                    "mean_ms": round(float(np.mean(v)), 1), "places": len(v)}
              for way, v in ms.items()}
    result.update(events=int(events.size), rate_hz=args.rate,
                  load_1min_before=round(load0, 2),
                  load_1min_after=round(os.getloadavg()[0], 2))
    for way in ("alone", "grouped"):
        print(f"{way}: median {result[way]['median_ms']} ms, mean {result[way]['mean_ms']} ms "
              f"CPU per place ({result[way]['places']} places)")
    print(f"load average (1 min): {load0:.2f} before, {os.getloadavg()[0]:.2f} after")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
