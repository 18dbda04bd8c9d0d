"""Bad input: each a clear error, never a silently wrong result."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.recording import channels as ch
from tests.conftest import random_events
from tests.recording.helpers import write_sample


def test_not_an_mcap(tmp_path: Path) -> None:
    (tmp_path / "a.mcap").write_text("t x y p\n0.1 1 2 1\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        RecordingReader(tmp_path / "a.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(RecordingError, match="empty"):
        RecordingReader(tmp_path / "empty.mcap")
    with pytest.raises(RecordingError, match="does not exist"):
        RecordingReader(tmp_path / "missing.mcap")


def _foreign(path: Path, topic: str, schema_name: str, schema_text: str) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="other")
        sid = w.register_schema(schema_name, "ros2msg", schema_text.encode())
        cid = w.register_channel(topic, "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00" + b"\x00" * 16, 1)
        w.finish()


def test_mcap_from_another_tool_without_our_channels(tmp_path: Path) -> None:
    path = tmp_path / "other.mcap"
    _foreign(path, "/chatter", "std_msgs/msg/String", "string data\n")
    with pytest.raises(RecordingError, match=r"none of our channels.*\/chatter"):
        RecordingReader(path)


def test_schema_mismatch(tmp_path: Path) -> None:
    path = tmp_path / "mismatch.mcap"
    _foreign(
        path, "/dvs/events", "event_camera_msgs/msg/EventPacket", "uint32 height\nuint8[] events\n"
    )
    with pytest.raises(RecordingError, match="schema mismatch on /dvs/events"):
        RecordingReader(path)
    path2 = tmp_path / "wrongtype.mcap"
    _foreign(path2, "/dvs/events", "dvs_msgs/msg/EventArray", "uint32 height\n")
    with pytest.raises(RecordingError, match="expected event_camera_msgs/msg/EventPacket"):
        RecordingReader(path2)


def _finished(path: Path, n: int = 200_000) -> np.ndarray:
    events = random_events(n, span_us=5_000_000)
    with RecordingWriter(path, chunk_bytes=64 * 1024) as rec:
        rec.write_events(events)
    return events


@pytest.mark.parametrize("keep", [0.999, 0.7, 0.31, 0.05])
def test_truncated_file_reads_up_to_its_last_complete_chunk(tmp_path: Path, keep: float) -> None:
    full = tmp_path / "full.mcap"
    events = _finished(full)
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: int(len(data) * keep)])
    with RecordingReader(cut) as rec:
        assert not rec.complete
        got = rec.read_events()
        summary = rec.summary()
    assert 0 < got.size <= events.size
    assert np.array_equal(got, events[: got.size])  # a prefix, nothing invented or reordered
    assert summary.events == got.size and not summary.complete
    if keep < 0.9:
        assert got.size < events.size


def test_corrupt_chunk_is_detected(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    _finished(path, 100_000)
    with RecordingReader(path) as rec:
        ref = rec._index.chunks[3]
    data = bytearray(path.read_bytes())
    mid = ref.offset + ref.length // 2
    data[mid : mid + 8] = bytes(8)
    path.write_bytes(bytes(data))
    with RecordingReader(path) as rec, pytest.raises(RecordingError, match="corrupt"):
        rec.read_events()


def test_foreign_libcaer_topic_is_found_by_type(tmp_path: Path) -> None:
    """libcaer_driver publishes on /event_camera/events: found by its message type."""
    from evpr_dataset.recording import messages as msgs

    path = tmp_path / "driver.mcap"
    events = random_events(3000, span_us=900)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="libcaer_driver")
        sid = w.register_schema(
            ch.EVENTS.msgtype, "ros2msg", ch.schema_text(ch.EVENTS.msgtype).encode()
        )
        cid = w.register_channel("/event_camera/events", "cdr", sid)
        data = msgs.pack_event_packet(events, seq=0, sensor_size=(346, 260), frame_id="cam")
        w.add_message(cid, int(events["t"][0]) * 1000, data, int(events["t"][0]) * 1000)
        w.finish()
    with RecordingReader(path) as rec:
        assert rec.topics["events"] == "/event_camera/events"
        assert rec.sensor_size == (346, 260)
        assert np.array_equal(rec.read_events(), events)


def test_disk_full_is_a_recording_error(tmp_path: Path) -> None:
    """A write failure (here /dev/full) names the file and the way out."""
    full = Path("/dev/full")
    if not full.exists():
        pytest.skip("/dev/full is not available")
    with pytest.raises(RecordingError, match="cannot write"):
        rec = RecordingWriter(full, overwrite=True)
        rec.write_events(random_events(200_000))
        rec.close()


def _cut_sizes(path: Path) -> list[int]:
    """Sizes a recording cut short before its first complete chunk may have."""
    from evpr_dataset.recording.mcap_io import load_index

    with open(path, "rb") as fh:
        first = load_index(fh, str(path)).chunks[0]
    # Inside the magic, right after it, inside the first definitions, with every
    # definition but no chunk, and inside the first chunk.
    return [5, 8, 1000, first.offset, first.offset + first.length // 2]


def test_a_file_cut_before_its_first_chunk_is_called_truncated(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    write_sample(full, chunk_bytes=64 * 1024)
    data = full.read_bytes()
    for size in _cut_sizes(full):
        cut = tmp_path / f"cut{size}.mcap"
        cut.write_bytes(data[:size])
        with pytest.raises(RecordingError) as caught:
            RecordingReader(cut)
        message = str(caught.value)
        assert message.startswith(f"{cut} is truncated: it ends after {size:,} bytes"), message
        assert "none of our channels" not in message and "import" not in message
        assert "`evpr-dataset recover` keeps only complete chunks" in message
        assert "cannot restore anything" in message


def test_a_foreign_file_without_a_footer_is_not_called_truncated(tmp_path: Path) -> None:
    """Another tool's file cut short still says whose channels it lacks."""
    path = tmp_path / "other.mcap"
    _foreign(path, "/chatter", "std_msgs/msg/String", "string data\n")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-30])  # no footer: read by a scan
    with pytest.raises(RecordingError, match=r"none of our channels.*\/chatter"):
        RecordingReader(cut)


def test_recording_is_finished_reads_only_the_end(tmp_path: Path) -> None:
    from evpr_dataset.recording import recording_is_finished

    full = tmp_path / "full.mcap"
    write_sample(full, chunk_bytes=64 * 1024)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:-100])
    (tmp_path / "text.mcap").write_text("t x y p\n")
    assert recording_is_finished(full)
    assert not recording_is_finished(cut)
    assert not recording_is_finished(tmp_path / "text.mcap")
    assert not recording_is_finished(tmp_path / "missing.mcap")
