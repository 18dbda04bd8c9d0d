"""Message serialisation: the hand-packed hot paths against the typestore of the .msg files,
and every other message through our reader, rosbags and an independent ROS 2 decoder."""

from __future__ import annotations

import dataclasses
import re
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording import messages as msgs
from evpr_dataset.samples import GPS_DTYPE, IMU_DTYPE, CameraInfo, Frame, RecordingStats
from tests.conftest import T0_US, random_events
from tests.recording.helpers import sample_special

FRAME_IDS = ["", "a", "cam", "davis346", "davis346_imu_frame"]


@pytest.mark.parametrize("cdef", ch.ALL_CHANNELS, ids=lambda c: c.key)
def test_schema_text_has_every_dependency_once(cdef: ch.ChannelDef) -> None:
    text = ch.schema_text(cdef.msgtype)
    deps = re.findall(r"^MSG: (\S+)$", text, flags=re.M)
    assert len(deps) == len(set(deps))
    assert all(line == "=" * 80 for line in re.findall(r"^=+$", text, flags=re.M))
    assert "std_msgs/Header" in deps and "builtin_interfaces/Time" in deps
    for dep in deps:  # each one verbatim from its .msg file
        assert f"MSG: {dep}\n{ch.msg_definition(dep).rstrip()}\n" in text


def test_every_msg_file_is_in_the_typestore() -> None:
    files = set(ch.msg_types())
    assert files >= {c.msgtype for c in ch.ALL_CHANNELS} | {ch.SIGNAL_TYPE}
    assert files <= set(ch.typestore().types)
    with pytest.raises(RecordingError, match="no message definition"):
        ch.dependencies("evpr_msgs/msg/Nothing")


# --- the hand-packed messages, byte for byte -------------------------------------------


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_event_packets_are_what_the_typestore_writes(frame_id: str) -> None:
    events = random_events(1000, t0_us=T0_US + 12_345)
    fast = msgs.pack_event_packet(events, seq=7, sensor_size=(346, 260), frame_id=frame_id)
    reference = msgs.serialize(
        "event_camera_msgs/msg/EventPacket",
        header=msgs.header(int(events["t"][0]), frame_id),
        height=260,
        width=346,
        seq=7,
        time_base=(int(events["t"][0]) & ~msgs.TS_MASK) * 1000,
        encoding="libcaer",
        is_bigendian=False,
        events=msgs.encode_libcaer(events).view(np.uint8),
    )
    assert fast == reference
    width, height, seq, base, enc, big, payload = msgs.parse_event_packet(fast)
    assert (width, height, seq, enc, big) == (346, 260, 7, "libcaer", False)
    assert np.array_equal(msgs.decode_libcaer(np.frombuffer(payload, np.uint8), base), events)
    with pytest.raises(RecordingError, match="truncated"):
        msgs.parse_event_packet(fast[:-1])


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_the_packet_parser_reads_any_packet_the_typestore_writes(frame_id: str) -> None:
    raw = msgs.serialize(
        "event_camera_msgs/msg/EventPacket",
        header=msgs.header(T0_US, frame_id),
        height=480, width=640, seq=2**40 + 3, time_base=123_456_789,
        encoding="evt3", is_bigendian=True, events=np.arange(10, dtype=np.uint8),
    )
    width, height, seq, base, enc, big, payload = msgs.parse_event_packet(raw)
    assert (width, height, seq, base, enc, big) == (640, 480, 2**40 + 3, 123_456_789, "evt3", True)
    assert bytes(payload) == bytes(range(10))


