"""Write and read throughput of the recording format, with its peers side by side.

    python benchmarks/recording_io.py [--events 50000000] [--peer-events 10000000]

Streams synthetic events with realistic statistics (see ``synthetic.py``: events
clustered on drifting edges, a bursty rate around 2 Mev/s) through

* ``ours``: ``RecordingWriter`` / ``RecordingReader.iter_events`` (MCAP, libcaer packets,
  zstd chunks — the default); ``ours_lz4`` the same with lz4 chunks;
* ``mcap_writer``: the same ``RecordingWriter`` (same packets, 1 MiB chunks, zstd) with the
  ``mcap`` package's ``Writer`` in place of our MCAP writer, read back by ours: what our
  writer saves (the package compresses on the calling thread at zstd's level 3 and
  computes a CRC-32 of every chunk);
* ``dv_lz4`` / ``dv_zstd``: dv-processing's AEDAT4 ``MonoCameraWriter`` /
  ``MonoCameraRecording`` reading into numpy (``EventStore.numpy()``);
* ``ros1_bag``: a ROS1 bag of ``dvs_msgs/EventArray`` (10 ms messages) written with
  ``rosbags`` and read back through its raw-bytes numpy path (the fastest way to read one);
* ``export_aedat4``: ``export_aedat4`` of one of our recordings (``--peer-events``; and a
  fifth of them, to show that its memory does not grow with the file), end to end: the
  recording read in batches, each event handed to dv-processing, the file closed; the
  AEDAT4 file is read back with dv-processing to check the count.

Every stage runs in a fresh child process so that its peak RSS is its own. A write stage
first builds its whole input in memory (the event blocks; for dv-processing its
``EventStore`` objects, which have no numpy constructor — per-event ``push_back`` is what
a user would pay on top, so the dv peers get fewer events by default), then times the
writing alone, from the first call to the file's close: nothing else runs meanwhile, so
work a writer leaves to background threads is inside the time.  The CPU time of every
stage (all its threads) is given beside the wall time, since a loaded machine slows the
wall clock of a run but not the work it does.  Its memory figure is
the peak RSS above that input.  ``ours`` is also run on a fifth of the events to show
that peak memory does not grow with the file.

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
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.synthetic import synthetic_blocks
from evpr_dataset.events import EventArray

SENSOR = (346, 260)
BAG_MESSAGE_US = 10_000


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _status_mb(field: str) -> float:
    """A ``/proc/self/status`` memory field (VmRSS, VmHWM) in MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0
    raise SystemExit(f"/proc/self/status has no {field}")


def _input_ready() -> float:
    """Reset the peak-RSS mark once the input is built; returns the RSS the input takes."""
    Path("/proc/self/clear_refs").write_text("5")  # Linux: VmHWM := VmRSS
    return _status_mb("VmRSS")


def _writer_memory(input_mb: float) -> float:
    """Peak RSS above the input since :func:`_input_ready`, MB."""
    return _status_mb("VmHWM") - input_mb


def _blocks(n: int) -> Iterator[EventArray]:
    return synthetic_blocks(n, seed=1)


# --- stages (each runs in its own process) ---------------------------------------------


def ours_write(path: Path, n: int, compression: str = "zstd") -> dict[str, Any]:
    from evpr_dataset.recording import RecordingWriter

    blocks = list(_blocks(n))
    input_mb = _input_ready()
    t0, cpu0 = time.perf_counter(), time.process_time()
    # Stored events written as imports and `clean` write them: without the message warm-up
    # a streaming camera's writer starts (~0.1 s of CPU once, on a thread of its own).
    with RecordingWriter(path, overwrite=True, compression=compression,
                         warm_messages=False) as rec:
        for block in blocks:
            rec.write_events(block)
    spent = time.perf_counter() - t0  # close() included: the last chunks and the summary
    return {"seconds": spent, "cpu_seconds": time.process_time() - cpu0,
            "bytes": path.stat().st_size, "writer_rss_mb": _writer_memory(input_mb)}


