"""Message order in the file, channels declared with their first message, same bytes twice.

Tools that read an MCAP file front to back (``mcap cat``, players without an index, the
``mcap`` package's ``iter_messages(log_time_order=False)``) see messages in file order,
and the official ``mcap doctor`` reports every message whose log time is before one it
has already seen.
"""

from __future__ import annotations

import datetime as dt
import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.records import Channel, Chunk
from mcap.stream_reader import StreamReader

from evpr_dataset.cli.main import cli
from evpr_dataset.recording import RecordingReader, RecordingWriter, recover
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording.mcap_writer import McapFileWriter
from evpr_dataset.samples import CameraInfo, Frame, empty_gps
from tests.conftest import T0_US, random_events
from tests.recording.helpers import (
    CAMERA_INFO,
    assert_in_log_time_order,
    doctor,
    file_order_log_times,
    messages_by_topic,
    sample_imu,
    sample_special,
    write_every_channel,
)

MOCK = "mock://?scene=bars&seed=1&rate=3e5"
CREATED = dt.datetime(2024, 5, 1, 12, 0, tzinfo=dt.UTC)


@pytest.fixture(scope="module")
def mock_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recording of the mocked camera: events, APS frames, IMU, specials, stats."""
    out = tmp_path_factory.mktemp("order") / "mock.mcap"
    result = CliRunner().invoke(cli, ["record", str(out), "--device", MOCK, "--duration",
                                      "1.0", "--no-realtime"])
    assert result.exit_code == 0, result.output
    return out


def test_a_camera_recording_is_in_log_time_order_in_the_file(mock_recording: Path) -> None:
    seen = file_order_log_times(mock_recording)
    topics = {t for t, _ in seen}
    assert {"/dvs/events", "/dvs/image_raw", "/dvs/imu", "/evpr/stats"} <= topics
    times = np.array([t for _, t in seen], dtype=np.int64)
    assert times.size > 2000
    assert np.all(np.diff(times) >= 0), f"{int(np.sum(np.diff(times) < 0))} steps back"
    assert doctor(mock_recording) == []
    with RecordingReader(mock_recording) as rec:
        assert rec.metadata["evpr.summary"]["late_messages"] == 0
        starts = [(c.start_ns, c.end_ns) for c in rec._index.chunks]
    # Chunks in order: each one starts at or after the end of the one before.
    assert all(a[1] <= b[0] for a, b in itertools.pairwise(starts))


def test_channels_without_messages_are_not_declared(mock_recording: Path) -> None:
    from mcap.reader import make_reader

    with open(mock_recording, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    topics = {c.topic for c in summary.channels.values()}
    assert ch.GPS.topic not in topics and ch.CAMERA_INFO.topic not in topics
    assert all(n > 0 for n in summary.statistics.channel_message_counts.values())
    assert len(summary.schemas) == len(summary.channels)
    with RecordingReader(mock_recording) as rec:
        info = rec.summary()
        assert ch.GPS.topic not in info.channels and info.gps_fixes == 0
        assert rec.read_gps().size == 0 and not rec.has("gps")
        import yaml
        bag = yaml.safe_load(rec.metadata["rosbag2"]["serialized_metadata"])
    listed = {t["topic_metadata"]["name"] for t in bag["topics_with_message_count"]}
    assert listed == topics


def _late_channels(path: Path, *, chunk_bytes: int = 16 * 1024) -> dict[str, Any]:
    """Events over 2 s, with GPS, calibration and a signal first appearing near the end."""
    events = random_events(200_000, span_us=2_000_000)
    fixes = empty_gps(2)
    fixes["t"] = T0_US + np.array([1_500_000, 1_900_000])
    fixes["latitude_deg"], fixes["longitude_deg"] = [-27.47, -27.48], [153.02, 153.03]
    info = CameraInfo(346, 260, "plumb_bob", (0.0,) * 5, (1.0,) * 9)
    with RecordingWriter(path, chunk_bytes=chunk_bytes, created_utc=CREATED) as rec:
        for i, part in enumerate(np.array_split(events, 20)):
            rec.write_events(part)
            if i == 15:
                rec.write_gps(fixes[:1])
                rec.write_camera_info(info, t_us=int(part["t"][0]))
            if i == 18:
                rec.write_gps(fixes[1:])
                rec.write_signal("vehicle_speed", [int(part["t"][0])], [3.5], unit="km/h")
        rec.flush()
    return {"events": events, "gps": fixes, "info": info}


def _first_offsets(path: Path) -> tuple[int, dict[str, int]]:
    """Offset of the first chunk, and of each channel record by topic."""
    first_chunk = -1
    declared: dict[str, int] = {}
    with open(path, "rb") as fh:
        reader = StreamReader(fh, emit_chunks=True)
        for record in reader.records:
            if isinstance(record, Chunk) and first_chunk < 0:
                first_chunk = fh.tell()
            elif isinstance(record, Channel) and record.topic not in declared:
                declared[record.topic] = fh.tell()
    return first_chunk, declared


def test_late_declared_channels_are_read_by_every_reader(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    path = tmp_path / "late.mcap"
    written = _late_channels(path)
    first_chunk, declared = _first_offsets(path)
    # Declared after messages of other channels were already in chunks.
    assert declared[ch.GPS.topic] > first_chunk and declared[ch.CAMERA_INFO.topic] > first_chunk
    assert declared["/vehicle/vehicle_speed"] > declared[ch.GPS.topic]
    assert doctor(path) == []
    with RecordingReader(path) as rec:  # the summary path
        assert rec.complete
        np.testing.assert_array_equal(rec.read_gps()["t"], written["gps"]["t"])
        assert rec.read_camera_info()[0][1] == written["info"]
        assert rec.read_signal("vehicle_speed").values.tolist() == [3.5]
        assert rec.read_events().tobytes() == written["events"].tobytes()
    with open(path, "rb") as fh:
        topics = [c.topic for _s, c, _m in make_reader(fh).iter_messages(log_time_order=False)]
    assert topics.count(ch.GPS.topic) == 2 and topics.count("/vehicle/vehicle_speed") == 1
    with AnyReader([path]) as reader:
        seen = [conn.topic for conn, _t, _raw in reader.messages()]
    assert seen.count(ch.GPS.topic) == 2 and seen.count(ch.CAMERA_INFO.topic) == 1


def test_late_declared_channels_survive_a_scan_and_recover(tmp_path: Path) -> None:
    path = tmp_path / "late.mcap"
    written = _late_channels(path)
    with RecordingReader(path) as rec:
        summary_start = rec._index.metadata_indexes[-1].offset
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:summary_start])  # no summary, every chunk kept
    with RecordingReader(cut) as rec:  # the scan path
        assert not rec.complete
        np.testing.assert_array_equal(rec.read_gps()["t"], written["gps"]["t"])
        assert rec.signal_names() == ["vehicle_speed"]
        assert rec.summary().gps_fixes == 2
    fixed = tmp_path / "fixed.mcap"
    recover(cut, fixed)
    with RecordingReader(fixed) as rec:
        assert rec.complete
        np.testing.assert_array_equal(rec.read_gps()["t"], written["gps"]["t"])
        assert rec.read_camera_info()[0][1] == written["info"]
        assert rec.read_events().tobytes() == written["events"].tobytes()


def test_recover_merges_the_channels_by_time(mock_recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "recovered.mcap"
    result = recover(mock_recording, out)
    assert_in_log_time_order(out)
    # Every message kept, byte for byte (events are cut into the same packets again).
    assert messages_by_topic(out) == messages_by_topic(mock_recording)
    assert result.frames == 25 and result.imu_samples == 1000 and result.stats_records == 1


def test_recover_of_a_cut_file_keeps_every_channel_in_time_order(tmp_path: Path) -> None:
    src = tmp_path / "every.mcap"
    events = write_every_channel(src)
    assert_in_log_time_order(src)
    with RecordingReader(src) as rec:
        summary_start = rec._index.metadata_indexes[-1].offset
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:summary_start])  # no summary, every chunk kept
    out = tmp_path / "fixed.mcap"
    result = recover(cut, out)
    assert_in_log_time_order(out)
    assert messages_by_topic(out) == messages_by_topic(src)
    assert (result.events, result.frames, result.imu_samples, result.special_events,
            result.stats_records, result.gps_fixes, result.camera_infos,
            result.signal_samples) == (events.size, 50, 2000, 40, 1, 2, 1, 60)
    with RecordingReader(out) as rec:
        assert rec.read_camera_info() == [(T0_US + 300_001, CAMERA_INFO)]


def test_recover_of_an_unchunked_file_keeps_every_message(tmp_path: Path) -> None:
    """Messages outside chunks (other writers' unchunked files), read by several streams."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    src = tmp_path / "every.mcap"
    write_every_channel(src, seconds=1)
    loose = tmp_path / "loose.mcap"
    with open(src, "rb") as fh, open(loose, "wb") as out_fh:
        reader = make_reader(fh)
        writer = Writer(out_fh, use_chunking=False)
        writer.start(profile="ros2", library="test")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id not in channels:
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding,
                                                                schema.data)
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding,
                    schemas[schema.id] if schema is not None else 0, channel.metadata)
            writer.add_message(channels[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)
        writer.finish()
    out = tmp_path / "fixed.mcap"
    recover(loose, out)
    assert_in_log_time_order(out)
    assert messages_by_topic(out) == messages_by_topic(src)


def test_streams_written_one_after_another_within_the_window_come_out_sorted(
    tmp_path: Path,
) -> None:
    # As a camera's batches arrive: events of each 100 ms first, then that batch's IMU
    # samples and frames, which are older than the batch's last events.
    path = tmp_path / "lag.mcap"
    events = random_events(100_000, span_us=1_000_000)
    imu = sample_imu(1000)
    imu["t"] = T0_US + np.arange(1000) * 1000
    img = np.zeros((260, 346), dtype=np.uint16)
    with RecordingWriter(path, chunk_bytes=8 * 1024) as rec:
        for k in range(10):
            lo, hi = T0_US + k * 100_000, T0_US + (k + 1) * 100_000
            rec.write_events(events[(events["t"] >= lo) & (events["t"] < hi)])
            rec.write_imu(imu[(imu["t"] >= lo) & (imu["t"] < hi)])
            rec.write_frame(img, t_us=lo + 5_000)
            special = sample_special()[:1].copy()
            special["t"] = lo + 50_000
            rec.write_special(special)
        assert rec.late_messages == 0
    times = [t for _topic, t in file_order_log_times(path)]
    assert times == sorted(times)
    assert doctor(path) == []
    with RecordingReader(path) as rec:
        assert rec.read_events().tobytes() == events.tobytes()
        np.testing.assert_array_equal(rec.read_imu()["t"], imu["t"])
        assert len(list(rec.iter_frames())) == 10


def test_a_message_older_than_what_is_written_is_kept_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "late.mcap"
    events = random_events(50_000, span_us=3_000_000)
    img = np.full((260, 346), 7, dtype=np.uint16)
    with RecordingWriter(path, chunk_bytes=8 * 1024) as rec:
        rec.write_events(events)
        # 2.5 s behind the newest event: beyond the reorder window, long since chunked.
        rec.write_frame(Frame(T0_US + 500_000, img, T0_US + 500_000, T0_US + 504_000))
        assert rec.late_messages == 2  # the image and its exposure record
    with RecordingReader(path) as rec:
        frames = list(rec.iter_frames())
        assert [f.t_us for f in frames] == [T0_US + 500_000] and frames[0].image[0, 0] == 7
        assert rec.read_events().tobytes() == events.tobytes()
        summary = rec.metadata["evpr.summary"]
        assert summary["late_messages"] == 2
        # Behind the newest message already in a chunk, which trails the newest event
        # by the window: 3 s - 0.5 s - 0.5 s.
        assert 1_900_000 < summary["max_lateness_us"] <= 2_000_000
    problems = doctor(path)
    # Only the late messages are out of order; every chunk's range is still its own.
    assert len(problems) == 2 and all("less than the latest" in p for p in problems)


def test_messages_after_a_flush_are_late_but_kept(tmp_path: Path) -> None:
    with open(tmp_path / "f.mcap", "wb") as fh:
        writer = McapFileWriter(fh, profile="ros2", library="t")
        sid = writer.register_schema("pkg/Msg", "ros2msg", b"int32 a")
        cid = writer.register_channel("/t", "cdr", sid, {})
        for t in (10, 30, 20):
            writer.add_message(cid, t, b"\0" * 4, t)
        writer.flush()
        writer.add_message(cid, 25, b"\0" * 4, 25)
        writer.add_message(cid, 40, b"\0" * 4, 40)
        writer.finish()
    assert writer.late_messages == 1 and writer.max_lateness_ns == 5
    assert [t for _topic, t in file_order_log_times(tmp_path / "f.mcap")] == [10, 20, 30, 25, 40]


def test_the_byte_cap_bounds_what_the_window_holds(tmp_path: Path) -> None:
    with open(tmp_path / "b.mcap", "wb") as fh:
        writer = McapFileWriter(fh, profile="ros2", library="t", reorder_bytes=10 * 100)
        sid = writer.register_schema("pkg/Msg", "ros2msg", b"uint8[] a")
        cid = writer.register_channel("/t", "cdr", sid, {})
        for k in range(100):
            writer.add_message(cid, 1000 + k, b"\0" * 69, 0)  # 100 bytes a record
            assert writer._held_bytes <= 10 * 100
        writer.finish()
    assert len(file_order_log_times(tmp_path / "b.mcap")) == 100


def _write_everything(path: Path) -> None:
    rng = np.random.default_rng(5)
    events = random_events(60_000, span_us=1_500_000)
    with RecordingWriter(path, chunk_bytes=32 * 1024) as rec:
        rec.set_metadata("device", {"serial": "00000391"})
        for k, part in enumerate(np.array_split(events, 15)):
            rec.write_events(part)
            t = int(part["t"][0])
            img = rng.integers(0, 1 << 16, (260, 346)).astype(np.uint16)
            rec.write_frame(img, t_us=t, exposure_end_us=t + 3000)
            imu = sample_imu(20)
            imu["t"] = t + np.arange(20) * 500
            rec.write_imu(imu)
            if k % 5 == 0:
                rec.write_signal("vehicle_speed", [t], [float(k)], unit="km/h")


def test_the_same_input_gives_the_same_bytes(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1714564800")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _write_everything(tmp_path / "a" / "r.mcap")  # the name is in the rosbag2 record
    _write_everything(tmp_path / "b" / "r.mcap")
    assert (tmp_path / "a" / "r.mcap").read_bytes() == (tmp_path / "b" / "r.mcap").read_bytes()
    with RecordingReader(tmp_path / "a" / "r.mcap") as rec:
        assert rec.metadata["evpr.recording"]["created_utc"] == CREATED.isoformat()


def test_created_utc_argument_and_a_bad_source_date_epoch(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from evpr_dataset.errors import RecordingError

    with RecordingWriter(tmp_path / "c.mcap", created_utc=CREATED) as rec:
        rec.write_events(random_events(10))
    with RecordingReader(tmp_path / "c.mcap") as reader:
        assert reader.metadata["evpr.recording"]["created_utc"] == "2024-05-01T12:00:00+00:00"
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    with pytest.raises(RecordingError, match="SOURCE_DATE_EPOCH"):
        RecordingWriter(tmp_path / "d.mcap")
    assert not (tmp_path / "d.mcap").exists()


def test_an_empty_recording_has_no_channels_and_still_opens(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "e.mcap"):
        pass
    with RecordingReader(tmp_path / "e.mcap") as rec:
        summary = rec.summary()
    assert summary.channels == {} and summary.events == 0 and summary.end_us is None
