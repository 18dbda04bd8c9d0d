"""An MCAP writer that compresses chunks on worker threads.

The ``mcap`` package's writer compresses each chunk on the calling thread at zstd's
default level, which caps event recording near 20 M events/s here.  Event payloads are
high-entropy 8-byte words, where zstd spends its time per match: its ``fast`` strategy
with a 5-byte minimum match and a small hash table packs them as small as level 3 (≈4.65
bytes/event on realistic streams) about 35 % faster, and the chunks decompress as fast
as level 3's.  (A 4-byte minimum saves another 7 % of size but costs 15 % more to
compress and 20 % more to decompress; on a two-core laptop that is the difference
between keeping up and not.)  Running it on worker threads (zstd releases the GIL)
overlaps compression with packing.  Output is a standard MCAP file: record
serialisation is done by the ``mcap`` package's record classes, and any zstd decoder
reads the chunks.

Chunks are assembled without copying payloads twice: messages are kept as the list of
buffers they arrived in (a payload may be a view of the caller's array) and joined once,
on the worker that compresses them.

Records reach the file in submission order, so offsets in the indexes (counted on the
calling thread) are exact.  The writing itself is done by one I/O thread: a ``write``
into the page cache can block for milliseconds when the kernel is flushing, and the
caller should be packing the next chunk meanwhile.  At most :data:`IO_QUEUE_BYTES` wait
for it; a failed write (a full disk) is raised on the next call, and by ``flush`` and
``finish``, which wait until everything is written.
"""

from __future__ import annotations

import contextlib
import os
import struct
import sys
import threading
import zlib
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import IO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from evpr_dataset.errors import RecordingError

MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_FOOTER, _OP_STATISTICS, _OP_CHUNK_INDEX, _OP_METADATA_INDEX = 0x02, 0x0B, 0x08, 0x0D
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start, end, size, crc


def _zstd_params() -> zstandard.ZstdCompressionParameters:
    # Measured on libcaer payloads of synthetic street scenes (benchmarks/recording_io.py):
    # smaller and faster than the default level 3; see the module docstring.
    return zstandard.ZstdCompressionParameters(
        write_checksum=True,
        window_log=20,
        hash_log=11,
        chain_log=13,
        search_log=1,
        min_match=5,
        target_length=0,
        strategy=zstandard.STRATEGY_FAST,
    )


_local = threading.local()
_NO_TIME = 1 << 64
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel, records length
_OP_MESSAGE_INDEX = 0x07


def _compress(parts: list[bytes | memoryview], compression: str) -> tuple[bytes, int]:
    """Join and compress one chunk's records; returns ``(data, crc32 of the records or 0)``.

    The records arrive as the list of buffers they were added as (message headers and
    payload views), so the one copy that assembles the chunk happens here, on the worker.

    zstd chunks carry zstd's own content checksum (XXH64, checked by every zstd decoder
    and several times cheaper than CRC-32), so their MCAP CRC is left at 0, which the
    format defines as "not computed". Other chunks get the CRC-32.
    """
    records = b"".join(parts)
    if compression == "zstd":
        cctx = getattr(_local, "cctx", None)
        if cctx is None:
            cctx = _local.cctx = zstandard.ZstdCompressor(compression_params=_zstd_params())
        return cctx.compress(records), 0
    crc = zlib.crc32(records)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress(records), crc
    return records, crc


@dataclass
class _OpenChunk:
    parts: list[bytes | memoryview] = field(default_factory=list)
    size: int = 0
    start_ns: int = _NO_TIME
    end_ns: int = -1
    count: int = 0
    # per channel: log time, offset, log time, offset, ... (flat: one list append per message)
    index: dict[int, list[int]] = field(default_factory=dict)


@dataclass
class _PendingChunk:
    future: Future[tuple[bytes, int]]
    uncompressed_size: int
    start_ns: int
    end_ns: int
    index: dict[int, list[int]]


BACKGROUND_NICENESS = 5
"""How much nicer than the caller the compression and I/O threads run (Linux only).

They do throughput work with queues in front of them; the threads that must answer in
time (a camera driver's USB reader) should win the cores when both want them."""


def _lower_priority() -> None:
    """Make the calling thread nicer by :data:`BACKGROUND_NICENESS`, where the OS allows."""
    if sys.platform != "linux":
        return  # elsewhere setpriority(PRIO_PROCESS) would renice the whole process
    with contextlib.suppress(OSError):
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid)
                       + BACKGROUND_NICENESS)


IO_QUEUE_BYTES = 64 * 1024 * 1024
"""Bytes that may wait for the I/O thread before the calling thread waits for it."""


