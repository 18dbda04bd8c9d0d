"""Builders of small recordings for the recording tests."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Chunk, Message, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk

from evpr_dataset.events import EventArray
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import (
    IMU_DTYPE,
    SPECIAL_DTYPE,
    CameraInfo,
    Frame,
    RecordingStats,
    SpecialKind,
    empty_gps,
)
from tests.conftest import T0_US, random_events

# Starts 5 ms before a multiple of 2^31 µs, so the libcaer time base changes mid-recording.
WRAP_US = ((T0_US >> 31) + 1) << 31
START_US = WRAP_US - 5_000


def sample_events(n: int = 20_000, seed: int = 0) -> EventArray:
    """Events over 10 ms that cross a 2^31 µs boundary."""
    return random_events(n, seed=seed, t0_us=START_US, span_us=10_000)


def sample_frames() -> list[Frame]:
    rng = np.random.default_rng(3)
    frames = []
    for i in range(3):
        t = START_US + 1_000 * i
        img = (rng.integers(0, 1024, (260, 346)) << 6).astype(np.uint16)
        frames.append(Frame(t, img, t, t + 800 + i, "mono16", i))
    return frames


def sample_imu(n: int = 50) -> np.ndarray[Any, Any]:
    rng = np.random.default_rng(4)
    imu = np.zeros(n, dtype=IMU_DTYPE)
    imu["t"] = START_US + np.arange(n) * 200
    for name in ("ax", "ay", "az", "gx", "gy", "gz"):
        imu[name] = rng.normal(size=n)
    imu["temperature_c"] = rng.normal(30, 1, n)
    imu["temperature_c"][::7] = np.nan  # some samples carry no temperature
    return imu


def sample_special() -> np.ndarray[Any, Any]:
    sp = np.zeros(4, dtype=SPECIAL_DTYPE)
    sp["t"] = START_US + np.array([0, 10, 4_999, 5_001])
    sp["kind"] = [
        SpecialKind.TIMESTAMP_RESET,
        SpecialKind.EXTERNAL_INPUT_RISING_EDGE,
        SpecialKind.EXTERNAL_INPUT_FALLING_EDGE,
        SpecialKind.APS_FRAME_START,
    ]
    sp["data"] = [0, 1, 2, 0x7FFFFFFF]
    return sp


METADATA: dict[str, dict[str, Any]] = {
    "device": {
        "serial": "00000391",
        "firmware": 6,
        "logic": 18,
        "biases": {"PrBp_coarse": 2, "PrBp_fine": 58},
        "clock_offset_us": -12.5,
        "colour": False,
        "roi": [0, 0, 346, 260],
    },
    "notes": {"operator": "field team", "weather": "overcast"},
}


@dataclass(frozen=True)
class Sample:
    """What :func:`write_sample` wrote."""

    events: EventArray
    frames: list[Frame]
    imu: np.ndarray[Any, Any]
    special: np.ndarray[Any, Any]
    stats: list[RecordingStats]


def write_sample(path: Path, *, chunk_bytes: int = 1 << 20) -> Sample:
    """Write a recording holding every kind of data; returns what was written."""
    events = sample_events()
    frames, imu, special = sample_frames(), sample_imu(), sample_special()
    stats = [
        RecordingStats(
            START_US + i * 1000,
            START_US + (i + 1) * 1000,
            events=10 + i,
            queue_depth=i,
            queue_capacity=64,
        )
        for i in range(3)
    ]
    with RecordingWriter(path, chunk_bytes=chunk_bytes) as rec:
        for name, record in METADATA.items():
            rec.set_metadata(name, record)
        for part in np.array_split(events, 7):
            rec.write_events(part)
        for frame in frames:
            rec.write_frame(frame)
        rec.write_imu(imu)
        rec.write_special(special)
        for s in stats:
            rec.write_stats(s)
    return Sample(events, frames, imu, special, stats)


# --- message order in the file -----------------------------------------------------------


def doctor(path: Path) -> list[str]:
    """The order and declaration checks of ``mcap doctor``, done with the mcap package.

    The mcap CLI is a Go/Rust binary not installable here; this follows its checks in
    foxglove/mcap ``rust/cli/src/commands/doctor.rs`` (@95d0673): a message's log time
    must not be less than the latest log time before it in the file (the CLI warns, and
    fails with ``--strict-message-order``); a message's channel must have been declared
    by a Channel record earlier in the data section; a chunk's message_start_time and
    message_end_time must be its messages' earliest and latest; and the Statistics record
    must count what the file holds.  Returns one line per problem.
    """
    problems: list[str] = []
    declared: set[int] = set()
    latest: int | None = None
    count = 0
    counts: dict[int, int] = {}
    times: list[int] = []

    def message(msg: Message) -> None:
        nonlocal latest, count
        if msg.channel_id not in declared:
            problems.append(f"message on channel {msg.channel_id} before its channel record")
        if latest is not None and msg.log_time < latest:
            problems.append(f"Message.log_time {msg.log_time} is less than the latest {latest}")
        latest = msg.log_time if latest is None else max(latest, msg.log_time)
        count += 1
        counts[msg.channel_id] = counts.get(msg.channel_id, 0) + 1
        times.append(msg.log_time)

    with open(path, "rb") as fh:
        for record in StreamReader(fh, emit_chunks=True).records:
            if isinstance(record, Channel):
                declared.add(record.id)
            elif isinstance(record, Message):
                message(record)
            elif isinstance(record, Chunk):
                inner = breakup_chunk(record, validate_crc=True)
                in_chunk = []
                for rec in inner:
                    if isinstance(rec, Channel):
                        declared.add(rec.id)
                    elif isinstance(rec, Message):
                        message(rec)
                        in_chunk.append(rec.log_time)
                if in_chunk and (min(in_chunk), max(in_chunk)) != (
                    record.message_start_time, record.message_end_time):
                    problems.append(f"chunk time range {record.message_start_time}.."
                                    f"{record.message_end_time} is not its messages'")
            elif isinstance(record, Statistics):
                if record.message_count != count or record.channel_message_counts != counts:
                    problems.append("Statistics counts differ from the messages")
                if times and (record.message_start_time, record.message_end_time) != (
                        min(times), max(times)):
                    problems.append("Statistics time range differs from the messages")
    return problems


def file_order_log_times(path: Path) -> list[tuple[str, int]]:
    """``(topic, log time)`` of every message as the mcap package reads them in file order."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return [(c.topic, m.log_time)
                for _s, c, m in make_reader(fh).iter_messages(log_time_order=False)]


