"""The non-event data of a recording: APS frames, IMU samples, special events, stats.

Like :mod:`evpr_dataset.events` this is a base module: the driver produces these types,
the recording stores them and everything downstream reads them.

IMU axis convention: a right-handed triad fixed to the camera, x to the right of the image,
y up, z backwards (from the scene into the lens), after the device's own axis flips
(IMU orientation bits, which the driver applies); angular rates follow the right-hand rule
(a positive ``gy`` is a left turn). The rpg_dvs_ros driver negates x and z on top of its
own convention; we do not. Units are SI: m/s², rad/s and °C. This convention has not been
checked against a physical DAVIS346 yet.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

IMU_DTYPE = np.dtype(
    [
        ("t", "<i8"),
        ("ax", "<f8"),
        ("ay", "<f8"),
        ("az", "<f8"),
        ("gx", "<f8"),
        ("gy", "<f8"),
        ("gz", "<f8"),
        ("temperature_c", "<f8"),
    ]
)
"""One IMU sample: ``t`` µs since the Unix epoch, acceleration (m/s²), angular rate (rad/s),
temperature (°C, NaN when unknown)."""

SPECIAL_DTYPE = np.dtype([("t", "<i8"), ("kind", "u1"), ("data", "<u4")])
"""One special event: ``t`` µs since the Unix epoch, ``kind`` a :class:`SpecialKind`,
``data`` the 31-bit data word."""


GPS_DTYPE = np.dtype(
    [
        ("t", "<i8"),
        ("latitude_deg", "<f8"),
        ("longitude_deg", "<f8"),
        ("altitude_m", "<f8"),
        ("status", "i1"),
        ("service", "<u2"),
    ]
)
"""One GNSS fix: ``t`` µs since the Unix epoch, WGS 84 degrees, altitude in m (NaN when
unknown), ``status`` and ``service`` as in ``sensor_msgs/NavSatStatus`` (status -1 = no fix,
0 = fix; service 1 = GPS)."""


class SpecialKind(enum.IntEnum):
    """Special-event types, numbered as libcaer's ``caer_special_event_types``."""

    TIMESTAMP_WRAP = 0
    TIMESTAMP_RESET = 1
    EXTERNAL_INPUT_RISING_EDGE = 2
    EXTERNAL_INPUT_FALLING_EDGE = 3
    EXTERNAL_INPUT_PULSE = 4
    DVS_ROW_ONLY = 5
    EXTERNAL_GENERATOR_RISING_EDGE = 12
    EXTERNAL_GENERATOR_FALLING_EDGE = 13
    APS_FRAME_START = 14
    APS_FRAME_END = 15
    APS_EXPOSURE_START = 16
    APS_EXPOSURE_END = 17
    EVENT_READOUT_START = 18


STANDARD_GRAVITY = 9.80665
"""m/s² per g: what converts the g of DV's (AEDAT4) accelerometer values to SI."""

DV_TRIGGER_KINDS: dict[int, SpecialKind] = {
    0: SpecialKind.TIMESTAMP_RESET,
    1: SpecialKind.EXTERNAL_INPUT_RISING_EDGE,
    2: SpecialKind.EXTERNAL_INPUT_FALLING_EDGE,
    3: SpecialKind.EXTERNAL_INPUT_PULSE,
    4: SpecialKind.EXTERNAL_GENERATOR_RISING_EDGE,
    5: SpecialKind.EXTERNAL_GENERATOR_FALLING_EDGE,
    6: SpecialKind.APS_FRAME_START,
    7: SpecialKind.APS_FRAME_END,
    8: SpecialKind.APS_EXPOSURE_START,
    9: SpecialKind.APS_EXPOSURE_END,
}
"""``dv::TriggerType`` value (AEDAT4 triggers) -> the special-event kind it stands for."""

DV_COLOR_FILTERS: dict[str, str] = {"RGBG": "rggb", "GRGB": "grbg", "GBGR": "gbrg",
                                    "BGRG": "bggr"}
"""libcaer's colour filter names, which ``dv.PixelArrangement`` repeats (the 2×2 cell
read clockwise from the top-left pixel) -> the cell read row by row, as the ``bayer_*``
frame encodings name it (RGBG: first row R G, second row G B = ``bayer_rggb``)."""


