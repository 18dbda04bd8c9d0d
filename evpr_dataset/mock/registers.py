"""The mocked DAVIS346's identity and its FPGA register file (reference §3, §8.2).

:class:`RegisterFile` holds every register the host can address through the 0xBF/0xC2
vendor requests, with its width, its power-on value and whether it is read-only, and
answers what the rest of the camera asks of it: whether a producer runs, how the IMU is
set, which APS window is read out.  What a write *does* beyond storing the value
(a timestamp reset, a FIFO that empties) is the camera's business, not the file's.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.encoder import ImuEncoding


@dataclass(frozen=True)
class MockIdentity:
    """What the mocked camera reports about itself (reference §8.1/§8.2 defaults).

    Clocks are UNCONFIRMED for a real FX3 DAVIS346; distinct values are used so that a
    host converting µs to cycles with the wrong clock is caught.

    ``activity_filter``: the DVS stream goes through the background-activity and
    refractory filters as their registers set them (the pixel and ROI filters always
    apply).  Off by default: the driver turns the background-activity filter on, as
    libcaer does, and the events of existing mock URLs must stay as they were (their
    streams are compared across versions); ``mock://?...&ba_filter=1`` turns it on.
    """

    serial: str = "00000001"
    product_id: int = k.PRODUCT_ID_FX3
    firmware: int = 6
    logic_version: int = 18
    logic_patch: int = 1
    chip_id: int = 5
    is_master: bool = True
    color_filter: int = 0
    aps_orientation: int = 4
    imu_type: int = 1
    imu_orientation: int = 0
    logic_clock_mhz: int = 104
    adc_clock_mhz: int = 30
    usb_clock_mhz: int = 80
    clock_deviation: int = 1000
    bus: int = 1
    address: int = 7
    port: int = 2
    superspeed: bool = True
    manufacturer: str = "iniVation"
    product: str = "DAVIS FX3"
    activity_filter: bool = False

    @property
    def adc_mhz(self) -> float:
        """The ADC clock as the FPGA runs it (nominal times the deviation), MHz."""
        return self.adc_clock_mhz * self.clock_deviation / 1000


@dataclass
class Register:
    """One FPGA register: ``width`` bits, its value, and whether writes are ignored."""

    width: int
    value: int
    read_only: bool = False


Address = tuple[int, int]
"""A register's ``(module, parameter)``."""

_IMPULSES: frozenset[Address] = frozenset({(k.Module.MUX, k.Mux.TIMESTAMP_RESET)})
"""Registers that act on a write and read back 0 (the value written is kept, though)."""

_CONTENT_MODULES = frozenset({k.Module.MUX, k.Module.DVS, k.Module.APS, k.Module.IMU,
                              k.Module.EXTINPUT})
"""Modules whose registers shape what the stream carries (biases and USB do not)."""


