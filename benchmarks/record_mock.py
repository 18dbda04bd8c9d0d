"""``record`` from a mocked DAVIS346 in real time: does the pipeline keep up?

Runs what ``evpr-dataset record OUT --device mock://?rate=12e6 --duration 60`` runs, in
this process: the mock produces 12 Mev/s of moving-edge traffic (plus 25 fps frames and a
1 kHz IMU) on the wall clock, the driver's reader thread reads it over the pyusb
backend, and the main thread decodes and writes the MCAP file.

A real camera renders nothing on the host; the mock does, in a child process of its own
(``process=1``, the default for a real-time mock).  It is measured two ways, one after
the other:

* ``live``: the mock renders the scene and encodes it as it streams.  On a machine with
  few cores this competes with the recorder for CPU (about half a core at 12 Mev/s).
* ``loop``: the mock renders the first ``--loop-s`` seconds once (``loop_s=``) and then
  replays those words, so the camera costs the host almost nothing and the figures are
  the recorder's own.  The first second or so, while the loop renders, carries only
  timestamps; the event rate is given over the whole duration and over the looping part.

Figures per mode: events recorded; events lost (target 0) on the host, in transfers
dropped from a full queue, and in the camera, counted by the FPGA's (here the mock's)
DVS drop counter when the host reads too late; mean and max queue lag (a transfer's
arrival to its decoding); CPU seconds of the recorder's process, of its reader thread
(USB reads), of its decoder thread and of the mocked camera's process; CPU utilisation per core;
output size; the 1-minute load average before and after.  The last line is one JSON
object with both modes.  ``--split-size``/``--split-duration`` record a split set, as
``record --split-size`` does (the figures add the parts and the events read back).

``--transfers N`` sets how many bulk transfers the driver keeps in flight (the driver's
default otherwise; 1 reads one transfer at a time, the synchronous way).

``--view`` serves the live view (``record --view``) during each run, with a headless
client polling it from a process of its own (``live_view_client.py``), and adds what the
client got: the view must cost no events.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil

import evpr_dataset.mock  # noqa: F401 - registers mock://
from evpr_dataset.cli.record_output import open_output, output_path
from evpr_dataset.davis import DeviceConfig, capture, open_device
from evpr_dataset.davis.device import DEFAULT_TRANSFERS
from evpr_dataset.gps.fake import fake_receiver_logger
from evpr_dataset.liveview import record_view
from evpr_dataset.recording import RecordingReader
from evpr_dataset.recording.split import parse_duration_us, parse_size, recording_bytes
from evpr_dataset.runtime import tune_for_streaming

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks.* from a checkout
from benchmarks.live_view_client import Client
from benchmarks.read_stalls import StallTracer, format_report


def _camera_process(proc: psutil.Process) -> psutil.Process | None:
    """The mocked camera's child process (``process=1``), if there is one."""
    children = proc.children()
    return children[0] if children else None


