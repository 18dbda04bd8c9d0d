"""Import ROS bags: ROS 1 ``.bag`` files and rosbag2 folders, read through ``rosbags``.

What is taken, by message type (topic names configurable, ``/dvs/...`` by default):

===================================  =========================================================
``dvs_msgs/EventArray``              events (rpg_dvs_ros, Brisbane-Event-VPR); a numpy fast
                                     path views the serialised payload instead of building
                                     one Python object per event
``event_camera_msgs/EventPacket``    events, encoding ``libcaer`` (libcaer_driver, our export)
``sensor_msgs/Image``                APS frames: ``mono8``, ``mono16``, ``rgb8``, ``bgr8``, Bayer
``sensor_msgs/Imu``                  IMU samples (m/s², rad/s)
``sensor_msgs/CameraInfo``           calibration on ``/dvs/camera_info``: each distinct
                                     calibration once, stamped with the first message that
                                     carried it (drivers repeat it with every frame); the
                                     first is also the ``camera_info`` metadata record
``sensor_msgs/NavSatFix``            GNSS fixes on ``/gps/fix`` (``/gps/fix`` by default, else
                                     the one topic of the type); the covariance is dropped
``evpr_msgs/VehicleSignal``          ``/vehicle/<name>`` topics, one signal each, as written
                                     by ``export ros2``
``sensor_msgs/Temperature``,         the other channels of our own recordings, so that a
``evpr_msgs/FrameExposure``,         recording exported with ``export ros2`` comes back
``evpr_msgs/SpecialEvents``          exactly
===================================  =========================================================

ROS 1 bags are streamed chunk by chunk by :mod:`evpr_dataset.importers.ros1bag` (memory
does not grow with the bag); rosbag2 folders are read with rosbags' ``AnyReader``.

Times are the messages' own stamps (ROS time, ns) floored to µs since the Unix epoch;
the bag's receive times are not used.  Frame times are the image ``header.stamp``; for
rpg_dvs_ros that is the middle of the exposure (libcaer's frame timestamp).

The message payloads are read by :mod:`~evpr_dataset.importers.bag_messages` and the
topics chosen by :mod:`~evpr_dataset.importers.bag_topics`.

Long because the import of one bag is one run: the handlers of :class:`_BagImport` share
the writer, the event orderer, the pairers and every channel's buffer, and splitting them
apart would pass that state from module to module.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.serde import SerdeError

from evpr_dataset.errors import EvprError
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.importers.bag_messages import (
    IMU_MD5,
    ROS1_EVENT,
    camera_info_metadata,
    camera_info_of,
    deserialised_events,
    dvs_layout_matches,
    image_array,
    imu_values,
    parse_cdr_event_array,
    parse_ros1_event_array,
    parse_ros1_event_words,
    parse_ros1_imu,
    stamp_us,
)
from evpr_dataset.importers.bag_topics import (
    CAMERA_INFO,
    DEFAULT_GPS_TOPIC,
    EVENT_ARRAY,
    EVENT_PACKET,
    EVENT_TYPES,
    EXPOSURE,
    IMAGE,
    IMU,
    NAVSAT_FIX,
    SPECIAL,
    TEMPERATURE,
    VEHICLE_SIGNAL,
    BagTopics,
    resolve_topics,
)
from evpr_dataset.importers.common import (
    DEFAULT_SORT_WINDOW_US,
    IMPORTER,
    EventOrderer,
    ImporterError,
    ImportReport,
    check_color_filter,
    check_policy,
    progress,
    staged_output,
    store_color_filter,
    time_range,
)
from evpr_dataset.importers.ros1bag import MAGIC as ROS1_MAGIC
from evpr_dataset.importers.ros1bag import BagFormatError, Ros1BagReader
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.recording.channels import SIGNAL_PREFIX
from evpr_dataset.recording.messages import decode_libcaer, parse_event_packet
from evpr_dataset.samples import GPS_DTYPE, IMU_DTYPE, SPECIAL_DTYPE

# The message readers and topic names, importable from here as before the split.
__all__ = [
    "CAMERA_INFO", "DEFAULT_GPS_TOPIC", "EVENT_ARRAY", "EVENT_PACKET", "EVENT_TYPES",
    "EXPOSURE", "IMAGE", "IMU", "IMU_AXES", "IMU_MD5", "NAVSAT_FIX", "ROS1_EVENT", "SPECIAL",
    "TEMPERATURE", "VEHICLE_SIGNAL", "BagTopics", "ImuAxes", "camera_info_of",
    "dvs_layout_matches", "image_array", "import_bag", "parse_cdr_event_array",
    "parse_ros1_event_array", "parse_ros1_event_words", "parse_ros1_imu", "resolve_topics",
]

ImuAxes = Literal["as-is", "rpg"]
IMU_AXES: tuple[str, ...] = ("as-is", "rpg")

_IMU_FLUSH = 2048
_SAMPLE_FLUSH = 4096  # GPS fixes and signal samples buffered per write call
_VIEW_DECODER = "numpy view of the serialised EventArray"


# --- pairing frames with exposures and IMU samples with temperatures -----------------------


class _Pairer:
    """Join two message streams on equal stamps, releasing a side that waits too long."""

    def __init__(self, emit: Callable[[int, Any, Any], None], *, wait: int = 8) -> None:
        self._emit = emit
        self.wait = wait
        self.left: dict[int, Any] = {}
        self.right: dict[int, Any] = {}
        self.unpaired_right = 0

    def add_left(self, t: int, value: Any) -> None:
        if t in self.right:
            self._emit(t, value, self.right.pop(t))
            return
        self.left[t] = value
        if len(self.left) > self.wait:
            oldest = min(self.left)
            self._emit(oldest, self.left.pop(oldest), None)

    def add_right(self, t: int, value: Any) -> None:
        if t in self.left:
            self._emit(t, self.left.pop(t), value)
            return
        self.right[t] = value
        if len(self.right) > self.wait:
            self.right.pop(min(self.right))
            self.unpaired_right += 1

    def finish(self) -> None:
        for t in sorted(self.left):
            self._emit(t, self.left[t], None)
        self.left.clear()
        self.unpaired_right += len(self.right)
        self.right.clear()


# --- the importer -------------------------------------------------------------------------


def _is_ros1_bag(path: Path) -> bool:
    if not path.is_file():
        return False
    with open(path, "rb") as fh:
        return fh.read(len(ROS1_MAGIC)) == ROS1_MAGIC


def _check_ros1_header(path: Path) -> None:
    """Refuse a ``.bag`` file that does not start as a ROS 1 bag, before rosbags reads it.

    rosbags' own message for such a file quotes the bytes it could not decode; a file of
    random bytes would print hundreds of escaped characters.
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(ROS1_MAGIC))
    except OSError as exc:
        raise ImporterError(f"cannot read {path}: {exc.strerror or exc}") from None
    if head == ROS1_MAGIC:
        return
    why = "it is empty" if not head else "no '#ROSBAG V2.0' header"
    raise ImporterError(f"{path} is not a ROS 1 bag ({why}); pass a ROS 1 .bag file or a "
                        "rosbag2 folder")


