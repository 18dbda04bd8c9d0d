"""The DAVIS346's wire formats that the decoder, the encoder and the transport share.

:mod:`~evpr_dataset.davis.decoder` reads the 16-bit word stream and
:mod:`~evpr_dataset.davis.encoder` writes it, so what both must agree on lives here: the
camera layout that decides how addresses map to pixels (:class:`StreamLayout`), the
timestamp-reset word, the numbering of the external-input special events, and the IMU's
scale byte and unit conversions (reference §5, §7).  The word codes themselves are in
:mod:`~evpr_dataset.davis.constants`.  The 0xC2 multi-register payload is here too: the
transport writes it and the tests read it back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.errors import ProtocolError
from evpr_dataset.events import SensorSize
from evpr_dataset.samples import SpecialKind

U16 = npt.NDArray[np.uint16]
I64 = npt.NDArray[np.int64]

RESET_WORD = 0x0001
"""Special 1: the device zeroed its timestamp counter."""

SPECIAL_KINDS = {
    k.Special.EXT_INPUT_FALLING: SpecialKind.EXTERNAL_INPUT_FALLING_EDGE,
    k.Special.EXT_INPUT_RISING: SpecialKind.EXTERNAL_INPUT_RISING_EDGE,
    k.Special.EXT_INPUT_PULSE: SpecialKind.EXTERNAL_INPUT_PULSE,
    k.Special.EXT_GENERATOR_FALLING: SpecialKind.EXTERNAL_GENERATOR_FALLING_EDGE,
    k.Special.EXT_GENERATOR_RISING: SpecialKind.EXTERNAL_GENERATOR_RISING_EDGE,
}
"""Device special numbers of the external inputs → output kinds (rising/falling swap,
reference §5.2)."""
SPECIAL_CODES = {int(v): int(key) for key, v in SPECIAL_KINDS.items()}
"""Output kinds → device special numbers: the inverse of :data:`SPECIAL_KINDS`."""


@dataclass(frozen=True)
class StreamLayout:
    """What the decoder must know about the camera, read from its registers at open.

    Sizes are the raw register values (the DAVIS346 reports 260 columns and 346 rows);
    orientation bit 2 (invert XY) makes the host swap axes, so the output sensor is
    346 x 260.  APS orientation bits 1/0 flip X/Y; IMU orientation bits 2/1/0 negate the
    X/Y/Z axes.  ``imu_type`` selects the temperature formula (1 MPU-6050/6150,
    2 MPU-9250).
    """

    dvs_columns: int = k.DAVIS346_COLUMNS
    dvs_rows: int = k.DAVIS346_ROWS
    dvs_orientation: int = k.ORIENTATION_INVERT_XY
    aps_columns: int = k.DAVIS346_COLUMNS
    aps_rows: int = k.DAVIS346_ROWS
    aps_orientation: int = k.ORIENTATION_INVERT_XY
    imu_type: int = 1
    imu_orientation: int = 0

    @property
    def dvs_invert_xy(self) -> bool:
        """Whether DVS row words carry X (true on every DAVIS346)."""
        return bool(self.dvs_orientation & k.ORIENTATION_INVERT_XY)

    @property
    def aps_invert_xy(self) -> bool:
        """Whether APS chip columns run along Y."""
        return bool(self.aps_orientation & k.ORIENTATION_INVERT_XY)

    @property
    def sensor_size(self) -> SensorSize:
        """Output ``(width, height)`` of the DVS array."""
        if self.dvs_invert_xy:
            return (self.dvs_rows, self.dvs_columns)
        return (self.dvs_columns, self.dvs_rows)

    @property
    def aps_size(self) -> SensorSize:
        """Output ``(width, height)`` of a full APS frame."""
        if self.aps_invert_xy:
            return (self.aps_rows, self.aps_columns)
        return (self.aps_columns, self.aps_rows)

    @property
    def imu_temperature(self) -> tuple[float, float]:
        """``(LSB per °C, °C at raw 0)`` of this camera's IMU (reference §7.2)."""
        return (333.87, 21.0) if self.imu_type == 2 else (340.0, 35.0)


# --- the IMU scale byte (misc-8 sub-code 3, reference §7.1) -------------------------------

IMU_ACCEL_ON = 0x80
"""Scale byte bit 7: the accelerometer runs (its 6 data bytes follow)."""
IMU_GYRO_ON = 0x40
"""Scale byte bit 6: the gyroscope runs."""
IMU_TEMPERATURE_ON = 0x20
"""Scale byte bit 5: the temperature sensor runs."""


def accel_lsb_per_g(full_scale: int) -> float:
    """LSB per g for accelerometer range ±(2 << fs) g (reference §7.2)."""
    return 65536.0 / (4 * (1 << full_scale))


def gyro_lsb_per_dps(full_scale: int) -> float:
    """LSB per °/s for gyroscope range ±(250 << fs) °/s (reference §7.2)."""
    return 65536.0 / (500 * (1 << full_scale))


# --- the 0xC2 payload (reference §2.3) ----------------------------------------------------


def encode_registers(entries: list[tuple[int, int, int]]) -> bytes:
    """Pack ``(module, param, value)`` entries as one 0xC2 payload (6 bytes each)."""
    out = bytearray()
    for module, param, value in entries:
        out += bytes((module & 0xFF, param & 0xFF)) + (value & 0xFFFFFFFF).to_bytes(4, "big")
    return bytes(out)


def decode_registers(payload: bytes) -> list[tuple[int, int, int]]:
    """Unpack a 0xC2 payload into ``(module, param, value)`` entries.

    Raises :class:`~evpr_dataset.davis.errors.ProtocolError` for a payload that is not
    whole 6-byte entries.
    """
    if len(payload) % 6:
        raise ProtocolError(f"a 0xC2 payload holds 6-byte entries; got {len(payload)} bytes")
    return [(payload[i], payload[i + 1], int.from_bytes(payload[i + 2: i + 6], "big"))
            for i in range(0, len(payload), 6)]