def _imu_samples(n: int) -> np.ndarray[Any, Any]:
    rng = np.random.default_rng(3)
    samples = np.zeros(n, dtype=IMU_DTYPE)
    samples["t"] = T0_US + np.sort(rng.integers(0, 10**9, n))
    for name in ("ax", "ay", "az", "gx", "gy", "gz", "temperature_c"):
        samples[name] = rng.normal(size=n)
    return samples


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_imu_and_temperature_batches_are_what_the_typestore_writes(frame_id: str) -> None:
    types = ch.typestore().types
    samples = _imu_samples(40)

    def vec(s: np.void, a: str, b: str, c: str) -> Any:
        return types["geometry_msgs/msg/Vector3"](x=float(s[a]), y=float(s[b]), z=float(s[c]))

    unknown = np.array([-1.0] + [0.0] * 8)  # no orientation estimate (REP 145)
    imu = [
        msgs.serialize(
            "sensor_msgs/msg/Imu",
            header=msgs.header(int(s["t"]), frame_id),
            orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=unknown,
            angular_velocity=vec(s, "gx", "gy", "gz"),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vec(s, "ax", "ay", "az"),
            linear_acceleration_covariance=np.zeros(9),
        )
        for s in samples
    ]
    assert msgs.pack_imu_batch(samples, frame_id) == imu
    assert [msgs.parse_imu(m) for m in imu] == [
        tuple(s[k].item() for k in ("t", "ax", "ay", "az", "gx", "gy", "gz")) for s in samples
    ]
    temps = [
        msgs.serialize("sensor_msgs/msg/Temperature", header=msgs.header(int(s["t"]), frame_id),
                       temperature=float(s["temperature_c"]), variance=0.0)
        for s in samples
    ]
    assert msgs.pack_temperature_batch(samples["t"], samples["temperature_c"], frame_id) == temps
    assert msgs.pack_imu_batch(samples[:0], frame_id) == []
    with pytest.raises(RecordingError, match="truncated"):
        msgs.parse_imu(imu[0][:-8])


# --- every other message: ours, rosbags' and an independent decoder agree ----------------


def _frame(encoding: str, shape: tuple[int, ...], dtype: type[np.generic]) -> Frame:
    image = np.random.default_rng(5).integers(0, 250, shape).astype(dtype)
    return Frame(T0_US + 17, image, T0_US - 900, T0_US + 5, encoding, 41)


def _fix() -> np.void:
    fix = np.zeros(1, dtype=GPS_DTYPE)
    fix[0] = (T0_US + 3, -27.4698, 153.0251, np.nan, -1, 9)
    first: np.void = fix[0]
    return first


CAMERA = CameraInfo(346, 260, "plumb_bob", (0.1, -0.2, 0.0, 0.0, 0.01),
                    (250.0, 0, 173, 0, 250.0, 130, 0, 0, 1), (1.0, 0, 0, 0, 1, 0, 0, 0, 1),
                    tuple(float(v) for v in range(12)), 1, 2, (3, 4, 200, 300, True))
STATS = RecordingStats(T0_US, T0_US + 1_000_000, events=2**40, frames=25, imu_samples=1000,
                       usb_transfers=99, usb_bytes=2**33, dropped_words=1, garbled_words=2,
                       incomplete_frames=3, queue_depth=4, queue_capacity=64,
                       gps_sentences=31, gps_fixes=10, gps_bad_bytes=2**35, gps_disconnects=1,
                       gps_no_fix_s=600, gps_state=2)

NMEA_LINE = "$GPGGA,095317.799,2712.6397,S,15303.1210,E,1,05,07.5,13.1,M,42.2,M,,*44"


def _image_view(m: Any, frame: Frame) -> tuple[int, str, list[Any]]:
    pixels = np.frombuffer(bytes(m.data), frame.image.dtype).reshape(frame.image.shape)
    return msgs.stamp_us(m), m.encoding, pixels.tolist()


def _camera_view(m: Any) -> tuple[int, CameraInfo]:
    roi = m.roi
    d, k, r, p = (tuple(getattr(m, name)) for name in "dkrp")
    return msgs.stamp_us(m), CameraInfo(
        m.width, m.height, m.distortion_model, d, k, r, p, m.binning_x, m.binning_y,
        (roi.x_offset, roi.y_offset, roi.height, roi.width, roi.do_rectify))


def _ours_image(data: bytes) -> tuple[int, str, list[Any]]:
    t, encoding, image = msgs.unpack_image(data)
    return t, encoding, image.tolist()


def _ours_gps(data: bytes) -> tuple[Any, ...]:
    t, lat, lon, alt, status, service = msgs.unpack_gps(data)
    return t, lat, lon, str(alt), status, service  # str: NaN == NaN


_FRAMES = [_frame("mono16", (6, 5), np.uint16), _frame("mono8", (3, 7), np.uint8),
           _frame("rgb8", (2, 3, 3), np.uint8)]
_EXPOSED = _frame("mono8", (1, 1), np.uint8)

# msgtype, packer (of a frame_id), what our reader returns, and the same from a decoded message
_MATCH = {"place": 7, "reference_place": 5, "reference_t_us": T0_US - 3_600_000_000,
          "distance": 0.25, "margin": 0.125, "latency_ms": 12.5, "method": "ensemble_mean"}

