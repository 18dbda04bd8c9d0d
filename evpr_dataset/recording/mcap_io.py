"""Low-level MCAP access: the file's index, chunk reading and a truncation-tolerant scan.

The ``mcap`` package parses the summary of a finished file.  Reading message payloads goes
through this module instead: a chunk is read and decompressed once and its message
records are located with ``struct`` (no record objects per message), which is what makes
reading tens of millions of events per second possible.  The same record walker also scans
files without a summary (a writer that was killed), stopping at the first incomplete
record, so such files stay readable up to their last complete chunk.
"""

from __future__ import annotations

import io
import os
import struct
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import IO

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Metadata, MetadataIndex, Schema, Statistics

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording.mcap_records import (
    CHUNK_HEAD,
    CHUNK_INDEX_HEAD,
    FOOTER_RECORD,
    MAGIC,
    MESSAGE_HEAD,
    RECORD_HEAD,
    parse_chunk_head,
    read_footer,
)

# Plain ints for the loops over every record of a chunk (an enum member is looked up each time).
_OP_MESSAGE = int(Opcode.MESSAGE)
_CHANNEL_ID = struct.Struct("<H")  # a message record's first field


@dataclass(frozen=True, slots=True)
class ChunkRef:
    """Where one chunk lies and what it covers (slots: a reader holds one per chunk)."""

    offset: int  # of the chunk record's opcode byte
    length: int  # of the whole record, opcode and length included
    start_ns: int
    end_ns: int
    channel_ids: frozenset[int] | None  # None when unknown (scanned files)


@dataclass
class McapIndex:
    """What a reader needs to know of a file before reading messages."""

    complete: bool
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    channel_message_counts: dict[int, int] | None = None
    has_statistics: bool = False
    message_start_ns: int | None = None
    message_end_ns: int | None = None
    loose_messages: bool = False  # messages outside chunks (other writers)
    stop_reason: str = ""  # why a scan of an incomplete file stopped


NOTHING_TO_RECOVER = (
    "`evpr-dataset recover` keeps only complete chunks and this file has none, so it cannot "
    "restore anything; copy the file again if a whole original exists"
)
"""What a message about a file with no readable content says of ``recover``."""


def truncated_error(what: str, size: int, where: str) -> RecordingError:
    """Return the error for a recording cut short before anything in it could be read.

    ``where`` says where the file ends, e.g. ``"inside the MCAP magic"``.
    """
    return RecordingError(
        f"{what} is truncated: it ends after {size:,} bytes, {where}, so nothing in it can "
        f"be read (a recording cut short: its writer killed, a full disk or an interrupted "
        f"copy); {NOTHING_TO_RECOVER}"
    )


def check_magic(stream: IO[bytes], what: str) -> None:
    """Raise :class:`RecordingError` unless ``stream`` starts with the MCAP magic."""
    stream.seek(0)
    head = stream.read(len(MAGIC))
    if head != MAGIC:
        if head and MAGIC.startswith(head):  # cut inside the magic: not another format
            raise truncated_error(what, len(head), "inside the MCAP magic")
        hint = " (it is empty)" if not head else ""
        raise RecordingError(
            f"{what} is not an MCAP file{hint}: it does not start with the MCAP magic bytes; "
            "import other formats with `evpr-dataset import`"
        )


def load_index(stream: IO[bytes], what: str) -> McapIndex:
    """Read the summary of a finished file, or scan an unfinished one."""
    check_magic(stream, what)
    idx = _read_summary(stream, what)
    if idx is None or (not idx.chunks and not idx.has_statistics):
        return scan(stream, what)
    # Files whose statistics count more messages than their chunks index were written
    # without chunking for some channels; those are only found by a scan.
    if not idx.chunks and idx.channel_message_counts:
        scanned = scan(stream, what)
        scanned.complete = True
        scanned.channel_message_counts = idx.channel_message_counts
        return scanned
    return idx


