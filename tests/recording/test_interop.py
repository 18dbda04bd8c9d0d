"""Files we write, read by tools we did not write."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from evpr_dataset.exporters import export_ros2_bag
from evpr_dataset.recording import RecordingReader
from tests.recording.helpers import Sample, write_sample


@pytest.fixture(scope="module")
def sample(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Sample]:
    path = tmp_path_factory.mktemp("interop") / "sample.mcap"
    return path, write_sample(path, chunk_bytes=16 * 1024)


def _libcaer_by_the_rules(events: Any, time_base_ns: int) -> np.ndarray[Any, Any]:
    """Decode a libcaer payload as event_camera_codecs does (ecosystem.md §2.4/§2.6)."""
    words = np.asarray(events, dtype=np.uint8).view("<u4").reshape(-1, 2)
    data, ts = words[:, 0].astype(np.int64), words[:, 1].astype(np.int64)
    t_ns = time_base_ns + ts * 1000
    return np.stack([t_ns // 1000, data >> 17 & 0x7FFF, data >> 2 & 0x7FFF, data >> 1 & 1], 1)


def _as_rows(events: Any) -> np.ndarray[Any, Any]:
    return np.stack([events["t"], events["x"], events["y"], events["p"]], 1).astype(np.int64)


def test_rosbags_anyreader_deserialises_every_channel(sample: tuple[Path, Sample]) -> None:
    from rosbags.highlevel import AnyReader

    path, written = sample
    bag = export_ros2_bag(path, path.parent / "bag")
    rows, images, imus = [], [], []
    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/dvs/events"] == "event_camera_msgs/msg/EventPacket"
        for conn, _t, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/dvs/events":
                assert msg.encoding == "libcaer" and (msg.width, msg.height) == (346, 260)
                rows.append(_libcaer_by_the_rules(msg.events, msg.time_base))
            elif conn.topic == "/dvs/image_raw":
                assert msg.encoding == "mono16"
                images.append(msg.data.view("<u2").reshape(msg.height, msg.width))
            elif conn.topic == "/dvs/imu":
                assert msg.orientation_covariance[0] == -1
                imus.append((msg.linear_acceleration.x, msg.angular_velocity.z))
    assert np.array_equal(np.concatenate(rows), _as_rows(written.events))
    assert all(np.array_equal(a, f.image) for a, f in zip(images, written.frames, strict=True))
    imu = written.imu
    assert imus == list(zip(imu["ax"].tolist(), imu["gz"].tolist(), strict=True))


def test_rosbags_reads_the_bare_mcap_file(sample: tuple[Path, Sample]) -> None:
    from rosbags.rosbag2 import Reader

    path, _written = sample
    with Reader(path) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/dvs/imu"] == 50 and counts["/dvs/image_raw"] == 3


def test_mcap_ros2_decoder_reads_our_messages(sample: tuple[Path, Sample]) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, written = sample
    rows, stats = [], []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for _s, channel, _m, msg in reader.iter_decoded_messages(log_time_order=False):
            if channel.topic == "/dvs/events":
                rows.append(
                    _libcaer_by_the_rules(np.frombuffer(msg.events, np.uint8), msg.time_base)
                )
            elif channel.topic == "/evpr/stats":
                stats.append(msg.events)
            elif channel.topic == "/dvs/special":
                assert list(msg.kind) == written.special["kind"].tolist()
        assert reader.get_header().profile == "ros2"
        for channel in summary.channels.values():
            qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert qos[0]["reliability"] == 1 and qos[0]["history"] == 1
        names = [m.name for m in reader.iter_metadata()]
        assert "rosbag2" in names
    assert np.array_equal(np.concatenate(rows), _as_rows(written.events))
    assert stats == [s.events for s in written.stats]


# What rosbag2 itself writes into an MCAP file's "rosbag2" metadata record, read from its
# source (github ros2/rosbag2 @25304dd): rosbag2_storage_mcap/src/mcap_storage.cpp,
# MCAPStorage::update_metadata, stores {"serialized_metadata": YAML::Dump(node)} with
# node = YAML::convert<rosbag2_storage::BagMetadata>::encode(metadata): the bare BagMetadata
# mapping. Its keys, in the order encode() writes them, are in
# rosbag2_storage/include/rosbag2_storage/yaml.hpp (convert<BagMetadata>::encode); decode()
# reads them straight off that node, those up to "files" for a version-5 record
# ("custom_data" from 6, "ros_distro" from 8). Only a bag folder's metadata.yaml
# (rosbag2_storage/src/rosbag2_storage/metadata_io.cpp, write_metadata/read_metadata) nests
# it under "rosbag2_bagfile_information".
ROSBAG2_RECORD_KEYS_V5 = [
    "version", "storage_identifier", "duration", "starting_time", "message_count",
    "topics_with_message_count", "compression_format", "compression_mode",
    "relative_file_paths", "files",
]
# yaml.hpp: convert<TopicInformation>, convert<TopicMetadata> (version < 7 has no
# type_description_hash), convert<FileInformation>, and the duration / time point nodes.
TOPIC_KEYS = ["topic_metadata", "message_count"]
TOPIC_METADATA_KEYS_V5 = ["name", "type", "serialization_format", "offered_qos_profiles"]
FILE_KEYS = ["path", "starting_time", "duration", "message_count"]


def _decode_bag_metadata(node: dict[str, Any]) -> dict[str, Any]:
    """Read a BagMetadata node the way rosbag2's convert<BagMetadata>::decode does."""
    version = node["version"]  # a wrapped node fails here, as in rosbag2
    out = {key: node[key] for key in [*ROSBAG2_RECORD_KEYS_V5[:6], "relative_file_paths"]}
    if version >= 3:
        out["compression_format"] = node["compression_format"]
        out["compression_mode"] = node["compression_mode"]
    if version >= 5:
        out["files"] = [{key: f[key] for key in FILE_KEYS} for f in node["files"]]
    return out