class _PackageWriter:
    """The ``mcap`` package's ``Writer`` behind the interface ``RecordingWriter`` uses."""

    def __init__(self, stream: IO[bytes], *, profile: str, library: str, chunk_bytes: int,
                 compression: str) -> None:
        from mcap.writer import CompressionType, Writer

        self._writer = Writer(stream, chunk_size=chunk_bytes,
                              compression=CompressionType[compression.upper()])
        self._writer.start(profile=profile, library=library)
        self.late_messages = self.max_lateness_ns = 0  # it writes in arrival order

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        return int(self._writer.register_schema(name, encoding, data))

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str]) -> int:
        return int(self._writer.register_channel(topic, message_encoding, schema_id, metadata))

    def add_message(self, channel_id: int, log_time: int,
                    data: bytes | tuple[bytes, memoryview], publish_time: int,
                    sequence: int = 0) -> None:
        payload = b"".join(data) if isinstance(data, tuple) else data  # it takes one buffer
        self._writer.add_message(channel_id, log_time, payload, publish_time, sequence)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def release(self) -> None:
        pass

    def finish(self) -> None:
        self._writer.finish()

    def abort(self) -> None:
        pass


def mcap_package_write(path: Path, n: int) -> dict[str, Any]:
    from evpr_dataset.recording import writer

    with mock.patch.object(writer, "McapFileWriter", _PackageWriter):
        return ours_write(path, n)


def ours_read(path: Path, n: int) -> dict[str, Any]:
    from evpr_dataset.recording import RecordingReader

    t0, cpu0 = time.perf_counter(), time.process_time()
    count = 0
    checksum = 0
    with RecordingReader(path) as rec:
        for batch in rec.iter_events():
            count += batch.size
            checksum ^= int(batch["t"][-1])
    return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - cpu0,
            "events": count, "checksum": checksum}


def export_aedat4_stage(path: Path, n: int) -> dict[str, Any]:
    from evpr_dataset.exporters import export_aedat4

    t0, cpu0 = time.perf_counter(), time.process_time()
    report = export_aedat4(path, path.with_suffix(".aedat4"), overwrite=True)
    if report.events != n:
        raise SystemExit(f"export_aedat4: exported {report.events} events of {n}")
    return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - cpu0,
            "bytes": path.with_suffix(".aedat4").stat().st_size}


def _dv_store(block: EventArray) -> Any:
    import dv_processing as dv

    store = dv.EventStore()
    for t, x, y, p in zip(
        block["t"].tolist(),
        block["x"].tolist(),
        block["y"].tolist(),
        block["p"].tolist(),
        strict=True,
    ):
        store.push_back(t, x, y, bool(p))
    return store


def dv_write(path: Path, n: int, compression: str) -> dict[str, Any]:
    import dv_processing as dv

    comp = {"lz4": dv.CompressionType.LZ4, "zstd": dv.CompressionType.ZSTD}[compression]
    config = dv.io.MonoCameraWriter.EventOnlyConfig("DAVIS346_bench", SENSOR, comp)
    stores = [_dv_store(block) for block in _blocks(n)]  # the writer's input, not timed
    input_mb = _input_ready()
    t0, cpu0 = time.perf_counter(), time.process_time()
    writer = dv.io.MonoCameraWriter(str(path), config)
    for store in stores:
        writer.writeEvents(store)
    del writer  # the destructor flushes and closes the file
    spent = time.perf_counter() - t0
    return {"seconds": spent, "cpu_seconds": time.process_time() - cpu0,
            "bytes": path.stat().st_size, "writer_rss_mb": _writer_memory(input_mb)}


def dv_read(path: Path, n: int) -> dict[str, Any]:
    import dv_processing as dv

    t0, cpu0 = time.perf_counter(), time.process_time()
    reader = dv.io.MonoCameraRecording(str(path))
    count = 0
    checksum = 0
    while True:
        store = reader.getNextEventBatch()
        if store is None:
            break
        arr = store.numpy()
        if arr.size:
            count += arr.size
            checksum ^= int(arr["timestamp"][-1])
    return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - cpu0,
            "events": count, "checksum": checksum}


_EVENT_ARRAY_MSG = "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"
_EVENT_MSG = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
_ROS1_EVENT = np.dtype([("x", "<u2"), ("y", "<u2"), ("sec", "<u4"), ("nsec", "<u4"), ("p", "u1")])


