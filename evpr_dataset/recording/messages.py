"""The recording's messages as CDR, and the ``libcaer`` event encoding.

Every layout is the ``.msg`` file in ``schemas/ros2``.  Messages go through the rosbags
typestore built from those files (:func:`~evpr_dataset.recording.channels.typestore`),
but for the three a recording holds a thousand or more of a second, which are packed by
hand: ``EventPacket`` (:func:`event_packet_head`, read by :func:`parse_event_packet`
without a message object), and ``Imu`` and ``Temperature``, one of each per IMU sample,
packed as one numpy array per batch (:func:`pack_imu_batch`,
:func:`pack_temperature_batch`; ``Imu`` read by :func:`parse_imu`), which costs a
twentieth of a typestore message each.  Tests check them byte for byte against the
typestore.

The ``libcaer`` encoding packs one event into 8 bytes: a uint32
``x << 17 | y << 2 | p << 1 | 1`` (bit 0 is libcaer's valid mark) and an int32 holding the
low 31 bits of the timestamp in µs; the packet's ``time_base`` (ns) holds the rest, so the
event's time is ``time_base + ts * 1000`` ns.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import RecordingError
from evpr_dataset.events import EVENT_DTYPE, EventArray
from evpr_dataset.recording import channels as ch
from evpr_dataset.samples import SPECIAL_DTYPE, CameraInfo, Frame, RecordingStats

TS_MASK = 0x7FFFFFFF
"""The ``libcaer`` encoding keeps 31 bits of µs per event; a packet never spans a wrap."""

LIBCAER_WORD = np.dtype([("data", "<u4"), ("ts", "<i4")])

# Image encodings we write and read, with (channels, numpy dtype).
IMAGE_ENCODINGS: dict[str, tuple[int, str]] = {
    "mono8": (1, "u1"),
    "mono16": (1, "<u2"),
    "rgb8": (3, "u1"),
    "bgr8": (3, "u1"),
    "bayer_rggb8": (1, "u1"),
    "bayer_bggr8": (1, "u1"),
    "bayer_gbrg8": (1, "u1"),
    "bayer_grbg8": (1, "u1"),
    "bayer_rggb16": (1, "<u2"),
    "bayer_bggr16": (1, "<u2"),
    "bayer_gbrg16": (1, "<u2"),
    "bayer_grbg16": (1, "<u2"),
}


RECORDER_TYPES = (
    "sensor_msgs/msg/Image",
    "evpr_msgs/msg/FrameExposure",
    "evpr_msgs/msg/SpecialEvents",
    "evpr_msgs/msg/RecordingStats",
)
"""The typestore's messages a camera recorder writes while the camera streams."""


def prepare(msgtypes: tuple[str, ...] = RECORDER_TYPES) -> None:
    """Build the typestore and the serialisers of ``msgtypes`` before their first message.

    rosbags parses the ``.msg`` files once and generates code for each message type on
    its first use: some 80 ms of CPU for a recorder's types, which must not be spent
    between two reads of a streaming camera.
    """
    store = ch.typestore()
    for msgtype in msgtypes:
        store.get_msgdef(msgtype)


def serialize(msgtype: str, **fields: Any) -> bytes:
    """Serialise one ``msgtype`` message (``pkg/msg/Type``) with the typestore.

    Nested messages are built by the caller from ``typestore().types``; primitive arrays
    must be contiguous numpy arrays of the field's type.
    """
    from rosbags.serde import SerdeError  # here: reading events alone needs no rosbags

    store = ch.typestore()
    try:
        return bytes(store.serialize_cdr(store.types[msgtype](**fields), msgtype))
    except (struct.error, ValueError, TypeError, AttributeError, SerdeError) as exc:
        raise RecordingError(f"cannot serialise a {msgtype}: {exc}") from exc


def deserialize(msgtype: str, data: bytes | memoryview) -> Any:
    """Deserialise one ``msgtype`` message; :class:`RecordingError` when it is corrupt."""
    from rosbags.serde import SerdeError

    try:
        return ch.typestore().deserialize_cdr(data, msgtype)
    except SerdeError as exc:
        raise RecordingError(
            f"a {msgtype} message is truncated or corrupt ({exc}); the file is damaged or "
            "uses another definition of the message"
        ) from exc


