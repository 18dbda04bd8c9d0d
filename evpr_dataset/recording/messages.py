"""CDR layouts of the recording's messages and the ``libcaer`` event encoding.

Each ``*_SPEC`` mirrors a ``.msg`` file in ``schemas/ros2`` field by field (a test checks
that they agree).  The ``libcaer`` encoding packs one event into 8 bytes: a uint32
``x << 17 | y << 2 | p << 1 | 1`` (bit 0 is libcaer's valid mark) and an int32 holding the
low 31 bits of the timestamp in µs; the packet's ``time_base`` (ns) holds the rest, so the
event's time is ``time_base + ts * 1000`` ns.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import RecordingError
from evpr_dataset.events import EVENT_DTYPE, EventArray
from evpr_dataset.recording.cdr import FieldSpec, deserialize, serialize
from evpr_dataset.samples import (
    IMU_DTYPE,
    SPECIAL_DTYPE,
    CameraInfo,
    Frame,
    RecordingStats,
)

TIME_SPEC: FieldSpec = (("sec", "int32"), ("nanosec", "uint32"))
HEADER_SPEC: FieldSpec = (("stamp", TIME_SPEC), ("frame_id", "string"))
EVENT_PACKET_SPEC: FieldSpec = (
    ("header", HEADER_SPEC),
    ("height", "uint32"),
    ("width", "uint32"),
    ("seq", "uint64"),
    ("time_base", "uint64"),
    ("encoding", "string"),
    ("is_bigendian", "bool"),
    ("events", "uint8[]"),
)
IMAGE_SPEC: FieldSpec = (
    ("header", HEADER_SPEC),
    ("height", "uint32"),
    ("width", "uint32"),
    ("encoding", "string"),
    ("is_bigendian", "uint8"),
    ("step", "uint32"),
    ("data", "uint8[]"),
)
QUATERNION_SPEC: FieldSpec = (
    ("x", "float64"),
    ("y", "float64"),
    ("z", "float64"),
    ("w", "float64"),
)
VECTOR3_SPEC: FieldSpec = (("x", "float64"), ("y", "float64"), ("z", "float64"))
IMU_SPEC: FieldSpec = (
    ("header", HEADER_SPEC),
    ("orientation", QUATERNION_SPEC),
    ("orientation_covariance", "float64[9]"),
    ("angular_velocity", VECTOR3_SPEC),
    ("angular_velocity_covariance", "float64[9]"),
    ("linear_acceleration", VECTOR3_SPEC),
    ("linear_acceleration_covariance", "float64[9]"),
)
TEMPERATURE_SPEC: FieldSpec = (
    ("header", HEADER_SPEC),
    ("temperature", "float64"),
    ("variance", "float64"),
)
FRAME_EXPOSURE_SPEC: FieldSpec = (
    ("header", HEADER_SPEC),
    ("frame_index", "uint64"),
    ("exposure_start_us", "int64"),
    ("exposure_end_us", "int64"),
)
SPECIAL_EVENTS_SPEC: FieldSpec = (
    ("header", HEADER_SPEC),
    ("t_us", "int64[]"),
    ("kind", "uint8[]"),
    ("data", "uint32[]"),
)
_STATS_COUNTERS = (
    "events",
    "frames",
    "imu_samples",
    "usb_transfers",
    "usb_bytes",
    "dropped_words",
    "garbled_words",
    "incomplete_frames",
)
RECORDING_STATS_SPEC: FieldSpec = (
    ("header", HEADER_SPEC),
    ("interval_start_us", "int64"),
    ("interval_end_us", "int64"),
    *((name, "uint64") for name in _STATS_COUNTERS),
    ("queue_depth", "uint32"),
    ("queue_capacity", "uint32"),
)

NAVSAT_STATUS_SPEC: FieldSpec = (("status", "int8"), ("service", "uint16"))
NAVSAT_FIX_SPEC: FieldSpec = (
    ("header", HEADER_SPEC),
    ("status", NAVSAT_STATUS_SPEC),
    ("latitude", "float64"),
    ("longitude", "float64"),
    ("altitude", "float64"),
    ("position_covariance", "float64[9]"),
    ("position_covariance_type", "uint8"),
)
ROI_SPEC: FieldSpec = (
    ("x_offset", "uint32"),
    ("y_offset", "uint32"),
    ("height", "uint32"),
    ("width", "uint32"),
    ("do_rectify", "bool"),
)
CAMERA_INFO_SPEC: FieldSpec = (
    ("header", HEADER_SPEC),
    ("height", "uint32"),
    ("width", "uint32"),
    ("distortion_model", "string"),
    ("d", "float64[]"),
    ("k", "float64[9]"),
    ("r", "float64[9]"),
    ("p", "float64[12]"),
    ("binning_x", "uint32"),
    ("binning_y", "uint32"),
    ("roi", ROI_SPEC),
)
VEHICLE_SIGNAL_SPEC: FieldSpec = (("header", HEADER_SPEC), ("value", "float64"), ("unit", "string"))

SPECS_BY_TYPE: dict[str, FieldSpec] = {
    "sensor_msgs/msg/NavSatFix": NAVSAT_FIX_SPEC,
    "sensor_msgs/msg/NavSatStatus": NAVSAT_STATUS_SPEC,
    "sensor_msgs/msg/CameraInfo": CAMERA_INFO_SPEC,
    "sensor_msgs/msg/RegionOfInterest": ROI_SPEC,
    "evpr_msgs/msg/VehicleSignal": VEHICLE_SIGNAL_SPEC,
    "event_camera_msgs/msg/EventPacket": EVENT_PACKET_SPEC,
    "sensor_msgs/msg/Image": IMAGE_SPEC,
    "sensor_msgs/msg/Imu": IMU_SPEC,
    "sensor_msgs/msg/Temperature": TEMPERATURE_SPEC,
    "evpr_msgs/msg/FrameExposure": FRAME_EXPOSURE_SPEC,
    "evpr_msgs/msg/SpecialEvents": SPECIAL_EVENTS_SPEC,
    "evpr_msgs/msg/RecordingStats": RECORDING_STATS_SPEC,
    "std_msgs/msg/Header": HEADER_SPEC,
    "builtin_interfaces/msg/Time": TIME_SPEC,
    "geometry_msgs/msg/Quaternion": QUATERNION_SPEC,
    "geometry_msgs/msg/Vector3": VECTOR3_SPEC,
}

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


def header(t_us: int, frame_id: str) -> dict[str, Any]:
    """Build a ``std_msgs/Header`` value for a time in µs since the Unix epoch."""
    sec, rem_us = divmod(int(t_us), 1_000_000)
    return {"stamp": {"sec": sec, "nanosec": rem_us * 1000}, "frame_id": frame_id}


def stamp_us(hdr: dict[str, Any]) -> int:
    """Return a header's stamp in µs (nanoseconds below a µs are dropped)."""
    return int(hdr["stamp"]["sec"]) * 1_000_000 + int(hdr["stamp"]["nanosec"]) // 1000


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

    Equivalent to ``serialize(EVENT_PACKET_SPEC, ...)`` (a test checks it) but built with
    a few ``struct`` calls around the words, since it runs for every millisecond of a
    recording (the writer itself uses :func:`event_packet_head` and a view of the words).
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
    words over as a view instead of copying them into one ``bytes`` first.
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


