r"""A streaming reader of ROS 1 bags (format 2.0) that holds one chunk at a time.

rosbags' ``Reader`` loads the index of every message when it opens a bag (about 140 bytes
per message: 500 MB for an hour at 1 kHz IMU), and then seeks message by message in
time order.  Importing wants neither: it reads every message once, so this reader walks
the chunks in file order, decompresses one, yields views of its messages and drops it.
Memory is one chunk plus the connection table, whatever the bag's length.  The types,
their definitions and the deserialisation of non-event messages are still rosbags'.

The layout (wiki.ros.org/Bags/Format/2.0): ``#ROSBAG V2.0\n``, then records of
``uint32 header_len, header, uint32 data_len, data``; a header is a list of
``uint32 len, name=value`` fields, ``op`` giving the record type.  A bag header (op 3)
points to the index at the end (connections, op 7, and chunk infos, op 6); chunks (op 5,
``compression`` none/bz2/lz4) hold message records (op 2: ``conn``, ``time``) and
connection records, each followed by index records (op 4), which are skipped.  Messages
come in record order, which rosbag writes in arrival order.
"""

from __future__ import annotations

import bz2
import os
import struct
from collections.abc import Collection, Iterator
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag1,
    MessageDefinition,
    MessageDefinitionFormat,
)
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.msg import normalize_msgtype

from evpr_dataset.importers.common import ImporterError

OP_MSG_DATA, OP_BAG_HEADER, OP_INDEX_DATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = (
    2, 3, 4, 5, 6, 7)
MAGIC = b"#ROSBAG V2.0\n"
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_TIME = struct.Struct("<II")
# A message-data record header is almost always one of two 38-byte layouts: fields in
# the order op, conn, time (rosbags, rospy) or conn, op, time (the C++ recorder keeps
# them in a std::map).  Matching those with one struct call skips the generic parser on
# every message, which matters at 1 kHz IMU.
_MSG_OP_FIRST = struct.Struct("<8s9sI9sII")
_MSG_CONN_FIRST = struct.Struct("<9sI8s9sII")
_OP_FIELD = b"\x04\x00\x00\x00op=\x02"
_CONN_FIELD = b"\x09\x00\x00\x00conn="
_TIME_FIELD = b"\x0d\x00\x00\x00time="


class BagFormatError(ImporterError):
    """The bag's bytes do not follow the ROS 1 bag format (truncated or damaged)."""


def parse_header(buf: bytes | memoryview, what: str) -> dict[str, bytes]:
    """Split a record header into its ``name=value`` fields."""
    view = memoryview(buf)
    fields: dict[str, bytes] = {}
    pos = 0
    while pos < len(view):
        if pos + 4 > len(view):
            raise BagFormatError(f"{what}: a record header ends inside a field length")
        (size,) = _U32.unpack_from(view, pos)
        pos += 4
        if pos + size > len(view):
            raise BagFormatError(f"{what}: a record header field runs past its record")
        name, sep, value = bytes(view[pos : pos + size]).partition(b"=")
        if not sep:
            raise BagFormatError(f"{what}: a record header field has no '='")
        fields[name.decode("ascii", "replace")] = value
        pos += size
    return fields


def _op(fields: dict[str, bytes], what: str) -> int:
    op = fields.get("op")
    if op is None or len(op) != 1:
        raise BagFormatError(f"{what}: a record has no op field")
    return op[0]


def _read_record(fh: IO[bytes], what: str) -> tuple[dict[str, bytes], int, int]:
    """Read a record header at the file position; return it, the data offset and length."""
    raw = fh.read(4)
    if len(raw) < 4:
        raise BagFormatError(f"{what}: the file ends where a record should start")
    (hlen,) = _U32.unpack(raw)
    head = fh.read(hlen)
    size_raw = fh.read(4)
    if len(head) < hlen or len(size_raw) < 4:
        raise BagFormatError(f"{what}: the file ends inside a record header")
    fields = parse_header(head, what)
    (dlen,) = _U32.unpack(size_raw)
    return fields, fh.tell(), dlen