def header(t_us: int, frame_id: str) -> Any:
    """Build a ``std_msgs/Header`` for a time in µs since the Unix epoch."""
    types = ch.typestore().types
    sec, rem_us = divmod(int(t_us), 1_000_000)
    return types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=rem_us * 1000),
        frame_id=frame_id,
    )


def stamp_us(msg: Any) -> int:
    """Return a message's header stamp in µs (nanoseconds below a µs are dropped)."""
    return int(msg.header.stamp.sec) * 1_000_000 + int(msg.header.stamp.nanosec) // 1000


# --- events -----------------------------------------------------------------------------


def libcaer_data(events: EventArray) -> npt.NDArray[np.uint32]:
    """Return the ``libcaer`` data word of each event: ``x << 17 | y << 2 | p << 1 | 1``."""
    data: npt.NDArray[np.uint32] = np.left_shift(events["x"], 17, dtype=np.uint32)
    tmp = np.left_shift(events["y"], 2, dtype=np.uint32)
    np.bitwise_or(data, tmp, out=data)
    np.left_shift(events["p"], 1, out=tmp, dtype=np.uint32)
    np.bitwise_or(data, tmp, out=data)
    np.bitwise_or(data, 1, out=data)  # libcaer's valid mark
    return data


def pixel_maxima(data: npt.NDArray[np.uint32]) -> tuple[int, int]:
    """Return the largest x and the largest y of non-empty ``libcaer`` data words.

    x is the word's top field, so the largest word holds the largest x: one ``max`` for
    x and one masked ``max`` for y, instead of unpacking both fields.
    """
    return int(data.max()) >> 17, int(np.bitwise_and(data, 0x7FFF << 2).max()) >> 2


def libcaer_words(
    t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
) -> npt.NDArray[np.void]:
    """Interleave data words and times into ``libcaer`` 8-byte words (ts = t mod 2^31)."""
    words = np.empty(t.size, dtype=LIBCAER_WORD)
    words["data"] = data
    np.bitwise_and(t, TS_MASK, out=words["ts"], casting="unsafe")
    return words


def libcaer_events(
    t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
) -> EventArray:
    """Build an event array from times (µs) and ``libcaer`` data words."""
    n = data.size
    out = np.empty(n, dtype=EVENT_DTYPE)
    out["t"] = t
    tmp = np.empty(n, dtype=np.uint32)
    np.right_shift(data, 17, out=tmp)
    out["x"] = tmp
    np.right_shift(data, 2, out=tmp)
    np.bitwise_and(tmp, 0x7FFF, out=tmp)
    out["y"] = tmp
    np.right_shift(data, 1, out=tmp)
    np.bitwise_and(tmp, 1, out=tmp)
    out["p"] = tmp
    return out


def encode_libcaer(events: EventArray) -> npt.NDArray[np.void]:
    """Pack events into ``libcaer`` 8-byte words (one packet's events share ``t >> 31``)."""
    return libcaer_words(np.ascontiguousarray(events["t"]), libcaer_data(events))


def decode_libcaer(payload: npt.NDArray[np.uint8] | bytes, time_base_ns: int) -> EventArray:
    """Unpack ``libcaer`` words into events; events without the valid bit are skipped."""
    buf = np.frombuffer(payload, dtype=np.uint8) if isinstance(payload, bytes) else payload
    if buf.size % 8:
        raise RecordingError(
            f"libcaer event payload of {buf.size} bytes is not a multiple of 8; "
            "the packet is corrupt"
        )
    words = buf.view(LIBCAER_WORD)
    data = words["data"]
    out = np.empty(words.size, dtype=EVENT_DTYPE)
    if time_base_ns % 1000 == 0:
        out["t"] = words["ts"].astype(np.int64) + time_base_ns // 1000
    else:  # a foreign writer with a sub-µs time base: compute in ns, then floor
        out["t"] = (words["ts"].astype(np.int64) * 1000 + time_base_ns) // 1000
    out["x"] = (data >> 17) & 0x7FFF
    out["y"] = (data >> 2) & 0x7FFF
    out["p"] = (data >> 1) & 1
    valid = (data & 1).astype(bool)
    if not valid.all():
        out = out[valid]
    return out


_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iII")  # sec, nanosec, frame_id length
_SIZE = struct.Struct("<II")  # height, width
_SEQ_BASE = struct.Struct("<QQ")  # seq, time_base
_LIBCAER_STR = _U32.pack(8) + b"libcaer\x00"