def parse_event_packet(
    data: bytes | memoryview,
) -> tuple[int, int, int, int, str, bool, memoryview]:
    """Return ``(width, height, seq, time_base_ns, encoding, is_bigendian, payload)``.

    The fast counterpart of ``deserialize(EVENT_PACKET_SPEC, ...)``: the payload is a view
    into ``data``.  Raises :class:`RecordingError` when the message is short or corrupt.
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


def unpack_event_packet(data: bytes | memoryview) -> tuple[dict[str, Any], EventArray]:
    """Deserialise an ``EventPacket``; returns its fields and the decoded events."""
    msg = deserialize(EVENT_PACKET_SPEC, data, what="EventPacket")
    if msg["encoding"] != "libcaer":
        raise RecordingError(
            f"EventPacket encoding {msg['encoding']!r} is not supported; this reader decodes "
            "'libcaer' (convert with the tool that wrote it)"
        )
    if msg["is_bigendian"]:
        raise RecordingError("big-endian EventPacket payloads are not supported")
    return msg, decode_libcaer(msg["events"], int(msg["time_base"]))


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
        IMAGE_SPEC,
        {
            "header": header(frame.t_us, frame_id),
            "height": height,
            "width": width,
            "encoding": frame.encoding,
            "is_bigendian": 0,
            "step": width * channels * img.dtype.itemsize,
            "data": img.view(np.uint8).ravel(),
        },
    )


def unpack_image(data: bytes | memoryview) -> tuple[int, str, npt.NDArray[Any]]:
    """Deserialise a ``sensor_msgs/Image``; returns ``(t_us, encoding, image)``."""
    msg = deserialize(IMAGE_SPEC, data, what="Image")
    enc = msg["encoding"]
    if enc not in IMAGE_ENCODINGS:
        raise RecordingError(f"image encoding {enc!r} is not supported by this reader")
    channels, dt = IMAGE_ENCODINGS[enc]
    height, width, step = int(msg["height"]), int(msg["width"]), int(msg["step"])
    itemsize = np.dtype(dt).itemsize
    raw = msg["data"]
    if raw.size != step * height or step < width * channels * itemsize:
        raise RecordingError(
            f"image of {width}x{height} {enc} with step {step} holds {raw.size} bytes; corrupt"
        )
    rows = raw.reshape(height, step)[:, : width * channels * itemsize]
    dtype = np.dtype(dt).newbyteorder(">" if msg["is_bigendian"] else "<") if itemsize > 1 else dt
    img = np.ascontiguousarray(rows).view(dtype).astype(np.dtype(dt).newbyteorder("="))
    shape = (height, width) if channels == 1 else (height, width, channels)
    return stamp_us(msg["header"]), enc, img.reshape(shape)


def pack_exposure(frame: Frame, frame_id: str) -> bytes:
    """Serialise the exposure record that accompanies a frame."""
    return serialize(
        FRAME_EXPOSURE_SPEC,
        {
            "header": header(frame.t_us, frame_id),
            "frame_index": frame.index,
            "exposure_start_us": frame.exposure_start_us,
            "exposure_end_us": frame.exposure_end_us,
        },
    )


def unpack_exposure(data: bytes | memoryview) -> tuple[int, int, int, int]:
    """Return ``(t_us, frame_index, exposure_start_us, exposure_end_us)``."""
    msg = deserialize(FRAME_EXPOSURE_SPEC, data, what="FrameExposure")
    return (
        stamp_us(msg["header"]),
        int(msg["frame_index"]),
        int(msg["exposure_start_us"]),
        int(msg["exposure_end_us"]),
    )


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

    Equivalent to ``serialize(IMU_SPEC, ...)`` per sample (a test checks it), built with
    one numpy array per batch: IMU at 1 kHz is a recording's most frequent message.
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
    """Serialise ``sensor_msgs/Temperature`` messages (variance 0 = unknown), one per time."""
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


def unpack_imu(data: bytes | memoryview) -> npt.NDArray[np.void]:
    """Deserialise a ``sensor_msgs/Imu`` into a one-element IMU array (temperature NaN)."""
    t, ax, ay, az, gx, gy, gz = parse_imu(data)
    out = np.zeros(1, dtype=IMU_DTYPE)
    out[0] = (t, ax, ay, az, gx, gy, gz, np.nan)
    return out


def unpack_temperature(data: bytes | memoryview) -> tuple[int, float]:
    """Return ``(t_us, temperature_c)``."""
    msg = deserialize(TEMPERATURE_SPEC, data, what="Temperature")
    return stamp_us(msg["header"]), float(msg["temperature"])


# --- special events and stats -----------------------------------------------------------


def pack_special(specials: npt.NDArray[np.void], frame_id: str) -> bytes:
    """Serialise a batch of special events (stamp = the first event's time)."""
    return serialize(
        SPECIAL_EVENTS_SPEC,
        {
            "header": header(int(specials["t"][0]), frame_id),
            "t_us": specials["t"],
            "kind": specials["kind"],
            "data": specials["data"],
        },
    )


def unpack_special(data: bytes | memoryview) -> npt.NDArray[np.void]:
    """Deserialise a ``SpecialEvents`` batch into a special-event array."""
    msg = deserialize(SPECIAL_EVENTS_SPEC, data, what="SpecialEvents")
    n = msg["t_us"].size
    if msg["kind"].size != n or msg["data"].size != n:
        raise RecordingError(
            f"SpecialEvents has {n} times but {msg['kind'].size} kinds and "
            f"{msg['data'].size} data words; corrupt"
        )
    out = np.empty(n, dtype=SPECIAL_DTYPE)
    out["t"] = msg["t_us"]
    out["kind"] = msg["kind"]
    out["data"] = msg["data"]
    return out


def pack_stats(stats: RecordingStats, frame_id: str) -> bytes:
    """Serialise a :class:`RecordingStats`."""
    values: dict[str, Any] = {
        name: getattr(stats, name) for name, _ in RECORDING_STATS_SPEC if name != "header"
    }
    values["header"] = header(stats.interval_end_us, frame_id)
    return serialize(RECORDING_STATS_SPEC, values)


def unpack_stats(data: bytes | memoryview) -> RecordingStats:
    """Deserialise a ``RecordingStats`` message."""
    msg = deserialize(RECORDING_STATS_SPEC, data, what="RecordingStats")
    msg.pop("header")
    return RecordingStats(**{k: int(v) for k, v in msg.items()})


# --- GPS, camera info, vehicle signals --------------------------------------------------


def pack_gps(fix: np.void, frame_id: str) -> bytes:
    """Serialise one GNSS fix as ``sensor_msgs/NavSatFix`` (covariance unknown)."""
    return serialize(
        NAVSAT_FIX_SPEC,
        {
            "header": header(int(fix["t"]), frame_id),
            "status": {"status": int(fix["status"]), "service": int(fix["service"])},
            "latitude": float(fix["latitude_deg"]),
            "longitude": float(fix["longitude_deg"]),
            "altitude": float(fix["altitude_m"]),
            "position_covariance": np.zeros(9),
            "position_covariance_type": 0,
        },
    )


def unpack_gps(data: bytes | memoryview) -> tuple[int, float, float, float, int, int]:
    """Return ``(t_us, latitude, longitude, altitude, status, service)``."""
    msg = deserialize(NAVSAT_FIX_SPEC, data, what="NavSatFix")
    return (
        stamp_us(msg["header"]),
        float(msg["latitude"]),
        float(msg["longitude"]),
        float(msg["altitude"]),
        int(msg["status"]["status"]),
        int(msg["status"]["service"]),
    )


def pack_camera_info(t_us: int, info: CameraInfo, frame_id: str) -> bytes:
    """Serialise a :class:`CameraInfo` as ``sensor_msgs/CameraInfo``."""
    x, y, h, w, rectify = info.roi
    return serialize(
        CAMERA_INFO_SPEC,
        {
            "header": header(t_us, frame_id),
            "height": info.height,
            "width": info.width,
            "distortion_model": info.distortion_model,
            "d": np.asarray(info.d, float),
            "k": np.asarray(info.k, float),
            "r": np.asarray(info.r, float),
            "p": np.asarray(info.p, float),
            "binning_x": info.binning_x,
            "binning_y": info.binning_y,
            "roi": {
                "x_offset": x,
                "y_offset": y,
                "height": h,
                "width": w,
                "do_rectify": bool(rectify),
            },
        },
    )


def unpack_camera_info(data: bytes | memoryview) -> tuple[int, CameraInfo]:
    """Return ``(t_us, CameraInfo)``."""
    m = deserialize(CAMERA_INFO_SPEC, data, what="CameraInfo")
    roi = m["roi"]
    info = CameraInfo(
        width=int(m["width"]),
        height=int(m["height"]),
        distortion_model=m["distortion_model"],
        d=tuple(float(v) for v in m["d"]),
        k=tuple(float(v) for v in m["k"]),
        r=tuple(float(v) for v in m["r"]),
        p=tuple(float(v) for v in m["p"]),
        binning_x=int(m["binning_x"]),
        binning_y=int(m["binning_y"]),
        roi=(
            int(roi["x_offset"]),
            int(roi["y_offset"]),
            int(roi["height"]),
            int(roi["width"]),
            bool(roi["do_rectify"]),
        ),
    )
    return stamp_us(m["header"]), info


def pack_signal(t_us: int, value: float, unit: str, frame_id: str) -> bytes:
    """Serialise one vehicle-signal sample."""
    return serialize(
        VEHICLE_SIGNAL_SPEC, {"header": header(t_us, frame_id), "value": value, "unit": unit}
    )


def unpack_signal(data: bytes | memoryview) -> tuple[int, float, str]:
    """Return ``(t_us, value, unit)``."""
    m = deserialize(VEHICLE_SIGNAL_SPEC, data, what="VehicleSignal")
    return stamp_us(m["header"]), float(m["value"]), str(m["unit"])