COLD: list[tuple[str, Callable[[str], bytes], Any, Callable[[Any], Any]]] = [
    *[
        ("sensor_msgs/msg/Image", lambda fid, f=frame: msgs.pack_image(f, fid),
         (frame.t_us, frame.encoding, frame.image.tolist()),
         lambda m, f=frame: _image_view(m, f))
        for frame in _FRAMES
    ],
    ("evpr_msgs/msg/FrameExposure", lambda fid: msgs.pack_exposure(_EXPOSED, fid),
     (T0_US + 17, 41, T0_US - 900, T0_US + 5),
     lambda m: (msgs.stamp_us(m), m.frame_index, m.exposure_start_us, m.exposure_end_us)),
    ("evpr_msgs/msg/SpecialEvents", lambda fid: msgs.pack_special(sample_special(), fid),
     sample_special().tolist(),
     lambda m: list(zip(list(m.t_us), list(m.kind), list(m.data), strict=True))),
    ("evpr_msgs/msg/RecordingStats", lambda fid: msgs.pack_stats(STATS, fid), STATS,
     lambda m: RecordingStats(**{k: getattr(m, k) for k in STATS.__dataclass_fields__})),
    ("sensor_msgs/msg/NavSatFix", lambda fid: msgs.pack_gps(_fix(), fid),
     (T0_US + 3, -27.4698, 153.0251, "nan", -1, 9),
     lambda m: (msgs.stamp_us(m), m.latitude, m.longitude, str(m.altitude), m.status.status,
                m.status.service)),
    ("sensor_msgs/msg/NavSatFix",
     lambda fid: msgs.pack_gps(_fix(), fid, np.diag([4.0, 4.0, 16.0]).reshape(9)),
     (T0_US + 3, -27.4698, 153.0251, "nan", -1, 9),
     lambda m: (msgs.stamp_us(m), m.latitude, m.longitude, str(m.altitude), m.status.status,
                m.status.service)),
    ("nmea_msgs/msg/Sentence", lambda fid: msgs.pack_nmea(T0_US + 5, NMEA_LINE, fid),
     (T0_US + 5, NMEA_LINE), lambda m: (msgs.stamp_us(m), m.sentence)),
    ("sensor_msgs/msg/CameraInfo", lambda fid: msgs.pack_camera_info(T0_US, CAMERA, fid),
     (T0_US, CAMERA), _camera_view),
    ("evpr_msgs/msg/VehicleSignal", lambda fid: msgs.pack_signal(T0_US, -3.25, "km/h", fid),
     (T0_US, -3.25, "km/h"), lambda m: (msgs.stamp_us(m), m.value, m.unit)),
    ("sensor_msgs/msg/Temperature",
     lambda fid: msgs.pack_temperature_batch(np.array([T0_US + 9]), np.array([31.5]), fid)[0],
     (T0_US + 9, 31.5), lambda m: (msgs.stamp_us(m), m.temperature)),
    ("evpr_msgs/msg/PlaceMatch", lambda fid: msgs.pack_place_match(T0_US + 5, _MATCH, fid),
     {"t_us": T0_US + 5, **_MATCH},
     lambda m: {"t_us": msgs.stamp_us(m), "place": m.place,
                "reference_place": m.reference_place, "reference_t_us": m.reference_t_us,
                "distance": m.distance, "margin": m.margin, "latency_ms": m.latency_ms,
                "method": m.method}),
]

OURS: dict[str, Callable[[bytes], Any]] = {
    "sensor_msgs/msg/Image": _ours_image,
    "evpr_msgs/msg/FrameExposure": msgs.unpack_exposure,
    "evpr_msgs/msg/SpecialEvents": lambda d: msgs.unpack_special(d).tolist(),
    "evpr_msgs/msg/RecordingStats": msgs.unpack_stats,
    "sensor_msgs/msg/NavSatFix": _ours_gps,
    "sensor_msgs/msg/CameraInfo": msgs.unpack_camera_info,
    "nmea_msgs/msg/Sentence": msgs.unpack_nmea,
    "evpr_msgs/msg/VehicleSignal": msgs.unpack_signal,
    "sensor_msgs/msg/Temperature": msgs.unpack_temperature,
    "evpr_msgs/msg/PlaceMatch": msgs.unpack_place_match,
}


@pytest.mark.parametrize("frame_id", ["", "cam", "davis346"])
@pytest.mark.parametrize(("msgtype", "pack", "expected", "view"), COLD,
                         ids=[c[0].rsplit("/")[-1] for c in COLD])
