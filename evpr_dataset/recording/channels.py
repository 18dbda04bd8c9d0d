"""Channel constants of the recording format and the ROS 2 message types behind them.

The ``.msg`` files live in the top-level ``schemas/ros2/`` folder, shipped in the wheel as
``evpr_dataset.schemas``; they are the one definition of every message's layout.
:func:`typestore` turns them into rosbags types (which serialise messages), and
:func:`schema_text` into the schemas a file carries: MCAP's ``ros2msg`` encoding wants the
top-level definition followed, for each dependency, by a line of 80 ``=``, a line
``MSG: pkg/Type`` and that definition.
"""

from __future__ import annotations

import functools
import re
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import resources
from typing import TYPE_CHECKING

from evpr_dataset.errors import RecordingError

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

FORMAT_NAME = "evpr-recording"
FORMAT_VERSION = 1
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"

RECORDING_METADATA = "evpr.recording"
"""Metadata record our writer puts first: format version, sensor size, packet length."""
SUMMARY_METADATA = "evpr.summary"
"""Metadata record the writer adds on close: event count and time range."""
ROSBAG2_METADATA = "rosbag2"
"""Metadata record rosbag2 writes (key ``serialized_metadata``: the bare ``BagMetadata`` YAML)."""

EVENTS_ENCODING = "libcaer"

# rmw enums: history 1 = keep last, reliability 1 = reliable, durability 2 = volatile,
# liveliness 1 = automatic; "infinite" durations as rosbag2 writes them.  This is rclcpp's
# default QoS(KeepLast(n)), the one libcaer_driver publishes with.
_INFINITE = "    sec: 9223372036\n    nsec: 854775807\n"
OFFERED_QOS_PROFILES = (
    "- history: 1\n  depth: 1000\n  reliability: 1\n  durability: 2\n"
    f"  deadline:\n{_INFINITE}  lifespan:\n{_INFINITE}  liveliness: 1\n"
    f"  liveliness_lease_duration:\n{_INFINITE}  avoid_ros_namespace_conventions: false"
)


@dataclass(frozen=True)
class ChannelDef:
    """One channel of a recording: topic, ROS 2 type, and what it carries."""

    key: str
    topic: str
    msgtype: str
    description: str


EVENTS = ChannelDef(
    "events",
    "/dvs/events",
    "event_camera_msgs/msg/EventPacket",
    "DVS events, encoding libcaer, about 1 ms per packet",
)
IMAGE = ChannelDef(
    "image", "/dvs/image_raw", "sensor_msgs/msg/Image", "APS frames (mono16 from the ADC)"
)
EXPOSURE = ChannelDef(
    "exposure",
    "/dvs/exposure",
    "evpr_msgs/msg/FrameExposure",
    "exposure start/end of each APS frame",
)
IMU = ChannelDef("imu", "/dvs/imu", "sensor_msgs/msg/Imu", "IMU samples (m/s², rad/s)")
TEMPERATURE = ChannelDef(
    "temperature",
    "/dvs/imu_temperature",
    "sensor_msgs/msg/Temperature",
    "IMU die temperature (°C), one per IMU sample",
)
SPECIAL = ChannelDef(
    "special",
    "/dvs/special",
    "evpr_msgs/msg/SpecialEvents",
    "special events: timestamp resets, external triggers, frame markers",
)
STATS = ChannelDef(
    "stats", "/evpr/stats", "evpr_msgs/msg/RecordingStats", "recording health per interval"
)

GPS = ChannelDef("gps", "/gps/fix", "sensor_msgs/msg/NavSatFix", "GNSS fixes (WGS 84)")
NMEA = ChannelDef(
    "nmea", "/gps/nmea", "nmea_msgs/msg/Sentence", "the GPS receiver's NMEA 0183 sentences, raw"
)
CAMERA_INFO = ChannelDef(
    "camera_info", "/dvs/camera_info", "sensor_msgs/msg/CameraInfo", "camera calibration"
)
LOCALIZATION = ChannelDef(
    "localization", "/evpr/localization", "evpr_msgs/msg/PlaceMatch",
    "live place recognition: the best reference place of each query place",
)

ALL_CHANNELS: tuple[ChannelDef, ...] = (
    EVENTS,
    IMAGE,
    EXPOSURE,
    IMU,
    TEMPERATURE,
    SPECIAL,
    STATS,
    GPS,
    NMEA,
    CAMERA_INFO,
    LOCALIZATION,
)

def camera_name(index: int) -> str:
    """Return camera ``index``'s name in a recording of several cameras (``dvs0``, ``dvs1``)."""
    return f"dvs{index}"


