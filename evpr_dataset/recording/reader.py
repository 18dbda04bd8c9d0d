"""Reading recordings: :class:`RecordingReader`.

Reads our own files and other ROS 2 MCAP files that carry ``event_camera_msgs/EventPacket``
(encoding ``libcaer``) events.  Finished files are read through their summary, so
``events_between`` decompresses only the chunks that overlap the asked interval; files a
killed writer left behind (no summary) are scanned and read up to their last complete
chunk, and :attr:`RecordingReader.complete` says so.

Long because :class:`RecordingReader` is the one reader of the format: every channel's
reading goes through the same chunk index, prefetching threads and schema checks, and
the scan of a file a killed writer left behind serves them all.
"""

from __future__ import annotations

import itertools
import os
import re
from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, TypeVar

import numpy as np
import numpy.typing as npt

from evpr_dataset.color_filter import METADATA_KEY as COLOR_FILTER_KEY
from evpr_dataset.color_filter import METADATA_RECORD as COLOR_FILTER_RECORD
from evpr_dataset.color_filter import ColorFilter, ColorFilterError, parse_color_filter
from evpr_dataset.errors import RecordingError
from evpr_dataset.events import EventArray, SensorSize, join_events
from evpr_dataset.progress import Progress
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording import messages as msgs
from evpr_dataset.recording.mcap_io import (
    NOTHING_TO_RECOVER,
    ChunkRef,
    McapIndex,
    decompress_chunk,
    is_finished,
    iter_loose_messages,
    iter_messages_in,
    load_index,
    truncated_error,
)
from evpr_dataset.recording.metadata import decode_metadata
from evpr_dataset.samples import (
    GPS_DTYPE,
    IMU_DTYPE,
    SPECIAL_DTYPE,
    CameraInfo,
    Frame,
    RecordingStats,
    VehicleSignal,
)

DEFAULT_BATCH_US = 100_000
_PREFETCH_WORKERS = 2
_PREFETCH_CHUNKS = 4

_FIELD = re.compile(r"^\s*([A-Za-z][\w/]*(?:\[[^\]]*\])?)\s+([a-z]\w*)\s*(?:$|[^=\s])")


def _fields(schema_text: str) -> list[tuple[str, str]]:
    """Return the ``(type, name)`` fields of a schema's top-level definition."""
    out = []
    for line in schema_text.split("=" * 80)[0].splitlines():
        line = line.split("#", 1)[0].rstrip()
        parts = line.split()
        if len(parts) >= 2 and "=" not in line:
            out.append((parts[0].replace("std_msgs/Header", "Header"), parts[1]))
    return out