def _pad(pos: int, n: int) -> int:
    return -pos % n


def pack_event_packet(
    events: EventArray,
    *,
    seq: int,
    sensor_size: tuple[int, int],
    frame_id: str,
    stamp_us: int | None = None,
) -> bytes:
    """Serialise one ``EventPacket`` (encoding ``libcaer``) holding ``events``.

    The writer itself uses :func:`event_packet_head` and a view of the words.
    """
    words = encode_libcaer(events).view(np.uint8)
    head = event_packet_head(
        words.size,
        int(events["t"][0]),
        seq=seq,
        sensor_size=sensor_size,
        frame_id=frame_id,
        stamp_us=stamp_us,
    )
    return head + words.tobytes()


def event_packet_head(
    n_bytes: int,
    first_t_us: int,
    *,
    seq: int,
    sensor_size: tuple[int, int],
    frame_id: str,
    stamp_us: int | None = None,
) -> bytes:
    """Return the serialised ``EventPacket`` up to its ``n_bytes`` of ``libcaer`` words.

    The packet is this head followed by the words themselves, so a writer can hand the
    words over as a view instead of copying them into one ``bytes`` first.  Built with a
    few ``struct`` calls, since it runs for every millisecond of a recording.
    """
    time_base_ns = (first_t_us & ~TS_MASK) * 1000
    sec, rem_us = divmod(first_t_us if stamp_us is None else int(stamp_us), 1_000_000)
    fid = frame_id.encode("utf-8") + b"\x00"
    pos = 12 + len(fid)
    pad1 = _pad(pos, 4)
    pos += pad1 + 8
    pad2 = _pad(pos, 8)
    pos += pad2 + 16 + 12 + 1
    return b"".join(
        (
            b"\x00\x01\x00\x00",
            _STAMP.pack(sec, rem_us * 1000, len(fid)),
            fid,
            b"\x00" * pad1,
            _SIZE.pack(sensor_size[1], sensor_size[0]),
            b"\x00" * pad2,
            _SEQ_BASE.pack(seq, time_base_ns),
            _LIBCAER_STR + b"\x00",  # encoding, then is_bigendian = false
            b"\x00" * _pad(pos, 4),
            _U32.pack(n_bytes),
        )
    )


class EventPacketHeads:
    """:func:`event_packet_head` for one sensor and frame id, from a layout made once.

    A writer calls it for every packet (every millisecond of a recording); the frame id,
    the sensor size and the paddings between them are the same each time, so one
    precompiled ``struct`` packs the whole head in a single call.  The bytes are those
    of :func:`event_packet_head` (the recording's time is its own stamp).
    """

    def __init__(self, sensor_size: tuple[int, int], frame_id: str) -> None:
        fid = frame_id.encode("utf-8") + b"\x00"
        pos = 12 + len(fid)
        pad1 = _pad(pos, 4)
        pos += pad1 + 8
        pad2 = _pad(pos, 8)
        pos += pad2 + 16 + 12 + 1
        # CDR header, stamp, frame id, size, seq and time base, "libcaer", is_bigendian
        # (false: a zero byte), padding, the words' length.
        self._struct = struct.Struct(
            f"<4siII{len(fid)}s{pad1}xII{pad2}xQQ{len(_LIBCAER_STR)}s{1 + _pad(pos, 4)}xI")
        self._fixed = (len(fid), fid, int(sensor_size[1]), int(sensor_size[0]))

    def __call__(self, n_bytes: int, first_t_us: int, seq: int) -> bytes:
        """Return the head of a packet of ``n_bytes`` of words from ``first_t_us``."""
        sec, rem_us = divmod(first_t_us, 1_000_000)
        n_fid, fid, height, width = self._fixed
        return self._struct.pack(b"\x00\x01\x00\x00", sec, rem_us * 1000, n_fid, fid, height,
                                 width, seq, (first_t_us & ~TS_MASK) * 1000, _LIBCAER_STR,
                                 n_bytes)