def test_cold_messages_round_trip_through_us_rosbags_and_mcap_ros2(
    msgtype: str, pack: Callable[[str], bytes], expected: Any, view: Callable[[Any], Any],
    frame_id: str,
) -> None:
    from mcap_ros2._dynamic import generate_dynamic

    data = pack(frame_id)
    assert OURS[msgtype](data) == expected
    from_rosbags: Any = ch.typestore().deserialize_cdr(data, msgtype)
    assert from_rosbags.header.frame_id == frame_id
    assert view(from_rosbags) == expected
    # mcap_ros2 decodes with the schema text a file carries, not with our typestore.
    independent = generate_dynamic(msgtype, ch.schema_text(msgtype))[msgtype](data)
    assert independent.header.frame_id == frame_id
    assert view(independent) == expected


def test_every_cold_channel_type_is_checked() -> None:
    hot = {ch.EVENTS.msgtype, ch.IMU.msgtype}
    assert {c[0] for c in COLD} == {c.msgtype for c in ch.ALL_CHANNELS} - hot | {ch.SIGNAL_TYPE}


def test_values_a_message_cannot_hold_are_an_error() -> None:
    with pytest.raises(RecordingError, match="RecordingStats"):
        msgs.pack_stats(RecordingStats(T0_US, T0_US + 1, events=-1), "cam")
    fix = _fix()
    fix["t"] = -(2**62)  # a header stamp beyond int32 seconds
    with pytest.raises(RecordingError, match="NavSatFix"):
        msgs.pack_gps(fix, "cam")


def test_a_stats_message_of_the_layout_before_the_gps_fields_reads_with_them_zero() -> None:
    # The layout up to queue_capacity, as recorders before the GPS fields wrote it.
    old = "\n".join(line for line in ch.msg_definition("evpr_msgs/msg/RecordingStats")
                    .splitlines() if "gps_" not in line)
    from rosbags.typesys import get_types_from_msg, get_typestore
    from rosbags.typesys.stores import Stores

    store = get_typestore(Stores.EMPTY)
    for dep in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time"):
        store.register(get_types_from_msg(ch.msg_definition(dep), dep))
    store.register(get_types_from_msg(old, "evpr_msgs/msg/RecordingStats"))
    camera = {k: v for k, v in dataclasses.asdict(STATS).items() if not k.startswith("gps_")}
    msg = store.types["evpr_msgs/msg/RecordingStats"](header=msgs.header(T0_US, "cam"), **camera)
    data = bytes(store.serialize_cdr(msg, "evpr_msgs/msg/RecordingStats"))
    assert len(data) < len(msgs.pack_stats(STATS, "cam"))
    assert msgs.unpack_stats(data) == RecordingStats(**camera)
    with pytest.raises(RecordingError, match="truncated or corrupt"):
        msgs.unpack_stats(data[:-1])


def test_a_navsatfix_carries_the_covariance_approximated_from_hdop() -> None:
    cov = np.diag([4.0, 4.0, 16.0]).reshape(9)
    m: Any = ch.typestore().deserialize_cdr(msgs.pack_gps(_fix(), "gps", cov),
                                            "sensor_msgs/msg/NavSatFix")
    assert m.position_covariance.tolist() == cov.tolist()
    assert m.position_covariance_type == msgs.COVARIANCE_TYPE_APPROXIMATED
    m = ch.typestore().deserialize_cdr(msgs.pack_gps(_fix(), "gps"), "sensor_msgs/msg/NavSatFix")
    assert m.position_covariance_type == msgs.COVARIANCE_TYPE_UNKNOWN


def test_a_truncated_or_foreign_cold_message_is_an_error() -> None:
    data = msgs.pack_stats(STATS, "cam")
    with pytest.raises(RecordingError, match="RecordingStats message is truncated or corrupt"):
        msgs.unpack_stats(data[:-3])
    with pytest.raises(RecordingError, match="truncated or corrupt"):
        msgs.unpack_stats(b"\x07\x07" + data[2:])  # no CDR encapsulation


def test_a_writer_has_the_typestore_ready_before_its_first_frame(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Building it on the first frame would stall a recorder while the camera streams."""
    monkeypatch.setattr(ch, "_TYPESTORE", [])
    with RecordingWriter(tmp_path / "w.mcap"):
        for thread in threading.enumerate():
            if thread.name == "evpr-typestore":
                thread.join(timeout=60)
        assert ch._TYPESTORE, "opening a writer did not build the typestore"
        assert set(msgs.RECORDER_TYPES) <= set(ch._TYPESTORE[0].cache)