def is_finished(stream: IO[bytes], what: str) -> bool:
    """Whether ``stream`` is an MCAP file with a valid summary (reads only its end)."""
    try:
        stream.seek(0)
        if stream.read(len(MAGIC)) != MAGIC:
            return False
        idx = _read_summary(stream, what)
    except (RecordingError, OSError):
        return False
    return idx is not None and bool(idx.chunks or idx.has_statistics)


def _read_summary(stream: IO[bytes], what: str) -> McapIndex | None:
    """Read a finished file's summary section (None: no valid footer or summary).

    Parsed here rather than by the ``mcap`` package's reader, which builds an object per
    chunk index (~0.7 KiB each, ~250 MB for an hour at the camera's full rate) where a
    chunk reference is all a reader needs.  The summary CRC is checked when present.
    """
    try:
        footer = read_footer(stream)
        if footer is None:
            return None
        footer_at, summary_start, offsets_start, crc = footer
        end = offsets_start or footer_at
        if summary_start == 0 or not len(MAGIC) <= summary_start <= end <= footer_at:
            return None
        stream.seek(summary_start)
        summary = stream.read(footer_at - summary_start + FOOTER_RECORD.size - 4)
        if crc and zlib.crc32(summary) != crc:  # the summary, and the footer up to its CRC
            return None
        idx = _parse_summary(memoryview(summary)[: end - summary_start])
        idx.metadata = [_read_metadata(stream, m) for m in idx.metadata_indexes]
    except (McapError, struct.error, EOFError, ValueError, KeyError, UnicodeDecodeError,
            OSError) as exc:
        if isinstance(exc, _MetadataError):
            raise RecordingError(f"{what}: its metadata records are corrupt ({exc})") from exc
        return None
    return idx


class _MetadataError(ValueError):
    """A metadata record the summary points to cannot be read."""


def _parse_summary(section: memoryview) -> McapIndex:
    idx = McapIndex(complete=True)
    channel_sets: dict[frozenset[int], frozenset[int]] = {}  # one set object per mix
    id_formats: dict[int, struct.Struct] = {}
    pos, end = 0, len(section)
    while pos + RECORD_HEAD.size <= end:
        opcode, length = RECORD_HEAD.unpack_from(section, pos)
        body, pos = pos + RECORD_HEAD.size, pos + RECORD_HEAD.size + length
        if pos > end:
            raise ValueError("a summary record runs past the summary's end")
        if opcode == Opcode.CHUNK_INDEX:
            start_ns, end_ns, offset, chunk_len, map_len = CHUNK_INDEX_HEAD.unpack_from(
                section, body)
            n = map_len // 10
            ids: frozenset[int] | None = None
            if n:
                fmt = id_formats.get(n)
                if fmt is None:  # the channel ids of n (u16 id, u64 offset) entries
                    fmt = id_formats[n] = struct.Struct("<" + "H8x" * n)
                found = frozenset(fmt.unpack_from(section, body + CHUNK_INDEX_HEAD.size))
                ids = channel_sets.setdefault(found, found)
            idx.chunks.append(ChunkRef(offset, chunk_len, start_ns, end_ns, ids))
            continue
        content = ReadDataStream(io.BytesIO(section[body:pos].tobytes()))
        if _read_definition(idx, opcode, content):
            continue
        if opcode == Opcode.STATISTICS:
            stats = Statistics.read(content)
            idx.has_statistics = True
            idx.channel_message_counts = dict(stats.channel_message_counts)
            idx.message_start_ns = stats.message_start_time
            idx.message_end_ns = stats.message_end_time
        elif opcode == Opcode.METADATA_INDEX:
            idx.metadata_indexes.append(MetadataIndex.read(content))
    idx.chunks.sort(key=lambda c: c.offset)
    return idx


def _read_definition(idx: McapIndex, opcode: int, content: ReadDataStream) -> bool:
    """Add a Schema or Channel record to ``idx``; False for any other record."""
    if opcode == Opcode.SCHEMA:
        schema = Schema.read(content)
        idx.schemas[schema.id] = schema
    elif opcode == Opcode.CHANNEL:
        channel = Channel.read(content)
        idx.channels[channel.id] = channel
    else:
        return False
    return True