def parse_event_packet(
    data: bytes | memoryview,
) -> tuple[int, int, int, int, str, bool, memoryview]:
    """Return ``(width, height, seq, time_base_ns, encoding, is_bigendian, payload)``.

    The payload is a view into ``data`` (no copy, no message object).  Raises
    :class:`RecordingError` when the message is short or corrupt.
    """
    buf = memoryview(data)
    try:
        if bytes(buf[:2]) != b"\x00\x01":
            raise RecordingError("EventPacket is not little-endian CDR")
        _sec, _nsec, fid_len = _STAMP.unpack_from(buf, 4)
        pos = 12 + fid_len
        pos += _pad(pos, 4)
        height, width = _SIZE.unpack_from(buf, 4 + pos)
        pos += 8
        pos += _pad(pos, 8)
        seq, time_base = _SEQ_BASE.unpack_from(buf, 4 + pos)
        pos += 16
        (enc_len,) = _U32.unpack_from(buf, 4 + pos)
        encoding = bytes(buf[8 + pos : 8 + pos + max(enc_len - 1, 0)]).decode("utf-8", "replace")
        pos += 4 + enc_len
        is_bigendian = bool(buf[4 + pos])
        pos += 1
        pos += _pad(pos, 4)
        (n_bytes,) = _U32.unpack_from(buf, 4 + pos)
        start = 8 + pos
    except (struct.error, IndexError) as exc:
        raise RecordingError(f"EventPacket is truncated or corrupt ({exc})") from exc
    if start + n_bytes > len(buf):
        raise RecordingError(
            f"EventPacket claims {n_bytes} event bytes but only {len(buf) - start} follow; "
            "the message is truncated"
        )
    return width, height, seq, time_base, encoding, is_bigendian, buf[start : start + n_bytes]


# --- frames -----------------------------------------------------------------------------


def pack_image(frame: Frame, frame_id: str) -> bytes:
    """Serialise a frame as ``sensor_msgs/Image`` (little-endian rows, no padding)."""
    try:
        channels, dt = IMAGE_ENCODINGS[frame.encoding]
    except KeyError:
        raise RecordingError(
            f"image encoding {frame.encoding!r} is not supported; use one of "
            f"{sorted(IMAGE_ENCODINGS)}"
        ) from None
    img = np.ascontiguousarray(frame.image, dtype=dt)
    expected_ndim = 2 if channels == 1 else 3
    if img.ndim != expected_ndim or (channels > 1 and img.shape[2] != channels):
        raise RecordingError(
            f"a {frame.encoding} image must have shape (height, width"
            f"{'' if channels == 1 else f', {channels}'}), got {frame.image.shape}"
        )
    height, width = img.shape[:2]
    return serialize(
        "sensor_msgs/msg/Image",
        header=header(frame.t_us, frame_id),
        height=height,
        width=width,
        encoding=frame.encoding,
        is_bigendian=0,
        step=width * channels * img.dtype.itemsize,
        data=img.view(np.uint8).reshape(-1),
    )


def unpack_image(data: bytes | memoryview) -> tuple[int, str, npt.NDArray[Any]]:
    """Deserialise a ``sensor_msgs/Image``; returns ``(t_us, encoding, image)``."""
    msg = deserialize("sensor_msgs/msg/Image", data)
    enc = msg.encoding
    if enc not in IMAGE_ENCODINGS:
        raise RecordingError(f"image encoding {enc!r} is not supported by this reader")
    channels, dt = IMAGE_ENCODINGS[enc]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = np.dtype(dt).itemsize
    raw = msg.data
    if raw.size != step * height or step < width * channels * itemsize:
        raise RecordingError(
            f"image of {width}x{height} {enc} with step {step} holds {raw.size} bytes; corrupt"
        )
    rows = raw.reshape(height, step)[:, : width * channels * itemsize]
    dtype = np.dtype(dt).newbyteorder(">" if msg.is_bigendian else "<") if itemsize > 1 else dt
    img = np.ascontiguousarray(rows).view(dtype).astype(np.dtype(dt).newbyteorder("="))
    shape = (height, width) if channels == 1 else (height, width, channels)
    return stamp_us(msg), enc, img.reshape(shape)


def pack_exposure(frame: Frame, frame_id: str) -> bytes:
    """Serialise the exposure record that accompanies a frame."""
    return serialize(
        "evpr_msgs/msg/FrameExposure",
        header=header(frame.t_us, frame_id),
        frame_index=frame.index,
        exposure_start_us=frame.exposure_start_us,
        exposure_end_us=frame.exposure_end_us,
    )