def run_once(url: str, duration: float, keep: Path | None, *, view: bool = False,
             gps_hz: float = 0.0, split_bytes: int | None = None,
             split_us: int | None = None, trace_stalls: bool = False,
             transfers: int | None = None) -> dict[str, Any]:
    """Record ``url`` for ``duration`` s of device time and return the figures.

    ``trace_stalls``: also time every read, write and observer call and run a 1 ms probe
    thread (the ``read_stalls`` figures).  Off by default: the tracing takes the
    interpreter itself and so changes what it measures.

    ``split_bytes``/``split_us`` record a split set (a folder of parts) instead of one file.
    """
    proc = psutil.Process()
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = output_path(keep or Path(tmp) / "record_mock.mcap",
                          split=split_bytes is not None or split_us is not None)
        psutil.cpu_percent(percpu=True)
        samples: list[list[float]] = []
        thread_cpu = {"reader": 0.0, "decoder": 0.0}
        thread_ids: dict[int, str] = {}
        stop = threading.Event()

        def sample_cpu() -> None:
            while not stop.wait(1.0):
                samples.append(psutil.cpu_percent(percpu=True))
                for t in proc.threads():
                    if t.id in thread_ids:
                        thread_cpu[thread_ids[t.id]] = t.user_time + t.system_time

        sampler = threading.Thread(target=sample_cpu, daemon=True)
        sampler.start()
        cpu0 = proc.cpu_times()
        wall0 = time.perf_counter()
        with open_device(url, **({} if transfers is None else {"transfers": transfers})
                         ) as cam:
            child = _camera_process(proc)
            child0 = child.cpu_times() if child is not None else None
            in_flight = cam.transfers
            cam.configure(DeviceConfig())
            tracer = StallTracer() if trace_stalls else None
            if tracer is not None:
                tracer.wrap_device(cam)
            with (open_output(out, sensor_size=cam.info.sensor_size, overwrite=True,
                              split_bytes=split_bytes, split_us=split_us) as rec,
                  record_view(view, cam.info.sensor_size, out) as live,
                  fake_receiver_logger(gps_hz) as gps):
                client = Client(live.server.port, live.server.token) if live.server else None
                cam.start()
                for name, thread in (("reader", cam._thread), ("decoder", cam._decode_thread)):
                    if thread is not None and thread.native_id is not None:
                        thread_ids[thread.native_id] = name
                observers = [*live.observers, *(() if gps is None else (gps,))]
                sink = rec if gps is None else gps.sink(rec)
                on_status = live.on_status
                if tracer is not None:
                    tracer.start_gc()
                    tracer.start_probe()
                    sink = tracer.wrap_sink(sink)
                    on_status = tracer.wrap_status(on_status)
                    observers = [tracer.wrap_observer(o) for o in observers]
                try:
                    result = capture(cam, sink, duration_s=duration, on_status=on_status,
                                     observers=observers)
                finally:
                    if tracer is not None:
                        tracer.stop_gc()
                        tracer.stop_probe()
                    view_counts = client.stop() if client is not None else None
                gps_info = {} if gps is None else {"gps": gps.metadata()}
            child1 = child.cpu_times() if child is not None else None
        wall = time.perf_counter() - wall0
        cpu1 = proc.cpu_times()
        stop.set()
        sampler.join()
        size = recording_bytes(out)
        with RecordingReader(out) as r:
            per_second = [s.events for s in r.iter_stats()]
            parts = len(getattr(r, "parts", [r]))
            read_back = r.count_events()
    cpu_total = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    child_cpu = None
    if child0 is not None and child1 is not None:
        child_cpu = round((child1.user - child0.user) + (child1.system - child0.system), 2)
    streaming = [n for n in per_second if n > 0]
    per_core = [round(sum(c) / len(c), 1) for c in zip(*samples, strict=True)] if samples else []
    lost = result.dropped_events + result.device_dropped_events
    return {
        "url": url, "transfers_in_flight": in_flight,
        "duration_s": result.duration_s, "wall_s": round(wall, 2),
        "stop_reason": result.stop_reason, "events": result.events,
        "event_rate_hz": round(result.events / result.duration_s),
        "event_rate_streaming_hz": round(float(np.median(streaming))) if streaming else 0,
        "seconds_streaming": len(streaming),
        "frames": result.frames, "imu_samples": result.imu_samples,
        "lost_events": lost, "lost_percent": round(100 * lost / max(1, result.events + lost), 2),
        "dropped_transfers": result.dropped_transfers, "dropped_bytes": result.dropped_bytes,
        "dropped_events": result.dropped_events,
        "device_dropped_events": result.device_dropped_events, "target_dropped_events": 0,
        "mean_queue_lag_ms": round(result.mean_lag_us / 1000, 2),
        "max_queue_lag_ms": round(result.max_lag_us / 1000, 2),
        "max_queue_depth": result.max_queue_depth,
        "cpu_s_recorder": round(cpu_total, 2),
        "cpu_s_reader_thread": round(thread_cpu["reader"], 2),
        "cpu_s_decoder_thread": round(thread_cpu["decoder"], 2),
        "cpu_s_camera_process": child_cpu,
        "cpu_per_core_percent": per_core, "cores": os.cpu_count(),
        "file_mb": round(size / 1e6, 1), "parts": parts, "events_read_back": read_back,
        "garbled_words": result.decoder.garbled_words,
        "incomplete_frames": result.decoder.incomplete_frames,
        "view_client": view_counts, "read_stalls": None if tracer is None else tracer.report(),
        "load_average_1m_before": round(load_before, 2),
        "load_average_1m_after": round(os.getloadavg()[0], 2), **gps_info,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=12e6, help="DVS events per second")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of recording")
    ap.add_argument("--speed", type=float, default=1.0, help="device s per wall s")
    ap.add_argument("--loop-s", type=float, default=1.0,
                    help="seconds of stream the loop mode renders once and replays")
    ap.add_argument("--modes", nargs="+", choices=("live", "loop"), default=["live", "loop"])
    ap.add_argument("--keep", type=Path, default=None, help="keep the last recording here")
    ap.add_argument("--view", action="store_true",
                    help="serve the live view, polled by a headless client, while recording")
    ap.add_argument("--gps-hz", type=float, default=0.0,
                    help="record a fake GPS receiver too, this many epochs a second (0: none)")
    ap.add_argument("--split-size", type=parse_size, default=None,
                    help="record a split set, a new part at this size (e.g. 100MB)")
    ap.add_argument("--split-duration", type=parse_duration_us, default=None,
                    help="record a split set, a new part after this long (e.g. 10s)")
    ap.add_argument("--transfers", type=int, default=None,
                    help="bulk transfers the driver keeps in flight (default: the driver's, "
                         f"{DEFAULT_TRANSFERS}; 1: one synchronous read at a time)")
    ap.add_argument("--trace-stalls", action="store_true",
                    help="time every read, write and observer call and probe the interpreter "
                         "every 1 ms (read_stalls); the tracing itself costs events at 12 Mev/s")
    ap.add_argument("--default-allocator", action="store_true",
                    help="leave glibc's allocator settings as they are (the command tunes them)")
    args = ap.parse_args()
    base = f"mock://?scene=bars&seed=1&rate={args.rate:g}&speed={args.speed:g}"
    # As the `evpr-dataset` command does at start (see evpr_dataset.runtime).
    figures: dict[str, Any] = {
        "benchmark": "record_mock",
        "allocator_tuned": False if args.default_allocator else tune_for_streaming(),
    }
    for mode in args.modes:
        url = base if mode == "live" else f"{base}&loop_s={args.loop_s:g}"
        f = run_once(url, args.duration, args.keep, view=args.view, gps_hz=args.gps_hz,
                     split_bytes=args.split_size, split_us=args.split_duration,
                     trace_stalls=args.trace_stalls, transfers=args.transfers)
        figures[mode] = f
        print(f"{mode} ({f['transfers_in_flight']} transfers in flight): "
              f"{f['events']:,} events in {f['duration_s']:.1f} s "
              f"({f['event_rate_hz'] / 1e6:.2f} Mev/s; {f['event_rate_streaming_hz'] / 1e6:.2f} "
              f"Mev/s over the {f['seconds_streaming']} s that carried events), lost "
              f"{f['lost_events']:,} events ({f['lost_percent']} %: "
              f"{f['dropped_transfers']} transfers dropped on the host, "
              f"{f['device_dropped_events']:,} events dropped in the camera), queue lag mean "
              f"{f['mean_queue_lag_ms']} ms / max {f['max_queue_lag_ms']} ms, CPU recorder "
              f"{f['cpu_s_recorder']} s, camera process {f['cpu_s_camera_process']} s over "
              f"{f['wall_s']} s wall, per core {f['cpu_per_core_percent']} %; "
              f"{f['parts']} part(s), {f['events_read_back']:,} events read back"
              + (f"; view client {f['view_client']}" if args.view else ""), flush=True)
        if f["read_stalls"] is not None:
            print(format_report(f["read_stalls"]), flush=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
