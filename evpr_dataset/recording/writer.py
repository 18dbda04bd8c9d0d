"""Writing recordings: :class:`RecordingWriter`.

The file is written in place, chunk by chunk, so a writer that is killed leaves a file
that :func:`evpr_dataset.recording.recover` can finish: everything up to the last complete
chunk survives.  ``close()`` writes the summary (statistics, chunk and message indexes)
that lets readers seek by time, and the ``rosbag2`` metadata record ROS 2 tools look for.

Long because it writes every channel of the format, each with its own checks (the message
layouts are in :mod:`~evpr_dataset.recording.messages`).

Messages are written in log-time order whatever order the channels are written in, within
a reorder window (:data:`~evpr_dataset.recording.mcap_writer.REORDER_WINDOW_NS`); a
channel is declared (schema and channel records) when its first message comes, so a file
lists only the channels it has data on.

Long because :class:`RecordingWriter` is the one writer of the format: a method per channel.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import itertools
import os
import threading
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
import numpy.typing as npt
import yaml

from evpr_dataset._version import __version__
from evpr_dataset.errors import EventError, RecordingError, RecordingExistsError
from evpr_dataset.events import (
    DAVIS346_SENSOR_SIZE,
    EVENT_DTYPE,
    EventArray,
    SensorSize,
    first_step_back,
    validate_events,
)
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording import messages as msgs
from evpr_dataset.recording.chunk_codec import parse_compression
from evpr_dataset.recording.mcap_writer import McapFileWriter
from evpr_dataset.recording.metadata import encode_metadata
from evpr_dataset.samples import (
    GPS_DTYPE,
    IMU_DTYPE,
    SPECIAL_DTYPE,
    CameraInfo,
    Frame,
    RecordingStats,
)

DEFAULT_PACKET_US = 1000
DEFAULT_MAX_PACKET_EVENTS = 131_072  # 1 MiB of libcaer words, libcaer_driver's cap
DEFAULT_CHUNK_BYTES = 1 << 20


_NO_EVENTS: tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32]] = (
    np.empty(0, dtype=np.int64),
    np.empty(0, dtype=np.uint32),
)


class RecordingWriter:
    """Write a recording (one MCAP file, ROS 2 profile) channel by channel.

    Use it as a context manager; the file is finished when the block ends, also when it
    raises, so nothing written before the error is lost::

        with RecordingWriter("traverse.mcap") as rec:
            rec.set_metadata("device", {"serial": "00000391"})
            rec.write_events(events)

    Events are cut into ``EventPacket`` messages on a grid of ``packet_us`` microseconds
    (aligned to the Unix epoch, so a packet never spans more than ``packet_us``) and at
    every 2^31 µs boundary of the ``libcaer`` timestamp, with at most
    ``max_packet_events`` events per packet.  The last, still open, grid cell is held back
    until later events or ``close()`` complete it.

    Args:
        path: the ``.mcap`` file to create.
        sensor_size: ``(width, height)``; events outside it are refused.
        packet_us: packet length on the time grid, µs.
        max_packet_events: size cap of one packet.
        chunk_bytes: uncompressed MCAP chunk size; a crash loses at most the open chunk
            and the reorder window (the last 0.5 s of log time; :meth:`flush` writes both).
        compression: ``"zstd"`` (default: a tuned fast setting), ``"zstd:LEVEL"`` (one
            of zstd's levels, e.g. ``"zstd:1"``: faster, larger), ``"lz4"`` or ``"none"``
            (see :func:`~evpr_dataset.recording.chunk_codec.parse_compression`).
        frame_id: ``header.frame_id`` of every message.
        overwrite: replace an existing file instead of refusing.
        created_utc: the ``created_utc`` of the ``evpr.recording`` metadata record;
            default the ``SOURCE_DATE_EPOCH`` environment variable (seconds) if set, else
            now.  The file's bytes depend only on what is written and this time.
        warm_messages: build the message serialisers (~80 ms of CPU) on a thread as the
            file opens, for a streaming camera; writers fed from a file pass ``False``.

    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        sensor_size: SensorSize = DAVIS346_SENSOR_SIZE,
        packet_us: int = DEFAULT_PACKET_US,
        max_packet_events: int = DEFAULT_MAX_PACKET_EVENTS,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        compression: str = "zstd",
        frame_id: str = "davis346",
        overwrite: bool = False,
        created_utc: _dt.datetime | None = None,
        warm_messages: bool = True,
    ) -> None:
        self.path = Path(path)
        width, height = (int(v) for v in sensor_size)
        if not (0 < width <= 0x7FFF and 0 < height <= 0x7FFF):
            raise RecordingError(
                f"sensor_size {sensor_size} is out of range; libcaer packs x and y in 15 bits, "
                "so width and height must be 1..32767"
            )
        if packet_us <= 0 or max_packet_events <= 0:
            raise RecordingError("packet_us and max_packet_events must be positive")
        try:
            parse_compression(compression)
        except ValueError as exc:
            raise RecordingError(str(exc)) from None
        if self.path.exists() and not overwrite:
            raise RecordingExistsError(self.path)
        created = _created(created_utc)  # before the file exists: it may raise
        self.sensor_size: SensorSize = (width, height)
        self.packet_us = int(packet_us)
        self.max_packet_events = int(max_packet_events)
        self.frame_id = frame_id
        self._packet_heads = msgs.EventPacketHeads(self.sensor_size, frame_id)
        self._closed = False
        # Events of the last, still open packet cell: times and libcaer data words.
        self._pending: tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32]] = _NO_EVENTS
        self._n_events = 0
        self._n_special = 0
        self._first_event_t: int | None = None
        self._last_t: int | None = None
        self._seq = 0
        self._frame_index = 0
        self._counts: dict[str, int] = {c.key: 0 for c in ch.ALL_CHANNELS}
        self._signal_names: list[str] = []
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        try:
            self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(f"cannot create {self.path}: {exc.strerror}") from exc
        self._mcap = McapFileWriter(
            self._stream,
            profile=ch.PROFILE,
            library=f"evpr-dataset {__version__}",
            chunk_bytes=chunk_bytes,
            compression=compression,
        )
        # The first frame, special events or stats would otherwise wait for the typestore,
        # on the thread that must keep up with a streaming camera.
        if warm_messages:
            threading.Thread(target=_prepare_messages, name="evpr-typestore",
                             daemon=True).start()
        # Channels are declared on their first message (see _channel_id): one declared
        # but never written shows up in every tool as a topic without messages.
        self._channel_ids: dict[str, int] = {}
        # Written first, so that a recovered file still knows its sensor and layout.
        self._mcap.add_metadata(
            ch.RECORDING_METADATA,
            encode_metadata(
                ch.RECORDING_METADATA,
                {
                    "format": ch.FORMAT_NAME,
                    "format_version": ch.FORMAT_VERSION,
                    "sensor_width": width,
                    "sensor_height": height,
                    "packet_us": self.packet_us,
                    "events_encoding": ch.EVENTS_ENCODING,
                    "writer": f"evpr-dataset {__version__}",
                    "created_utc": created.isoformat(),
                },
            ),
        )

    # --- context manager ----------------------------------------------------------------

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- writing ------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RecordingError(f"{self.path} is closed; open a new RecordingWriter to write")

    def _channel_id(self, key: str) -> int:
        """Return the channel id of one of our channels, declaring it on first use."""
        channel_id = self._channel_ids.get(key)
        if channel_id is None:
            cdef = ch.CHANNELS_BY_KEY[key]
            schema_id = self._mcap.register_schema(
                cdef.msgtype, ch.SCHEMA_ENCODING, ch.schema_text(cdef.msgtype).encode()
            )
            meta = {"offered_qos_profiles": ch.OFFERED_QOS_PROFILES}
            if cdef is ch.EVENTS:
                meta["evpr.packet_us"] = str(self.packet_us)
            channel_id = self._channel_ids[key] = self._mcap.register_channel(
                cdef.topic, ch.MESSAGE_ENCODING, schema_id, meta
            )
        return channel_id

    def _add(
        self, key: str, t_us: int, data: bytes | tuple[bytes, memoryview], sequence: int = 0
    ) -> None:
        t_ns = int(t_us) * 1000
        if t_ns < 0:
            raise RecordingError(
                f"timestamp {t_us} µs is before the Unix epoch; timestamps are µs since "
                "1970-01-01 UTC (add the recording's start time to relative times)"
            )
        self._mcap.add_message(self._channel_id(key), t_ns, data, t_ns, sequence)
        self._counts[key] += 1
        self._first_ns = t_ns if self._first_ns is None else min(self._first_ns, t_ns)
        self._last_ns = t_ns if self._last_ns is None else max(self._last_ns, t_ns)

    def write_events(self, events: EventArray) -> None:
        """Append a batch of events (sorted by ``t``, inside the sensor, after earlier ones).

        Raises :class:`EventError` and writes nothing of the batch when it is invalid.
        """
        self._check_open()
        ok = isinstance(events, np.ndarray) and events.dtype == EVENT_DTYPE and events.ndim == 1
        t = np.ascontiguousarray(events["t"]) if ok else None
        validate_events(events, self.sensor_size, times=t)  # raises unless ``ok``
        if events.size == 0 or t is None:
            return
        self._append(t, msgs.libcaer_data(events))

    def write_event_words(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32], *,
        words_checked: bool = False,
    ) -> None:
        """Append events given as times (int64 µs) and ``libcaer`` data words.

        The form :meth:`RecordingReader.map_event_chunks` hands out, so a tool that
        only drops events (cleaning) writes them without building event arrays.  The
        same checks as :meth:`write_events` apply: times sorted and after earlier ones,
        pixels inside the sensor, and every word carrying libcaer's valid bit.

        ``words_checked`` skips the checks within the batch (sorted times, pixels, valid
        bits) for a caller that took the batch from a recording of the same sensor
        (whose reader checked it) and only dropped events; the batch must still start
        after the events written before.  The checks read every event once more, a
        tenth of what writing costs.
        """
        self._check_open()
        t = np.ascontiguousarray(t)
        data = np.ascontiguousarray(data)
        if t.dtype != np.int64 or data.dtype != np.uint32 or t.ndim != 1 or t.shape != data.shape:
            raise EventError(
                "write_event_words takes equally long 1-D arrays of int64 times and uint32 "
                f"libcaer data words, got {t.dtype}{t.shape} and {data.dtype}{data.shape}"
            )
        if t.size == 0:
            return
        if not words_checked:
            self._check_words(t, data)
        self._append(t, data)

    def _check_words(self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]) -> None:
        """Raise :class:`EventError` unless times are sorted and words valid and inside."""
        i = first_step_back(t)
        if i is not None:
            raise EventError(
                f"events are not sorted by time: event {i} has t={int(t[i])} µs before its "
                f"predecessor's t={int(t[i - 1])} µs"
            )
        width, height = self.sensor_size
        x_max, y_max = msgs.pixel_maxima(data)
        if x_max >= width or y_max >= height:
            raise EventError(
                f"an event at x={x_max} or y={y_max} lies outside the {width}x{height} sensor; "
                "pass the right sensor_size=(width, height) or drop those events"
            )
        # Bit 0 is libcaer's valid mark: one AND over all words tells whether all have it.
        if not int(np.bitwise_and.reduce(data)) & 1:
            raise EventError("a libcaer data word lacks its valid bit (bit 0); drop such events")

    def _append(self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]) -> None:
        """Packetise checked events given as contiguous times and data words."""
        first = int(t[0])
        if first < 0:
            raise EventError(f"event time {first} µs is before the Unix epoch")
        if self._last_t is not None and first < self._last_t:
            raise EventError(
                f"events out of order: batch starts at t={first} µs but t={self._last_t} µs "
                "was already written; write batches in time order"
            )
        self._last_t = int(t[-1])
        if self._first_event_t is None:
            self._first_event_t = first
        self._n_events += t.size
        pt, pd = self._pending
        if pt.size:
            # Complete the held-back cell with the batch's head only (copying the whole
            # batch onto it would cost more than everything else the writer does).
            head = int(self._packet_cuts_from(int(pt[0]), t))
            pt, pd = np.concatenate((pt, t[:head])), np.concatenate((pd, data[:head]))
            if head == t.size:
                self._pending = pt, pd
                return
            self._emit(pt, pd, self._packet_cuts(pt))
            self._pending = _NO_EVENTS
            t, data = t[head:], data[head:]
        cuts = self._packet_cuts(t)
        if cuts.size == 0:
            self._pending = t.copy(), data.copy()
            return
        done = int(cuts[-1])
        self._emit(t[:done], data[:done], cuts[:-1])
        self._pending = t[done:].copy(), data[done:].copy()

    def _packet_cuts_from(self, first_t: int, t: npt.NDArray[np.int64]) -> int:
        """Return how many leading times of ``t`` still belong to the cell of ``first_t``."""
        cell_end = (first_t // self.packet_us + 1) * self.packet_us
        wrap_end = ((first_t >> 31) + 1) << 31
        return int(np.searchsorted(t, min(cell_end, wrap_end), side="left"))

    def _packet_cuts(self, t: npt.NDArray[np.int64]) -> npt.NDArray[np.intp]:
        """Return where new packets start: a new ``packet_us`` grid cell or 2^31 µs wrap.

        Found by binary search over the boundaries that fall inside the batch, so the cost
        is per packet, not per event.
        """
        first, last = int(t[0]), int(t[-1])
        step = self.packet_us
        grid = np.arange(first // step + 1, last // step + 1, dtype=np.int64) * step
        wraps = np.arange((first >> 31) + 1, (last >> 31) + 1, dtype=np.int64) << 31
        bounds = np.union1d(grid, wraps) if wraps.size else grid
        cuts = np.unique(np.searchsorted(t, bounds, side="left"))
        return cuts[(cuts > 0) & (cuts < t.size)] if cuts.size else cuts

    def _emit(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32], cuts: npt.NDArray[np.intp]
    ) -> None:
        """Write complete packets; ``cuts`` are the packet starts after the first."""
        words = msgs.libcaer_words(t, data).view(np.uint8)  # one pass per batch
        view = words.data
        bounds = np.concatenate(([0], cuts, [t.size])).tolist()
        cap = self.max_packet_events
        heads = self._packet_heads
        for lo, hi in itertools.pairwise(bounds):
            for start in range(lo, hi, cap):
                end = min(hi, start + cap)
                t0 = int(t[start])
                head = heads((end - start) * 8, t0, self._seq)
                # The words go into the chunk as a view: ``words`` is this call's own array.
                self._add("events", t0, (head, view[start * 8 : end * 8]), self._seq)
                self._seq += 1

    def _flush_events(self) -> None:
        pt, pd = self._pending
        if pt.size:
            self._emit(pt, pd, np.empty(0, dtype=np.intp))
            self._pending = _NO_EVENTS

    def write_frame(
        self,
        image: npt.NDArray[Any] | Frame,
        *,
        t_us: int | None = None,
        exposure_start_us: int | None = None,
        exposure_end_us: int | None = None,
        encoding: str | None = None,
    ) -> None:
        """Write one APS frame (and its exposure record).

        Pass a :class:`Frame`, or an image with ``t_us`` and optionally the exposure
        bounds (both default to ``t_us``).  uint16 images default to ``mono16``, uint8
        ones to ``mono8``; colour cameras pass their raw mosaic with a ``bayer_*``
        encoding.
        """
        self._check_open()
        if isinstance(image, Frame):
            frame = image
        else:
            if t_us is None:
                raise RecordingError("write_frame needs t_us (µs since the Unix epoch)")
            img = np.asarray(image)
            enc = encoding or ("mono8" if img.dtype == np.uint8 else "mono16")
            start = t_us if exposure_start_us is None else exposure_start_us
            end = t_us if exposure_end_us is None else exposure_end_us
            frame = Frame(int(t_us), img, int(start), int(end), enc, self._frame_index)
        if frame.exposure_end_us < frame.exposure_start_us:
            raise RecordingError(
                f"exposure ends at {frame.exposure_end_us} µs before it starts at "
                f"{frame.exposure_start_us} µs"
            )
        frame = Frame(
            frame.t_us,
            frame.image,
            frame.exposure_start_us,
            frame.exposure_end_us,
            frame.encoding,
            self._frame_index,
        )
        self._add("image", frame.t_us, msgs.pack_image(frame, self.frame_id), self._frame_index)
        self._add(
            "exposure", frame.t_us, msgs.pack_exposure(frame, self.frame_id), self._frame_index
        )
        self._frame_index += 1

    def write_imu(self, samples: npt.NDArray[np.void]) -> None:
        """Write IMU samples (an array of :data:`~evpr_dataset.samples.IMU_DTYPE`).

        Each sample becomes one ``sensor_msgs/Imu``; a temperature that is not NaN also
        becomes one ``sensor_msgs/Temperature`` with the same stamp.
        """
        self._check_open()
        if not isinstance(samples, np.ndarray) or samples.dtype != IMU_DTYPE:
            raise RecordingError("write_imu takes an array of evpr_dataset.samples.IMU_DTYPE")
        if samples.size == 0:
            return
        times = samples["t"].astype(np.int64)
        imu = msgs.pack_imu_batch(samples, self.frame_id)
        temps = samples["temperature_c"]
        has_temp = ~np.isnan(temps)
        temp_msgs = iter(
            msgs.pack_temperature_batch(times[has_temp], temps[has_temp], self.frame_id)
        )
        for t, data, with_temp in zip(times.tolist(), imu, has_temp.tolist(), strict=True):
            self._add("imu", t, data)
            if with_temp:
                self._add("temperature", t, next(temp_msgs))

    def write_special(self, specials: npt.NDArray[np.void]) -> None:
        """Write a batch of special events (an array of ``SPECIAL_DTYPE``) as one message."""
        self._check_open()
        if not isinstance(specials, np.ndarray) or specials.dtype != SPECIAL_DTYPE:
            raise RecordingError(
                "write_special takes an array of evpr_dataset.samples.SPECIAL_DTYPE"
            )
        if specials.size == 0:
            return
        if np.any(np.diff(specials["t"]) < 0):
            raise RecordingError("special events must be sorted by t")
        self._add("special", int(specials["t"][0]), msgs.pack_special(specials, self.frame_id))
        self._n_special += specials.size

    def write_stats(self, stats: RecordingStats) -> None:
        """Write one interval of recording health to ``/evpr/stats``."""
        self._check_open()
        self._add("stats", stats.interval_end_us, msgs.pack_stats(stats, self.frame_id))

    def write_gps(self, fixes: npt.NDArray[np.void], *,
                  covariance: npt.NDArray[np.float64] | None = None,
                  frame_id: str | None = None) -> None:
        """Write GNSS fixes (``GPS_DTYPE``) to ``/gps/fix`` as NavSatFix, in ``frame_id``.

        ``covariance``: per fix, 9 ENU position covariances (m², from HDOP); NaN: unknown.
        """
        self._check_open()
        if not isinstance(fixes, np.ndarray) or fixes.dtype != GPS_DTYPE:
            raise RecordingError("write_gps takes an array of evpr_dataset.samples.GPS_DTYPE")
        cov = np.full((fixes.size, 9), np.nan) if covariance is None else covariance
        if np.shape(cov) != (fixes.size, 9):
            raise RecordingError("write_gps: covariance must be one row of 9 per fix")
        fid = self.frame_id if frame_id is None else frame_id
        for fix, c in zip(fixes, cov, strict=True):
            known = None if np.isnan(c).any() else c
            self._add("gps", int(fix["t"]), msgs.pack_gps(fix, fid, known))

    def write_nmea(self, t_us: int, sentence: str, *, frame_id: str | None = None) -> None:
        """Write one raw NMEA 0183 sentence, received at ``t_us``, to ``/gps/nmea``."""
        self._check_open()
        fid = self.frame_id if frame_id is None else frame_id
        self._add("nmea", t_us, msgs.pack_nmea(t_us, sentence, fid))

    def write_localization(self, t_us: int, answer: Mapping[str, Any]) -> None:
        """Write one live localisation answer to ``/evpr/localization`` (``PlaceMatch``)."""
        self._check_open()
        self._add("localization", t_us, msgs.pack_place_match(t_us, answer, self.frame_id))

    def write_camera_info(self, info: CameraInfo, *, t_us: int) -> None:
        """Write the camera calibration valid from ``t_us`` to ``/dvs/camera_info``."""
        self._check_open()
        self._add("camera_info", t_us, msgs.pack_camera_info(t_us, info, self.frame_id))

    def write_signal(
        self, name: str, t_us: npt.ArrayLike, values: npt.ArrayLike, *, unit: str
    ) -> None:
        """Write samples of the vehicle signal ``name`` (e.g. ``vehicle_speed``, km/h).

        Each signal gets its own channel ``/vehicle/<name>`` (``evpr_msgs/VehicleSignal``),
        created with its first sample; names are lower case letters, digits and
        underscores.
        """
        self._check_open()
        if not ch.SIGNAL_NAME.match(name):
            raise RecordingError(
                f"vehicle signal name {name!r} is invalid; use lower-case letters, digits and "
                "underscores, starting with a letter (e.g. 'vehicle_speed')"
            )
        t = np.asarray(t_us, dtype=np.int64)
        v = np.asarray(values, dtype=np.float64)
        if t.shape != v.shape or t.ndim != 1:
            raise RecordingError(
                f"signal {name!r}: t_us and values must be 1-D and equally long, got shapes "
                f"{t.shape} and {v.shape}"
            )
        if t.size == 0:
            return
        key = f"signal:{name}"
        if key not in self._channel_ids:
            schema_id = self._mcap.register_schema(
                ch.SIGNAL_TYPE, ch.SCHEMA_ENCODING, ch.schema_text(ch.SIGNAL_TYPE).encode()
            )
            self._channel_ids[key] = self._mcap.register_channel(
                ch.SIGNAL_PREFIX + name,
                ch.MESSAGE_ENCODING,
                schema_id,
                {"offered_qos_profiles": ch.OFFERED_QOS_PROFILES, "evpr.unit": unit},
            )
            self._counts[key] = 0
            self._signal_names.append(name)
        for ti, vi in zip(t.tolist(), v.tolist(), strict=True):
            self._add(key, ti, msgs.pack_signal(ti, vi, unit, self.frame_id))

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Store a named metadata record (JSON-compatible values; read back exactly).

        Written at once, so it survives a crash; setting the same name again supersedes
        the earlier record for readers.
        """
        self._check_open()
        if name in (ch.RECORDING_METADATA, ch.ROSBAG2_METADATA, ch.SUMMARY_METADATA):
            raise RecordingError(f"metadata name {name!r} is reserved for the format itself")
        self._mcap.add_metadata(name, encode_metadata(name, data))

    def continue_numbering(self, previous: RecordingWriter) -> None:
        """Continue the frame and event-packet numbers from where ``previous`` stopped.

        For the next part of a split recording, so the numbers run on as in one file.
        """
        self._frame_index, self._seq = previous._frame_index, previous._seq

    def flush(self) -> None:
        """Write every message so far (the reorder window too) and hand it to the OS.

        Events of the still-open packet cell stay buffered.  Call it periodically in
        long recordings to bound what a power cut can lose; messages written afterwards
        with times before the last one flushed are stored out of order (counted in
        :attr:`late_messages`).
        """
        self._check_open()
        self._mcap.flush()

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far per channel key."""
        return dict(self._counts)

    @property
    def late_messages(self) -> int:
        """Messages that came too late to be stored in log-time order.

        A message trailing the newest one by more than the reorder window (or written
        after a :meth:`flush` with an earlier time) cannot go before what is already in
        chunks; it is kept, in a chunk of its own, and counted here and in the
        ``evpr.summary`` record (``late_messages``, ``max_lateness_us``).
        """
        return self._mcap.late_messages

    # --- closing ------------------------------------------------------------------------

    def _rosbag2_metadata(self) -> dict[str, str]:
        first = self._first_ns or 0
        duration = (self._last_ns or 0) - first
        total = sum(self._counts.values())
        info = rosbag2_info(
            file_name=self.path.name,
            starting_ns=first,
            duration_ns=duration,
            counts={
                **{
                    c.topic: (c.msgtype, self._counts[c.key])
                    for c in ch.ALL_CHANNELS
                    if c.key in self._channel_ids
                },
                **{
                    ch.SIGNAL_PREFIX + name: (ch.SIGNAL_TYPE, self._counts[f"signal:{name}"])
                    for name in self._signal_names
                },
            },
            message_count=total,
        )
        return rosbag2_metadata_record(info)

    def close(self) -> None:
        """Flush buffered events and write the summary; calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush_events()
            # Every message goes before the closing records: the rosbag2 record is then
            # the data section's last, and a recovered copy of a file cut anywhere in
            # them has every message.
            self._mcap.release()
            self._mcap.add_metadata(
                ch.SUMMARY_METADATA,
                encode_metadata(
                    ch.SUMMARY_METADATA,
                    {
                        "events": self._n_events,
                        "special_events": self._n_special,
                        "first_event_us": self._first_event_t,
                        "last_event_us": self._last_t,
                        "late_messages": self._mcap.late_messages,
                        "max_lateness_us": self._mcap.max_lateness_ns // 1000,
                    },
                ),
            )
            self._mcap.add_metadata(ch.ROSBAG2_METADATA, self._rosbag2_metadata())
            self._mcap.finish()
        except BaseException:
            self._mcap.abort()
            # The failure that got here is the one to report, not a second one from
            # flushing the file's buffer to the same full disk.
            with contextlib.suppress(OSError):
                self._stream.close()
            raise
        self._stream.close()


def rosbag2_info(
    *,
    file_name: str,
    starting_ns: int,
    duration_ns: int,
    counts: Mapping[str, tuple[str, int]],
    message_count: int,
) -> dict[str, Any]:
    """Build rosbag2's ``BagMetadata`` mapping (metadata version 5).

    This bare mapping is what rosbag2's MCAP storage plugin stores in the ``rosbag2``
    metadata record (:func:`rosbag2_metadata_record`); a bag folder's ``metadata.yaml``
    holds it under the key ``rosbag2_bagfile_information`` (:func:`rosbag2_metadata_yaml`).
    """
    topics = [
        {
            "topic_metadata": {
                "name": topic,
                "type": msgtype,
                "serialization_format": ch.MESSAGE_ENCODING,
                "offered_qos_profiles": ch.OFFERED_QOS_PROFILES,
            },
            "message_count": n,
        }
        for topic, (msgtype, n) in counts.items()
    ]
    return {
        "version": 5,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration_ns},
        "starting_time": {"nanoseconds_since_epoch": starting_ns},
        "message_count": message_count,
        "topics_with_message_count": topics,
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": starting_ns},
                "duration": {"nanoseconds": duration_ns},
                "message_count": message_count,
            }
        ],
    }


def rosbag2_metadata_record(info: Mapping[str, Any]) -> dict[str, str]:
    """Return the ``rosbag2`` MCAP metadata record's map: the bare mapping as YAML.

    rosbag2's MCAP plugin writes ``{"serialized_metadata": YAML of BagMetadata}`` and
    decodes that YAML as a ``BagMetadata`` node directly (a wrapping key fails with
    ``invalid node; first invalid key: "version"``).
    """
    return {"serialized_metadata": yaml.safe_dump(dict(info), sort_keys=False)}


def rosbag2_metadata_yaml(info: Mapping[str, Any]) -> str:
    """Return a bag folder's ``metadata.yaml``: ``info`` under ``rosbag2_bagfile_information``."""
    return yaml.safe_dump({"rosbag2_bagfile_information": dict(info)}, sort_keys=False)


def _prepare_messages() -> None:
    with contextlib.suppress(Exception):  # if it fails, the first message that needs it says why
        msgs.prepare()


def _created(when: _dt.datetime | None) -> _dt.datetime:
    """Return the creation time to record: ``when``, else ``SOURCE_DATE_EPOCH``, else now."""
    if when is not None:
        return when.astimezone(_dt.UTC) if when.tzinfo else when.replace(tzinfo=_dt.UTC)
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch:
        try:
            return _dt.datetime.fromtimestamp(int(epoch), _dt.UTC)
        except (ValueError, OverflowError, OSError) as exc:
            raise RecordingError(
                f"SOURCE_DATE_EPOCH={epoch!r} is not a whole number of seconds since the "
                "Unix epoch; set it to one (e.g. 1700000000) or unset it"
            ) from exc
    return _dt.datetime.now(_dt.UTC)
