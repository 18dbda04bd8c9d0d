"""Everything written comes back exactly."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evpr_dataset.errors import EventError, RecordingError
from evpr_dataset.events import time_slice
from evpr_dataset.recording import RecordingReader, RecordingWriter, mcap_io
from evpr_dataset.samples import Frame
from tests.conftest import T0_US, random_events
from tests.recording.helpers import METADATA, START_US, WRAP_US, Sample, write_sample


@pytest.fixture(scope="module")
def sample(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Sample]:
    path = tmp_path_factory.mktemp("rec") / "sample.mcap"
    return path, write_sample(path, chunk_bytes=32 * 1024)


def test_events_round_trip_across_the_2_31_boundary(sample: tuple[Path, Sample]) -> None:
    path, written = sample
    events = written.events
    assert events["t"][0] < WRAP_US <= events["t"][-1]
    with RecordingReader(path) as rec:
        assert np.array_equal(rec.read_events(), events)
        assert rec.count_events() == events.size
        assert rec.sensor_size == (346, 260)


@pytest.mark.parametrize("batch_us", [1, 137, 1_000, 2_500, 10**9])
def test_batches_are_on_the_grid_and_cover_everything(
    sample: tuple[Path, Sample], batch_us: int
) -> None:
    path, written = sample
    with RecordingReader(path) as rec:
        batches = list(rec.iter_events(batch_us=batch_us))
    assert all(b.size for b in batches)
    assert np.array_equal(np.concatenate(batches), written.events)
    first = int(written.events["t"][0])
    cells = [((b["t"] - first) // batch_us) for b in batches]
    assert all(c.min() == c.max() for c in cells)  # one grid cell per batch
    assert [int(c[0]) for c in cells] == sorted({int(c[0]) for c in cells})


@settings(max_examples=40, deadline=None)
@given(st.integers(-2_000, 12_000), st.integers(0, 14_000))
def test_events_between_equals_a_slice(sample: tuple[Path, Sample], a: int, length: int) -> None:
    path, written = sample
    start, end = START_US + a, START_US + a + length
    with RecordingReader(path) as rec:
        got = rec.events_between(start, end)
        batches = list(rec.iter_events(start_us=start, end_us=end, batch_us=777))
    want = time_slice(written.events, start, end)
    assert np.array_equal(got, want)
    assert np.array_equal(np.concatenate(batches) if batches else want[:0], want)


def test_events_between_reads_only_overlapping_chunks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "long.mcap"
    events = random_events(300_000, span_us=30_000_000)
    with RecordingWriter(path, chunk_bytes=64 * 1024) as writer:
        writer.write_events(events)
    reads: list[int] = []
    real = mcap_io.decompress_chunk

    def counting(stream, ref, what, *, verify_crc):  # type: ignore[no-untyped-def]
        reads.append(ref.offset)
        return real(stream, ref, what, verify_crc=verify_crc)

    monkeypatch.setattr("evpr_dataset.recording.reader.decompress_chunk", counting)
    with RecordingReader(path) as rec:
        n_chunks = len(rec._index.chunks)
        got = rec.events_between(T0_US + 10_000_000, T0_US + 10_050_000)
    assert np.array_equal(got, time_slice(events, T0_US + 10_000_000, T0_US + 10_050_000))
    assert n_chunks > 30 and 1 <= len(reads) <= 3


def test_frames_imu_special_stats_metadata_round_trip(sample: tuple[Path, Sample]) -> None:
    path, written = sample
    with RecordingReader(path) as rec:
        frames = list(rec.iter_frames())
        imu = rec.read_imu()
        special = rec.read_special()
        stats = list(rec.iter_stats())
        meta = rec.metadata
    assert len(frames) == len(written.frames)
    for got, want in zip(frames, written.frames, strict=True):
        assert (got.t_us, got.exposure_start_us, got.exposure_end_us, got.encoding, got.index) == (
            want.t_us,
            want.exposure_start_us,
            want.exposure_end_us,
            want.encoding,
            want.index,
        )
        assert got.image.dtype == np.uint16 and np.array_equal(got.image, want.image)
    want_imu = written.imu
    assert np.array_equal(imu["t"], want_imu["t"])
    for name in ("ax", "ay", "az", "gx", "gy", "gz"):
        assert np.array_equal(imu[name], want_imu[name])
    assert np.array_equal(imu["temperature_c"], want_imu["temperature_c"], equal_nan=True)
    assert np.array_equal(special, written.special)
    assert stats == written.stats
    for name, record in METADATA.items():
        assert meta[name] == record


@pytest.mark.parametrize(
    ("encoding", "shape", "dtype"),
    [
        ("mono8", (260, 346), np.uint8),
        ("rgb8", (4, 5, 3), np.uint8),
        ("bgr8", (4, 5, 3), np.uint8),
        ("bayer_rggb8", (6, 8), np.uint8),
        ("bayer_grbg16", (6, 8), np.uint16),
    ],
)
def test_image_encodings_round_trip(
    tmp_path: Path, encoding: str, shape: tuple[int, ...], dtype: type
) -> None:
    rng = np.random.default_rng(1)
    img: np.ndarray[Any, Any] = rng.integers(0, np.iinfo(dtype).max, shape).astype(dtype)
    with RecordingWriter(tmp_path / "f.mcap") as rec:
        rec.write_frame(img, t_us=T0_US, encoding=encoding)
    with RecordingReader(tmp_path / "f.mcap") as rec:
        (frame,) = rec.iter_frames()
    assert frame.encoding == encoding and np.array_equal(frame.image, img)


def test_summary(sample: tuple[Path, Sample]) -> None:
    path, written = sample
    with RecordingReader(path) as rec:
        s = rec.summary()
    assert s.complete and s.events == written.events.size
    assert s.frames == 3 and s.imu_samples == 50 and s.special_events == 4 and s.stats_records == 3
    assert s.sensor_size == (346, 260)
    assert s.channels["/dvs/events"]["type"] == "event_camera_msgs/msg/EventPacket"
    assert s.start_us == START_US and s.duration_s > 0
    assert "device" in s.metadata and "evpr.recording" in s.metadata


def test_the_summary_of_an_unfinished_file_reads_each_chunk_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    from evpr_dataset.recording import reader as reader_module

    path = tmp_path / "r.mcap"
    written = write_sample(path, chunk_bytes=16 * 1024)
    with RecordingReader(path) as rec:
        summary_start = rec._index.metadata_indexes[-1].offset
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:summary_start])  # no summary, every chunk kept
    real = mcap_io.decompress_chunk  # what the reader calls
    reads: list[int] = []

    def counted(stream: Any, ref: mcap_io.ChunkRef, what: str, *, verify_crc: bool) -> bytes:
        reads.append(ref.offset)
        return real(stream, ref, what, verify_crc=verify_crc)

    with RecordingReader(cut) as rec:  # opening scans the file (its own reads)
        monkeypatch.setattr(reader_module, "decompress_chunk", counted)
        s = rec.summary()
        chunks = sorted(ref.offset for ref in rec._index.chunks)
    assert len(chunks) >= 3 and sorted(reads) == chunks  # events and specials in one pass
    assert not s.complete and s.events == written.events.size and s.special_events == 4
    assert s.last_event_us == int(written.events["t"][-1])


def test_packets_never_span_more_than_packet_us(tmp_path: Path) -> None:
    events = random_events(50_000, span_us=100_000)
    with RecordingWriter(tmp_path / "p.mcap", packet_us=1000, max_packet_events=300) as rec:
        rec.write_events(events)
    from evpr_dataset.recording import messages

    with RecordingReader(tmp_path / "p.mcap") as rec:
        sizes, spans = [], []
        for _key, log_ns, payload in rec._payloads(["events"], None, None):
            *_fields, time_base, _enc, _big, words = messages.parse_event_packet(payload)
            packet = messages.decode_libcaer(np.frombuffer(words, np.uint8), time_base)
            sizes.append(packet.size)
            spans.append(int(packet["t"][-1]) // 1000 - log_ns // 1_000_000)
            assert int(packet["t"][0]) * 1000 == log_ns
    assert max(sizes) <= 300 and max(spans) == 0  # same 1 ms grid cell


def test_writer_refuses_bad_events_and_keeps_what_it_had(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    good = random_events(1000)
    with RecordingWriter(path) as rec:
        rec.write_events(good)
        with pytest.raises(EventError, match="out of order"):
            rec.write_events(random_events(10, t0_us=T0_US - 10_000))
        outside = random_events(10, t0_us=T0_US + 2_000_000)
        outside["y"][3] = 260
        with pytest.raises(EventError, match="outside the 346x260 sensor"):
            rec.write_events(outside)
        with pytest.raises(EventError, match="EVENT_DTYPE"):
            rec.write_events(np.zeros(3))  # type: ignore[arg-type]
    with RecordingReader(path) as rec:
        assert np.array_equal(rec.read_events(), good)


def test_close_is_idempotent_and_runs_when_the_block_raises(tmp_path: Path) -> None:
    path = tmp_path / "raise.mcap"
    events = random_events(500)
    with pytest.raises(ZeroDivisionError), RecordingWriter(path) as rec:
        rec.write_events(events)
        _ = 1 / 0
    rec.close()
    rec.close()
    with pytest.raises(RecordingError, match="closed"):
        rec.write_events(events)
    with RecordingReader(path) as reader:
        assert reader.complete and np.array_equal(reader.read_events(), events)


def test_existing_file_is_not_overwritten_by_default(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="already exists"):
        RecordingWriter(path)
    assert path.read_bytes() == b"precious"
    with RecordingWriter(path, overwrite=True):
        pass


def test_writer_argument_errors(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="sensor_size"):
        RecordingWriter(tmp_path / "a.mcap", sensor_size=(0, 10))
    with pytest.raises(RecordingError, match="compression"):
        RecordingWriter(tmp_path / "b.mcap", compression="brotli")
    with RecordingWriter(tmp_path / "c.mcap") as rec:
        with pytest.raises(RecordingError, match="reserved"):
            rec.set_metadata("rosbag2", {})
        with pytest.raises(RecordingError, match="JSON"):
            rec.set_metadata("x", {"bad": object()})
        with pytest.raises(RecordingError, match="before it starts"):
            rec.write_frame(Frame(T0_US, np.zeros((2, 2), np.uint16), T0_US, T0_US - 1))
        with pytest.raises(RecordingError, match="mono16 image must have shape"):
            rec.write_frame(np.zeros((2, 2, 3), np.uint16), t_us=T0_US)


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_compression_options(tmp_path: Path, compression: str) -> None:
    events = random_events(5000)
    with RecordingWriter(tmp_path / "c.mcap", compression=compression) as rec:
        rec.write_events(events)
    with RecordingReader(tmp_path / "c.mcap") as rec:
        assert np.array_equal(rec.read_events(), events)


def test_gps_camera_info_and_vehicle_signals_round_trip(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    from evpr_dataset.exporters import export_ros2_bag
    from evpr_dataset.samples import CameraInfo, empty_gps

    fixes = empty_gps(3)
    fixes["t"] = T0_US + np.array([0, 1_000_000, 2_000_000])
    fixes["latitude_deg"] = [-27.4698, -27.4699, -27.47]
    fixes["longitude_deg"] = [153.0251, 153.0252, 153.0253]
    fixes["altitude_m"] = [12.0, np.nan, 13.5]
    fixes["status"] = [0, 0, -1]
    fixes["service"] = 1
    info = CameraInfo(
        346,
        260,
        "plumb_bob",
        (0.1, -0.2, 0.0, 0.0, 0.01),
        (250.0, 0, 173, 0, 250.0, 130, 0, 0, 1),
        p=(1.0,) * 12,
        roi=(0, 0, 260, 346, False),
    )
    speed_t = T0_US + np.arange(5) * 100_000
    with RecordingWriter(tmp_path / "g.mcap") as rec:
        rec.write_events(random_events(100))
        rec.write_gps(fixes)
        rec.write_camera_info(info, t_us=T0_US)
        rec.write_signal("vehicle_speed", speed_t, [0.0, 1.5, 3.0, 4.5, 6.0], unit="km/h")
        rec.write_signal("steering_wheel_angle", speed_t[:2], [-3.0, 2.0], unit="deg")
        with pytest.raises(RecordingError, match="invalid"):
            rec.write_signal("Vehicle Speed", speed_t, speed_t, unit="km/h")
    with RecordingReader(tmp_path / "g.mcap") as reader:
        gps = reader.read_gps()
        for field in ("t", "status", "service", "latitude_deg", "longitude_deg"):
            assert np.array_equal(gps[field], fixes[field])
        assert np.array_equal(gps["altitude_m"], fixes["altitude_m"], equal_nan=True)
        assert reader.read_camera_info() == [(T0_US, info)]
        assert reader.signal_names() == ["steering_wheel_angle", "vehicle_speed"]
        speed = reader.read_signal("vehicle_speed")
        assert speed.unit == "km/h" and np.array_equal(speed.t_us, speed_t)
        assert speed.values.tolist() == [0.0, 1.5, 3.0, 4.5, 6.0]
        assert reader.summary().gps_fixes == 3
        with pytest.raises(RecordingError, match="no vehicle signal 'rpm'"):
            reader.read_signal("rpm")
    bag = export_ros2_bag(tmp_path / "g.mcap", tmp_path / "bag")
    seen: dict[str, Any] = {}
    with AnyReader([bag]) as any_reader:
        for conn, _t, raw in any_reader.messages():
            msg: Any = any_reader.deserialize(raw, conn.msgtype)
            seen.setdefault(conn.topic, msg)
    assert seen["/gps/fix"].latitude == fixes["latitude_deg"][0]
    assert seen["/dvs/camera_info"].distortion_model == "plumb_bob"
    assert seen["/vehicle/vehicle_speed"].unit == "km/h"


def test_map_event_chunks_sees_every_stored_word_in_order(tmp_path: Path) -> None:
    import threading

    from evpr_dataset.recording.messages import encode_libcaer

    events = random_events(60_000, span_us=3_000_000)
    path = tmp_path / "m.mcap"
    with RecordingWriter(path, chunk_bytes=16_384) as rec:
        for part in np.array_split(events, 9):
            rec.write_events(part)
    threads: set[str] = set()

    def columns(t: np.ndarray[Any, Any], data: np.ndarray[Any, Any]) -> tuple[Any, Any]:
        threads.add(threading.current_thread().name)
        return t.copy(), data.copy()

    with RecordingReader(path) as reader:
        parts = list(reader.map_event_chunks(columns))
        assert len(parts) > 10
        t = np.concatenate([p[0] for p in parts])
        data = np.concatenate([p[1] for p in parts])
        np.testing.assert_array_equal(t, events["t"])
        np.testing.assert_array_equal(data, encode_libcaer(events)["data"])
        assert threading.current_thread().name not in threads  # computed on the workers
        lo, hi = int(events["t"][1234]), int(events["t"][45_678])
        inside = list(reader.map_event_chunks(lambda t, d: t.copy(), start_us=lo, end_us=hi))
        np.testing.assert_array_equal(np.concatenate(inside),
                                      time_slice(events, lo, hi)["t"])

        def fail(t: np.ndarray[Any, Any], data: np.ndarray[Any, Any]) -> None:
            raise ValueError("from the worker")

        with pytest.raises(ValueError, match="from the worker"):
            list(reader.map_event_chunks(fail))


def test_words_read_from_a_recording_may_skip_the_checks(tmp_path: Path) -> None:
    events = random_events(30_000, span_us=2_000_000)
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    with RecordingWriter(a) as rec:
        rec.write_events(events)
    for path, checked in ((b, False), (c, True)):
        with RecordingReader(a) as src, RecordingWriter(path) as rec:
            for t, data in src.map_event_chunks(lambda t, d: (t.copy(), d.copy())):
                rec.write_event_words(t[::2], data[::2], words_checked=checked)
    with RecordingReader(b) as rb, RecordingReader(c) as rc:
        np.testing.assert_array_equal(rc.read_events(), rb.read_events())
        np.testing.assert_array_equal(rc.read_events(), events[::2])
    from evpr_dataset.recording.messages import libcaer_data

    t = np.ascontiguousarray(events["t"])
    with RecordingWriter(tmp_path / "d.mcap") as rec:
        rec.write_event_words(t[10:], libcaer_data(events[10:]), words_checked=True)
        with pytest.raises(EventError, match="out of order"):  # across batches: still checked
            rec.write_event_words(t[:10], libcaer_data(events[:10]), words_checked=True)


def test_events_written_as_words_equal_events_written_as_arrays(tmp_path: Path) -> None:
    from evpr_dataset.recording.messages import libcaer_data

    events = random_events(30_000, span_us=2_000_000)
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with RecordingWriter(a) as rec:
        for part in np.array_split(events, 5):
            rec.write_events(part)
    with RecordingReader(a) as src, RecordingWriter(b) as rec:
        for t, data in src.map_event_chunks(lambda t, d: (t.copy(), d.copy())):
            rec.write_event_words(t, data)
    with RecordingReader(b) as rec:
        np.testing.assert_array_equal(rec.read_events(), events)
    t = np.ascontiguousarray(events["t"])
    data = libcaer_data(events)
    with RecordingWriter(tmp_path / "c.mcap") as rec:
        with pytest.raises(EventError, match="not sorted"):
            rec.write_event_words(t[::-1], data)
        with pytest.raises(EventError, match="valid bit"):
            rec.write_event_words(t, data & ~np.uint32(1))
        with pytest.raises(EventError, match="int64 times and uint32"):
            rec.write_event_words(t.astype(np.float64), data)
        rec.write_event_words(t[10:], data[10:])
        with pytest.raises(EventError, match="out of order"):
            rec.write_event_words(t[:10], data[:10])
    with RecordingWriter(tmp_path / "d.mcap", sensor_size=(10, 10)) as rec, pytest.raises(
        EventError, match="outside the 10x10 sensor"
    ):
        rec.write_event_words(t, data)


def test_zstd_levels_round_trip_and_unknown_names_are_refused(tmp_path: Path) -> None:
    from evpr_dataset.recording.chunk_codec import parse_compression

    assert parse_compression("zstd") == ("zstd", None)
    assert parse_compression("zstd:1") == ("zstd", 1)
    assert parse_compression("zstd:-7") == ("zstd", -7)
    events = random_events(20_000, seed=3)
    sizes = {}
    for name in ("zstd", "zstd:1", "zstd:19"):
        path = tmp_path / f"{name.replace(':', '_')}.mcap"
        with RecordingWriter(path, compression=name) as rec:
            rec.write_events(events)
        with RecordingReader(path) as rec:
            np.testing.assert_array_equal(rec.read_events(), events)
        sizes[name] = path.stat().st_size
    assert sizes["zstd:19"] < sizes["zstd:1"]
    for bad in ("zstd:23", "zstd:", "zstd:one", "brotli"):
        with pytest.raises(RecordingError, match="zstd:LEVEL"):
            RecordingWriter(tmp_path / "bad.mcap", compression=bad)
        assert not (tmp_path / "bad.mcap").exists()