def _decompress(compression: bytes, data: bytes, size: int, what: str) -> bytes:
    if compression == b"none":
        return data
    try:
        if compression == b"bz2":
            out = bz2.decompress(data)
        elif compression == b"lz4":
            import lz4.frame

            out = lz4.frame.decompress(data)
        else:
            raise BagFormatError(
                f"{what}: chunk compression {compression.decode(errors='replace')!r} is not "
                "supported (none, bz2 and lz4 are)"
            )
    except (OSError, ValueError, RuntimeError) as exc:
        raise BagFormatError(f"{what}: a chunk does not decompress ({exc})") from None
    if len(out) != size:
        raise BagFormatError(f"{what}: a chunk decompresses to {len(out)} bytes, not {size}")
    return bytes(out)


class Ros1BagReader:
    """Read a ROS 1 bag chunk by chunk (the subset of rosbags' ``AnyReader`` imports use).

    Attributes ``connections`` (rosbags ``Connection`` tuples with message counts),
    ``start_time``/``end_time`` (ns) and ``message_count`` come from the bag's index;
    :meth:`messages` yields ``(connection, time_ns, payload)`` in record order and
    :meth:`deserialize` decodes a payload with rosbags' types built from the bag's own
    message definitions.
    """

    is2 = False

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._what = str(self.path)
        self._fh: IO[bytes] | None = None
        self.connections: list[Connection] = []
        self.start_time = 0
        self.end_time = 0
        self.message_count = 0
        self._data_start = 0
        self._index_pos = 0
        self._typestore: Any = None

    def __enter__(self) -> Ros1BagReader:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def open(self) -> None:
        """Read the bag header, the connections and the chunk infos (the index)."""
        try:
            self._fh = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise ImporterError(f"cannot open {self.path}: {exc.strerror}") from None
        try:
            self._read_index()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def _read_index(self) -> None:
        fh = self._fh
        assert fh is not None
        if fh.read(len(MAGIC)) != MAGIC:
            raise BagFormatError(f"{self._what} does not start with '#ROSBAG V2.0'")
        fields, data_pos, dlen = _read_record(fh, self._what)
        if _op(fields, self._what) != OP_BAG_HEADER:
            raise BagFormatError(f"{self._what}: the first record is not the bag header")
        try:
            (index_pos,) = _U64.unpack(fields["index_pos"])
            (conn_count,) = _U32.unpack(fields["conn_count"])
            (chunk_count,) = _U32.unpack(fields["chunk_count"])
        except (KeyError, struct.error):
            raise BagFormatError(f"{self._what}: the bag header lacks index fields") from None
        if fields.get("encryptor"):
            raise ImporterError(f"{self._what} is encrypted; decrypt it with rosbag first")
        self._data_start = data_pos + dlen
        size = self.path.stat().st_size
        if index_pos == 0 or index_pos >= size:
            raise BagFormatError(
                f"{self._what} has no index (index_pos={index_pos}, file size {size} B)"
            )
        self._index_pos = index_pos
        fh.seek(index_pos)
        counts: dict[int, int] = {}
        raw_conns = []
        for _ in range(conn_count):
            fields, _pos, dlen = _read_record(fh, self._what)
            if _op(fields, self._what) != OP_CONNECTION:
                raise BagFormatError(f"{self._what}: the index holds a non-connection record")
            data = fh.read(dlen)
            if len(data) < dlen:
                raise BagFormatError(f"{self._what}: the file ends inside the index")
            raw_conns.append((fields, parse_header(data, self._what)))
        start, end = None, None
        for _ in range(chunk_count):
            fields, _pos, dlen = _read_record(fh, self._what)
            if _op(fields, self._what) != OP_CHUNK_INFO:
                raise BagFormatError(f"{self._what}: the index holds a non-chunk-info record")
            data = fh.read(dlen)
            if len(data) < dlen:
                raise BagFormatError(f"{self._what}: the file ends inside the index")
            n = _U32.unpack(fields["count"])[0]
            for i in range(n):
                conn, count = struct.unpack_from("<II", data, 8 * i)
                counts[conn] = counts.get(conn, 0) + count
            if n:
                t0 = _ns(fields["start_time"])
                t1 = _ns(fields["end_time"])
                start = t0 if start is None else min(start, t0)
                end = t1 if end is None else max(end, t1)
        self.start_time = start or 0
        self.end_time = end or 0
        for fields, info in raw_conns:
            cid = _U32.unpack(fields["conn"])[0]
            topic = fields["topic"].decode()
            msgtype = normalize_msgtype(info["type"].decode())
            latching = info.get("latching")
            self.connections.append(Connection(
                cid, topic, msgtype,
                MessageDefinition(MessageDefinitionFormat.MSG,
                                  info.get("message_definition", b"").decode()),
                info.get("md5sum", b"").decode(), counts.get(cid, 0),
                ConnectionExtRosbag1(
                    info["callerid"].decode() if "callerid" in info else None,
                    int(latching) if latching not in (None, b"") else None),
                self,
            ))
        self.message_count = sum(counts.values())

    @property
    def typestore(self) -> Any:
        """Rosbags' typestore of the bag's own message definitions (built on first use)."""
        if self._typestore is None:
            types: dict[str, Any] = {}
            for conn in self.connections:
                types.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            store = get_typestore(Stores.EMPTY)
            store.register(types)
            self._typestore = store
        return self._typestore

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        """Deserialise a ROS 1 payload with rosbags."""
        return self.typestore.deserialize_ros1(raw, msgtype)

    def messages(
        self, connections: Collection[Connection] = ()
    ) -> Iterator[tuple[Connection, int, memoryview]]:
        """Yield ``(connection, bag time ns, payload view)`` of the given connections."""
        fh = self._fh
        if fh is None:
            raise ImporterError(f"{self._what} is not open")
        by_id = {c.id: c for c in (connections or self.connections)}
        fh.seek(self._data_start)
        while fh.tell() < self._index_pos:
            fields, data_pos, dlen = _read_record(fh, self._what)
            op = _op(fields, self._what)
            if op != OP_CHUNK:  # index records (and stray ones) are skipped
                fh.seek(data_pos + dlen)
                continue
            data = fh.read(dlen)
            if len(data) < dlen:
                raise BagFormatError(f"{self._what}: the file ends inside a chunk")
            try:
                size = _U32.unpack(fields["size"])[0]
            except (KeyError, struct.error):
                raise BagFormatError(f"{self._what}: a chunk header has no size") from None
            chunk = _decompress(fields.get("compression", b"none"), data, size, self._what)
            yield from self._chunk_messages(memoryview(chunk), by_id)

    def _chunk_messages(
        self, chunk: memoryview, by_id: dict[int, Connection]
    ) -> Iterator[tuple[Connection, int, memoryview]]:
        pos = 0
        end = len(chunk)
        while pos < end:
            if pos + 4 > end:
                raise BagFormatError(f"{self._what}: a chunk ends inside a record")
            (hlen,) = _U32.unpack_from(chunk, pos)
            hstart = pos + 4
            if hstart + hlen + 4 > end:
                raise BagFormatError(f"{self._what}: a chunk ends inside a record header")
            (dlen,) = _U32.unpack_from(chunk, hstart + hlen)
            dstart = hstart + hlen + 4
            if dstart + dlen > end:
                raise BagFormatError(f"{self._what}: a chunk ends inside a message")
            pos = dstart + dlen
            known = _message_header(chunk, hstart) if hlen == _MSG_OP_FIRST.size else None
            if known is None:
                fields = parse_header(chunk[hstart : hstart + hlen], self._what)
                if _op(fields, self._what) != OP_MSG_DATA:
                    continue  # connection records are repeated in chunks; the index has them
                known = _U32.unpack(fields["conn"])[0], _ns(fields["time"])
            conn = by_id.get(known[0])
            if conn is not None:
                yield conn, known[1], chunk[dstart:pos]


def _message_header(chunk: memoryview, start: int) -> tuple[int, int] | None:
    """Return ``(conn, time ns)`` when the header at ``start`` has a usual layout."""
    a, b, conn, c, sec, nsec = _MSG_OP_FIRST.unpack_from(chunk, start)
    if a == _OP_FIELD and b == _CONN_FIELD and c == _TIME_FIELD:
        return conn, sec * 1_000_000_000 + nsec
    b, conn, a, c, sec, nsec = _MSG_CONN_FIRST.unpack_from(chunk, start)
    if a == _OP_FIELD and b == _CONN_FIELD and c == _TIME_FIELD:
        return conn, sec * 1_000_000_000 + nsec
    return None


def _ns(raw: bytes) -> int:
    sec, nsec = _TIME.unpack(raw)
    return int(sec) * 1_000_000_000 + int(nsec)