class _FileWriterThread:
    """Write byte strings to a stream in order, on a thread of its own."""

    def __init__(self, stream: IO[bytes]) -> None:
        self._stream = stream
        self._items: deque[bytes | memoryview] = deque()
        self._bytes = 0
        self._cv = threading.Condition()
        self._closing = False
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="mcap-io", daemon=True)
        self._thread.start()

    def put(self, data: bytes | memoryview) -> None:
        """Queue ``data`` (waits while :data:`IO_QUEUE_BYTES` are already queued)."""
        with self._cv:
            while self._bytes > IO_QUEUE_BYTES and self.error is None:
                self._cv.wait()
            self._items.append(data)
            self._bytes += len(data)
            self._cv.notify_all()

    def wait_written(self) -> None:
        """Return once everything queued is written (or a write failed)."""
        with self._cv:
            while self._items and self.error is None:
                self._cv.wait()

    def close(self) -> None:
        """Write what is queued, then end the thread."""
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        self._thread.join()

    def _run(self) -> None:
        _lower_priority()
        while True:
            with self._cv:
                while not self._items and not self._closing:
                    self._cv.wait()
                if not self._items:
                    return
                data = self._items[0]
            try:
                if self.error is None:
                    self._stream.write(data)
            except Exception as exc:  # a full disk, or a stream closed under it
                self.error = exc
            with self._cv:
                self._items.popleft()
                self._bytes -= len(data)
                self._cv.notify_all()