@dataclass(frozen=True)
class RecordingSummary:
    """What ``evpr-dataset info`` shows of a recording.

    ``start_us`` is the first message's log time; ``end_us`` the last time the recording
    covers: its last event's time (``last_event_us``), or a later message's log time.
    ``last_message_us`` is the last message's log time, what MCAP's statistics and
    rosbag2 call the end: an event packet is logged at its first event, so with events
    it falls up to a packet's length (1 ms) before ``end_us``.
    """

    path: str
    complete: bool
    file_bytes: int
    sensor_size: SensorSize
    start_us: int | None
    end_us: int | None
    events: int
    frames: int
    imu_samples: int
    special_events: int
    gps_fixes: int
    stats_records: int
    channels: dict[str, dict[str, Any]]
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    last_event_us: int | None = None
    last_message_us: int | None = None

    @property
    def duration_s(self) -> float:
        """Seconds from ``start_us`` to ``end_us`` (0 for an empty recording)."""
        if self.start_us is None or self.end_us is None:
            return 0.0
        return (self.end_us - self.start_us) / 1e6

    @property
    def event_rate_hz(self) -> float:
        """Mean event rate over the recording, events per second."""
        return self.events / self.duration_s if self.duration_s > 0 else 0.0

    @property
    def bytes_per_event(self) -> float:
        """File size divided by the event count (all channels included)."""
        return self.file_bytes / self.events if self.events else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view (the ``info --json`` object)."""
        return {
            "path": self.path,
            "complete": self.complete,
            "file_bytes": self.file_bytes,
            "sensor_size": list(self.sensor_size),
            "start_us": self.start_us,
            "end_us": self.end_us,
            "last_event_us": self.last_event_us,
            "last_message_us": self.last_message_us,
            "duration_s": self.duration_s,
            "events": self.events,
            "event_rate_hz": self.event_rate_hz,
            "bytes_per_event": self.bytes_per_event,
            "frames": self.frames,
            "imu_samples": self.imu_samples,
            "special_events": self.special_events,
            "gps_fixes": self.gps_fixes,
            "stats_records": self.stats_records,
            "channels": self.channels,
            "metadata": self.metadata,
        }


class RecordingReader:
    """Read a recording written by :class:`~evpr_dataset.recording.RecordingWriter`.

    Args:
        path: the ``.mcap`` file, or the folder of a recording set (its parts are read
            as one recording; see :mod:`evpr_dataset.recording.recording_set`).
        verify_crc: check each chunk's CRC while reading (a corrupt chunk raises instead
            of yielding wrong events).
        camera: in a recording of several cameras, the one to read (``dvs0``, ``dvs1``…;
            see :attr:`cameras`); default camera 0.

    """

    _require_camera = True
    """Whether a ``camera`` the file lacks is an error (a set's part may lack one)."""

    def __new__(cls, path: str | os.PathLike[str], *, verify_crc: bool = True,
                camera: str | None = None) -> RecordingReader:
        """Open a folder as a recording set: its parts read as one (``RecordingSet``)."""
        if cls is RecordingReader and Path(path).is_dir():
            from evpr_dataset.recording.recording_set import RecordingSet

            return super().__new__(RecordingSet)
        return super().__new__(cls)

    def __init__(self, path: str | os.PathLike[str], *, verify_crc: bool = True,
                 camera: str | None = None) -> None:
        self.path = Path(path)
        self.camera = camera
        self.verify_crc = verify_crc
        self._what = str(self.path)
        if not self.path.is_file():
            raise RecordingError(f"{self.path} does not exist or is not a file")
        try:
            self._stream: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(f"cannot open {self.path}: {exc.strerror}") from exc
        try:
            self._index: McapIndex = load_index(self._stream, self._what)
            self._metadata = self._read_metadata()
            self._topic_ids = self._resolve_channels()
            if not self._index.complete and not any(
                (self._index.channel_message_counts or {}).values()
            ):
                raise self._nothing_readable()
            self.sensor_size: SensorSize = self._find_sensor_size()
        except BaseException:
            self._stream.close()
            raise

    # --- opening ------------------------------------------------------------------------

    def _read_metadata(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for record in self._index.metadata:  # later records supersede earlier ones
            out[record.name] = decode_metadata(record.metadata)
        return out

    def _resolve_channels(self) -> dict[str, int]:
        """Map our channel keys to channel ids, checking that schemas match ours."""
        found: dict[str, int] = {}
        by_topic = {c.topic: c for c in self._index.channels.values()}
        if self.camera is None and not any(t.startswith("/dvs/") for t in by_topic) and (
                ch.camera_name(0) in self.cameras):
            self.camera = ch.camera_name(0)  # several cameras: camera 0 unless asked
        if self.camera is not None and self.camera not in self.cameras and (
                self._require_camera):
            raise RecordingError(f"{self._what} has no camera {self.camera!r}; it has "
                                 f"{self.cameras or 'one camera, read without camera='}")
        for cdef in ch.ALL_CHANNELS:
            topic = cdef.topic if self.camera is None else ch.camera_topic(cdef.topic,
                                                                          self.camera)
            chan = by_topic.get(topic)
            if chan is None:
                # Other ROS 2 writers name topics differently (e.g. /event_camera/events):
                # fall back to the one channel of the right type, if there is exactly one
                # (never in a recording of several cameras: it would be another camera's).
                if self.camera is not None:
                    continue
                typed = [
                    c
                    for c in self._index.channels.values()
                    if (s := self._index.schemas.get(c.schema_id)) is not None
                    and s.name == cdef.msgtype
                ]
                if len(typed) != 1:
                    continue
                chan = typed[0]
            schema = self._index.schemas.get(chan.schema_id)
            if schema is None or schema.name != cdef.msgtype:
                raise RecordingError(
                    f"{self._what}: channel {chan.topic} has schema "
                    f"{schema.name if schema else 'none'!r}, expected {cdef.msgtype}; the file "
                    "was written by another tool with other message types"
                )
            if chan.message_encoding != ch.MESSAGE_ENCODING:
                raise RecordingError(
                    f"{self._what}: channel {chan.topic} uses message encoding "
                    f"{chan.message_encoding!r}, expected 'cdr'"
                )
            ours = _fields(ch.msg_definition(cdef.msgtype))
            theirs = _fields(schema.data.decode("utf-8", errors="replace"))
            if ours != theirs:
                raise RecordingError(
                    f"{self._what}: schema mismatch on {chan.topic} ({cdef.msgtype}): the file "
                    f"defines fields {theirs}, this version reads {ours}; re-export the file "
                    "with a matching evpr-dataset version"
                )
            found[cdef.key] = chan.id
        for chan in self._index.channels.values():
            schema = self._index.schemas.get(chan.schema_id)
            if (
                schema is not None
                and schema.name == ch.SIGNAL_TYPE
                and chan.topic.startswith(ch.SIGNAL_PREFIX)
            ):
                found[f"signal:{chan.topic.removeprefix(ch.SIGNAL_PREFIX)}"] = chan.id
        if not self._index.complete and not self._index.channels:
            # Cut before any channel was declared: a truncated recording, not a foreign file.
            raise self._nothing_readable()
        own = self._metadata.get(ch.RECORDING_METADATA, {}).get("format") == ch.FORMAT_NAME
        if not own and "events" not in found and "image" not in found and "imu" not in found:
            # (Our writer declares channels with their first message, so a finished
            # recording of ours may have none of them.)
            topics = sorted(c.topic for c in self._index.channels.values())
            raise RecordingError(
                f"{self._what} is an MCAP file but has none of our channels "
                f"({ch.EVENTS.topic}, {ch.IMAGE.topic}, {ch.IMU.topic}); it has "
                f"{topics or 'no channels'}; convert it with `evpr-dataset import`"
            )
        return found

    def _nothing_readable(self) -> RecordingError:
        """Return the error for an unfinished file in which no message survived."""
        size = self.path.stat().st_size
        reason = self._index.stop_reason
        if reason.startswith("corrupt"):
            return RecordingError(
                f"{self._what} is damaged before its first complete chunk ({reason}), so "
                f"nothing in it can be read; {NOTHING_TO_RECOVER}"
            )
        if reason == "finished file":  # a data section that ends, but no usable summary
            return RecordingError(
                f"{self._what} holds no messages and its summary is damaged; there is "
                "nothing in it to read or recover"
            )
        return truncated_error(self._what, size, "before its first complete chunk")

    def _find_sensor_size(self) -> SensorSize:
        meta = self._metadata.get(ch.RECORDING_METADATA)
        if meta and "sensor_width" in meta:
            return int(meta["sensor_width"]), int(meta["sensor_height"])
        for _ch, _t, payload in self._payloads(["events"], None, None):
            width, height, *_rest = msgs.parse_event_packet(payload)
            return int(width), int(height)
        return 0, 0

    # --- context manager ----------------------------------------------------------------

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the file (idempotent)."""
        self._stream.close()

    # --- properties ---------------------------------------------------------------------

    @property
    def complete(self) -> bool:
        """False when the file has no summary (its writer did not finish)."""
        return self._index.complete

    @property
    def stop_reason(self) -> str:
        """Why a scan of an unfinished file stopped (empty for a finished file)."""
        return "" if self.complete else self._index.stop_reason

    @property
    def metadata(self) -> dict[str, dict[str, Any]]:
        """Every metadata record by name (the last one of a name wins)."""
        return {k: dict(v) for k, v in self._metadata.items()}

    @property
    def color_filter(self) -> ColorFilter | None:
        """The camera's colour filter layout, or None where the file does not say.

        From the ``color_filter`` key of the ``evpr.sensor`` record, else from the
        camera's ``COLOR_FILTER`` in the ``evpr.device`` record (:mod:`evpr_dataset.color_filter`).
        In a recording of several cameras these are the camera's own records
        (``evpr.dvs1.sensor``, ``evpr.dvs1.device`` for ``camera="dvs1"``); a recording-wide
        ``evpr.sensor`` applies to a camera that names no layout of its own.

        Raises:
            RecordingError: the file names a layout libcaer does not have.

        """
        records = [COLOR_FILTER_RECORD, "evpr.device"]
        if self.camera is not None:
            records = [ch.camera_metadata(r, self.camera) for r in records] + records[:1]
        name = None
        for record in records:
            data = self._metadata.get(record, {})
            if record.endswith(".device"):
                device = data.get("device")
                name = device.get("color_filter") if isinstance(device, dict) else None
            else:
                name = data.get(COLOR_FILTER_KEY)
            if name is not None:
                break
        if name is None:
            return None
        try:
            return parse_color_filter(name)
        except ColorFilterError as exc:
            raise RecordingError(f"{self._what}: {exc}") from None

    @property
    def cameras(self) -> list[str]:
        """The cameras of a recording of several (``dvs0``, ``dvs1``…); [] for one camera.

        A camera is known by any channel of its own (``/dvs1/…``, ``/evpr/dvs1/stats``), not
        only its events: a covered or starved sensor may have sent none.
        """
        names = set()
        for c in self._index.channels.values():
            parts = c.topic.split("/")
            if len(parts) > 2 and parts[1].startswith("dvs"):
                names.add(parts[1])
            elif len(parts) > 3 and parts[1] == "evpr" and parts[2].startswith("dvs"):
                names.add(parts[2])
        return sorted(n for n in names if n[3:].isdigit())

    @property
    def topics(self) -> dict[str, str]:
        """Topic of each of our channels present in the file, by channel key."""
        return {k: self._index.channels[i].topic for k, i in self._topic_ids.items()}

    def has(self, key: str) -> bool:
        """Whether the file has the channel ``key`` (``events``, ``image``, ``imu``...)."""
        return key in self._topic_ids

    # --- raw payload iteration ----------------------------------------------------------

    def _payloads(
        self, keys: Iterable[str], start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[str, int, memoryview]]:
        """Yield ``(key, log_ns, payload)`` in file order for messages in ``[start, end)``."""
        ids = {self._topic_ids[k]: k for k in keys if k in self._topic_ids}
        if not ids:
            return
        wanted = frozenset(ids)
        refs = [r for r in self._index.chunks if self._chunk_matches(r, wanted, start_ns, end_ns)]
        for records in self._decompressed(refs):
            view = memoryview(records)
            for ch_id, _seq, log_ns, _pub, lo, hi, _buf in iter_messages_in(records):
                key = ids.get(ch_id)
                if key is None:
                    continue
                if (start_ns is not None and log_ns < start_ns) or (
                    end_ns is not None and log_ns >= end_ns
                ):
                    continue
                yield key, log_ns, view[lo:hi]
        if self._index.loose_messages:
            # A file position of its own: iterations over several channels may take turns
            # (tools merge them by time), and a shared one would skip records.
            with open(self.path, "rb") as stream:
                for ch_id, _seq, log_ns, _pub, lo, hi, buf in iter_loose_messages(stream):
                    key = ids.get(ch_id)
                    if (
                        key is not None
                        and (start_ns is None or log_ns >= start_ns)
                        and (end_ns is None or log_ns < end_ns)
                    ):
                        yield key, log_ns, memoryview(buf)[lo:hi]

    def _decompressed(self, refs: list[ChunkRef]) -> Iterator[bytes]:
        """Decompress chunks in order, a few ahead on worker threads (zstd drops the GIL)."""
        return _prefetch(
            lambda ref: decompress_chunk(self._stream, ref, self._what, verify_crc=self.verify_crc),
            refs,
        )

    @staticmethod
    def _chunk_matches(
        ref: ChunkRef, wanted: frozenset[int], start_ns: int | None, end_ns: int | None
    ) -> bool:
        if ref.channel_ids is not None and not (ref.channel_ids & wanted):
            return False
        if start_ns is not None and ref.end_ns < start_ns:
            return False
        return not (end_ns is not None and ref.start_ns >= end_ns)

    # --- events -------------------------------------------------------------------------

    @property
    def packet_us(self) -> int:
        """Longest span of one event packet (µs), from the writer's metadata."""
        meta = self._metadata.get(ch.RECORDING_METADATA, {})
        return int(meta.get("packet_us", 0))

    def iter_events(
        self,
        *,
        start_us: int | None = None,
        end_us: int | None = None,
        batch_us: int = DEFAULT_BATCH_US,
    ) -> Iterator[EventArray]:
        """Yield events with ``start_us <= t < end_us`` in batches of about ``batch_us``.

        Batches are cut on a grid of ``batch_us`` from the first event (or ``start_us``),
        never empty, sorted, and together hold every event of the interval exactly once.
        Memory is bounded by one batch plus a few chunks, whatever the file's length.
        """
        if batch_us <= 0:
            raise RecordingError(f"batch_us must be positive, got {batch_us}")
        if start_us is not None and end_us is not None and end_us < start_us:
            raise RecordingError(f"end_us={end_us} is before start_us={start_us}")
        next_cut: int | None = None if start_us is None else start_us + batch_us
        # Decoded pieces not yet emitted, each with a contiguous copy of its times
        # (searchsorted on the strided field would copy it on every call). Batches are
        # joined from pieces once, when emitted, so no event is copied twice.
        pieces: deque[tuple[EventArray, npt.NDArray[np.int64]]] = deque()
        last_t: int | None = None
        for decoded, t, final_us in self._event_pieces(start_us, end_us):
            if start_us is not None or end_us is not None:
                lo = 0 if start_us is None else int(np.searchsorted(t, start_us, side="left"))
                hi = t.size if end_us is None else int(np.searchsorted(t, end_us, side="left"))
                decoded, t = decoded[lo:hi], t[lo:hi]
            if t.size:
                if last_t is not None and t[0] < last_t:
                    raise self._order_error(int(t[0]), last_t)
                last_t = int(t[-1])
                pieces.append((decoded, t))
            if not pieces:
                continue
            if next_cut is None:
                next_cut = int(pieces[0][1][0]) + batch_us
            # Every event before ``final_us`` has been seen: emit the batches it completes.
            while next_cut <= final_us and pieces:
                batch = _take_before(pieces, next_cut)
                if batch is not None:
                    yield batch
                nxt = int(pieces[0][1][0]) if pieces else final_us
                next_cut += ((nxt - next_cut) // batch_us + 1) * batch_us  # skip gaps
        while pieces and next_cut is not None:
            batch = _take_before(pieces, next_cut)
            if batch is not None:
                yield batch
            if pieces:
                next_cut += ((int(pieces[0][1][0]) - next_cut) // batch_us + 1) * batch_us

    def _event_chunks(
        self, start_us: int | None, end_us: int | None
    ) -> tuple[int, int | None, int | None, list[ChunkRef]] | None:
        """Return the event channel, the log-time range and the chunks to read (None: none)."""
        ch_id = self._topic_ids.get("events")
        if ch_id is None:
            return None
        # A packet starts at its first event and spans less than packet_us, so packets
        # logged up to packet_us before start_us may still hold events of the interval.
        start_ns = None
        if start_us is not None and self.packet_us > 0:
            start_ns = (start_us - self.packet_us) * 1000
        end_ns = None if end_us is None else end_us * 1000
        wanted = frozenset((ch_id,))
        refs = [r for r in self._index.chunks if self._chunk_matches(r, wanted, start_ns, end_ns)]
        return ch_id, start_ns, end_ns, refs

    def _event_pieces(
        self, start_us: int | None, end_us: int | None
    ) -> Iterator[tuple[EventArray, npt.NDArray[np.int64], int]]:
        """Yield ``(events, t, final_us)`` per chunk (``t`` a contiguous copy of the times).

        ``final_us`` is the log time of the piece's last packet: packets come in time order
        and hold no event before their log time, so no later piece has events before it.
        """
        plan = self._event_chunks(start_us, end_us)
        if plan is None:
            return
        ch_id, start_ns, end_ns, refs = plan
        last_log = -1
        def work(ref: ChunkRef) -> tuple[EventArray, npt.NDArray[np.int64], int, int]:
            records = decompress_chunk(self._stream, ref, self._what, verify_crc=self.verify_crc)
            t, data, first, last = self._chunk_columns(records, ch_id, start_ns, end_ns)
            return msgs.libcaer_events(t, data), t, first, last

        for decoded, t, first_log, final_log in _prefetch(work, refs):
            if final_log < 0:
                continue
            if first_log < last_log:
                raise self._order_error(first_log // 1000, last_log // 1000)
            last_log = final_log
            yield decoded, t, final_log // 1000
        loose = self._loose_columns(start_ns, end_ns)
        if loose is not None:
            t, data, final_log = loose
            yield msgs.libcaer_events(t, data), t, final_log // 1000

    def _loose_columns(
        self, start_ns: int | None, end_ns: int | None
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32], int] | None:
        """Decode event packets stored outside chunks: times, data words, last log time."""
        if not self._index.loose_messages:
            return None
        blobs: list[memoryview] = []
        bases: list[int] = []
        sizes: list[int] = []
        last_log = -1
        for _key, log_ns, payload in self._payloads(["events"], start_ns, end_ns):
            blob, base = self._event_blob(payload)
            blobs.append(blob)
            bases.append(base)
            sizes.append(blob.nbytes // 8)
            last_log = log_ns
        if not blobs:
            return None
        t, data = self._checked(*_columns(blobs, bases, sizes))
        return t, data, last_log

    def map_event_chunks(
        self,
        func: Callable[[npt.NDArray[np.int64], npt.NDArray[np.uint32]], _R],
        *,
        start_us: int | None = None,
        end_us: int | None = None,
    ) -> Generator[_R, None, None]:
        """Yield ``func(t, words)`` for the events of each chunk, in time order.

        ``t`` holds the events' times (int64 µs, contiguous) and ``words`` their
        ``libcaer`` data words (``x << 17 | y << 2 | p << 1 | 1``, uint32), restricted
        to ``start_us <= t < end_us``; chunks without such events are skipped.  ``func``
        runs on the reader's worker threads, several chunks at a time, so it must not
        change shared state; its results come back in chunk order.  This is the fast
        way to compute statistics over a whole recording: no event array is built.
        """
        plan = self._event_chunks(start_us, end_us)
        if plan is None:
            return
        ch_id, start_ns, end_ns, refs = plan

        def trimmed(
            t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
        ) -> tuple[int, int, _R] | None:
            if start_us is not None or end_us is not None:
                lo = 0 if start_us is None else int(np.searchsorted(t, start_us, side="left"))
                hi = t.size if end_us is None else int(np.searchsorted(t, end_us, side="left"))
                t, data = t[lo:hi], data[lo:hi]
            if t.size == 0:
                return None
            return int(t[0]), int(t[-1]), func(t, data)

        def work(ref: ChunkRef) -> tuple[int, int, _R] | None:
            records = decompress_chunk(self._stream, ref, self._what, verify_crc=self.verify_crc)
            t, data, _first, _last = self._chunk_columns(records, ch_id, start_ns, end_ns)
            return trimmed(t, data)

        def results() -> Iterator[tuple[int, int, _R] | None]:
            yield from _prefetch(work, refs)
            loose = self._loose_columns(start_ns, end_ns)
            if loose is not None:
                yield trimmed(loose[0], loose[1])

        last_t: int | None = None
        for item in results():
            if item is None:
                continue
            first, last, result = item
            if last_t is not None and first < last_t:
                raise self._order_error(first, last_t)
            last_t = last
            yield result

    def event_time_range(self) -> tuple[int, int] | None:
        """Return the times of the first and the last event (µs); None when there are none.

        Only the chunks at either end that hold events are decoded: the events are in
        time order (every read checks it), so those two hold the first and the last.
        """
        plan = self._event_chunks(None, None)
        if plan is None:
            return None
        ch_id, _start, _end, refs = plan

        def ends(ref: ChunkRef) -> tuple[int, int] | None:
            records = decompress_chunk(self._stream, ref, self._what, verify_crc=self.verify_crc)
            t = self._chunk_columns(records, ch_id, None, None)[0]
            return (int(t[0]), int(t[-1])) if t.size else None

        first = next((e for e in map(ends, refs) if e is not None), None)
        last = next((e for e in map(ends, reversed(refs)) if e is not None), None)
        loose = self._loose_columns(None, None)
        if loose is not None and loose[0].size:  # read after the chunks
            first = first or (int(loose[0][0]), int(loose[0][-1]))
            last = (int(loose[0][0]), int(loose[0][-1]))
        return None if first is None or last is None else (first[0], last[1])

    def _chunk_columns(
        self, records: bytes, ch_id: int, start_ns: int | None, end_ns: int | None
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32], int, int]:
        """Decode the event packets in ``[start_ns, end_ns)`` of one decompressed chunk.

        Returns the events' times and data words, and the log times of the first and
        last packet (-1 if none).
        """
        view = memoryview(records)
        blobs: list[memoryview] = []
        bases: list[int] = []
        sizes: list[int] = []
        first, last = -1, -1
        for cid, _seq, log_ns, _pub, lo, hi, _buf in iter_messages_in(records):
            if (
                cid != ch_id
                or (start_ns is not None and log_ns < start_ns)
                or (end_ns is not None and log_ns >= end_ns)
            ):
                continue
            if log_ns < last:
                raise self._order_error(log_ns // 1000, last // 1000)
            if first < 0:
                first = log_ns
            last = log_ns
            blob, base = self._event_blob(view[lo:hi])
            if blob.nbytes:
                blobs.append(blob)
                bases.append(base)
                sizes.append(blob.nbytes // 8)
        t, data = self._checked(*_columns(blobs, bases, sizes))
        return t, data, first, last

    def _checked(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32]]:
        if t.size > 1 and np.any(t[1:] < t[:-1]):
            bad = int(np.argmax(t[1:] < t[:-1]))
            raise self._order_error(int(t[bad + 1]), int(t[bad]))
        return t, data

    def _order_error(self, t: int, last: int) -> RecordingError:
        return RecordingError(
            f"{self._what}: event packets are out of time order (t={t} µs after t={last} µs); "
            "the file was not written by evpr-dataset — rewrite it with `evpr-dataset import`"
        )

    def _event_blob(self, payload: memoryview) -> tuple[memoryview, int]:
        _w, _h, _seq, time_base, encoding, bigendian, events = msgs.parse_event_packet(payload)
        if encoding != ch.EVENTS_ENCODING or bigendian:
            raise RecordingError(
                f"{self._what}: EventPacket encoding {encoding!r}"
                f"{' (big endian)' if bigendian else ''} is not supported; "
                "this reader decodes little-endian 'libcaer'"
            )
        if events.nbytes % 8:
            raise RecordingError(
                f"{self._what}: an EventPacket holds {events.nbytes} bytes, not a multiple of 8"
            )
        return events, time_base

    def events_between(self, start_us: int, end_us: int) -> EventArray:
        """Return all events with ``start_us <= t < end_us`` as one array.

        Seeks with the chunk index: only chunks overlapping the interval are read.
        """
        return join_events(
            list(self.iter_events(start_us=start_us, end_us=end_us, batch_us=1 << 62))
        )

    def read_events(self) -> EventArray:
        """Return every event in the file (for small files; use iter_events otherwise)."""
        return join_events(list(self.iter_events(batch_us=1 << 62)))

    def count_events(self) -> int:
        """Count events without decoding them (uses the summary record when present)."""
        # (The summary record of a recording of several cameras counts all of them.)
        summary = self._metadata.get(ch.SUMMARY_METADATA) if self.camera is None else None
        if summary is not None and self.complete:
            return int(summary["events"])
        n = 0
        for _key, _t, payload in self._reported(["events"], f"counting events in {self.path.name}"):
            n += self._event_blob(payload)[0].nbytes // 8
        return n

    def _reported(self, keys: Iterable[str], desc: str) -> Iterator[tuple[str, int, memoryview]]:
        """:meth:`_payloads` of the whole file, its progress counted in seconds of recording."""
        start, end = self._index.message_start_ns, self._index.message_end_ns
        span = None if start is None or end is None or end <= start else (end - start) / 1e9
        origin = start or 0
        with Progress(desc, total=span, unit="s") as bar:
            for item in self._payloads(keys, None, None):
                if span is not None:
                    bar.update_to(min(span, max(0.0, (item[1] - origin) / 1e9)))
                yield item

    # --- frames, IMU, special events, stats ---------------------------------------------

    def iter_frames(
        self, *, start_us: int | None = None, end_us: int | None = None
    ) -> Iterator[Frame]:
        """Yield APS frames with their exposure, in time order."""
        start_ns = None if start_us is None else start_us * 1000
        end_ns = None if end_us is None else end_us * 1000
        has_exposure = "exposure" in self._topic_ids
        images: dict[int, tuple[str, npt.NDArray[Any]]] = {}
        exposures: dict[int, tuple[int, int, int]] = {}
        count = 0
        for key, _log, payload in self._payloads(["image", "exposure"], start_ns, end_ns):
            if key == "image":
                t, enc, img = msgs.unpack_image(payload)
                if not has_exposure:
                    yield Frame(t, img, t, t, enc, count)
                    count += 1
                    continue
                images[t] = (enc, img)
            else:
                t, index, start, end = msgs.unpack_exposure(payload)
                exposures[t] = (index, start, end)
            if t in images and t in exposures:
                enc, img = images.pop(t)
                index, start, end = exposures.pop(t)
                yield Frame(t, img, start, end, enc, index)
        for t in sorted(images):  # images whose exposure record was lost
            enc, img = images[t]
            yield Frame(t, img, t, t, enc, -1)

    def iter_imu(
        self, *, start_us: int | None = None, end_us: int | None = None, batch: int = 10_000
    ) -> Iterator[npt.NDArray[np.void]]:
        """Yield IMU samples (``IMU_DTYPE`` arrays of up to ``batch`` samples) in time order.

        Temperatures come from ``/dvs/imu_temperature`` messages with the same stamp;
        samples without one get NaN.
        """
        start_ns = None if start_us is None else start_us * 1000
        end_ns = None if end_us is None else end_us * 1000
        rows: list[tuple[int, float, float, float, float, float, float]] = []
        temps: dict[int, float] = {}
        for key, _log, payload in self._payloads(["imu", "temperature"], start_ns, end_ns):
            if key == "imu":
                # The writer puts each temperature right after its sample, so a batch cut
                # just before an IMU message never separates a pair.
                if len(rows) >= batch:
                    yield _imu_array(rows, temps)
                    rows, temps = [], {}
                rows.append(msgs.parse_imu(payload))
            else:
                t, temp = msgs.unpack_temperature(payload)
                temps[t] = temp
        if rows:
            yield _imu_array(rows, temps)

    def read_imu(self) -> npt.NDArray[np.void]:
        """Return every IMU sample in the file."""
        parts = list(self.iter_imu())
        return np.concatenate(parts) if parts else np.zeros(0, dtype=IMU_DTYPE)

    def iter_special(
        self, *, start_us: int | None = None, end_us: int | None = None
    ) -> Iterator[npt.NDArray[np.void]]:
        """Yield special-event batches (``SPECIAL_DTYPE`` arrays) as they were written."""
        start_ns = None if start_us is None else start_us * 1000
        end_ns = None if end_us is None else end_us * 1000
        for _key, _log, payload in self._payloads(["special"], start_ns, end_ns):
            yield msgs.unpack_special(payload)

    def read_special(self) -> npt.NDArray[np.void]:
        """Return every special event in the file."""
        parts = list(self.iter_special())
        return np.concatenate(parts) if parts else np.zeros(0, dtype=SPECIAL_DTYPE)

    def read_gps(self) -> npt.NDArray[np.void]:
        """Return every GNSS fix (``GPS_DTYPE``) in time order."""
        rows = [msgs.unpack_gps(p) for _k, _t, p in self._payloads(["gps"], None, None)]
        out = np.empty(len(rows), dtype=GPS_DTYPE)
        if rows:
            out[:] = rows
        return out[np.argsort(out["t"], kind="stable")]

    def read_nmea(self) -> list[tuple[int, str]]:
        """Return every raw NMEA sentence as ``(t_us, sentence)``, in receive order."""
        rows = [msgs.unpack_nmea(p) for _k, _t, p in self._payloads(["nmea"], None, None)]
        return sorted(rows, key=lambda row: row[0])

    def read_camera_info(self) -> list[tuple[int, CameraInfo]]:
        """Return every ``(t_us, CameraInfo)`` record in time order."""
        items = [
            msgs.unpack_camera_info(p) for _k, _t, p in self._payloads(["camera_info"], None, None)
        ]
        return sorted(items, key=lambda item: item[0])

    def read_localization(self) -> list[dict[str, Any]]:
        """Return the live localisation answers (``/evpr/localization``) in time order."""
        rows = [msgs.unpack_place_match(p) for _k, _t, p in
                self._payloads(["localization"], None, None)]
        return sorted(rows, key=lambda r: (r["t_us"], r["method"]))

    def signal_names(self) -> list[str]:
        """Names of the vehicle signals in the file (channels ``/vehicle/<name>``)."""
        return sorted(k.removeprefix("signal:") for k in self._topic_ids if k.startswith("signal:"))

    def read_signal(self, name: str) -> VehicleSignal:
        """Return the vehicle signal ``name`` (times, values and unit)."""
        key = f"signal:{name}"
        if key not in self._topic_ids:
            raise RecordingError(
                f"{self._what} has no vehicle signal {name!r}; it has {self.signal_names()}"
            )
        rows = [msgs.unpack_signal(p) for _k, _t, p in self._payloads([key], None, None)]
        t = np.array([r[0] for r in rows], dtype=np.int64)
        v = np.array([r[1] for r in rows], dtype=np.float64)
        order = np.argsort(t, kind="stable")
        chan = self._index.channels[self._topic_ids[key]]
        unit = rows[0][2] if rows else chan.metadata.get("evpr.unit", "")
        return VehicleSignal(name, t[order], v[order], unit)

    def iter_stats(self) -> Iterator[RecordingStats]:
        """Yield the recorder's health records in order."""
        for _key, _log, payload in self._payloads(["stats"], None, None):
            yield msgs.unpack_stats(payload)

    # --- summary ------------------------------------------------------------------------

    def _channel_count(self, key: str) -> int:
        counts = self._index.channel_message_counts or {}
        return int(counts.get(self._topic_ids[key], 0)) if key in self._topic_ids else 0

    def summary(self) -> RecordingSummary:
        """Duration, counts per channel, event count and rate, sensor size, metadata."""
        stored = (self._metadata.get(ch.SUMMARY_METADATA)
                  if self.complete and self.camera is None else None)
        counts = self._index.channel_message_counts or {}
        channels: dict[str, dict[str, Any]] = {}
        for chan in sorted(self._index.channels.values(), key=lambda c: c.topic):
            schema = self._index.schemas.get(chan.schema_id)
            channels[chan.topic] = {
                "type": schema.name if schema else "",
                "messages": int(counts.get(chan.id, 0)),
            }
        if stored is not None:
            events = int(stored["events"])
            special = int(stored["special_events"])
            last_event = stored.get("last_event_us")
        else:
            events, last_event, special = self._count_events()
        start = self._index.message_start_ns
        end = self._index.message_end_ns
        last_message = None if end is None or not counts else end // 1000
        end_us = last_message
        if last_event is not None:
            end_us = int(last_event) if end_us is None else max(end_us, int(last_event))
        meta = {
            k: v
            for k, v in self._metadata.items()
            if k not in (ch.ROSBAG2_METADATA, ch.SUMMARY_METADATA)
        }
        return RecordingSummary(
            path=str(self.path),
            complete=self.complete,
            file_bytes=self.path.stat().st_size,
            sensor_size=self.sensor_size,
            start_us=None if start is None or not counts else start // 1000,
            end_us=end_us,
            events=events,
            frames=self._channel_count("image"),
            imu_samples=self._channel_count("imu"),
            gps_fixes=self._channel_count("gps"),
            special_events=special,
            stats_records=self._channel_count("stats"),
            channels=channels,
            metadata=meta,
            last_event_us=None if last_event is None else int(last_event),
            last_message_us=last_message,
        )

    def _count_events(self) -> tuple[int, int | None, int]:
        """Count events (without decoding them) and special events, in one pass.

        Returns the event count, the last event's time (µs) and the special-event count.
        """
        n = special = 0
        last: tuple[memoryview, int, int] | None = None  # words, time base, log time
        for key, log_ns, payload in self._reported(["events", "special"],
                                                   f"counting events in {self.path.name}"):
            if key == "special":
                special += msgs.unpack_special(payload).size
                continue
            blob, base = self._event_blob(payload)
            if blob.nbytes:
                n += blob.nbytes // 8
                if last is None or log_ns >= last[2]:
                    last = blob, base, log_ns
        if last is None:
            return n, None, special
        t, _data = _columns([last[0]], [last[1]], [last[0].nbytes // 8])
        return n, int(t[-1]) if t.size else last[2] // 1000, special


def recording_is_finished(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a finished recording: an MCAP file ending with a valid summary.

    Reads only the file's end, so it is cheap whatever the size (opening an unfinished
    file with :class:`RecordingReader` scans all of it).  False for anything else,
    unreadable or missing files included.  A recording set's folder is finished when its
    ``metadata.yaml`` lists every part and each part is finished.
    """
    if Path(path).is_dir():
        from evpr_dataset.recording.recording_set import set_is_finished

        return set_is_finished(path)
    try:
        with open(path, "rb") as stream:
            return is_finished(stream, str(path))
    except OSError:
        return False


def _columns(
    blobs: list[memoryview], bases: list[int], sizes: list[int]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32]]:
    """Decode gathered ``libcaer`` payloads: times (µs) and data words of the valid events."""
    if not blobs:
        return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.uint32)
    words = np.frombuffer(b"".join(blobs), dtype="<u4")
    data, ts = words[0::2], words[1::2]  # ts holds 31 bits, so uint32 is exact
    if all(b == bases[0] for b in bases) and bases[0] % 1000 == 0:
        t = np.add(ts, np.int64(bases[0] // 1000), dtype=np.int64)
    elif all(b % 1000 == 0 for b in bases):
        t = np.add(
            ts, np.repeat(np.asarray(bases, dtype=np.int64) // 1000, sizes), dtype=np.int64
        )
    else:  # a foreign writer with a sub-µs time base: compute in ns, then floor
        base_ns = np.repeat(np.asarray(bases, dtype=np.int64), sizes)
        t = (ts.astype(np.int64) * 1000 + base_ns) // 1000
    data = np.ascontiguousarray(data)
    # libcaer's valid mark is bit 0: one AND over all words tells whether every one has it.
    if data.size and not int(np.bitwise_and.reduce(data)) & 1:
        keep = np.bitwise_and(data, 1).astype(bool)  # skip events a writer invalidated
        return t[keep], data[keep]
    return t, data


def _take_before(
    pieces: deque[tuple[EventArray, npt.NDArray[np.int64]]], cut: int
) -> EventArray | None:
    """Remove the events with ``t < cut`` from the front of ``pieces`` and return them."""
    out: list[EventArray] = []
    while pieces:
        events, t = pieces[0]
        if t[-1] < cut:
            out.append(events)
            pieces.popleft()
            continue
        k = int(np.searchsorted(t, cut, side="left"))
        if k:
            out.append(events[:k])
            pieces[0] = (events[k:], t[k:])
        break
    return join_events(out) if out else None


_T = TypeVar("_T")
_R = TypeVar("_R")


def _prefetch(func: Callable[[_T], _R], items: list[_T]) -> Iterator[_R]:
    """Yield ``func(item)`` in order, computing a few items ahead on worker threads."""
    if len(items) <= 1:
        for item in items:
            yield func(item)
        return
    ahead: deque[Future[_R]] = deque()
    pending = iter(items)
    with ThreadPoolExecutor(max_workers=_PREFETCH_WORKERS) as pool:
        try:
            for item in itertools.islice(pending, _PREFETCH_CHUNKS):
                ahead.append(pool.submit(func, item))
            while ahead:
                result = ahead.popleft().result()
                nxt = next(pending, None)
                if nxt is not None:
                    ahead.append(pool.submit(func, nxt))
                yield result
        finally:
            for fut in ahead:
                fut.cancel()


def _imu_array(
    rows: list[tuple[int, float, float, float, float, float, float]], temps: dict[int, float]
) -> npt.NDArray[np.void]:
    out = np.empty(len(rows), dtype=IMU_DTYPE)
    cols = list(zip(*rows, strict=True))
    for name, col in zip(("t", "ax", "ay", "az", "gx", "gy", "gz"), cols, strict=True):
        out[name] = col
    out["temperature_c"] = [temps.get(t, np.nan) for t in cols[0]]
    return out[np.argsort(out["t"], kind="stable")]