def messages_by_topic(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """``(log time, data)`` of every message per topic, in log-time order."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as fh:
        for _s, c, m in make_reader(fh).iter_messages(log_time_order=True):
            out.setdefault(c.topic, []).append((m.log_time, bytes(m.data)))
    return out


def assert_in_log_time_order(path: Path) -> None:
    """Every message of ``path`` is in log-time order in the file, and none came late."""
    times = [t for _topic, t in file_order_log_times(path)]
    steps_back = sum(b < a for a, b in itertools.pairwise(times))
    assert steps_back == 0, f"{path.name}: {steps_back} messages before an earlier one"
    assert doctor(path) == []
    with RecordingReader(path) as rec:
        summary = rec.metadata["evpr.summary"]
    assert (summary["late_messages"], summary["max_lateness_us"]) == (0, 0)


CAMERA_INFO = CameraInfo(346, 260, "plumb_bob", (0.1, 0.0, 0.0, 0.0, 0.0), (1.0,) * 9)


def write_every_channel(path: Path, *, seconds: int = 2) -> EventArray:
    """Write ``seconds`` of a recording with messages on every channel, as a camera would.

    Events at 100 kev/s, 25 fps frames, 1 kHz IMU, special events, stats once a second,
    GNSS fixes at 1 Hz, a calibration and two vehicle signals, handed to the writer 100 ms
    at a time (each stream in time order); returns the events.
    """
    events = random_events(100_000 * seconds, span_us=seconds * 1_000_000, seed=8)
    rng = np.random.default_rng(9)
    with RecordingWriter(path, chunk_bytes=64 * 1024) as rec:
        rec.set_metadata("device", {"serial": "00000391"})
        for k in range(10 * seconds):
            lo = T0_US + k * 100_000
            rec.write_events(events[(events["t"] >= lo) & (events["t"] < lo + 100_000)])
            for start in (lo, lo + 40_000, lo + 80_000)[: 3 if k % 2 else 2]:
                img = rng.integers(0, 1 << 16, (260, 346)).astype(np.uint16)
                rec.write_frame(img, t_us=start, exposure_end_us=start + 5_000)
            imu = sample_imu(100)
            imu["t"] = lo + np.arange(100) * 1000
            rec.write_imu(imu)
            special = sample_special()[:2].copy()
            special["t"] = [lo + 20_000, lo + 60_000]
            rec.write_special(special)
            if k % 10 == 0:
                if k:
                    rec.write_stats(RecordingStats(lo - 1_000_000, lo, events=100_000))
                fix = empty_gps(1)
                fix["t"] = lo + 50_000
                fix["latitude_deg"], fix["longitude_deg"] = -27.47 - k * 1e-5, 153.02
                fix["status"] = 0
                rec.write_gps(fix)
                rec.write_nmea(lo + 40_000, "$GPZDA,201530.00,04,07,2002,00,00*60")
                rec.write_localization(lo + 60_000, {
                    "place": k // 10, "reference_place": k // 10 + 1,
                    "reference_t_us": lo - 5_000_000, "distance": 0.25 * k, "margin": 0.5,
                    "latency_ms": 12.5, "method": "ensemble_mean"})
            if k == 3:
                rec.write_camera_info(CAMERA_INFO, t_us=lo + 1)
            rec.write_signal("vehicle_speed", [lo + 30_000, lo + 80_000], [k, k + 0.5],
                             unit="km/h")
            rec.write_signal("steering_wheel_angle", [lo + 45_000], [-k], unit="deg")
    return events
