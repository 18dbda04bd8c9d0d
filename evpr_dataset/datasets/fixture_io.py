"""Writing the miniature Brisbane-Event-VPR's files: NMEA sentences and ROS 1 messages.

The bags' messages are serialised by rosbags (``serialize_ros1``), except the events of a
``dvs_msgs/EventArray``, packed with numpy in their fixed ROS 1 layout; the NMEA lines
are what a consumer dash camera logs.
"""

from __future__ import annotations

import datetime as _dt
import functools
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.events import EventArray
from evpr_dataset.groundtruth.nmea import KNOT_MPS
from evpr_dataset.importers.bag_messages import ROS1_EVENT

_EVENT_MSG = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
_EVENT_ARRAY_MSG = "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"


# -- NMEA -------------------------------------------------------------------------------------

def nmea_sentence(body: str) -> str:
    """``$body*CS`` with its XOR checksum."""
    check = functools.reduce(lambda a, c: a ^ ord(c), body, 0)
    return f"${body}*{check:02X}"


def _dm(value: float, width: int, signs: str) -> tuple[str, str]:
    v = abs(value)
    deg = int(v)
    minutes = round((v - deg) * 60, 4)
    if minutes >= 60:
        deg, minutes = deg + 1, 0.0
    return f"{deg:0{width}d}{minutes:07.4f}", signs[0] if value >= 0 else signs[1]


def nmea_lines(utc_s: int, lat: float | None, lon: float | None, speed_mps: float,
               extra: bool) -> list[str]:
    """Return the lines a dash camera logs in one second (RMC, GGA, maybe GSV/VTG/GSA)."""
    when = _dt.datetime.fromtimestamp(utc_s, _dt.UTC)
    hms, dmy = when.strftime("%H%M%S") + ".000", when.strftime("%d%m%y")
    knots = speed_mps / KNOT_MPS
    if lat is None or lon is None:
        rmc = f"GPRMC,{hms},V,,,,,,,{dmy},,,N"
        gga = f"GPGGA,{hms},,,,,0,00,99.9,,M,,M,,"
    else:
        la, ns = _dm(lat, 2, "NS")
        lo, ew = _dm(lon, 3, "EW")
        rmc = f"GPRMC,{hms},A,{la},{ns},{lo},{ew},{knots:.2f},0.00,{dmy},,,A"
        gga = f"GPGGA,{hms},{la},{ns},{lo},{ew},1,09,0.9,25.0,M,39.5,M,,"
    out = [nmea_sentence(rmc), nmea_sentence(gga)]
    if extra:
        out += [nmea_sentence("GPGSA,A,3,02,05,06,12,18,21,24,,,,,,1.6,0.9,1.3"),
                nmea_sentence("GPGSV,2,1,08,02,15,123,40,05,45,347,45,06,58,198,38,12,39,002,45"),
                nmea_sentence(f"GPVTG,0.00,T,,M,{knots:.2f},N,"
                              f"{speed_mps * 3.6:.2f},K,A")]
    return out


# -- ROS 1 messages ---------------------------------------------------------------------------

def ros1_store() -> Any:
    """Return rosbags' ROS 1 type store with the dvs_msgs types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register({**get_types_from_msg(_EVENT_MSG, "dvs_msgs/msg/Event"),
                    **get_types_from_msg(_EVENT_ARRAY_MSG, "dvs_msgs/msg/EventArray")})
    return store


def _header(store: Any, t_us: int, seq: int, frame_id: str = "DAVIS-fixture") -> Any:
    stamp = store.types["builtin_interfaces/msg/Time"](
        sec=t_us // 1_000_000, nanosec=(t_us % 1_000_000) * 1000)
    return store.types["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)


def event_array_bytes(store: Any, events: EventArray, seq: int,
                      width: int = 346, height: int = 260) -> bytes:
    """Serialise a ``dvs_msgs/EventArray``: rosbags the header, numpy the events.

    One Python object per event would make the bags slow to write; the events' ROS 1
    layout is fixed (``x, y`` uint16, ``ts`` sec and nsec uint32, ``polarity`` uint8).
    """
    t0 = int(events["t"][0]) if events.size else 0
    msg = store.types["dvs_msgs/msg/EventArray"](
        header=_header(store, t0, seq), height=height, width=width, events=[])
    head = bytes(store.serialize_ros1(msg, "dvs_msgs/msg/EventArray"))[:-4]
    rec = np.empty(events.size, dtype=ROS1_EVENT)  # what the importer reads back
    t = events["t"].astype(np.int64)
    rec["x"], rec["y"], rec["p"] = events["x"], events["y"], events["p"]
    rec["sec"], rec["nsec"] = t // 1_000_000, (t % 1_000_000) * 1000
    return head + np.uint32(events.size).tobytes() + rec.tobytes()


def image_bytes(store: Any, t_us: int, img: npt.NDArray[np.uint8], seq: int) -> bytes:
    """Serialise a ``bgr8`` ``sensor_msgs/Image``."""
    height, width = img.shape[:2]
    msg = store.types["sensor_msgs/msg/Image"](
        header=_header(store, t_us, seq), height=height, width=width, encoding="bgr8",
        is_bigendian=0, step=width * 3, data=np.ascontiguousarray(img).ravel())
    return bytes(store.serialize_ros1(msg, "sensor_msgs/msg/Image"))


def imu_bytes(store: Any, sample: np.void, seq: int) -> bytes:
    """Serialise one IMU sample as a ``sensor_msgs/Imu``."""
    vec = store.types["geometry_msgs/msg/Vector3"]
    msg = store.types["sensor_msgs/msg/Imu"](
        header=_header(store, int(sample["t"]), seq),
        orientation=store.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9),
        angular_velocity=vec(x=float(sample["gx"]), y=float(sample["gy"]),
                             z=float(sample["gz"])),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vec(x=float(sample["ax"]), y=float(sample["ay"]),
                                z=float(sample["az"])),
        linear_acceleration_covariance=np.zeros(9))
    return bytes(store.serialize_ros1(msg, "sensor_msgs/msg/Imu"))


def camera_info_bytes(store: Any, t_us: int, seq: int) -> bytes:
    """Serialise the simulated camera's ``sensor_msgs/CameraInfo``."""
    roi = store.types["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    f = 250.0
    msg = store.types["sensor_msgs/msg/CameraInfo"](
        header=_header(store, t_us, seq), height=260, width=346, distortion_model="plumb_bob",
        D=np.zeros(5), K=np.array([f, 0, 173.0, 0, f, 130.0, 0, 0, 1.0]), R=np.eye(3).ravel(),
        P=np.array([f, 0, 173.0, 0, 0, f, 130.0, 0, 0, 0, 1.0, 0]), binning_x=0,
        binning_y=0, roi=roi)
    return bytes(store.serialize_ros1(msg, "sensor_msgs/msg/CameraInfo"))
