"""``record`` from a mocked DAVIS346 in real time: does the pipeline keep up?

Runs what ``evpr-dataset record OUT --device mock://?rate=12e6 --duration 60`` runs, in
this process: the mock produces 12 Mev/s of moving-edge traffic (plus 25 fps frames and a
1 kHz IMU) on the wall clock, the driver's reader thread reads it over the pyusb
backend, and the main thread decodes and writes the MCAP file.  Note that the mocked
camera's own work (rendering the scene and encoding the word stream, done by the FPGA on
a real camera) runs on the same CPU here, inside the reader thread.

Figures: events recorded; events lost (target 0) on the host, in transfers dropped from a
full queue, and in the camera, counted by the FPGA's (here the mock's) DVS drop counter
when the host reads too late; mean and max queue lag (time from a
transfer's arrival to its decoding), CPU seconds of the reader thread (mock + USB
reads + decoding) and of the whole process (with writing), CPU utilisation per core,
output size, and the machine's 1-minute load average before and after (other programs
sharing the cores make the host read late, which the camera answers with drops).
The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from pathlib import Path

import psutil

import evpr_dataset.mock  # noqa: F401 - registers mock://
from evpr_dataset.davis import DeviceConfig, capture, open_device
from evpr_dataset.recording import RecordingWriter


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=12e6, help="DVS events per second")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of recording")
    ap.add_argument("--speed", type=float, default=1.0, help="device s per wall s")
    ap.add_argument("--keep", type=Path, default=None, help="keep the recording here")
    args = ap.parse_args()
    url = f"mock://?scene=bars&seed=1&rate={args.rate:g}&speed={args.speed:g}"
    proc = psutil.Process()
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp) / "record_mock.mcap"
        psutil.cpu_percent(percpu=True)
        samples: list[list[float]] = []
        reader_cpu = [0.0]
        reader_id: list[int] = []
        stop = threading.Event()

        def sample_cpu() -> None:
            while not stop.wait(1.0):
                samples.append(psutil.cpu_percent(percpu=True))
                for t in proc.threads():
                    if reader_id and t.id == reader_id[0]:
                        reader_cpu[0] = t.user_time + t.system_time

        sampler = threading.Thread(target=sample_cpu, daemon=True)
        sampler.start()
        cpu0 = proc.cpu_times()
        wall0 = time.perf_counter()
        with open_device(url) as cam:
            cam.configure(DeviceConfig())
            with RecordingWriter(out, overwrite=True) as rec:
                cam.start()
                if cam._thread is not None and cam._thread.native_id is not None:
                    reader_id.append(cam._thread.native_id)
                result = capture(cam, rec, duration_s=args.duration)
        wall = time.perf_counter() - wall0
        cpu1 = proc.cpu_times()
        stop.set()
        sampler.join()
        size = out.stat().st_size
    cpu_total = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    dropped_events = result.dropped_events + result.device_dropped_events
    per_core = [round(sum(c) / len(c), 1) for c in zip(*samples, strict=True)] if samples else []
    figures = {
        "benchmark": "record_mock", "url": url, "duration_s": result.duration_s,
        "wall_s": round(wall, 2), "stop_reason": result.stop_reason,
        "events": result.events, "event_rate_hz": round(result.events / result.duration_s),
        "frames": result.frames, "imu_samples": result.imu_samples,
        "dropped_transfers": result.dropped_transfers, "dropped_bytes": result.dropped_bytes,
        "dropped_events": result.dropped_events,
        "device_dropped_events": result.device_dropped_events, "target_dropped_events": 0,
        "mean_queue_lag_ms": round(result.mean_lag_us / 1000, 2),
        "max_queue_lag_ms": round(result.max_lag_us / 1000, 2),
        "max_queue_depth": result.max_queue_depth,
        "cpu_s_total": round(cpu_total, 2),
        "cpu_s_reader_thread": round(reader_cpu[0], 2),
        "cpu_per_core_percent": per_core, "cores": os.cpu_count(),
        "file_mb": round(size / 1e6, 1), "garbled_words": result.decoder.garbled_words,
        "load_average_1m_before": round(load_before, 2),
        "load_average_1m_after": round(os.getloadavg()[0], 2),
    }
    print(f"{result.events:,} events in {result.duration_s:.1f} s "
          f"({figures['event_rate_hz'] / 1e6:.2f} Mev/s), lost {dropped_events:,} events "
          f"({result.dropped_transfers} transfers dropped on the host, "
          f"{result.device_dropped_events:,} events dropped in the camera), queue lag mean "
          f"{figures['mean_queue_lag_ms']} ms / max {figures['max_queue_lag_ms']} ms, "
          f"CPU {cpu_total:.1f} s over {wall:.1f} s wall, per core {per_core} %")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