def unpack_exposure(data: bytes | memoryview) -> tuple[int, int, int, int]:
    """Return ``(t_us, frame_index, exposure_start_us, exposure_end_us)``."""
    m = deserialize("evpr_msgs/msg/FrameExposure", data)
    return stamp_us(m), int(m.frame_index), int(m.exposure_start_us), int(m.exposure_end_us)


# --- IMU --------------------------------------------------------------------------------


_IMU_BODY = struct.Struct("<37d")  # orientation 4, covariance 9, gyro 3, 9, accel 3, 9


def _stamped_layout(frame_id: str, n_doubles: int) -> tuple[np.dtype[np.void], bytes]:
    """Return a record dtype for a header-then-float64 message, and its fixed prefix.

    ``sensor_msgs/Imu`` and ``sensor_msgs/Temperature`` are a ``std_msgs/Header``
    followed by float64s, so for one ``frame_id`` every message has the same length and
    only the stamp and the values differ: a batch is serialised as one numpy array.
    """
    fid = frame_id.encode("utf-8") + b"\x00"
    pos = 12 + len(fid)
    body = 4 + pos + _pad(pos, 8)
    dtype = np.dtype(
        {
            "names": ["sec", "nsec", "v"],
            "formats": ["<i4", "<u4", ("<f8", (n_doubles,))],
            "offsets": [4, 8, body],
            "itemsize": body + 8 * n_doubles,
        }
    )
    prefix = b"\x00\x01\x00\x00" + bytes(8) + _U32.pack(len(fid)) + fid
    return dtype, prefix


