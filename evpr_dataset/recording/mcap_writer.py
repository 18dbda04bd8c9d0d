"""An MCAP writer that compresses chunks on worker threads.

The ``mcap`` package's writer compresses each chunk on the calling thread at zstd's
default level, which caps event recording near 20 M events/s here.  Event payloads are
high-entropy 8-byte words, where zstd spends its time per match: its ``fast`` strategy
with a 5-byte minimum match and a small hash table packs them as small as level 3 (≈4.65
bytes/event on realistic streams) about 35 % faster, and the chunks decompress as fast
as level 3's.  (A 4-byte minimum saves another 7 % of size but costs 15 % more to
compress and 20 % more to decompress; on a two-core laptop that is the difference
between keeping up and not.)  Running it on worker threads (zstd releases the GIL)
overlaps compression with packing.  Output is a standard MCAP file: records are laid
out by :mod:`~evpr_dataset.recording.mcap_records`, and any zstd decoder reads the
chunks.  (``benchmarks/recording_io.py`` writes the same events through the ``mcap``
package's writer too, its row ``mcap_writer``: that takes about twice the CPU time.)

Chunks are assembled without copying payloads twice: messages are kept as the list of
buffers they arrived in (a payload may be a view of the caller's array) and joined once,
on the worker that compresses them.

Messages are written in log-time order: within each chunk, and chunk after chunk.  Callers
hand them over in roughly that order only (a camera's events, frames and IMU samples come
from different streams, a frame some tens of ms after the events of its exposure), so they
pass through a reorder window first; see :class:`McapFileWriter`.

Records reach the file in submission order, so offsets in the indexes (counted on the
calling thread) are exact.  The writing itself is done by one I/O thread: a ``write``
into the page cache can block for milliseconds when the kernel is flushing, and the
caller should be packing the next chunk meanwhile.  At most :data:`IO_QUEUE_BYTES` wait
for it; a failed write (a full disk) is raised on the next call, and by ``flush`` and
``finish``, which wait until everything is written.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import os
import sys
import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import IO

import numpy as np
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording.chunk_codec import compress as _compress
from evpr_dataset.recording.chunk_codec import parse_compression
from evpr_dataset.recording.mcap_records import (
    DATA_END_RECORD,
    MAGIC,
    MESSAGE_HEAD,
    MESSAGE_INDEX_RECORD_HEAD,
    MESSAGE_RECORD_HEAD,
    RECORD_HEAD,
    chunk_record_head,
    footer_record,
    read_footer,
    record,
)

_NO_TIME = 1 << 64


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

REORDER_WINDOW_NS = 500_000_000
"""How far (log time) a message may trail the newest one handed over and still be written
in order.

