"""Builders of small inputs in each source format, written with the format's own tools.

* ROS 1 bags: ``rosbags``' ROS 1 writer and its ``serialize_ros1`` (no hand-made bytes);
* DDD-17: ``h5py`` in the layout of the ddd17-utils recorder (cAER packets per row);
* AEDAT4: ``dv-processing``'s ``MonoCameraWriter``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evpr_dataset.events import EventArray
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import GPS_DTYPE, IMU_DTYPE
from tests.conftest import random_events

EVENT_MSG = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
EVENT_ARRAY_MSG = "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"
T0_US = 1_650_000_000_123_456


def ros1_store(event_msg: str = EVENT_MSG, array_msg: str = EVENT_ARRAY_MSG) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register({**get_types_from_msg(event_msg, "dvs_msgs/msg/Event"),
                    **get_types_from_msg(array_msg, "dvs_msgs/msg/EventArray")})
    return store


def _stamp(store: Any, t_us: int, extra_ns: int = 0) -> Any:
    return store.types["builtin_interfaces/msg/Time"](
        sec=t_us // 1_000_000, nanosec=(t_us % 1_000_000) * 1000 + extra_ns)


def _header(store: Any, t_us: int, frame_id: str = "davis") -> Any:
    header = store.types["std_msgs/msg/Header"]
    seq = {"seq": 0} if "seq" in header.__dataclass_fields__ else {}  # ROS 1 only
    return header(stamp=_stamp(store, t_us), frame_id=frame_id, **seq)


def event_array(store: Any, events: EventArray, *, width: int = 346, height: int = 260,
                extra_ns: int = 0) -> Any:
    ev_t = store.types["dvs_msgs/msg/Event"]
    items = [ev_t(x=int(e["x"]), y=int(e["y"]), ts=_stamp(store, int(e["t"]), extra_ns),
                  polarity=bool(e["p"])) for e in events]
    t0 = int(events["t"][0]) if events.size else T0_US
    return store.types["dvs_msgs/msg/EventArray"](header=_header(store, t0), height=height,
                                                   width=width, events=items)


def image_msg(store: Any, t_us: int, img: np.ndarray[Any, Any], encoding: str,
              *, bigendian: bool = False, pad: int = 0) -> Any:
    height, width = img.shape[:2]
    data = img.astype(img.dtype.newbyteorder(">" if bigendian else "<")).view(np.uint8)
    rows = data.reshape(height, -1)
    if pad:
        rows = np.concatenate([rows, np.zeros((height, pad), np.uint8)], axis=1)
    return store.types["sensor_msgs/msg/Image"](
        header=_header(store, t_us), height=height, width=width, encoding=encoding,
        is_bigendian=int(bigendian), step=rows.shape[1], data=rows.ravel())


def imu_msg(store: Any, sample: np.void) -> Any:
    vec = store.types["geometry_msgs/msg/Vector3"]
    return store.types["sensor_msgs/msg/Imu"](
        header=_header(store, int(sample["t"]), "base_link"),
        orientation=store.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9),
        angular_velocity=vec(x=float(sample["gx"]), y=float(sample["gy"]), z=float(sample["gz"])),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vec(x=float(sample["ax"]), y=float(sample["ay"]),
                                z=float(sample["az"])),
        linear_acceleration_covariance=np.zeros(9))


def camera_info_msg(store: Any, t_us: int, fx: float = 200.0) -> Any:
    roi = store.types["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return store.types["sensor_msgs/msg/CameraInfo"](
        header=_header(store, t_us), height=260, width=346, distortion_model="plumb_bob",
        D=np.array([-0.1, 0.05, 0.0, 0.0, 0.0]),
        K=np.array([fx, 0, 173.0, 0, fx, 130.0, 0, 0, 1.0]),
        R=np.eye(3).ravel(), P=np.array([fx, 0, 173.0, 0, 0, fx, 130.0, 0, 0, 0, 1.0, 0]),
        binning_x=0, binning_y=0, roi=roi)


def navsat_msg(store: Any, fix: np.void) -> Any:
    status = store.types["sensor_msgs/msg/NavSatStatus"](
        status=int(fix["status"]), service=int(fix["service"]))
    return store.types["sensor_msgs/msg/NavSatFix"](
        header=_header(store, int(fix["t"]), "gps"), status=status,
        latitude=float(fix["latitude_deg"]), longitude=float(fix["longitude_deg"]),
        altitude=float(fix["altitude_m"]), position_covariance=np.full(9, 2.5),
        position_covariance_type=1)


def sample_gps(n: int, t0_us: int = T0_US, seed: int = 6) -> np.ndarray[Any, Any]:
    """``n`` fixes at 10 Hz near Brisbane, the first one without a fix."""
    rng = np.random.default_rng(seed)
    out = np.zeros(n, dtype=GPS_DTYPE)
    out["t"] = t0_us + 311 + np.arange(n) * 100_000
    out["latitude_deg"] = -27.4698 + rng.normal(scale=1e-4, size=n)
    out["longitude_deg"] = 153.0251 + rng.normal(scale=1e-4, size=n)
    out["altitude_m"] = rng.uniform(10, 40, n)
    out["altitude_m"][1::3] = np.nan  # a receiver without an altitude solution
    out["status"] = 0
    out["service"] = 1
    if n:
        out["status"][0] = -1
    return out


def sample_imu(n: int, t0_us: int = T0_US, seed: int = 5) -> np.ndarray[Any, Any]:
    rng = np.random.default_rng(seed)
    out = np.zeros(n, dtype=IMU_DTYPE)
    out["t"] = t0_us + 137 + np.arange(n) * 1000
    for name in ("ax", "ay", "az", "gx", "gy", "gz"):
        out[name] = rng.normal(size=n)
    out["temperature_c"] = np.nan
    return out


@dataclass
class BagContent:
    """What a test bag holds, to compare an import with."""

    events: EventArray
    frames: list[tuple[int, str, np.ndarray[Any, Any]]] = field(default_factory=list)
    imu: np.ndarray[Any, Any] = field(default_factory=lambda: np.zeros(0, dtype=IMU_DTYPE))
    gps: np.ndarray[Any, Any] = field(default_factory=lambda: np.zeros(0, dtype=GPS_DTYPE))


def write_bag(
    path: Path, *, n_events: int = 6000, n_messages: int = 6, seed: int = 0,
    frames: Sequence[str] = ("mono8", "mono16", "rgb8", "bgr8", "bayer_grbg8"),
    n_imu: int = 30, camera_info: bool = True, namespace: str = "/dvs",
    sizes: Sequence[tuple[int, int]] | None = None, extra_ns: int = 0,
    events_type_store: Any = None, other_topics: bool = True, compression: str | None = None,
    n_gps: int = 0, gps_topic: str = "/gps/fix",
) -> BagContent:
    """Write a ROS 1 bag like rpg_dvs_ros records; return what it holds."""
    from rosbags.rosbag1 import Writer

    store = events_type_store or ros1_store()
    events = random_events(n_events, seed=seed, t0_us=T0_US, span_us=60_000)
    parts = np.array_split(events, n_messages)
    rng = np.random.default_rng(seed + 1)
    content = BagContent(events=events)
    imu = sample_imu(n_imu)
    content.imu = imu
    writer = Writer(path)
    if compression:
        writer.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    with writer as bag:
        ev_c = bag.add_connection(f"{namespace}/events", "dvs_msgs/msg/EventArray",
                                  typestore=store)
        img_c = bag.add_connection(f"{namespace}/image_raw", "sensor_msgs/msg/Image",
                                   typestore=store) if frames else None
        imu_c = bag.add_connection(f"{namespace}/imu", "sensor_msgs/msg/Imu",
                                   typestore=store) if n_imu else None
        cam_c = bag.add_connection(f"{namespace}/camera_info", "sensor_msgs/msg/CameraInfo",
                                   typestore=store) if camera_info else None
        exp_c = bag.add_connection(f"{namespace}/exposure", "std_msgs/msg/Int32",
                                   typestore=store) if other_topics else None
        gps_c = bag.add_connection(gps_topic, "sensor_msgs/msg/NavSatFix",
                                   typestore=store) if n_gps else None
        records: list[tuple[int, Any, bytes]] = []
        for i, part in enumerate(parts):
            w, h = sizes[i] if sizes else (346, 260)
            msg = event_array(store, part, width=w, height=h, extra_ns=extra_ns)
            t_rec = int(part["t"][-1]) * 1000 + 5000  # bag time: arrival after the last event
            records.append((t_rec, ev_c, bytes(store.serialize_ros1(msg, ev_c.msgtype))))
        for k, enc in enumerate(frames):
            t = T0_US + 5_000 + 10_000 * k
            if enc in ("rgb8", "bgr8"):
                img = rng.integers(0, 256, (260, 346, 3), dtype=np.uint8)
            elif enc.endswith("16"):
                img = rng.integers(0, 65536, (260, 346), dtype=np.uint16)
            else:
                img = rng.integers(0, 256, (260, 346), dtype=np.uint8)
            msg = image_msg(store, t, img, enc, bigendian=enc == "mono16", pad=4 * (k % 2))
            assert img_c is not None
            records.append((t * 1000 + 100, img_c, bytes(store.serialize_ros1(msg, img_c.msgtype))))
            content.frames.append((t, enc, img))
            if exp_c is not None:
                records.append((t * 1000 + 200, exp_c, bytes(store.serialize_ros1(
                    store.types["std_msgs/msg/Int32"](data=4000), exp_c.msgtype))))
        for sample in imu:
            assert imu_c is not None
            records.append((int(sample["t"]) * 1000 + 50, imu_c,
                            bytes(store.serialize_ros1(imu_msg(store, sample), imu_c.msgtype))))
        content.gps = sample_gps(n_gps)
        for fix in content.gps:
            assert gps_c is not None
            records.append((int(fix["t"]) * 1000 + 70, gps_c,
                            bytes(store.serialize_ros1(navsat_msg(store, fix), gps_c.msgtype))))
        if cam_c is not None:
            for k in range(3):
                t = T0_US + 20_000 * k
                records.append((t * 1000, cam_c, bytes(store.serialize_ros1(
                    camera_info_msg(store, t, fx=200.0 if k < 2 else 210.0), cam_c.msgtype))))
        for t_rec, conn, raw in sorted(records, key=lambda r: r[0]):
            bag.write(conn, t_rec, raw)
    return content


# --- DDD-17 ------------------------------------------------------------------------------

HEADER = struct.Struct("<hhiiiiii")


def caer_packet(etype: int, size: int, events: bytes, number: int,
                overflow: int = 0) -> tuple[bytes, bytes]:
    """A cAER packet: its 28-byte header and payload."""
    head = HEADER.pack(etype, 1, size, 4, overflow, number, number, number)
    return head, events


def polarity_packet(t_dev: np.ndarray[Any, Any], x: np.ndarray[Any, Any],
                    y: np.ndarray[Any, Any], p: np.ndarray[Any, Any],
                    valid: np.ndarray[Any, Any] | None = None) -> tuple[bytes, bytes]:
    overflow = int(t_dev[0]) >> 31
    assert np.all((t_dev >> 31) == overflow)
    words = np.empty((t_dev.size, 2), dtype="<u4")
    v = np.ones(t_dev.size, np.uint32) if valid is None else valid.astype(np.uint32)
    words[:, 0] = (x.astype(np.uint32) << 17) | (y.astype(np.uint32) << 2) | (
        p.astype(np.uint32) << 1) | v
    words[:, 1] = t_dev & 0x7FFFFFFF
    return caer_packet(1, 8, words.tobytes(), t_dev.size, overflow)


def frame_packet(t_start_exp: int, t_end_exp: int,
                 img: np.ndarray[Any, Any]) -> tuple[bytes, bytes]:
    ly, lx = img.shape
    low = [(t & 0x7FFFFFFF) for t in (t_start_exp - 10, t_end_exp + 10, t_start_exp, t_end_exp)]
    head = struct.pack("<Iiiiiiiii", 1 | (1 << 1), *low, lx, ly, 0, 0)
    payload = head + img.astype("<u2").tobytes()
    return caer_packet(2, len(payload), payload, 1, t_start_exp >> 31)


def imu_packet(t_dev: np.ndarray[Any, Any], values: np.ndarray[Any, Any]) -> tuple[bytes, bytes]:
    rec = np.zeros(t_dev.size, dtype=[("info", "<u4"), ("t", "<i4"), ("v", "<f4", (7,))])
    rec["info"] = 1
    rec["t"] = t_dev & 0x7FFFFFFF
    rec["v"] = values
    return caer_packet(3, 36, rec.tobytes(), t_dev.size, int(t_dev[0]) >> 31)


def special_packet(t_dev: int, kind: int, data: int = 0) -> tuple[bytes, bytes]:
    words = np.array([[(data << 8) | (kind << 1) | 1, t_dev & 0x7FFFFFFF]], dtype="<u4")
    return caer_packet(0, 8, words.tobytes(), 1, t_dev >> 31)


def write_ddd17(path: Path, rows: Sequence[tuple[int, tuple[bytes, bytes]]], *,
                signals: dict[str, np.ndarray[Any, Any]] | None = None, padding: int = 5,
                extra: dict[str, Any] | None = None) -> None:
    """Write a DDD-17 file: ``rows`` of (host µs, packet); signals as (t, value) rows."""
    import h5py

    n = len(rows) + padding  # the recorder grows datasets in blocks: trailing rows stay empty
    with h5py.File(path, "w") as f:
        data = f.create_dataset("dvs/data", (n, 3), dtype=h5py.vlen_dtype(np.uint8))
        stamps = f.create_dataset("dvs/timestamp", (n,), dtype=np.int64)
        for i, (host, (head, payload)) in enumerate(rows):
            data[i, 0] = np.frombuffer(str(host).encode(), np.uint8)
            data[i, 1] = np.frombuffer(head, np.uint8)
            data[i, 2] = np.frombuffer(payload, np.uint8)
            stamps[i] = host
        for i in range(len(rows), n):
            for j in range(3):
                data[i, j] = np.zeros(0, np.uint8)
        for name, values in (signals or {}).items():
            m = values.shape[0] + padding
            d = f.create_dataset(f"{name}/data", (m, 2), dtype=np.float64)
            t = f.create_dataset(f"{name}/timestamp", (m,), dtype=np.int64)
            d[: values.shape[0]] = values
            t[: values.shape[0]] = values[:, 0].astype(np.int64)
        for name, value in (extra or {}).items():
            f.create_dataset(name, data=value)


# --- AEDAT4 ------------------------------------------------------------------------------


def write_aedat4(path: Path, events: EventArray | Sequence[EventArray], *,
                 frames: Sequence[tuple[int, int, Any]] = (),
                 imu: np.ndarray[Any, Any] | None = None,
                 triggers: Sequence[tuple[int, int]] = (), size: tuple[int, int] = (346, 260),
                 camera: str = "DAVIS346_00000499",
                 frame_sources: Sequence[str] | None = None) -> None:
    """Write an AEDAT4 file with dv-processing (imu: t, acc g x3, gyro °/s x3, temp).

    ``events`` may be a list of arrays: each becomes its own packet.  ``frame_sources``
    names each frame's ``dv.FrameSource`` (default ``SENSOR``).
    """
    import dv_processing as dv

    writer = dv.io.MonoCameraWriter(str(path), dv.io.MonoCameraWriter.DAVISConfig(camera, size))
    for part in [events] if isinstance(events, np.ndarray) else events:
        store = dv.EventStore()
        for e in part:
            store.push_back(int(e["t"]), int(e["x"]), int(e["y"]), bool(e["p"]))
        writer.writeEvents(store)
    sources = frame_sources if frame_sources is not None else ["SENSOR"] * len(frames)
    for (t, exposure, img), source in zip(frames, sources, strict=True):
        writer.writeFrame(dv.Frame(t, exposure, 0, 0, img, getattr(dv.FrameSource, source)))
    for row in (imu if imu is not None else []):
        writer.writeImu(dv.IMU(int(row[0]), float(row[7]), *(float(v) for v in row[1:7]),
                               0.0, 0.0, 0.0))
    for t, kind in triggers:
        writer.writeTrigger(dv.Trigger(t, dv.TriggerType(kind)))
    del writer  # the file is finished when the writer is destroyed


# --- comparing recordings -------------------------------------------------------------------


def assert_same_recording(a: Path, b: Path, *, frames: bool = True, imu: bool = True,
                          extras: bool = True) -> None:
    """Assert that two recordings hold the same events, frames, IMU and special events.

    ``extras`` compares GNSS fixes, vehicle signals and camera calibrations too.
    """
    with RecordingReader(a) as ra, RecordingReader(b) as rb:
        assert ra.sensor_size == rb.sensor_size
        ea, eb = ra.read_events(), rb.read_events()
        assert ea.size == eb.size and ea.tobytes() == eb.tobytes()
        if frames:
            fa, fb = list(ra.iter_frames()), list(rb.iter_frames())
            assert len(fa) == len(fb)
            for x, y in zip(fa, fb, strict=True):
                assert (x.t_us, x.exposure_start_us, x.exposure_end_us, x.encoding) == (
                    y.t_us, y.exposure_start_us, y.exposure_end_us, y.encoding)
                assert x.image.dtype == y.image.dtype and np.array_equal(x.image, y.image)
        if imu:
            ia, ib = ra.read_imu(), rb.read_imu()
            assert ia.size == ib.size
            for name in IMU_DTYPE.names or ():
                assert np.array_equal(ia[name], ib[name], equal_nan=True), name
            assert ra.read_special().tobytes() == rb.read_special().tobytes()
        if extras:
            ga, gb = ra.read_gps(), rb.read_gps()
            assert ga.size == gb.size
            for name in GPS_DTYPE.names or ():
                assert np.array_equal(ga[name], gb[name], equal_nan=True), name
            assert ra.signal_names() == rb.signal_names()
            for name in ra.signal_names():
                sa, sb = ra.read_signal(name), rb.read_signal(name)
                assert sa.unit == sb.unit and np.array_equal(sa.t_us, sb.t_us)
                assert np.array_equal(sa.values, sb.values, equal_nan=True), name
            assert repr(ra.read_camera_info()) == repr(rb.read_camera_info())