def _reset_values(ident: MockIdentity) -> dict[Address, Register]:
    """Build the FPGA registers with their power-on values (reference §3, §8.2)."""
    m = k.Module
    adc = ident.adc_mhz
    logic = ident.logic_clock_mhz * ident.clock_deviation / 1000
    usbc = ident.usb_clock_mhz * ident.clock_deviation / 1000
    r: dict[Address, Register] = {}

    def rw(module: int, params: list[int] | range, width: int, value: int = 0) -> None:
        for p in params:
            r[(module, p)] = Register(width, value)

    def ro(module: int, param: int, value: int) -> None:
        r[(module, param)] = Register(32, value, True)

    rw(m.MUX, [0, 1, 2, 3, 4, 5], 1)
    ro(m.MUX, 80, 1)
    for p in range(81, 85):
        ro(m.MUX, p, 0)
    ro(m.DVS, 0, k.DAVIS346_COLUMNS)
    ro(m.DVS, 1, k.DAVIS346_ROWS)
    ro(m.DVS, 2, k.ORIENTATION_INVERT_XY)
    rw(m.DVS, [3, 4, 5], 1)
    for p in (10, 30, 40, 50, 60, 80):
        ro(m.DVS, p, 1)
    rw(m.DVS, range(11, 27, 2), 9, k.DAVIS346_COLUMNS)  # pixel n row (Y): size disables
    rw(m.DVS, range(12, 28, 2), 9, k.DAVIS346_ROWS)     # pixel n column (X)
    rw(m.DVS, [31, 33], 1)
    rw(m.DVS, [32], 12, 80)
    rw(m.DVS, [34], 12, 2)
    rw(m.DVS, [41, 42], 9, 0)
    rw(m.DVS, [43], 9, k.DAVIS346_ROWS - 1)
    rw(m.DVS, [44], 9, k.DAVIS346_COLUMNS - 1)
    rw(m.DVS, [51, 61, 62, 63], 1)
    rw(m.DVS, [52], 8, 5)
    for p in range(81, 93):
        ro(m.DVS, p, 0)
    ro(m.APS, 0, k.DAVIS346_COLUMNS)
    ro(m.APS, 1, k.DAVIS346_ROWS)
    ro(m.APS, 2, ident.aps_orientation)
    ro(m.APS, 3, ident.color_filter)
    rw(m.APS, [4], 1)
    rw(m.APS, [5], 1, 1)
    ro(m.APS, 6, 1)
    rw(m.APS, [7], 1, 1)
    rw(m.APS, [8, 9], 9, 0)
    rw(m.APS, [10], 9, k.DAVIS346_ROWS - 1)
    rw(m.APS, [11], 9, k.DAVIS346_COLUMNS - 1)
    rw(m.APS, [12], 32, round(4000 * adc))
    rw(m.APS, [13], 32, round(50000 * adc))
    ro(m.IMU, 0, ident.imu_type)
    ro(m.IMU, 1, ident.imu_orientation)
    rw(m.IMU, [2, 3, 4], 1)
    rw(m.IMU, [5], 8, 0)
    rw(m.IMU, [6, 9], 3, 1)
    rw(m.IMU, [7, 10], 2, 1)
    rw(m.EXTINPUT, [0, 1, 2, 11, 15, 16], 1)
    rw(m.EXTINPUT, [3, 4, 12], 1, 1)
    rw(m.EXTINPUT, [5, 13], 32, round(1 * logic))
    rw(m.EXTINPUT, [14], 32, round(0.5 * logic))
    ro(m.EXTINPUT, 10, 1)
    rw(m.BIAS, range(0, 5), 9)
    rw(m.BIAS, [*range(8, 28), 34], 15)
    rw(m.BIAS, [35, 36], 16)
    rw(m.BIAS, range(128, 136), 4)
    rw(m.BIAS, [137, 140, 141, 143, 144], 1)
    rw(m.BIAS, [136, 138, 142], 1, 1)
    ro(m.SYSINFO, 0, ident.logic_version)
    ro(m.SYSINFO, 1, ident.chip_id)
    ro(m.SYSINFO, 2, int(ident.is_master))
    ro(m.SYSINFO, 3, ident.logic_clock_mhz)
    ro(m.SYSINFO, 4, ident.adc_clock_mhz)
    ro(m.SYSINFO, 5, ident.usb_clock_mhz)
    ro(m.SYSINFO, 6, ident.clock_deviation)
    ro(m.SYSINFO, 7, ident.logic_patch)
    rw(m.USB, [0], 1, 1)
    rw(m.USB, [1], 32, round(1000 * usbc))
    return r