def _rosbag2_record(path: Path) -> dict[str, Any]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        records = [m for m in make_reader(fh).iter_metadata() if m.name == "rosbag2"]
    assert len(records) == 1 and list(records[0].metadata) == ["serialized_metadata"]
    node: dict[str, Any] = yaml.safe_load(records[0].metadata["serialized_metadata"])
    return node


def test_rosbag2_metadata_record_has_rosbag2s_layout(sample: tuple[Path, Sample]) -> None:
    path, _written = sample
    node = _rosbag2_record(path)
    assert list(node) == ROSBAG2_RECORD_KEYS_V5 and node["version"] == 5
    info = _decode_bag_metadata(node)
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["sample.mcap"]
    assert list(node["duration"]) == ["nanoseconds"]
    assert list(node["starting_time"]) == ["nanoseconds_since_epoch"]
    for topic in node["topics_with_message_count"]:
        assert list(topic) == TOPIC_KEYS
        assert list(topic["topic_metadata"]) == TOPIC_METADATA_KEYS_V5
        assert isinstance(topic["topic_metadata"]["offered_qos_profiles"], str)  # v < 9
    assert [list(f) for f in node["files"]] == [FILE_KEYS]
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
    }
    assert counts["/dvs/imu"] == 50 and info["message_count"] == sum(counts.values())
    with RecordingReader(path) as rec:
        assert yaml.safe_load(rec.metadata["rosbag2"]["serialized_metadata"]) == node