def _read_metadata(stream: IO[bytes], index: MetadataIndex) -> Metadata:
    stream.seek(index.offset)
    raw = stream.read(index.length)
    try:
        opcode, length = RECORD_HEAD.unpack_from(raw)
        if opcode != Opcode.METADATA or len(raw) < RECORD_HEAD.size + length:
            raise ValueError(f"no metadata record at byte {index.offset}")
        record: Metadata = Metadata.read(ReadDataStream(io.BytesIO(raw[RECORD_HEAD.size :])))
        return record
    except (McapError, struct.error, EOFError, ValueError, UnicodeDecodeError) as exc:
        raise _MetadataError(str(exc)) from exc


def _records(stream: IO[bytes], start: int) -> Iterator[tuple[int, int, int, bytes]]:
    """Yield ``(offset, opcode, record length, content)``; stop at the first short record."""
    stream.seek(start)
    offset = start
    while True:
        head = stream.read(RECORD_HEAD.size)
        if len(head) < RECORD_HEAD.size:
            return
        opcode, length = RECORD_HEAD.unpack(head)
        content = stream.read(length)
        if len(content) < length:
            return
        yield offset, opcode, RECORD_HEAD.size + length, content
        offset += RECORD_HEAD.size + length


def scan(stream: IO[bytes], what: str) -> McapIndex:
    """Walk a file record by record (no summary needed), tolerating a truncated tail."""
    idx = McapIndex(complete=False)
    counts: dict[int, int] = {}
    idx.stop_reason = "end of file without a footer (the writer did not finish)"
    for offset, opcode, length, content in _records(stream, len(MAGIC)):
        rds = ReadDataStream(io.BytesIO(content))
        try:
            if _read_definition(idx, opcode, rds):
                pass
            elif opcode == Opcode.METADATA:
                idx.metadata.append(Metadata.read(rds))
            elif opcode == Opcode.CHUNK:
                start_ns, end_ns, _, _ = CHUNK_HEAD.unpack_from(content)
                ref = ChunkRef(offset, length, start_ns, end_ns, None)
                records = decompress_chunk(stream, ref, what, verify_crc=True)
                _scan_chunk(records, idx, counts)
                idx.chunks.append(ref)
            elif opcode == Opcode.MESSAGE:
                idx.loose_messages = True
                (ch_id,) = _CHANNEL_ID.unpack_from(content)
                counts[ch_id] = counts.get(ch_id, 0) + 1
            elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                idx.stop_reason = "finished file"
                break
        except (
            RecordingError,
            McapError,
            struct.error,
            EOFError,
            ValueError,
            zstandard.ZstdError,
        ) as exc:
            idx.stop_reason = f"corrupt record at byte {offset}: {exc}"
            break
        finally:
            stream.seek(offset + length)
    idx.channel_message_counts = counts
    starts = [c.start_ns for c in idx.chunks]
    ends = [c.end_ns for c in idx.chunks]
    idx.message_start_ns = min(starts) if starts else None
    idx.message_end_ns = max(ends) if ends else None
    return idx


def _scan_chunk(records: bytes, idx: McapIndex, counts: dict[int, int]) -> None:
    """Count a chunk's messages and collect the schemas and channels written inside it."""
    pos = 0
    while pos + RECORD_HEAD.size <= len(records):
        opcode, length = RECORD_HEAD.unpack_from(records, pos)
        body = records[pos + RECORD_HEAD.size : pos + RECORD_HEAD.size + length]
        pos += RECORD_HEAD.size + length
        if len(body) < length:
            raise RecordingError("a record inside a chunk runs past the chunk's end; corrupt")
        if opcode == _OP_MESSAGE:
            (ch_id,) = _CHANNEL_ID.unpack_from(body)
            counts[ch_id] = counts.get(ch_id, 0) + 1
        else:
            _read_definition(idx, opcode, ReadDataStream(io.BytesIO(body)))


# One decompression context per thread: zstd contexts are not safe to share.
_tls = threading.local()