class RegisterFile:
    """The FPGA's registers at their power-on values, and what they configure.

    Not thread-safe by itself: the camera holds its lock around every call.

    Attributes:
        changes: how many writes have changed a register so far (the camera's reads
            watch it to tell that the host is reconfiguring).

    """

    def __init__(self, identity: MockIdentity) -> None:
        self._regs = _reset_values(identity)
        self.changes = 0

    def copy(self) -> RegisterFile:
        """Return an independent copy (values and all)."""
        return copy.deepcopy(self)

    def read(self, module: int, param: int) -> int:
        """Return a register as a host read sees it (unknown addresses read 0)."""
        reg = self._regs.get((module, param))
        if reg is None or (module, param) in _IMPULSES:
            return 0
        return reg.value

    def write(self, module: int, param: int, value: int) -> int | None:
        """Store a host write, masked to the register's width; return the value stored.

        None when the FPGA ignores the write: an unknown address or a read-only register
        (reference §2.3).
        """
        reg = self._regs.get((module, param))
        if reg is None or reg.read_only:
            return None
        reg.value = value & ((1 << reg.width) - 1)
        self.changes += 1
        return reg.value

    def set_status(self, module: int, param: int, value: int) -> None:
        """Set a read-only status register: the FPGA's own state (e.g. master or slave)."""
        self._regs[(module, param)].value = value

    def value(self, module: int, param: int) -> int:
        """Return the stored value of a register the FPGA has (impulses included)."""
        return self._regs[(module, param)].value

    def on(self, module: int, param: int) -> bool:
        """Whether a one-bit switch (or any register) is non-zero."""
        return bool(self._regs[(module, param)].value)

    def streaming(self) -> bool:
        """Whether data flows to the host: the USB FIFO and the multiplexer both run."""
        return self.on(k.Module.USB, k.UsbParam.RUN) and self.on(k.Module.MUX, k.Mux.RUN)

    def producing(self) -> bool:
        """Whether any producer runs (DVS, APS, an IMU sensor, the external input)."""
        m = k.Module
        return (self.on(m.DVS, k.Dvs.RUN) or self.on(m.APS, k.Aps.RUN)
                or self.on(m.IMU, k.Imu.RUN_ACCELEROMETER) or self.on(m.IMU, k.Imu.RUN_GYROSCOPE)
                or self.on(m.IMU, k.Imu.RUN_TEMPERATURE)
                or self.on(m.EXTINPUT, k.ExtInput.RUN_DETECTOR))

    def content_key(self) -> tuple[int, ...]:
        """Return the values of every register that shapes what the stream carries."""
        return tuple(reg.value for (module, _), reg in self._regs.items()
                     if module in _CONTENT_MODULES)

    def imu_encoding(self) -> ImuEncoding | None:
        """How the IMU's samples are encoded, or None while no IMU sensor runs."""
        imu = k.Module.IMU
        accel = self.on(imu, k.Imu.RUN_ACCELEROMETER)
        gyro = self.on(imu, k.Imu.RUN_GYROSCOPE)
        temperature = self.on(imu, k.Imu.RUN_TEMPERATURE)
        if not (accel or gyro or temperature):
            return None
        return ImuEncoding(accel=accel, gyro=gyro, temperature=temperature,
                           accel_full_scale=self.value(imu, k.Imu.ACCEL_FULL_SCALE),
                           gyro_full_scale=self.value(imu, k.Imu.GYRO_FULL_SCALE))

    def aps_window(self, width: int, height: int) -> tuple[int, int, int, int]:
        """Return the APS readout window ``(x0, y0, x1, y1)``, inclusive, clipped to the array.

        An empty window reads out the whole array.
        """
        aps = k.Module.APS
        x0 = min(self.value(aps, k.Aps.START_COLUMN_0), width - 1)
        y0 = min(self.value(aps, k.Aps.START_ROW_0), height - 1)
        x1 = min(self.value(aps, k.Aps.END_COLUMN_0), width - 1)
        y1 = min(self.value(aps, k.Aps.END_ROW_0), height - 1)
        if x1 < x0 or y1 < y0:
            return 0, 0, width - 1, height - 1
        return x0, y0, x1, y1
