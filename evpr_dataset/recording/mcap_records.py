"""MCAP's record layouts, for the writer and the reader alike.

Records on the hot paths (messages, chunks, message and chunk indexes, the footer) are
packed and parsed here with ``struct``, without a record object each; the others are
built by the ``mcap`` package's record classes (:func:`record`), and the opcodes are the
package's own.  Every record is an opcode (u8), a content length (u64) and the content;
the layouts below are of the content, but for those named ``*_RECORD*``, which start with
the opcode and the length.
"""

from __future__ import annotations

import os
import struct
import zlib
from typing import IO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import McapRecord

MAGIC = b"\x89MCAP0\r\n"  # (the mcap package has it in its writer, which imports lz4)

RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time; data
MESSAGE_RECORD_HEAD = struct.Struct(RECORD_HEAD.format + MESSAGE_HEAD.format[1:])
# start, end, uncompressed size, uncompressed CRC-32; then the compression (u32-prefixed
# string) and the records (u64-prefixed)
CHUNK_HEAD = struct.Struct("<QQQI")
# channel id, byte length of the (log time u64, offset u64) entries that follow
MESSAGE_INDEX_RECORD_HEAD = struct.Struct("<BQHI")
# start, end, chunk offset and length, byte length of the (channel u16, offset u64) entries
# that follow; then the message index length, compression, compressed and uncompressed size
CHUNK_INDEX_HEAD = struct.Struct("<QQQQI")
FOOTER_RECORD = struct.Struct("<BQQQI")  # summary start, summary offsets start, summary CRC
DATA_END_RECORD = struct.Struct("<BQI")  # data section CRC
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


def record(rec: McapRecord) -> bytes:
    """Serialise one record with the ``mcap`` package's record class."""
    builder = RecordBuilder()
    rec.write(builder)
    return bytes(builder.end())


def chunk_record_head(
    start_ns: int, end_ns: int, uncompressed_size: int, crc: int, compression: str, size: int
) -> bytes:
    """Return a chunk record up to its ``size`` bytes of (compressed) records."""
    comp = compression.encode()
    length = CHUNK_HEAD.size + 4 + len(comp) + 8 + size
    return b"".join((
        RECORD_HEAD.pack(Opcode.CHUNK, length),
        CHUNK_HEAD.pack(start_ns, end_ns, uncompressed_size, crc),
        _U32.pack(len(comp)),
        comp,
        _U64.pack(size),
    ))


def parse_chunk_head(raw: bytes) -> tuple[int, int, str, int, int]:
    """Return ``(uncompressed size, crc, compression, records offset, records size)``.

    ``raw`` is a whole chunk record; raises ``struct.error`` or ``UnicodeDecodeError``
    when its head is cut short or corrupt.
    """
    _start, _end, size, crc = CHUNK_HEAD.unpack_from(raw, RECORD_HEAD.size)
    pos = RECORD_HEAD.size + CHUNK_HEAD.size
    (comp_len,) = _U32.unpack_from(raw, pos)
    compression = raw[pos + 4 : pos + 4 + comp_len].decode("utf-8")
    pos += 4 + comp_len
    (data_len,) = _U64.unpack_from(raw, pos)
    return size, crc, compression, pos + 8, data_len


def footer_record(summary: bytes | bytearray, summary_start: int, offsets_start: int) -> bytes:
    """Return the footer record of a summary section that starts at ``summary_start``.

    Its CRC covers the summary and the footer up to the CRC itself.
    """
    head = FOOTER_RECORD.pack(Opcode.FOOTER, FOOTER_RECORD.size - 9, summary_start,
                              offsets_start, 0)[:-4]
    return head + _U32.pack(zlib.crc32(head, zlib.crc32(summary)))


def read_footer(stream: IO[bytes]) -> tuple[int, int, int, int] | None:
    """Return ``(footer offset, summary start, summary offsets start, CRC)`` of a file.

    ``None`` when the file does not end with a footer and the magic.  The summary
    offsets start is 0 when the file has none.
    """
    size = stream.seek(0, os.SEEK_END)
    footer_at = size - len(MAGIC) - FOOTER_RECORD.size
    if footer_at < len(MAGIC):
        return None
    stream.seek(footer_at)
    tail = stream.read(FOOTER_RECORD.size + len(MAGIC))
    if tail[FOOTER_RECORD.size :] != MAGIC:
        return None
    opcode, length, summary_start, offsets_start, crc = FOOTER_RECORD.unpack_from(tail)
    if opcode != Opcode.FOOTER or length != FOOTER_RECORD.size - 9:
        return None
    return footer_at, summary_start, offsets_start, crc