def _ros1_payload(seq: int, events: EventArray) -> bytes:
    """Serialise a ROS1 dvs_msgs/EventArray with numpy (what a fast converter does)."""
    t0 = int(events["t"][0])
    frame_id = b"dvs"
    head = np.array([seq, t0 // 1_000_000, (t0 % 1_000_000) * 1000, len(frame_id)], "<u4")
    body = np.empty(events.size, dtype=_ROS1_EVENT)
    body["x"], body["y"], body["p"] = events["x"], events["y"], events["p"]
    body["sec"] = events["t"] // 1_000_000
    body["nsec"] = (events["t"] % 1_000_000) * 1000
    sizes = np.array([SENSOR[1], SENSOR[0], events.size], "<u4")
    return head.tobytes() + frame_id + sizes.tobytes() + body.tobytes()


def bag_write(path: Path, n: int) -> dict[str, Any]:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types = get_types_from_msg(_EVENT_MSG, "dvs_msgs/msg/Event")
    types.update(get_types_from_msg(_EVENT_ARRAY_MSG, "dvs_msgs/msg/EventArray"))
    store.register(types)
    seq = 0
    path.unlink(missing_ok=True)
    blocks = list(_blocks(n))
    input_mb = _input_ready()
    t0, cpu0 = time.perf_counter(), time.process_time()
    with Writer(path) as writer:
        conn = writer.add_connection("/dvs/events", "dvs_msgs/msg/EventArray", typestore=store)
        for block in blocks:
            cuts = np.flatnonzero(np.diff(block["t"] // BAG_MESSAGE_US)) + 1
            for part in np.split(block, cuts):
                writer.write(conn, int(part["t"][-1]) * 1000, _ros1_payload(seq, part))
                seq += 1
    spent = time.perf_counter() - t0
    return {"seconds": spent, "cpu_seconds": time.process_time() - cpu0,
            "bytes": path.stat().st_size, "writer_rss_mb": _writer_memory(input_mb)}


def bag_read(path: Path, n: int) -> dict[str, Any]:
    from rosbags.rosbag1 import Reader

    t0, cpu0 = time.perf_counter(), time.process_time()
    count = 0
    checksum = 0
    with Reader(path) as reader:
        for _conn, _t, raw in reader.messages():
            (fid_len,) = np.frombuffer(raw, "<u4", 1, 12)
            off = 16 + int(fid_len)
            (k,) = np.frombuffer(raw, "<u4", 1, off + 8)
            ev = np.frombuffer(raw, _ROS1_EVENT, int(k), off + 12)
            t = ev["sec"].astype(np.int64) * 1_000_000 + ev["nsec"] // 1000
            count += ev.size
            checksum ^= int(t[-1])
    return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - cpu0,
            "events": count, "checksum": checksum}


STAGES = {
    "ours_write": ours_write,
    "ours_read": ours_read,
    "ours_lz4_write": lambda p, n: ours_write(p, n, "lz4"),
    "ours_lz4_read": ours_read,
    "mcap_writer_write": mcap_package_write,
    "mcap_writer_read": ours_read,
    "dv_lz4_write": lambda p, n: dv_write(p, n, "lz4"),
    "dv_lz4_read": dv_read,
    "dv_zstd_write": lambda p, n: dv_write(p, n, "zstd"),
    "dv_zstd_read": dv_read,
    "ros1_bag_write": bag_write,
    "ros1_bag_read": bag_read,
    "export_aedat4": export_aedat4_stage,
}


def _child(stage: str, path: Path, n: int) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, __file__, "--stage", stage, "--path", str(path), "--events", str(n)],
        check=True,
        capture_output=True,
        text=True,
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def _export_aedat4_rows(tmp: Path, n_events: int, figures: dict[str, Any]) -> None:
    """Time ``export_aedat4`` on recordings of ``n_events`` and a fifth of them."""
    for name, n in (("export_aedat4", n_events), ("export_aedat4_small", n_events // 5)):
        path = tmp / f"{name}.mcap"
        _child("ours_write", path, n)
        os.sync()
        e = _child("export_aedat4", path, n)
        os.sync()
        r = _child("dv_lz4_read", path.with_suffix(".aedat4"), n)
        if r["events"] != n:
            raise SystemExit(f"{name}: dv-processing read {r['events']} events, exported {n}")
        f = figures[name] = {
            "events": n, "export_mev_s": n / e["seconds"] / 1e6,
            "export_cpu_s": e["cpu_seconds"], "bytes_per_event": e["bytes"] / n,
            "export_peak_rss_mb": e["peak_rss_mb"],  # the whole process: reader and writer
        }
        print(f"{name:19s} {n / 1e6:6.1f} M events  export {f['export_mev_s']:6.2f} Mev/s  "
              f"CPU {f['export_cpu_s']:6.2f} s  {f['bytes_per_event']:5.2f} B/event  "
              f"peak RSS {f['export_peak_rss_mb']:5.0f} MB", flush=True)
        path.unlink(missing_ok=True)
        path.with_suffix(".aedat4").unlink(missing_ok=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--events", type=int, default=50_000_000)
    parser.add_argument(
        "--peer-events",
        type=int,
        default=10_000_000,
        help="events for the dv-processing peers (their input is built per event)",
    )
    parser.add_argument(
        "--bag-events",
        type=int,
        default=None,
        help="events for the ROS1 bag peer (default: --events)",
    )
    parser.add_argument("--stage", help=argparse.SUPPRESS)
    parser.add_argument("--path", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--skip-peers", action="store_true")
    args = parser.parse_args()
    if args.stage:
        result = STAGES[args.stage](args.path, args.events)
        result["peak_rss_mb"] = _peak_rss_mb()
        print(json.dumps(result))
        return

    figures: dict[str, Any] = {"events": args.events}
    with tempfile.TemporaryDirectory() as tmp:
        plan: list[tuple[str, str, int]] = [
            ("ours", ".mcap", args.events),
            ("ours_small", ".mcap", args.events // 5),
            ("ours_lz4", ".mcap", args.events),
            ("mcap_writer", ".mcap", args.events),
        ]
        if not args.skip_peers:
            plan += [
                ("dv_lz4", ".aedat4", args.peer_events),
                ("dv_zstd", ".aedat4", args.peer_events),
                ("ros1_bag", ".bag", args.bag_events or args.events),
            ]
        for name, suffix, n in plan:
            base = name.removesuffix("_small")
            path = Path(tmp) / f"{name}{suffix}"
            w = _child(f"{base}_write", path, n)
            # Let the kernel write the new file back before reading it, so that no format's
            # read competes with its own write-back (the file stays in the page cache).
            os.sync()
            r = _child(f"{base}_read", path, n)
            if r["events"] != n:
                raise SystemExit(f"{name}: read {r['events']} events, wrote {n}")
            figures[name] = {
                "events": n,
                "write_mev_s": n / w["seconds"] / 1e6,
                "read_mev_s": n / r["seconds"] / 1e6,
                "write_cpu_s": w["cpu_seconds"],
                "read_cpu_s": r["cpu_seconds"],
                "bytes_per_event": w["bytes"] / n,
                "write_peak_rss_mb": w["writer_rss_mb"],  # above the input held in memory
                "read_peak_rss_mb": r["peak_rss_mb"],
            }
            f = figures[name]
            print(
                f"{name:11s} {n / 1e6:6.1f} M events  write {f['write_mev_s']:6.1f} Mev/s  "
                f"read {f['read_mev_s']:6.1f} Mev/s  CPU write {f['write_cpu_s']:5.2f} s "
                f"read {f['read_cpu_s']:5.2f} s  {f['bytes_per_event']:5.2f} B/event  "
                f"peak RSS write (above input) {f['write_peak_rss_mb']:5.0f} MB "
                f"read {f['read_peak_rss_mb']:6.0f} MB",
                flush=True,
            )
            path.unlink(missing_ok=True)
        if not args.skip_peers:
            _export_aedat4_rows(Path(tmp), args.peer_events, figures)
    ours = figures["ours"]
    targets = {
        "write_ge_30_mev_s": ours["write_mev_s"] >= 30,
        "read_ge_60_mev_s": ours["read_mev_s"] >= 60,
        "le_5_bytes_per_event": ours["bytes_per_event"] <= 5,
        "peak_rss_independent_of_length": (
            ours["read_peak_rss_mb"] <= 1.25 * figures["ours_small"]["read_peak_rss_mb"]
            and ours["write_peak_rss_mb"] <= 1.25 * figures["ours_small"]["write_peak_rss_mb"]
        ),
    }
    if "dv_zstd" in figures:
        # Like for like: each compression against dv-processing's with the same codec.
        targets["read_zstd_at_least_dv_zstd"] = (
            ours["read_mev_s"] >= figures["dv_zstd"]["read_mev_s"]
        )
        targets["read_lz4_at_least_dv_lz4"] = (
            figures["ours_lz4"]["read_mev_s"] >= figures["dv_lz4"]["read_mev_s"]
        )
    figures["targets_met"] = targets
    figures["cpu_count"] = os.cpu_count()
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