class _ThreadLocalDctx:
    def decompress(self, data: memoryview, max_output_size: int) -> bytes:
        dctx = getattr(_tls, "dctx", None)
        if dctx is None:
            dctx = _tls.dctx = zstandard.ZstdDecompressor()
        out: bytes = dctx.decompress(data, max_output_size=max_output_size)
        return out


_DCTX = _ThreadLocalDctx()


def decompress_chunk(stream: IO[bytes], ref: ChunkRef, what: str, *, verify_crc: bool) -> bytes:
    """Read one chunk record and return its decompressed records.

    Uses ``os.pread`` on the file descriptor, so worker threads may call it concurrently
    with each other and with the reading thread.
    """
    try:
        raw = os.pread(stream.fileno(), ref.length, ref.offset)
    except (OSError, io.UnsupportedOperation):
        stream.seek(ref.offset)
        raw = stream.read(ref.length)
    if len(raw) < ref.length:
        raise RecordingError(f"{what}: chunk at byte {ref.offset} is truncated")
    try:
        size, crc, compression, pos, data_len = parse_chunk_head(raw)
    except (struct.error, UnicodeDecodeError) as exc:
        raise RecordingError(f"{what}: chunk at byte {ref.offset} is corrupt ({exc})") from exc
    data = memoryview(raw)[pos : pos + data_len]
    if len(data) < data_len:
        raise RecordingError(f"{what}: chunk at byte {ref.offset} is truncated")
    try:
        if compression == "zstd":
            out = _DCTX.decompress(data, max_output_size=size)
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.decompress(bytes(data))
        elif compression == "":
            out = bytes(data)
        else:
            raise RecordingError(f"{what}: chunk compression {compression!r} is unknown")
    except (zstandard.ZstdError, RuntimeError) as exc:
        raise RecordingError(
            f"{what}: chunk at byte {ref.offset} does not decompress ({exc}); the file is "
            "corrupt — `evpr-dataset recover` keeps the chunks before it"
        ) from exc
    if len(out) != size:
        raise RecordingError(
            f"{what}: chunk at byte {ref.offset} decompressed to {len(out)} bytes, "
            f"expected {size}; the file is corrupt"
        )
    if verify_crc and crc and zlib.crc32(out) != crc:
        raise RecordingError(
            f"{what}: chunk at byte {ref.offset} fails its CRC check; the file is corrupt"
        )
    return out


def iter_messages_in(
    records: bytes,
) -> Iterator[tuple[int, int, int, int, int, int, bytes]]:
    """Yield ``(channel, sequence, log_ns, publish_ns, lo, hi, records)`` per message.

    ``records[lo:hi]`` is the payload; slicing is left to the caller so that skipped
    messages cost nothing.
    """
    pos = 0
    end = len(records)
    unpack_rec = RECORD_HEAD.unpack_from
    unpack_msg = MESSAGE_HEAD.unpack_from
    head_size, msg_size, op_message = RECORD_HEAD.size, MESSAGE_HEAD.size, _OP_MESSAGE
    while pos + head_size <= end:
        opcode, length = unpack_rec(records, pos)
        body = pos + head_size
        pos = body + length
        if pos > end:
            raise RecordingError("a record inside a chunk runs past the chunk's end; corrupt")
        if opcode == op_message:
            ch_id, seq, log_ns, pub_ns = unpack_msg(records, body)
            yield ch_id, seq, log_ns, pub_ns, body + msg_size, pos, records


def iter_loose_messages(
    stream: IO[bytes],
) -> Iterator[tuple[int, int, int, int, int, int, bytes]]:
    """Yield messages stored outside chunks (unchunked files from other writers)."""
    for _offset, opcode, _length, content in _records(stream, len(MAGIC)):
        if opcode == Opcode.MESSAGE:
            ch_id, seq, log_ns, pub_ns = MESSAGE_HEAD.unpack_from(content)
            yield ch_id, seq, log_ns, pub_ns, MESSAGE_HEAD.size, len(content), content
        elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
            return