class McapFileWriter:
    """Write one MCAP file: schemas, channels, chunked messages, metadata, full summary."""

    def __init__(
        self,
        stream: IO[bytes],
        *,
        profile: str,
        library: str,
        chunk_bytes: int = 1 << 20,
        compression: str = "zstd",
        workers: int = 2,
        max_pending: int = 4,
    ) -> None:
        self._stream = stream
        self._chunk_bytes = chunk_bytes
        self._compression = compression
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="mcap-zstd",
                                        initializer=_lower_priority)
        self._max_pending = max_pending
        self._queue: deque[_PendingChunk | bytes | tuple[bytes, str]] = deque()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        # The summary's chunk indexes, serialised as they are made: a file holds one per
        # MiB of messages, and as objects they would cost ~1.5 KiB each (0.5 GB for an
        # hour at the camera's full rate); as records, ~100 bytes.
        self._chunk_indexes = bytearray()
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(
            attachment_count=0,
            channel_count=0,
            channel_message_counts={},
            chunk_count=0,
            message_count=0,
            message_end_time=0,
            message_start_time=0,
            metadata_count=0,
            schema_count=0,
        )
        self._chunk = _OpenChunk()
        self._offset = 0
        self._finished = False
        self._io = _FileWriterThread(stream)
        self._write(MAGIC)
        self._write(_record(Header(profile=profile, library=library)))

    # --- low level ----------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        self._check_io()
        self._io.put(data)
        self._offset += len(data)

    def _check_io(self) -> None:
        """Raise the I/O thread's write failure, if there was one."""
        exc = self._io.error
        if exc is not None:
            name = getattr(self._stream, "name", "the recording")
            raise RecordingError(
                f"cannot write {name}: {getattr(exc, 'strerror', None) or exc}; free disk space "
                "or choose another "
                "location (what was written so far can be recovered with `evpr-dataset recover`)"
            ) from exc

    def _drain(self, *, block: bool) -> None:
        """Write queued items in order; wait for compression when ``block`` or queue full."""
        while self._queue:
            head = self._queue[0]
            if isinstance(head, _PendingChunk):
                if not (block or len(self._queue) > self._max_pending or head.future.done()):
                    return
                data, crc = head.future.result()
                self._queue.popleft()
                self._write_chunk(head, data, crc)
            elif isinstance(head, tuple):  # (metadata record, name)
                self._queue.popleft()
                record, name = head
                self._metadata_indexes.append(
                    MetadataIndex(offset=self._offset, length=len(record), name=name)
                )
                self._write(record)
            else:
                self._queue.popleft()
                self._write(head)

    def _write_chunk(self, chunk: _PendingChunk, data: bytes, crc: int) -> None:
        comp = self._compression if self._compression != "none" else ""
        content_len = 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(data)
        start = self._offset
        self._write(
            _CHUNK_HEAD.pack(
                _OP_CHUNK, content_len, chunk.start_ns, chunk.end_ns, chunk.uncompressed_size, crc
            )
            + struct.pack("<I", len(comp))
            + comp.encode()
            + struct.pack("<Q", len(data))
        )
        self._write(data)
        chunk_length = self._offset - start
        index_start = self._offset
        offsets: dict[int, int] = {}
        parts: list[bytes] = []
        pos = index_start
        for ch_id in sorted(chunk.index):
            entries = np.array(chunk.index[ch_id], dtype="<u8").tobytes()
            offsets[ch_id] = pos
            head = _MESSAGE_INDEX_HEAD.pack(
                _OP_MESSAGE_INDEX, 6 + len(entries), ch_id, len(entries)
            )
            parts += (head, entries)
            pos += len(head) + len(entries)
        index_bytes = b"".join(parts)
        self._write(index_bytes)
        self._chunk_indexes += _record(
            ChunkIndex(
                message_start_time=chunk.start_ns,
                message_end_time=chunk.end_ns,
                chunk_start_offset=start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=len(index_bytes),
                compression=comp,
                compressed_size=len(data),
                uncompressed_size=chunk.uncompressed_size,
            )
        )
        self._stats.chunk_count += 1

    def _finalize_chunk(self) -> None:
        chunk = self._chunk
        if not chunk.count:
            return
        stats = self._stats
        if stats.message_count == 0:
            stats.message_start_time, stats.message_end_time = chunk.start_ns, chunk.end_ns
        else:
            stats.message_start_time = min(stats.message_start_time, chunk.start_ns)
            stats.message_end_time = max(stats.message_end_time, chunk.end_ns)
        stats.message_count += chunk.count
        for ch_id, entries in chunk.index.items():
            stats.channel_message_counts[ch_id] += len(entries) // 2
        future = self._pool.submit(_compress, chunk.parts, self._compression)
        self._queue.append(
            _PendingChunk(future, chunk.size, chunk.start_ns, chunk.end_ns, chunk.index)
        )
        self._chunk = _OpenChunk()
        self._drain(block=False)

    # --- public -------------------------------------------------------------------------

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema record; returns its id (from 1)."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas[schema.id] = schema
        self._stats.schema_count += 1
        self._queue.append(_record(schema))
        return schema.id

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        """Add a channel record; returns its id (from 1)."""
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            metadata=dict(metadata),
            schema_id=schema_id,
        )
        self._channels[channel.id] = channel
        self._stats.channel_count += 1
        self._stats.channel_message_counts[channel.id] = 0
        self._queue.append(_record(channel))
        return channel.id

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        data: bytes | tuple[bytes, memoryview],
        publish_time: int,
        sequence: int = 0,
    ) -> None:
        """Append a message to the open chunk (compressed once the chunk is full).

        ``data`` is the serialised message, or ``(head, body)`` whose concatenation is:
        the body (a view of a large payload) is then copied only once, into the chunk.
        The caller must not modify a body's memory after handing it over.
        """
        chunk = self._chunk
        offset = chunk.size
        if isinstance(data, tuple):
            head, body = data
            n = len(head) + body.nbytes
            chunk.parts += (
                _MESSAGE.pack(_OP_MESSAGE, 22 + n, channel_id, sequence, log_time, publish_time),
                head,
                body,
            )
        else:
            n = len(data)
            chunk.parts += (
                _MESSAGE.pack(_OP_MESSAGE, 22 + n, channel_id, sequence, log_time, publish_time),
                data,
            )
        chunk.size += 31 + n
        if log_time < chunk.start_ns:
            chunk.start_ns = log_time
        if log_time > chunk.end_ns:
            chunk.end_ns = log_time
        chunk.count += 1
        entries = chunk.index.get(channel_id)
        if entries is None:
            entries = chunk.index[channel_id] = []
        entries += (log_time, offset)
        if chunk.size >= self._chunk_bytes:
            self._finalize_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a metadata record (written after the chunks queued before it)."""
        self._stats.metadata_count += 1
        self._queue.append((_record(Metadata(name=name, metadata=dict(data))), name))
        self._drain(block=False)

    def flush(self) -> None:
        """Finish the open chunk, write everything queued and flush the stream."""
        self._finalize_chunk()
        self._drain(block=True)
        self._io.wait_written()
        self._check_io()
        self._stream.flush()

    def finish(self) -> None:
        """Write the summary section and footer; the stream is left open."""
        if self._finished:
            return
        self._finished = True
        try:
            self._finish()
        finally:
            self._io.close()
        self._check_io()

    def abort(self) -> None:
        """Stop the worker threads after a failure; what was queued is still written."""
        self._finished = True
        try:
            self._pool.shutdown(wait=True)
        finally:
            self._io.close()

    def _finish(self) -> None:
        try:
            self._finalize_chunk()
            self._drain(block=True)
        finally:
            self._pool.shutdown(wait=True)
        self._write(_record(DataEnd(data_section_crc=0)))
        summary_start = self._offset
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(
            opcode: int,
            records: list[Schema]
            | list[Channel]
            | list[Statistics]
            | list[MetadataIndex]
            | bytearray,
        ) -> None:
            start = builder.count
            if isinstance(records, bytearray):  # already serialised
                builder.write(records)
            else:
                for rec in records:
                    rec.write(builder)
            if builder.count > start:
                offsets.append(
                    SummaryOffset(
                        group_opcode=opcode,
                        group_start=summary_start + start,
                        group_length=builder.count - start,
                    )
                )

        group(_OP_SCHEMA, list(self._schemas.values()))
        group(_OP_CHANNEL, list(self._channels.values()))
        group(_OP_STATISTICS, [self._stats])
        group(_OP_CHUNK_INDEX, self._chunk_indexes)
        group(_OP_METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + builder.count
        for off in offsets:
            off.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", _OP_FOOTER, 20, summary_start, summary_offset_start), crc
        )
        self._write(summary)
        self._write(
            _record(
                Footer(
                    summary_start=summary_start,
                    summary_offset_start=summary_offset_start,
                    summary_crc=crc,
                )
            )
        )
        self._write(MAGIC)


def _record(
    rec: Header | Schema | Channel | Metadata | DataEnd | Footer | ChunkIndex,
) -> bytes:
    builder = RecordBuilder()
    rec.write(builder)
    return bytes(builder.end())