@dataclass(frozen=True)
class Frame:
    """One APS frame.

    ``image`` is a ``(height, width)`` uint16 array: the 10-bit ADC value (reset minus
    signal) shifted left so that 1023 maps near 65535, as libcaer does; other sources
    (8-bit bag images) are stored as they came with ``encoding`` saying so.
    ``t_us`` is the frame's timestamp (by our convention the exposure start; sources that
    only know one time use it for all three).
    """

    t_us: int
    image: npt.NDArray[np.generic]
    exposure_start_us: int
    exposure_end_us: int
    encoding: str = "mono16"
    index: int = 0

    @property
    def exposure_us(self) -> int:
        """Exposure duration in microseconds."""
        return self.exposure_end_us - self.exposure_start_us


@dataclass(frozen=True)
class CameraInfo:
    """Camera calibration as ``sensor_msgs/CameraInfo`` holds it (row-major matrices)."""

    width: int
    height: int
    distortion_model: str = ""
    d: tuple[float, ...] = ()
    k: tuple[float, ...] = (0.0,) * 9
    r: tuple[float, ...] = (0.0,) * 9
    p: tuple[float, ...] = (0.0,) * 12
    binning_x: int = 0
    binning_y: int = 0
    roi: tuple[int, int, int, int, bool] = (0, 0, 0, 0, False)
    """``(x_offset, y_offset, height, width, do_rectify)``."""


@dataclass(frozen=True)
class VehicleSignal:
    """One scalar vehicle signal over time (e.g. speed in km/h)."""

    name: str
    t_us: npt.NDArray[np.int64]
    values: npt.NDArray[np.float64]
    unit: str


def empty_gps(n: int = 0) -> npt.NDArray[np.void]:
    """Return an array of ``n`` GNSS fixes (NaN positions, status -1 = no fix)."""
    out = np.zeros(n, dtype=GPS_DTYPE)
    out["latitude_deg"] = out["longitude_deg"] = out["altitude_m"] = np.nan
    out["status"] = -1
    return out


@dataclass(frozen=True)
class RecordingStats:
    """Recording health over one interval (normally one second); see ``RecordingStats.msg``."""

    interval_start_us: int
    interval_end_us: int
    events: int = 0
    frames: int = 0
    imu_samples: int = 0
    usb_transfers: int = 0
    usb_bytes: int = 0
    dropped_words: int = 0
    garbled_words: int = 0
    incomplete_frames: int = 0
    queue_depth: int = 0
    queue_capacity: int = 0
    # GPS receiver health (0 without one); see GpsState for ``gps_state``.
    gps_sentences: int = 0
    gps_fixes: int = 0
    gps_bad_bytes: int = 0
    gps_disconnects: int = 0
    gps_no_fix_s: int = 0
    gps_state: int = 0


def empty_imu(n: int = 0) -> npt.NDArray[np.void]:
    """Return a zero-filled IMU sample array of length ``n`` (temperature NaN)."""
    out = np.zeros(n, dtype=IMU_DTYPE)
    out["temperature_c"] = np.nan
    return out


def empty_special(n: int = 0) -> npt.NDArray[np.void]:
    """Return a zero-filled special-event array of length ``n``."""
    return np.zeros(n, dtype=SPECIAL_DTYPE)


@dataclass(frozen=True)
class SensorChunk:
    """Everything a sensor (real, mocked or simulated) produced over ``[start_us, end_us)``.

    Times in the arrays and frames are in the producer's clock: µs since its own start
    for scenes (the mock camera turns them into device timestamps), µs since the Unix
    epoch once a driver has anchored them.
    """

    start_us: int
    end_us: int
    events: npt.NDArray[np.void]
    frames: tuple[Frame, ...] = ()
    imu: npt.NDArray[np.void] = field(default_factory=empty_imu)
    special: npt.NDArray[np.void] = field(default_factory=empty_special)


class Scene(Protocol):
    """A source of sensor data that the mocked camera can stream (see ``evpr_dataset.mock``).

    ``chunk`` is called with consecutive, non-overlapping intervals in µs from the scene's
    start; a scene is deterministic for a given seed, with no wall clock inside.
    """

    @property
    def sensor_size(self) -> tuple[int, int]:
        """``(width, height)`` of the simulated sensor."""
        ...

    @property
    def duration_us(self) -> int | None:
        """Length of the scene in µs, or None when it never ends."""
        ...

    def chunk(self, start_us: int, end_us: int) -> SensorChunk:
        """Produce the data of ``[start_us, end_us)``."""
        ...