def _open_error(source: Path, exc: BaseException) -> ImporterError:
    text = " ".join(str(a) for a in exc.args) or type(exc).__name__
    if source.is_file() and source.suffix == ".bag":
        if "not indexed" in text or "index" in text.lower() or isinstance(exc, struct.error):
            return ImporterError(
                f"{source} is truncated or was never closed (rosbags: {text}); a killed "
                "recorder leaves the bag without its index: run `rosbag reindex "
                f"{source.name}` in a ROS 1 environment, then import again"
            )
        return ImporterError(f"{source} is not a readable ROS 1 bag (rosbags: {text})")
    return ImporterError(
        f"{source} is not a readable bag (rosbags: {text}); pass a ROS 1 .bag file or a "
        "rosbag2 folder with metadata.yaml"
    )


EARLY_STAMP_S = 100
"""Frames stamped before this ROS time (s) carry the camera's clock before it was
synchronised to the host (seen in Brisbane-Event-VPR's bags); ``frame_quirks="drop"``
drops them."""

_READ_ERRORS = (AnyReaderError, Ros1ReaderError, Ros2ReaderError, SerdeError, struct.error,
                EOFError, ValueError, KeyError, OSError, AssertionError)


def import_bag(
    source: str | os.PathLike[str], target: str | os.PathLike[str], *,
    namespace: str = "/dvs", events_topic: str | None = None, image_topic: str | None = None,
    imu_topic: str | None = None, camera_info_topic: str | None = None,
    gps_topic: str | None = None, images: bool = True, imu: bool = True, gps: bool = True,
    signals: bool = True, sensor_size: SensorSize | None = None,
    imu_axes: str = "as-is", unsorted: str = "error",
    sort_window_us: int = DEFAULT_SORT_WINDOW_US, fast_path: bool = True,
    compression: str = "zstd", overwrite: bool = False, show_progress: bool = False,
    min_event_time_us: int | None = None, frame_quirks: str = "keep",
    color_filter: str | None = None,
) -> ImportReport:
    """Import a ROS 1 bag or a rosbag2 folder into the recording ``target``.

    Args:
        source: a ``.bag`` file (ROS 1, format 2.0) or a rosbag2 folder.
        target: the ``.mcap`` recording to write.
        namespace: prefix of the default topic names (``/dvs/events`` ...).
        events_topic: topic of the events; by default ``namespace/events``, else the
            one topic of an event type.
        image_topic: topic of the frames (default ``namespace/image_raw`` or by type).
        imu_topic: topic of the IMU (default ``namespace/imu`` or by type).
        camera_info_topic: topic of the calibration (``namespace/camera_info``); each
            distinct calibration is written once, at the first message carrying it.
        gps_topic: topic of the ``sensor_msgs/NavSatFix`` fixes (default ``/gps/fix``,
            else the one topic of that type).
        images: import the frames at all.
        imu: import the IMU samples at all.
        gps: import the GNSS fixes at all.
        signals: import ``/vehicle/<name>`` vehicle-signal topics at all.
        sensor_size: ``(width, height)``; by default the events' own ``width``/``height``
            (a bag whose event messages disagree is refused unless this is given).
        imu_axes: ``"as-is"`` keeps the bag's IMU axes; ``"rpg"`` undoes rpg_dvs_ros's
            sign flips of x and z, giving the sensor's own (libcaer) axes.
        unsorted: ``"error"`` rejects event times that go back; ``"sort"`` reorders them
            and reports how many moved.
        sort_window_us: with ``"sort"``, how late (µs) an event may arrive and be placed.
        fast_path: decode ``dvs_msgs/EventArray`` (and ROS 1 ``Imu``) with numpy
            (``False``: rosbags' deserialisation, one Python object per event — for
            comparison only).
        compression: chunk compression of the recording (``zstd``, ``lz4``, ``none``).
        overwrite: replace ``target`` if it exists.
        color_filter: the camera's colour filter layout (libcaer's name: ``RGBG``, ...,
            ``mono``), stored in the recording's metadata; None: not known.
        show_progress: show progress (a bar on a terminal, a line now and then elsewhere).
        min_event_time_us: drop (and count) the events and IMU samples stamped before
            this ROS time, µs since the epoch: a camera not yet synchronised to the host
            stamps them near 0.
        frame_quirks: ``"keep"`` writes every frame as stamped; ``"drop"`` drops (and
            counts) frames whose ``header.stamp.secs`` is below :data:`EARLY_STAMP_S` (the
            camera's clock before synchronisation) and frames whose size differs from
            the sensor's.

    Raises:
        ImporterError: unreadable or truncated bag, no event topic, mixed sensor sizes,
            times that go back (with ``unsorted="error"``), unsupported image encodings.

    """
    src = Path(source)
    policy = check_policy(unsorted)
    layout = check_color_filter(color_filter)
    if imu_axes not in IMU_AXES:
        raise ImporterError(f"imu_axes={imu_axes!r} is unknown; use 'as-is' or 'rpg'")
    if frame_quirks not in ("keep", "drop"):
        raise ImporterError(f"frame_quirks={frame_quirks!r} is unknown; use 'keep' or 'drop'")
    if not src.exists():
        raise ImporterError(f"{src} does not exist")
    if src.is_file() and src.suffix == ".bag":  # what rosbags reads as ROS 1
        _check_ros1_header(src)
    reader: AnyReader | Ros1BagReader
    try:
        # The fast path also streams ROS 1 bags chunk by chunk (see ros1bag.py).
        reader = Ros1BagReader(src) if fast_path and _is_ros1_bag(src) else AnyReader([src])
        reader.open()
    except BagFormatError as exc:
        raise ImporterError(
            f"{src} is truncated or was never closed ({exc}); a killed recorder leaves the "
            f"bag without its index: run `rosbag reindex {src.name}` in a ROS 1 "
            "environment, then import again"
        ) from None
    except FileNotFoundError as exc:
        raise ImporterError(
            f"{src} is not a bag: {exc}; pass a ROS 1 .bag file or a rosbag2 folder"
        ) from None
    except _READ_ERRORS as exc:
        raise _open_error(src, exc) from None
    try:
        return _BagImport(
            reader, src, Path(target), namespace=namespace, events_topic=events_topic,
            image_topic=image_topic, imu_topic=imu_topic,
            camera_info_topic=camera_info_topic, gps_topic=gps_topic, images=images,
            imu=imu, gps=gps, signals=signals, sensor_size=sensor_size, imu_axes=imu_axes,
            policy=policy, sort_window_us=sort_window_us, fast_path=fast_path,
            min_event_time_us=min_event_time_us, drop_odd_frames=frame_quirks == "drop",
        ).run(overwrite=overwrite, show_progress=show_progress, compression=compression,
              color_filter=layout)
    finally:
        reader.close()