The bound this relies on: within one recorder, no stream lags another by more than this.
Recordings of the mocked DAVIS346 (events, 25 fps APS, 1 kHz IMU, per-second stats) lag
by up to about 0.2 s: a frame is delivered after its exposure and readout, and a device
batch (at most 64 USB transfers) is written stream by stream, events first, so IMU
samples, frames and special events trail the batch's last events by up to the batch's
span.  500 ms leaves room for long exposures and a host that falls behind.  Writers that
write whole channels one after another (events, then all frames) exceed it by design;
their messages are written late (see :class:`McapFileWriter`), never lost."""

REORDER_BYTES = 64 * 1024 * 1024
"""Most message bytes the reorder window holds; past it the oldest messages are written
early (at the camera's full rate the window then spans about 0.4 s instead of 0.5 s)."""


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
    """Write one MCAP file: schemas, channels, chunked messages, metadata, full summary.

    Messages are held in a reorder window (a heap by log time) and go into chunks in
    log-time order once they trail the newest message handed over by more than
    ``reorder_window_ns``, or when more than ``reorder_bytes`` are held, or on
    :meth:`flush` and :meth:`finish`.  Equal log times keep their arrival order, so the
    output depends on the messages and their order only, never on timing.

    A message older than one already put into a chunk ("late": it trailed by more than
    the window, or came after a flush) is not dropped and not reordered into data
    already chunked: it starts a new chunk (so every chunk stays sorted; the new chunk's
    time range overlaps earlier ones, which MCAP allows and indexed readers handle).
    :attr:`late_messages` and :attr:`max_lateness_ns` count them.  Messages of one
    channel handed over in time order stay in that order in the file, late or not.
    """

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
        reorder_window_ns: int = REORDER_WINDOW_NS,
        reorder_bytes: int = REORDER_BYTES,
    ) -> None:
        self._stream = stream
        self._chunk_bytes = chunk_bytes
        self._window_ns = int(reorder_window_ns)
        self._max_held = int(reorder_bytes)
        # The reorder window: (log time, arrival number, channel, record parts, size).
        # The arrival number breaks ties, so entries never compare beyond it.
        self._held: list[tuple[int, int, int, tuple[bytes | memoryview, ...], int]] = []
        self._held_bytes = 0
        self._arrivals = 0
        self._newest_ns = -1  # newest log time handed over
        self._released_ns = -1  # newest log time put into a chunk
        self.late_messages = 0
        """Messages handed over after a newer one had already been put into a chunk."""
        self.max_lateness_ns = 0
        """The most a late message trailed the newest one already in a chunk (ns)."""
        self._compression, self._level = parse_compression(compression)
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
        self._write(record(Header(profile=profile, library=library)))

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
                metadata, name = head
                self._metadata_indexes.append(
                    MetadataIndex(offset=self._offset, length=len(metadata), name=name)
                )
                self._write(metadata)
            else:
                self._queue.popleft()
                self._write(head)

    def _write_chunk(self, chunk: _PendingChunk, data: bytes, crc: int) -> None:
        comp = self._compression if self._compression != "none" else ""
        start = self._offset
        self._write(chunk_record_head(
            chunk.start_ns, chunk.end_ns, chunk.uncompressed_size, crc, comp, len(data)))
        self._write(data)
        chunk_length = self._offset - start
        index_start = self._offset
        offsets: dict[int, int] = {}
        parts: list[bytes] = []
        pos = index_start
        for ch_id in sorted(chunk.index):
            entries = np.array(chunk.index[ch_id], dtype="<u8").tobytes()
            offsets[ch_id] = pos
            head = MESSAGE_INDEX_RECORD_HEAD.pack(
                Opcode.MESSAGE_INDEX,
                MESSAGE_INDEX_RECORD_HEAD.size - RECORD_HEAD.size + len(entries),
                ch_id,
                len(entries),
            )
            parts += (head, entries)
            pos += len(head) + len(entries)
        index_bytes = b"".join(parts)
        self._write(index_bytes)
        self._chunk_indexes += record(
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
        future = self._pool.submit(_compress, chunk.parts, self._compression, self._level)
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
        self._queue.append(record(schema))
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
        self._queue.append(record(channel))
        return channel.id

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        data: bytes | tuple[bytes, memoryview],
        publish_time: int,
        sequence: int = 0,
    ) -> None:
        """Hand over a message; it is put into a chunk in log-time order (see the class).

        ``data`` is the serialised message, or ``(head, body)`` whose concatenation is:
        the body (a view of a large payload) is then copied only once, into the chunk.
        The caller must not modify a body's memory after handing it over.
        """
        if isinstance(data, tuple):
            pieces: tuple[bytes | memoryview, ...] = data
            n = len(data[0]) + data[1].nbytes
        else:
            pieces, n = (data,), len(data)
        parts = (MESSAGE_RECORD_HEAD.pack(Opcode.MESSAGE, MESSAGE_HEAD.size + n, channel_id,
                                          sequence, log_time, publish_time), *pieces)
        if log_time < self._released_ns:
            self.late_messages += 1
            self.max_lateness_ns = max(self.max_lateness_ns, self._released_ns - log_time)
        size = MESSAGE_RECORD_HEAD.size + n
        heapq.heappush(self._held, (log_time, self._arrivals, channel_id, parts, size))
        self._arrivals += 1
        self._held_bytes += size
        if log_time > self._newest_ns:
            self._newest_ns = log_time
        self._release(self._newest_ns - self._window_ns)

    def _release(self, before_ns: int) -> None:
        """Move held messages older than ``before_ns`` (or over the byte cap) into chunks."""
        held = self._held
        while held and (held[0][0] < before_ns or self._held_bytes > self._max_held):
            log_time, _n, channel_id, parts, size = heapq.heappop(held)
            self._held_bytes -= size
            self._chunk_message(channel_id, log_time, parts, size)

    def _release_all(self) -> None:
        held = self._held
        while held:
            log_time, _n, channel_id, parts, size = heapq.heappop(held)
            self._chunk_message(channel_id, log_time, parts, size)
        self._held_bytes = 0

    def _chunk_message(
        self, channel_id: int, log_time: int, parts: tuple[bytes | memoryview, ...], size: int
    ) -> None:
        """Append a message to the open chunk (compressed once the chunk is full)."""
        chunk = self._chunk
        if chunk.count and log_time < chunk.end_ns:
            # A late message: a chunk of its own keeps every chunk sorted.
            self._finalize_chunk()
            chunk = self._chunk
        if log_time > self._released_ns:
            self._released_ns = log_time
        offset = chunk.size
        chunk.parts += parts
        chunk.size += size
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
        self._queue.append((record(Metadata(name=name, metadata=dict(data))), name))
        self._drain(block=False)

    def release(self) -> None:
        """Put every held message into chunks, so that records added next follow them.

        The chunks are compressed and written in the background, as usual.
        """
        self._release_all()
        self._finalize_chunk()

    def flush(self) -> None:
        """Write every message handed over (the reorder window too) and flush the stream.

        Messages handed over afterwards that are older than the newest one written are
        late (see the class).
        """
        self._release_all()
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
            self._release_all()
            self._finalize_chunk()
            self._drain(block=True)
        finally:
            self._pool.shutdown(wait=True)
        self._write(record(DataEnd(data_section_crc=0)))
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

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [self._stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + builder.count
        for off in offsets:
            off.write(builder)
        summary = builder.end()
        self._write(summary)
        self._write(footer_record(summary, summary_start, summary_offset_start))
        self._write(MAGIC)


def copy_with_metadata(
    source: IO[bytes], target: IO[bytes], name: str, data: dict[str, str], what: str
) -> None:
    """Copy a finished MCAP file, replacing its metadata record ``name`` by ``data``.

    Chunks are copied byte for byte: only the end of the data section and the summary are
    rewritten.  When the last record of the data section is the last ``name`` record (as
    our writer leaves the ``rosbag2`` record), it is replaced; otherwise the new record is
    appended after the others, where it supersedes them for readers that take the last.
    Raises :class:`RecordingError` for a file without a readable summary.
    """
    unreadable = RecordingError(
        f"{what} has no readable summary; run `evpr-dataset recover {what} FIXED.mcap` first"
    )
    footer = read_footer(source)
    if footer is None:
        raise unreadable
    footer_at, summary_start, offsets_start, _crc = footer
    data_end_at = summary_start - DATA_END_RECORD.size
    if not len(MAGIC) < data_end_at < summary_start <= footer_at:
        raise unreadable
    source.seek(data_end_at)
    end_op, end_len, _ = DATA_END_RECORD.unpack(source.read(DATA_END_RECORD.size))
    if end_op != Opcode.DATA_END or end_len != DATA_END_RECORD.size - 9:
        raise unreadable
    summary = source.read((offsets_start or footer_at) - summary_start)
    # The summary's records by group, in their order; summary offsets are recomputed.
    groups: dict[int, list[bytes]] = {}
    pos = 0
    while pos + RECORD_HEAD.size <= len(summary):
        op, length = RECORD_HEAD.unpack_from(summary, pos)
        end = pos + RECORD_HEAD.size + length
        if end > len(summary):
            raise unreadable
        if op != Opcode.SUMMARY_OFFSET:
            groups.setdefault(op, []).append(summary[pos:end])
        pos = end
    indexes = [
        MetadataIndex.read(ReadDataStream(io.BytesIO(r[RECORD_HEAD.size :])))
        for r in groups.get(Opcode.METADATA_INDEX, [])
    ]
    cut = data_end_at
    same = [i for i, m in enumerate(indexes) if m.name == name]
    if same and indexes[same[-1]].offset + indexes[same[-1]].length == data_end_at:
        cut = indexes[same[-1]].offset
        del indexes[same[-1]]
    new_record = record(Metadata(name=name, metadata=dict(data)))
    indexes.append(MetadataIndex(offset=cut, length=len(new_record), name=name))
    if len(indexes) != len(groups.get(Opcode.METADATA_INDEX, [])) and Opcode.STATISTICS in groups:
        stats = Statistics.read(
            ReadDataStream(io.BytesIO(groups[Opcode.STATISTICS][0][RECORD_HEAD.size :])))
        stats.metadata_count += 1
        groups[Opcode.STATISTICS] = [record(stats)]
    groups[Opcode.METADATA_INDEX] = [record(m) for m in indexes]

    source.seek(0)
    left = cut
    while left:
        block = source.read(min(left, 8 << 20))
        if not block:
            raise unreadable
        target.write(block)
        left -= len(block)
    target.write(new_record)
    target.write(record(DataEnd(data_section_crc=0)))
    new_start = cut + len(new_record) + DATA_END_RECORD.size
    builder = bytearray()
    offsets: list[SummaryOffset] = []
    for op, records in groups.items():
        start = len(builder)
        for rec in records:
            builder += rec
        offsets.append(SummaryOffset(op, new_start + start, len(builder) - start))
    new_offsets_start = new_start + len(builder)
    for off in offsets:
        builder += record(off)
    target.write(builder)
    target.write(footer_record(builder, new_start, new_offsets_start))
    target.write(MAGIC)