def camera_topic(topic: str, camera: str) -> str:
    """Return the topic of a single-camera channel for ``camera`` (``/dvs/x`` → ``/dvs1/x``)."""
    if topic.startswith("/dvs/"):
        return f"/{camera}/" + topic.removeprefix("/dvs/")
    if topic == STATS.topic:
        return f"/evpr/{camera}/stats"
    return topic


def camera_metadata(name: str, camera: str) -> str:
    """Return a camera's name for a metadata record (``evpr.device`` → ``evpr.dvs1.device``)."""
    return f"evpr.{camera}." + name.removeprefix("evpr.")


SIGNAL_TYPE = "evpr_msgs/msg/VehicleSignal"
SIGNAL_PREFIX = "/vehicle/"
"""Vehicle signals get one channel each, ``/vehicle/<name>``, created on first use."""
SIGNAL_NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
CHANNELS_BY_KEY = {c.key: c for c in ALL_CHANNELS}

_SEPARATOR = "=" * 80
_FIELD_TYPE = re.compile(r"^\s*([A-Za-z][\w/]*)(\[[^\]]*\])?\s+\w+")
_BUILTINS = {
    "bool",
    "byte",
    "char",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "float32",
    "float64",
    "string",
    "wstring",
}


def msg_types() -> Iterator[str]:
    """Yield ``pkg/msg/Type`` for every ``.msg`` file in ``schemas/ros2``."""
    root = resources.files("evpr_dataset.schemas").joinpath("ros2")
    for package in sorted(root.iterdir(), key=lambda p: p.name):
        if package.is_dir():
            for path in sorted(package.iterdir(), key=lambda p: p.name):
                if path.name.endswith(".msg"):
                    yield f"{package.name}/msg/{path.name.removesuffix('.msg')}"


_TYPESTORE: list[Typestore] = []  # built once, on first use
_TYPESTORE_LOCK = threading.Lock()


def typestore() -> Typestore:
    """Return a rosbags typestore of every message type in ``schemas/ros2``.

    The recording's message layouts are these ``.msg`` files and nothing else: the
    typestore serialises the messages that :mod:`~evpr_dataset.recording.messages` does
    not pack by hand, and tests check the hand-packed ones against it.  Built on first
    use, once (a writer has it built on a thread of its own while it opens).
    """
    with _TYPESTORE_LOCK:
        if not _TYPESTORE:
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore

            store = get_typestore(Stores.EMPTY)
            for msgtype in msg_types():
                store.register(get_types_from_msg(msg_definition(msgtype), msgtype))
            _TYPESTORE.append(store)
        return _TYPESTORE[0]


@functools.cache
def msg_definition(msgtype: str) -> str:
    """Return the ``.msg`` text of ``pkg/msg/Type`` (or ``pkg/Type``) from ``schemas/ros2``."""
    pkg, name = _split(msgtype)
    path = resources.files("evpr_dataset.schemas").joinpath("ros2", pkg, f"{name}.msg")
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise RecordingError(f"no message definition for {msgtype!r} in schemas/ros2") from exc


def _split(msgtype: str) -> tuple[str, str]:
    parts = msgtype.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise RecordingError(f"malformed message type {msgtype!r}; expected pkg/msg/Type")


def dependencies(msgtype: str) -> list[str]:
    """Return the ``pkg/Type`` names a message depends on, depth first, without repeats."""
    pkg, _ = _split(msgtype)
    seen: list[str] = []

    def visit(text: str, package: str) -> None:
        for line in text.splitlines():
            line = line.split("#", 1)[0]
            m = _FIELD_TYPE.match(line)
            if not m or m.group(1) in _BUILTINS:
                continue
            ftype = m.group(1)
            # ROS 1 habit kept by ROS 2 parsers: a bare ``Header`` means std_msgs/Header.
            dep = (
                "std_msgs/Header"
                if ftype == "Header"
                else (ftype if "/" in ftype else f"{package}/{ftype}")
            )
            if dep not in seen:
                seen.append(dep)
                visit(msg_definition(dep), dep.split("/")[0])

    visit(msg_definition(msgtype), pkg)
    return seen


@functools.cache
def schema_text(msgtype: str) -> str:
    """Return the full ``ros2msg`` schema text of ``msgtype`` with its dependencies."""
    parts = [msg_definition(msgtype).rstrip("\n")]
    for dep in dependencies(msgtype):
        parts.append(f"{_SEPARATOR}\nMSG: {dep}\n{msg_definition(dep).rstrip(chr(10))}")
    return "\n".join(parts) + "\n"
