from __future__ import annotations

from pathlib import Path

import pytest

from evpr_dataset.importers import ImporterError, import_bag
from evpr_dataset.importers.ros1bag import BagFormatError, Ros1BagReader, parse_header
from tests.importers.helpers import write_bag


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_reader_yields_what_rosbags_reads(tmp_path: Path, compression: str | None) -> None:
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "b.bag"
    write_bag(bag, n_events=3000, compression=compression)
    with AnyReader([bag]) as ref:
        want = [(c.topic, t, bytes(raw)) for c, t, raw in ref.messages()]
        ref_conns = {c.topic: (c.msgtype, c.digest, c.msgcount, c.msgdef.data)
                     for c in ref.connections}
        ref_times = (ref.start_time, ref.end_time, ref.message_count)
    with Ros1BagReader(bag) as reader:
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
        conns = {c.topic: (c.msgtype, c.digest, c.msgcount, c.msgdef.data)
                 for c in reader.connections}
        times = (reader.start_time, reader.end_time + 1, reader.message_count)
        imu = next(c for c in reader.connections if c.topic == "/dvs/imu")
        sample = next(raw for c, _t, raw in reader.messages([imu]))
        assert reader.deserialize(sample, imu.msgtype).header.frame_id == "base_link"
    assert got == want  # this bag was written in time order, so both orders agree
    assert conns == ref_conns and times == ref_times


def test_reader_refuses_damaged_bags(tmp_path: Path) -> None:
    bag = tmp_path / "b.bag"
    write_bag(bag, n_events=3000, frames=(), n_imu=0, camera_info=False)
    data = bag.read_bytes()
    wrong = tmp_path / "magic.bag"
    wrong.write_bytes(b"#ROSBAG V1.2\n" + data[13:])
    with pytest.raises(BagFormatError, match="does not start"), Ros1BagReader(wrong):
        pass
    # A damaged record inside a chunk: the import names the file and the fix.
    pos = data.index(b"op=\x02")
    broken = tmp_path / "broken.bag"
    broken.write_bytes(data[: pos - 8] + b"\xff\xff\xff\x7f" + data[pos - 4:])
    with pytest.raises(ImporterError, match=r"broken.bag is corrupt.*rosbag\s+reindex"):
        import_bag(broken, tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists()


def test_header_fields_parse() -> None:
    raw = b"".join(len(f).to_bytes(4, "little") + f for f in (b"op=\x05", b"size=abcd"))
    assert parse_header(raw, "x") == {"op": b"\x05", "size": b"abcd"}
    with pytest.raises(BagFormatError, match="no '='"):
        parse_header(b"\x03\x00\x00\x00abc", "x")
    with pytest.raises(BagFormatError, match="runs past"):
        parse_header(b"\x09\x00\x00\x00abc", "x")


@pytest.mark.parametrize("order", ["conn-op-time", "time-conn-op"])
def test_message_headers_in_any_field_order_read_the_same(tmp_path: Path, order: str) -> None:
    # rosbags writes op, conn, time; the C++ recorder writes conn, op, time (a std::map);
    # any other order must still be read by the generic header parser.
    import re

    bag = tmp_path / "b.bag"
    write_bag(bag, n_events=3000, compression=None)
    pattern = re.compile(
        rb"(\x04\x00\x00\x00op=\x02)(\x09\x00\x00\x00conn=.{4})(\x0d\x00\x00\x00time=.{8})",
        re.S,
    )

    def reorder(m: re.Match[bytes]) -> bytes:
        op, conn, time = m.groups()
        return conn + op + time if order == "conn-op-time" else time + conn + op

    data, n = pattern.subn(reorder, bag.read_bytes())
    assert n > 10
    other = tmp_path / "reordered.bag"
    other.write_bytes(data)
    with Ros1BagReader(bag) as a, Ros1BagReader(other) as b:
        want = [(c.topic, t, bytes(raw)) for c, t, raw in a.messages()]
        got = [(c.topic, t, bytes(raw)) for c, t, raw in b.messages()]
    assert got == want