class _BagImport:
    """One run of :func:`import_bag` (holds the state shared by the message handlers)."""

    def __init__(
        self, reader: AnyReader | Ros1BagReader, src: Path, target: Path, *, namespace: str,
        events_topic: str | None, image_topic: str | None, imu_topic: str | None,
        camera_info_topic: str | None, gps_topic: str | None, images: bool, imu: bool,
        gps: bool, signals: bool, sensor_size: SensorSize | None, imu_axes: str,
        policy: Literal["error", "sort"], sort_window_us: int, fast_path: bool,
        min_event_time_us: int | None = None, drop_odd_frames: bool = False,
    ) -> None:
        self.reader = reader
        self.src = src
        self.target = target
        self.ros1 = not reader.is2
        self.topics = resolve_topics(
            reader.connections, source=str(src), namespace=namespace,
            events_topic=events_topic, image_topic=image_topic, imu_topic=imu_topic,
            camera_info_topic=camera_info_topic, gps_topic=gps_topic, images=images,
            imu=imu, gps=gps, signals=signals,
        )
        self._signal_topics = frozenset(self.topics.signals)
        self.forced_size = sensor_size
        self.imu_axes = imu_axes
        self.fast_path = fast_path
        self.fast_imu = fast_path and self.ros1
        self.orderer = EventOrderer(
            policy, window_us=sort_window_us, source=str(src),
            hint="--unsorted sort (or a larger --sort-window-ms)",
        )
        self.options = {
            "namespace": namespace, "topics": self.topics.to_dict(), "images": images,
            "imu": imu, "gps": gps, "signals": signals, "imu_axes": imu_axes, "unsorted": policy,
            "sort_window_us": sort_window_us, "fast_path": fast_path,
            "sensor_size": list(sensor_size) if sensor_size else None,
            "min_event_time_us": min_event_time_us,
            "frame_quirks": "drop" if drop_odd_frames else "keep",
        }
        self.min_event_time_us = min_event_time_us
        self.drop_odd_frames = drop_odd_frames
        self.dropped: dict[str, int] = {}
        self.notes: list[str] = []
        self.first: int | None = None
        self.last: int | None = None
        self.n_frames = 0
        self.n_imu = 0
        self.n_special = 0
        self.size: SensorSize = (0, 0)
        self.size_seen: tuple[int, int] = (0, 0)
        self.camera_info: dict[str, Any] | None = None
        self.camera_info_messages = 0
        self.camera_info_changes = 0
        self.n_camera_info = 0
        self._last_calibration: str | None = None
        self._gps_buf = np.zeros(_SAMPLE_FLUSH, dtype=GPS_DTYPE)
        self._gps_n = 0
        self.n_gps = 0
        self._signal_buf: dict[str, tuple[str, list[int], list[float]]] = {}
        self.n_signal = 0
        self.odd_frames = 0
        # Samples gathered as plain tuples (a structured-array row assignment per sample
        # costs more than the rest of the IMU path) and converted per flush.
        self._imu_rows: list[tuple[float, ...]] = []
        self._imu_times: list[int] = []
        self.writer: RecordingWriter | None = None
        self._decode_events = self._choose_event_decoder()
        # Sorted ROS 1 EventArrays go straight to the recording's stored form.
        self.words_path = (self.ros1 and self.decoder == _VIEW_DECODER
                           and self.orderer.policy == "error")

    # --- set-up ---------------------------------------------------------------------

    def _conns(self, topic: str | None) -> list[Connection]:
        return [c for c in self.reader.connections if c.topic == topic]

    def _choose_event_decoder(
        self,
    ) -> Callable[[Connection, bytes | memoryview], tuple[int, int, EventArray]]:
        conns = self._conns(self.topics.events)
        msgtype = conns[0].msgtype
        if msgtype == EVENT_PACKET:
            self.decoder = "EventPacket libcaer (numpy)"
            return self._event_packet
        layout_ok = all(dvs_layout_matches(c.msgdef.data) for c in conns)
        if self.fast_path and layout_ok:
            self.decoder = _VIEW_DECODER
            return (lambda c, raw: parse_ros1_event_array(raw)) if self.ros1 else (
                lambda c, raw: parse_cdr_event_array(raw))
        if self.fast_path:
            self.notes.append(
                f"{self.topics.events}: the EventArray definition differs from dvs_msgs', so "
                "events were decoded by rosbags' deserialisation (slow)"
            )
        self.decoder = "rosbags deserialisation"
        return lambda c, raw: deserialised_events(self._decode(raw, c.msgtype))

    @staticmethod
    def _event_packet(conn: Connection, raw: bytes | memoryview) -> tuple[int, int, EventArray]:
        try:
            width, height, _seq, time_base, encoding, big, payload = parse_event_packet(raw)
        except EvprError as exc:
            raise ImporterError(f"{conn.topic}: {exc}") from None
        if encoding != "libcaer" or big:
            raise ImporterError(
                f"{conn.topic}: EventPacket encoding {encoding!r}"
                f"{' (big endian)' if big else ''} is not supported; only 'libcaer' is "
                "(decode other encodings with event_camera_codecs first)"
            )
        events = decode_libcaer(np.frombuffer(payload, dtype=np.uint8), time_base)
        return width, height, events

    def _probe_size(self) -> SensorSize:
        """Return the sensor size: forced, else the first event message's width x height."""
        if self.forced_size is not None:
            return self.forced_size
        conns = self._conns(self.topics.events)
        for conn, _t, raw in self._messages(conns):
            width, height, _ev = self._decode_events(conn, raw)
            if width <= 0 or height <= 0:
                raise ImporterError(
                    f"{self.src}: event messages on {conn.topic} give the sensor size as "
                    f"{width}x{height} px; pass --sensor-size WxH (346x260 for a DAVIS346)"
                )
            self.size_seen = (width, height)
            return width, height
        raise ImporterError(
            f"{self.src}: topic {self.topics.events} has no messages; there are no events "
            "to import"
        )

    # --- handlers -------------------------------------------------------------------

    def _events(self, conn: Connection, t_ns: int, raw: bytes | memoryview, index: int) -> None:
        where = f"message {index} on {conn.topic}"
        words = parse_ros1_event_words(raw) if self.words_path else None
        if words is not None:
            # Sorted ROS 1 events go to the recording's stored form without an event array.
            width, height, t, data = words
            self._check_size(width, height, where, t_ns)
            if t.size and self.min_event_time_us is not None and t[0] < self.min_event_time_us:
                keep = t >= self.min_event_time_us
                self._count_dropped("events_before_min_time", int(t.size - keep.sum()))
                t, data = t[keep], data[keep]
            if t.size:
                self.orderer.check(t, where)
                self._guarded(where, lambda w: w.write_event_words(t, data), t)
            return
        width, height, events = self._decode_events(conn, raw)
        self._check_size(width, height, where, t_ns)
        if self.min_event_time_us is not None and events.size:
            keep = events["t"] >= self.min_event_time_us
            if not keep.all():
                self._count_dropped("events_before_min_time", int(events.size - keep.sum()))
                events = events[keep]
        if events.size:
            self._write_events(self.orderer.push(events, where), where)

    def _check_size(self, width: int, height: int, where: str, t_ns: int) -> None:
        if self.forced_size is None and (width, height) != self.size_seen:
            raise ImporterError(
                f"{self.src}: mixed sensor sizes: event {where} (bag time {t_ns} ns) says "
                f"{width}x{height} px, earlier ones {self.size_seen[0]}x{self.size_seen[1]} "
                "px; import one camera at a time with --events-topic, or pass --sensor-size "
                "WxH big enough for all"
            )

    def _write_events(self, events: EventArray, where: str) -> None:
        if events.size:
            self._guarded(where, lambda w: w.write_events(events), events["t"])

    def _guarded(self, where: str, write: Callable[[RecordingWriter], None],
                 t: npt.NDArray[Any]) -> None:
        """Run one write of sorted events at times ``t``, naming ``where`` if it fails."""
        assert self.writer is not None
        try:
            write(self.writer)
        except EvprError as exc:
            raise ImporterError(f"{self.src}, {where}: {exc}") from None
        self.first, self.last = time_range(self.first, self.last, t[[0, -1]])

    def _count_dropped(self, what: str, n: int) -> None:
        if n:
            self.dropped[what] = self.dropped.get(what, 0) + n

    def _frame(self, t_us: int, image: tuple[str, npt.NDArray[Any]], exposure: Any) -> None:
        assert self.writer is not None
        enc, img = image
        if self.drop_odd_frames:
            if t_us < EARLY_STAMP_S * 1_000_000:
                self._count_dropped("frames_early_stamp", 1)
                return
            if img.shape[:2] != (self.size[1], self.size[0]):
                self._count_dropped("frames_other_shape", 1)
                return
        start, end = (t_us, t_us) if exposure is None else exposure
        self.writer.write_frame(img, t_us=t_us, exposure_start_us=start, exposure_end_us=end,
                                encoding=enc)
        if img.shape[:2] != (self.size[1], self.size[0]):
            self.odd_frames += 1
        self.n_frames += 1

    def _imu_sample(self, t_us: int, values: tuple[float, ...],
                    temperature: float | None) -> None:
        self._imu_times.append(t_us)
        self._imu_rows.append((*values, np.nan if temperature is None else temperature))
        if len(self._imu_times) == _IMU_FLUSH:
            self._flush_imu()

    def _flush_imu(self) -> None:
        n = len(self._imu_times)
        if n:
            assert self.writer is not None
            rows = np.array(self._imu_rows, dtype=np.float64).reshape(n, 7)
            if self.imu_axes == "rpg":  # rpg_dvs_ros flips x and z of both sensors
                rows[:, [0, 2, 3, 5]] *= -1.0
            out = np.empty(n, dtype=IMU_DTYPE)
            out["t"] = self._imu_times
            for i, name in enumerate(("ax", "ay", "az", "gx", "gy", "gz", "temperature_c")):
                out[name] = rows[:, i]
            self.writer.write_imu(out)
            self.n_imu += n
            self._imu_rows, self._imu_times = [], []

    def _special(self, msg: Any) -> None:
        assert self.writer is not None
        out = np.empty(len(msg.t_us), dtype=SPECIAL_DTYPE)
        out["t"] = msg.t_us
        out["kind"] = msg.kind
        out["data"] = msg.data
        if out.size:
            self.writer.write_special(out)
            self.n_special += out.size

    def _camera(self, msg: Any, t_ns: int) -> None:
        info = camera_info_metadata(msg)
        self.camera_info_messages += 1
        stamp = stamp_us(msg.header.stamp)
        if self.camera_info is None:
            self.camera_info = {**info, "first_stamp_us": stamp}
        elif any(info[k] != self.camera_info[k] for k in info if k != "frame_id"):
            self.camera_info_changes += 1
        calibration = camera_info_of(msg)
        # repr tells floats apart exactly (and NaN equals NaN there): a repeat is skipped.
        key = repr(calibration)
        if key != self._last_calibration:
            assert self.writer is not None
            # Some publishers leave the stamp at zero; the bag's receive time is the best
            # guess then of when the calibration was valid.
            self.writer.write_camera_info(calibration, t_us=stamp or t_ns // 1000)
            self._last_calibration = key
            self.n_camera_info += 1

    def _gps(self, msg: Any) -> None:
        self._gps_buf[self._gps_n] = (
            stamp_us(msg.header.stamp), float(msg.latitude), float(msg.longitude),
            float(msg.altitude), int(msg.status.status), int(msg.status.service))
        self._gps_n += 1
        if self._gps_n == _SAMPLE_FLUSH:
            self._flush_gps()

    def _flush_gps(self) -> None:
        if self._gps_n:
            assert self.writer is not None
            self.writer.write_gps(self._gps_buf[: self._gps_n].copy())
            self.n_gps += self._gps_n
            self._gps_n = 0

    def _signal(self, topic: str, msg: Any) -> None:
        name = topic[len(SIGNAL_PREFIX):]
        unit = str(msg.unit)
        buf = self._signal_buf.get(name)
        if buf is not None and buf[0] != unit:
            self._flush_signal(name)
            buf = None
        if buf is None:
            buf = self._signal_buf[name] = (unit, [], [])
        buf[1].append(stamp_us(msg.header.stamp))
        buf[2].append(float(msg.value))
        if len(buf[1]) == _SAMPLE_FLUSH:
            self._flush_signal(name)

    def _flush_signal(self, name: str) -> None:
        unit, ts, values = self._signal_buf.pop(name)
        if ts:
            assert self.writer is not None
            self.writer.write_signal(name, ts, values, unit=unit)
            self.n_signal += len(ts)

    # --- the run --------------------------------------------------------------------

    def _source_metadata(self) -> dict[str, Any]:
        topics: dict[str, Any] = {}
        for c in self.reader.connections:
            entry = topics.setdefault(c.topic, {"type": c.msgtype, "messages": 0,
                                                "digest": c.digest})
            entry["messages"] += c.msgcount
        return {
            "format": "rosbag1" if self.ros1 else "rosbag2", "file": self.src.name,
            "bytes": _size_of(self.src), "start_ns": int(self.reader.start_time),
            "end_ns": int(self.reader.end_time), "message_count": int(self.reader.message_count),
            "topics": topics,
        }

    def run(self, *, overwrite: bool, show_progress: bool, compression: str,
            color_filter: str | None = None) -> ImportReport:
        t = self.topics
        self.size = self._probe_size()
        wanted = t.all()
        conns = [c for c in self.reader.connections if c.topic in wanted]
        total = sum(c.msgcount for c in conns)
        frames = _Pairer(lambda ts, img, exp: self._frame(ts, img, exp))
        imus = _Pairer(lambda ts, s, temp: self._imu_sample(ts, s, temp))
        with staged_output(self.target, overwrite=overwrite) as path, RecordingWriter(
            path, sensor_size=self.size, overwrite=True, compression=compression,
            warm_messages=False,
        ) as writer:
            self.writer = writer
            store_color_filter(writer, color_filter)
            writer.set_metadata("source", self._source_metadata())
            index = 0
            bar = progress(total, f"import {self.src.name}", "msg", enabled=show_progress)
            with bar:
                for conn, t_ns, raw in self._messages(conns):
                    if conn.topic == t.events:
                        self._events(conn, t_ns, raw, index)
                        index += 1
                    else:
                        self._message(conn, t_ns, raw, frames, imus)
                    bar.update()
            self._finish(writer, frames, imus)
            report = self._report()
            writer.set_metadata("import", {
                "importer": IMPORTER, "command": "import bag", "options": self.options,
                "events_decoder": self.decoder, "time_source": "message stamps (ns floored "
                "to µs); frame time = image header.stamp (rpg_dvs_ros: mid-exposure)",
                "events": report.events, "frames": report.frames,
                "imu_samples": report.imu_samples, "special_events": report.special_events,
                "gps_fixes": report.gps_fixes, "signal_samples": report.signal_samples,
                "camera_info": report.camera_info, "reordered_events": report.reordered_events,
                "max_backstep_us": report.max_backstep_us, "skipped": report.skipped,
                "notes": list(report.notes), "dropped": report.dropped,
            })
        return report

    def _message(self, conn: Connection, t_ns: int, raw: bytes | memoryview,
                 frames: _Pairer, imus: _Pairer) -> None:
        """Send one message other than events to its channel (images and IMU via pairers)."""
        t = self.topics
        topic = conn.topic
        if topic == t.imu and self.fast_imu and conn.digest == IMU_MD5:
            self._imu_in(imus, *parse_ros1_imu(raw))
            return
        msg = self._deserialize(raw, conn, t_ns)
        if topic == t.image:
            stamp = stamp_us(msg.header.stamp)
            pair = image_array(msg)
            if t.exposure:
                frames.add_left(stamp, pair)
            else:
                self._frame(stamp, pair, None)
        elif topic == t.exposure:
            frames.add_right(stamp_us(msg.header.stamp),
                             (int(msg.exposure_start_us), int(msg.exposure_end_us)))
        elif topic == t.imu:
            self._imu_in(imus, stamp_us(msg.header.stamp), imu_values(msg))
        elif topic == t.temperature:
            imus.add_right(stamp_us(msg.header.stamp), float(msg.temperature))
        elif topic == t.special:
            self._special(msg)
        elif topic == t.camera_info:
            self._camera(msg, t_ns)
        elif topic == t.gps:
            self._gps(msg)
        elif topic in self._signal_topics:
            self._signal(topic, msg)

    def _imu_in(self, imus: _Pairer, stamp: int, values: tuple[float, ...]) -> None:
        """Take one IMU sample: paired with the temperature topic if there is one."""
        if self.min_event_time_us is not None and stamp < self.min_event_time_us:
            self._count_dropped("imu_before_min_time", 1)  # the same unsynchronised clock
            return
        if self.topics.temperature:
            imus.add_left(stamp, values)
        else:
            self._imu_sample(stamp, values, None)

    def _finish(self, writer: RecordingWriter, frames: _Pairer, imus: _Pairer) -> None:
        """Write what is still buffered, and the camera calibration's metadata."""
        self._write_events(self.orderer.flush(), "end of the bag")
        frames.finish()
        imus.finish()
        self._flush_imu()
        self._flush_gps()
        for name in list(self._signal_buf):
            self._flush_signal(name)
        if frames.unpaired_right:
            self.notes.append(f"{frames.unpaired_right} exposure records had no image")
        if self.camera_info is not None:
            writer.set_metadata("camera_info", {
                **self.camera_info, "topic": self.topics.camera_info,
                "messages": self.camera_info_messages,
                "messages_differing_from_first": self.camera_info_changes,
                "channel": "/dvs/camera_info", "distinct_calibrations": self.n_camera_info,
            })

    def _decode(self, raw: bytes | memoryview, msgtype: str) -> Any:
        if isinstance(self.reader, Ros1BagReader):
            return self.reader.deserialize(raw, msgtype)
        return self.reader.deserialize(raw if isinstance(raw, bytes) else bytes(raw), msgtype)

    def _messages(
        self, conns: list[Connection]
    ) -> Iterator[tuple[Connection, int, bytes | memoryview]]:
        try:
            yield from self.reader.messages(connections=conns)
        except _READ_ERRORS as exc:
            if isinstance(exc, BagFormatError):
                raise ImporterError(
                    f"{self.src} is corrupt: {exc}; if the bag was cut short, run `rosbag "
                    "reindex` on it in a ROS 1 environment and import again"
                ) from None
            if isinstance(exc, EvprError):
                raise
            text = " ".join(str(a) for a in exc.args) or type(exc).__name__
            raise ImporterError(
                f"{self.src} is corrupt: reading its messages failed (rosbags: {text}); "
                "the bag may be truncated: run `rosbag reindex` (ROS 1) or "
                "`ros2 bag reindex` (ROS 2) and import again"
            ) from None

    def _deserialize(self, raw: bytes | memoryview, conn: Connection, t_ns: int) -> Any:
        try:
            return self._decode(raw, conn.msgtype)
        except _READ_ERRORS as exc:
            raise ImporterError(
                f"{self.src}: a {conn.msgtype} message on {conn.topic} at bag time {t_ns} ns "
                f"cannot be decoded ({exc}); the bag is corrupt"
            ) from None

    def _report(self) -> ImportReport:
        wanted = set(self.topics.all())
        skipped: dict[str, int] = {}
        for c in self.reader.connections:
            if c.topic not in wanted and c.msgcount:
                skipped[c.topic] = skipped.get(c.topic, 0) + c.msgcount
        notes = list(self.notes)
        if self.odd_frames:
            notes.append(
                f"{self.odd_frames} frames differ in size from the {self.size[0]}x"
                f"{self.size[1]} sensor; kept as they are"
            )
        if self.orderer.reordered:
            notes.append(
                f"{self.orderer.reordered} events were out of time order (up to "
                f"{self.orderer.max_backstep_us} µs back) and were sorted"
            )
        return ImportReport(
            source=str(self.src), output=str(self.target),
            format="rosbag1" if self.ros1 else "rosbag2", sensor_size=self.size,
            events=self.orderer.count, frames=self.n_frames, imu_samples=self.n_imu,
            special_events=self.n_special, signal_samples=self.n_signal,
            gps_fixes=self.n_gps, camera_info=self.n_camera_info,
            start_us=self.first, end_us=self.last,
            reordered_events=self.orderer.reordered,
            max_backstep_us=self.orderer.max_backstep_us, skipped=skipped,
            notes=tuple(notes), dropped=dict(self.dropped),
        )


def _size_of(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