def _stamped_batch(
    t_us: npt.NDArray[np.int64], frame_id: str, values: npt.NDArray[np.float64]
) -> list[bytes]:
    dtype, prefix = _stamped_layout(frame_id, values.shape[1])
    n = t_us.size
    rec = np.zeros(n, dtype=dtype)
    raw = rec.view(np.uint8).reshape(n, dtype.itemsize)
    raw[:, : len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
    sec, rem = np.divmod(t_us, 1_000_000)
    rec["sec"] = sec
    rec["nsec"] = rem * 1000
    rec["v"] = values
    size = dtype.itemsize
    buf = rec.tobytes()
    return [buf[i : i + size] for i in range(0, n * size, size)]


def pack_imu_batch(samples: npt.NDArray[np.void], frame_id: str) -> list[bytes]:
    """Serialise IMU samples as ``sensor_msgs/Imu`` messages, one per sample.

    Built with one numpy array per batch: IMU at 1 kHz is a recording's most frequent
    message after the event packets.
    """
    values = np.zeros((samples.size, 37), dtype=np.float64)
    values[:, 3] = 1.0
    values[:, 4] = -1.0  # the DAVIS346's IMU gives no orientation estimate (REP 145)
    for col, name in ((13, "gx"), (14, "gy"), (15, "gz"), (25, "ax"), (26, "ay"), (27, "az")):
        values[:, col] = samples[name]
    return _stamped_batch(samples["t"].astype(np.int64), frame_id, values)


def pack_temperature_batch(
    t_us: npt.NDArray[np.int64], temperature_c: npt.NDArray[np.float64], frame_id: str
) -> list[bytes]:
    """Serialise ``sensor_msgs/Temperature`` messages (variance 0 = unknown), one per time.

    One per IMU sample, so packed like those.
    """
    values = np.zeros((t_us.size, 2), dtype=np.float64)
    values[:, 0] = temperature_c
    return _stamped_batch(np.asarray(t_us, dtype=np.int64), frame_id, values)


def parse_imu(data: bytes | memoryview) -> tuple[int, float, float, float, float, float, float]:
    """Return ``(t_us, ax, ay, az, gx, gy, gz)`` of a ``sensor_msgs/Imu``."""
    buf = memoryview(data)
    try:
        if bytes(buf[:2]) != b"\x00\x01":
            raise RecordingError("Imu message is not little-endian CDR")
        sec, nsec, fid_len = _STAMP.unpack_from(buf, 4)
        pos = 12 + fid_len
        pos += _pad(pos, 8)
        v = _IMU_BODY.unpack_from(buf, 4 + pos)
    except struct.error as exc:
        raise RecordingError(f"Imu message is truncated or corrupt ({exc})") from exc
    return sec * 1_000_000 + nsec // 1000, v[25], v[26], v[27], v[13], v[14], v[15]


def unpack_temperature(data: bytes | memoryview) -> tuple[int, float]:
    """Return ``(t_us, temperature_c)``."""
    msg = deserialize("sensor_msgs/msg/Temperature", data)
    return stamp_us(msg), float(msg.temperature)


# --- special events and stats -----------------------------------------------------------


_SPECIAL_FIELDS = (("t_us", "t"), ("kind", "kind"), ("data", "data"))  # message, SPECIAL_DTYPE


def pack_special(specials: npt.NDArray[np.void], frame_id: str) -> bytes:
    """Serialise a batch of special events (stamp = the first event's time)."""
    return serialize(
        "evpr_msgs/msg/SpecialEvents",
        header=header(int(specials["t"][0]), frame_id),
        **{name: np.ascontiguousarray(specials[column]) for name, column in _SPECIAL_FIELDS},
    )


def unpack_special(data: bytes | memoryview) -> npt.NDArray[np.void]:
    """Deserialise a ``SpecialEvents`` batch into a special-event array."""
    msg = deserialize("evpr_msgs/msg/SpecialEvents", data)
    n = msg.t_us.size
    if msg.kind.size != n or msg.data.size != n:
        raise RecordingError(
            f"SpecialEvents has {n} times but {msg.kind.size} kinds and "
            f"{msg.data.size} data words; corrupt"
        )
    out = np.empty(n, dtype=SPECIAL_DTYPE)
    for name, column in _SPECIAL_FIELDS:
        out[column] = getattr(msg, name)
    return out


def pack_stats(stats: RecordingStats, frame_id: str) -> bytes:
    """Serialise a :class:`RecordingStats` (its fields are the message's, header aside)."""
    return serialize(
        "evpr_msgs/msg/RecordingStats",
        header=header(stats.interval_end_us, frame_id),
        **dataclasses.asdict(stats),
    )


_STATS_GPS_BYTES = 3 * 8 + 2 * 4 + 1
"""Bytes of the GPS fields appended to ``RecordingStats`` (8-aligned where they start)."""


def unpack_stats(data: bytes | memoryview) -> RecordingStats:
    """Deserialise a ``RecordingStats`` message.

    A message of the older layout, without the GPS fields at its end, reads with those
    fields 0: CDR appends them after the last old field, so that message followed by as
    many zero bytes is exactly a message of the current layout (and only such a message:
    the size must match to the byte).
    """
    try:
        msg = deserialize("evpr_msgs/msg/RecordingStats", data)
    except RecordingError as exc:
        try:
            msg = deserialize("evpr_msgs/msg/RecordingStats",
                              bytes(data) + bytes(_STATS_GPS_BYTES))
        except RecordingError:
            raise exc from None
    return RecordingStats(
        **{f.name: int(getattr(msg, f.name)) for f in dataclasses.fields(RecordingStats)}
    )


# --- GPS, camera info, vehicle signals --------------------------------------------------


COVARIANCE_TYPE_UNKNOWN = 0
COVARIANCE_TYPE_APPROXIMATED = 1
"""``NavSatFix.position_covariance_type``: from a dilution of precision, as NMEA gives."""


def pack_gps(fix: np.void, frame_id: str, covariance: npt.ArrayLike | None = None) -> bytes:
    """Serialise one GNSS fix as ``sensor_msgs/NavSatFix``.

    ``covariance``: the 9 ENU position covariance values, m² (row-major), approximated
    (from HDOP); None: unknown (all zero, type unknown).
    """
    status = ch.typestore().types["sensor_msgs/msg/NavSatStatus"]
    cov = np.zeros(9) if covariance is None else np.asarray(covariance, np.float64).reshape(9)
    return serialize(
        "sensor_msgs/msg/NavSatFix",
        header=header(int(fix["t"]), frame_id),
        status=status(status=int(fix["status"]), service=int(fix["service"])),
        latitude=float(fix["latitude_deg"]),
        longitude=float(fix["longitude_deg"]),
        altitude=float(fix["altitude_m"]),
        position_covariance=np.ascontiguousarray(cov),
        position_covariance_type=COVARIANCE_TYPE_UNKNOWN if covariance is None
        else COVARIANCE_TYPE_APPROXIMATED,
    )


def pack_nmea(t_us: int, sentence: str, frame_id: str) -> bytes:
    """Serialise one NMEA sentence (without its line end) as ``nmea_msgs/Sentence``."""
    return serialize("nmea_msgs/msg/Sentence", header=header(t_us, frame_id), sentence=sentence)


def unpack_nmea(data: bytes | memoryview) -> tuple[int, str]:
    """Return ``(t_us, sentence)`` of a ``nmea_msgs/Sentence``."""
    m = deserialize("nmea_msgs/msg/Sentence", data)
    return stamp_us(m), str(m.sentence)


def unpack_gps(data: bytes | memoryview) -> tuple[int, float, float, float, int, int]:
    """Return ``(t_us, latitude, longitude, altitude, status, service)``."""
    m = deserialize("sensor_msgs/msg/NavSatFix", data)
    return (
        stamp_us(m),
        float(m.latitude),
        float(m.longitude),
        float(m.altitude),
        int(m.status.status),
        int(m.status.service),
    )


def pack_camera_info(t_us: int, info: CameraInfo, frame_id: str) -> bytes:
    """Serialise a :class:`CameraInfo` as ``sensor_msgs/CameraInfo``."""
    x, y, h, w, rectify = info.roi
    roi = ch.typestore().types["sensor_msgs/msg/RegionOfInterest"]
    return serialize(
        "sensor_msgs/msg/CameraInfo",
        header=header(t_us, frame_id),
        height=info.height,
        width=info.width,
        distortion_model=info.distortion_model,
        **{name: np.asarray(getattr(info, name), np.float64) for name in "dkrp"},
        binning_x=info.binning_x,
        binning_y=info.binning_y,
        roi=roi(x_offset=x, y_offset=y, height=h, width=w, do_rectify=bool(rectify)),
    )


def unpack_camera_info(data: bytes | memoryview) -> tuple[int, CameraInfo]:
    """Return ``(t_us, CameraInfo)``."""
    m = deserialize("sensor_msgs/msg/CameraInfo", data)
    roi = m.roi
    info = CameraInfo(
        width=int(m.width),
        height=int(m.height),
        distortion_model=m.distortion_model,
        d=tuple(float(v) for v in m.d),
        k=tuple(float(v) for v in m.k),
        r=tuple(float(v) for v in m.r),
        p=tuple(float(v) for v in m.p),
        binning_x=int(m.binning_x),
        binning_y=int(m.binning_y),
        roi=(
            int(roi.x_offset),
            int(roi.y_offset),
            int(roi.height),
            int(roi.width),
            bool(roi.do_rectify),
        ),
    )
    return stamp_us(m), info


def pack_signal(t_us: int, value: float, unit: str, frame_id: str) -> bytes:
    """Serialise one vehicle-signal sample."""
    return serialize(
        ch.SIGNAL_TYPE, header=header(t_us, frame_id), value=float(value), unit=unit
    )


def unpack_signal(data: bytes | memoryview) -> tuple[int, float, str]:
    """Return ``(t_us, value, unit)``."""
    m = deserialize(ch.SIGNAL_TYPE, data)
    return stamp_us(m), float(m.value), str(m.unit)


def pack_place_match(t_us: int, fields: Mapping[str, Any], frame_id: str) -> bytes:
    """Serialise one live localisation answer (``evpr_msgs/PlaceMatch``) stamped ``t_us``."""
    return serialize(
        ch.LOCALIZATION.msgtype, header=header(t_us, frame_id), place=int(fields["place"]),
        reference_place=int(fields["reference_place"]),
        reference_t_us=int(fields["reference_t_us"]), distance=float(fields["distance"]),
        margin=float(fields["margin"]), latency_ms=float(fields["latency_ms"]),
        method=str(fields["method"]))


def unpack_place_match(data: bytes | memoryview) -> dict[str, Any]:
    """Return one answer as a dict (``t_us`` and the message's fields)."""
    m = deserialize(ch.LOCALIZATION.msgtype, data)
    return {"t_us": stamp_us(m), "place": int(m.place),
            "reference_place": int(m.reference_place), "reference_t_us": int(m.reference_t_us),
            "distance": float(m.distance), "margin": float(m.margin),
            "latency_ms": float(m.latency_ms), "method": str(m.method)}