def test_rosbags_writes_the_same_bare_layout(tmp_path: Path) -> None:
    # A second writer of rosbag2 MCAP files: its record is a bare BagMetadata as well.
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(tmp_path / "ref", version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        msg = store.types["std_msgs/msg/String"](data="hi")
        writer.write(conn, 1, store.serialize_cdr(msg, "std_msgs/msg/String"))
    node = _rosbag2_record(next((tmp_path / "ref").glob("*.mcap")))
    assert "rosbag2_bagfile_information" not in node
    assert set(ROSBAG2_RECORD_KEYS_V5) <= set(node)  # (it sorts the keys)
    assert _decode_bag_metadata(node)["storage_identifier"] == "mcap"


def test_exported_folder_names_its_own_file(sample: tuple[Path, Sample]) -> None:
    from mcap.reader import make_reader

    from evpr_dataset.recording.mcap_io import load_index

    path, _written = sample
    bag = export_ros2_bag(path, path.parent / "bag2")
    copy = bag / "bag2_0.mcap"
    node = _rosbag2_record(copy)
    assert list(node) == ROSBAG2_RECORD_KEYS_V5
    info = _decode_bag_metadata(node)
    assert info["relative_file_paths"] == ["bag2_0.mcap"]
    assert [f["path"] for f in info["files"]] == ["bag2_0.mcap"]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    assert list(meta) == ["rosbag2_bagfile_information"]
    assert meta["rosbag2_bagfile_information"] == node  # the folder and its file agree
    with open(path, "rb") as fh:
        source = load_index(fh, str(path))
    with open(copy, "rb") as fh:
        copied = load_index(fh, str(copy))  # a valid summary (its CRC checks), not a scan
        fh.seek(0)
        summary = make_reader(fh).get_summary()
    assert copied.complete and copied.stop_reason == ""
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.metadata_count == len(copied.metadata) == len(source.metadata)
    # Everything before the rosbag2 record is copied byte for byte.
    cut = source.metadata_indexes[-1].offset
    assert source.metadata_indexes[-1].name == "rosbag2"
    assert copy.read_bytes()[:cut] == path.read_bytes()[:cut]
    assert [(c.offset, c.length) for c in copied.chunks] == [
        (c.offset, c.length) for c in source.chunks]
    assert [m.name for m in copied.metadata] == [m.name for m in source.metadata]
    with RecordingReader(path) as a, RecordingReader(copy) as b:
        assert a.read_events().tobytes() == b.read_events().tobytes()
        assert a.summary().channels == b.summary().channels
    with open(copy, "rb") as fh:
        n = sum(1 for _ in make_reader(fh).iter_messages(log_time_order=False))
    assert n == summary.statistics.message_count


def test_our_summary_parse_equals_the_mcap_readers(sample: tuple[Path, Sample]) -> None:
    # The reader parses the summary itself (no object per chunk index); it must see what
    # the mcap package's reader sees.
    from mcap.reader import make_reader

    from evpr_dataset.recording.mcap_io import load_index

    path, _sample = sample
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
        metadata = list(make_reader(fh).iter_metadata())
        assert summary is not None and summary.statistics is not None
        idx = load_index(fh, str(path))
    assert idx.complete and len(idx.chunks) == len(summary.chunk_indexes) > 5
    for ref, ci in zip(idx.chunks, sorted(summary.chunk_indexes,
                                          key=lambda c: c.chunk_start_offset), strict=True):
        assert (ref.offset, ref.length, ref.start_ns, ref.end_ns) == (
            ci.chunk_start_offset, ci.chunk_length, ci.message_start_time, ci.message_end_time)
        assert ref.channel_ids == frozenset(ci.message_index_offsets)
    assert idx.schemas == summary.schemas and idx.channels == summary.channels
    assert idx.channel_message_counts == summary.statistics.channel_message_counts
    assert (idx.message_start_ns, idx.message_end_ns) == (
        summary.statistics.message_start_time, summary.statistics.message_end_time)
    assert [(m.name, m.metadata) for m in idx.metadata] == [
        (m.name, m.metadata) for m in metadata]


def test_a_damaged_summary_falls_back_to_a_scan(sample: tuple[Path, Sample],
                                                tmp_path: Path) -> None:
    from evpr_dataset.recording.mcap_io import load_index

    path, _sample = sample
    data = bytearray(path.read_bytes())
    summary_start = int.from_bytes(data[-37 + 9 : -37 + 17], "little")
    data[summary_start + 20] ^= 0xFF  # inside the summary: its CRC no longer matches
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with open(damaged, "rb") as fh:
        idx = load_index(fh, str(damaged))
    assert not idx.complete and idx.stop_reason == "finished file"
    with RecordingReader(path) as good, RecordingReader(damaged) as bad:
        np.testing.assert_array_equal(bad.read_events(), good.read_events())


def test_a_damaged_metadata_record_is_named(sample: tuple[Path, Sample],
                                            tmp_path: Path) -> None:
    from evpr_dataset.errors import RecordingError
    from evpr_dataset.recording.mcap_io import load_index

    path, _sample = sample
    with open(path, "rb") as fh:
        offset = load_index(fh, str(path)).metadata_indexes[0].offset
    data = bytearray(path.read_bytes())
    data[offset] = 0x7F  # no longer a metadata record
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="metadata records are corrupt"):
        RecordingReader(damaged)


@pytest.mark.parametrize("options", [
    {}, {"use_summary_offsets": False}, {"enable_crcs": False},
    {"use_statistics": False}, {"use_chunking": False},
], ids=["default", "no-summary-offsets", "no-crcs", "no-statistics", "unchunked"])
def test_summaries_of_the_mcap_writer_read_as_the_mcap_reader_reads_them(
    tmp_path: Path, options: dict[str, bool],
) -> None:
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from evpr_dataset.recording.mcap_io import load_index

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as fh:
        writer = Writer(fh, chunk_size=2048, **options)  # type: ignore[arg-type]
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema("pkg/Msg", "ros2msg", b"int32 a")
        channels = [writer.register_channel(f"/t{i}", "cdr", schema) for i in range(3)]
        for k in range(300):
            writer.add_message(channels[k % 3], log_time=10**9 + k * 1000, data=bytes(40),
                               publish_time=10**9 + k * 1000, sequence=k)
        writer.add_metadata("note", {"a": "1"})
        writer.finish()
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
        idx = load_index(fh, str(path))
    assert summary is not None
    assert idx.schemas == summary.schemas and idx.channels == summary.channels
    assert [(c.offset, c.start_ns, c.end_ns) for c in idx.chunks] == sorted(
        (c.chunk_start_offset, c.message_start_time, c.message_end_time)
        for c in summary.chunk_indexes)
    if summary.statistics is not None:
        assert idx.channel_message_counts == summary.statistics.channel_message_counts
    assert [m.name for m in idx.metadata] == ["note"]
