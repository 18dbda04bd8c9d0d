"""DAVIS346 constants: USB identity, vendor requests, register map, word codes.

Every number here comes from ``davis346-protocol.md`` (the project's protocol reference),
which cites its primary sources: iniVation libcaer 3.3.x (``src/davis.h``,
``src/davis_common.h``, ``include/libcaer/devices/davis.h``), the iniVation FPGA logic
18.1 VHDL and the old FX3 firmware.  Section numbers below refer to that reference.
"""

from __future__ import annotations

import enum

from evpr_dataset.color_filter import COLOR_FILTER_CODES

# --- USB identity (reference §1.1, §1.2) -------------------------------------------------

VENDOR_ID = 0x152A
"""Thesycon vendor ID used by all iniVation cameras."""
PRODUCT_ID_FX3 = 0x841A
"""DAVIS FX3: the production DAVIS346 RED (mono/colour), USB 3."""
PRODUCT_ID_FX2 = 0x841B
"""DAVIS FX2: the DAVIS346 BLUE prototype, USB 2."""
PRODUCT_IDS = (PRODUCT_ID_FX3, PRODUCT_ID_FX2)

REQUIRED_FIRMWARE = {PRODUCT_ID_FX3: 6, PRODUCT_ID_FX2: 4}
"""Firmware version (low byte of bcdDevice) libcaer 3.3.x speaks, per product ID."""
REQUIRED_LOGIC_VERSION = 18
"""SYSINFO logic version; libcaer requires exactly 18."""
REQUIRED_LOGIC_PATCH = 1
"""SYSINFO logic patch level; libcaer requires at least 1 (logic 18.1)."""

CONFIGURATION = 1
INTERFACE = 0
EP_DATA_IN = 0x82
"""Bulk IN endpoint carrying the 16-bit word stream."""
EP_DEBUG_IN = 0x81
"""Interrupt IN endpoint with FX3 debug text messages."""

SERIAL_MAX_CHARS = 8
"""The FX3 reads an 8-character, zero-padded serial number from its SPI flash."""

# --- vendor requests (reference §2.3) ----------------------------------------------------

VR_FPGA_CONFIG = 0xBF
"""Read (IN, 0xC0) or write (OUT, 0x40) one 32-bit FPGA register, big-endian payload."""
VR_FPGA_CONFIG_MULTIPLE = 0xC2
"""Write many registers in one OUT transfer, 6 bytes per entry."""
REQUEST_TYPE_VENDOR_OUT = 0x40
REQUEST_TYPE_VENDOR_IN = 0xC0
MAX_MULTIPLE_ENTRIES = 682
"""The FX3 control buffer holds 4096 bytes, so one 0xC2 carries at most 682 entries."""

# --- register map (reference §3) ---------------------------------------------------------


class Module(enum.IntEnum):
    """FPGA configuration modules (wValue of a 0xBF request)."""

    MUX = 0
    DVS = 1
    APS = 2
    IMU = 3
    EXTINPUT = 4
    BIAS = 5
    SYSINFO = 6
    USB = 9


class Mux(enum.IntEnum):
    """MUX (module 0) parameters, reference §3.1."""

    RUN = 0
    TIMESTAMP_RUN = 1
    TIMESTAMP_RESET = 2
    RUN_CHIP = 3
    DROP_EXTINPUT_ON_TRANSFER_STALL = 4
    DROP_DVS_ON_TRANSFER_STALL = 5
    HAS_STATISTICS = 80
    STATISTICS_EXTINPUT_DROPPED = 81
    STATISTICS_DVS_DROPPED = 83


class Dvs(enum.IntEnum):
    """DVS (module 1) parameters, reference §3.2."""

    SIZE_COLUMNS = 0
    SIZE_ROWS = 1
    ORIENTATION_INFO = 2
    RUN = 3
    WAIT_ON_TRANSFER_STALL = 4
    EXTERNAL_AER_CONTROL = 5
    HAS_PIXEL_FILTER = 10
    FILTER_PIXEL_0_ROW = 11
    HAS_BACKGROUND_ACTIVITY_FILTER = 30
    FILTER_BACKGROUND_ACTIVITY = 31
    FILTER_BACKGROUND_ACTIVITY_TIME = 32
    FILTER_REFRACTORY_PERIOD = 33
    FILTER_REFRACTORY_PERIOD_TIME = 34
    HAS_ROI_FILTER = 40
    FILTER_ROI_START_COLUMN = 41
    FILTER_ROI_START_ROW = 42
    FILTER_ROI_END_COLUMN = 43
    FILTER_ROI_END_ROW = 44
    HAS_SKIP_FILTER = 50
    FILTER_SKIP_EVENTS = 51
    FILTER_SKIP_EVENTS_EVERY = 52
    HAS_POLARITY_FILTER = 60
    FILTER_POLARITY_FLATTEN = 61
    FILTER_POLARITY_SUPPRESS = 62
    FILTER_POLARITY_SUPPRESS_TYPE = 63
    HAS_STATISTICS = 80


class Aps(enum.IntEnum):
    """APS (module 2) parameters, reference §3.3."""

    SIZE_COLUMNS = 0
    SIZE_ROWS = 1
    ORIENTATION_INFO = 2
    COLOR_FILTER = 3
    RUN = 4
    WAIT_ON_TRANSFER_STALL = 5
    HAS_GLOBAL_SHUTTER = 6
    GLOBAL_SHUTTER = 7
    START_COLUMN_0 = 8
    START_ROW_0 = 9
    END_COLUMN_0 = 10
    END_ROW_0 = 11
    EXPOSURE = 12
    FRAME_INTERVAL = 13


class Imu(enum.IntEnum):
    """IMU (module 3) parameters, reference §3.4."""

    TYPE = 0
    ORIENTATION_INFO = 1
    RUN_ACCELEROMETER = 2
    RUN_GYROSCOPE = 3
    RUN_TEMPERATURE = 4
    SAMPLE_RATE_DIVIDER = 5
    ACCEL_DLPF = 6
    ACCEL_FULL_SCALE = 7
    GYRO_DLPF = 9
    GYRO_FULL_SCALE = 10


class ExtInput(enum.IntEnum):
    """EXTINPUT (module 4) parameters, reference §3.5."""

    RUN_DETECTOR = 0
    DETECT_RISING_EDGES = 1
    DETECT_FALLING_EDGES = 2
    DETECT_PULSES = 3
    DETECT_PULSE_POLARITY = 4
    DETECT_PULSE_LENGTH = 5
    HAS_GENERATOR = 10
    RUN_GENERATOR = 11


class Chip(enum.IntEnum):
    """Chip configuration shift register (module 5, params ≥ 128), reference §3.6."""

    DIGITALMUX0 = 128
    DIGITALMUX1 = 129
    DIGITALMUX2 = 130
    DIGITALMUX3 = 131
    ANALOGMUX0 = 132
    ANALOGMUX1 = 133
    ANALOGMUX2 = 134
    BIASMUX0 = 135
    RESETCALIBNEURON = 136
    TYPENCALIBNEURON = 137
    RESETTESTPIXEL = 138
    AERNAROW = 140
    USEAOUT = 141
    GLOBAL_SHUTTER = 142
    SELECTGRAYCOUNTER = 143
    TESTADC = 144


CHIP_CONFIG_DEFAULTS: tuple[tuple[Chip, int], ...] = (
    (Chip.DIGITALMUX0, 0), (Chip.DIGITALMUX1, 0), (Chip.DIGITALMUX2, 0),
    (Chip.DIGITALMUX3, 0), (Chip.ANALOGMUX0, 0), (Chip.ANALOGMUX1, 0),
    (Chip.ANALOGMUX2, 0), (Chip.BIASMUX0, 0), (Chip.RESETCALIBNEURON, 1),
    (Chip.TYPENCALIBNEURON, 0), (Chip.RESETTESTPIXEL, 1), (Chip.AERNAROW, 0),
    (Chip.USEAOUT, 0), (Chip.SELECTGRAYCOUNTER, 1), (Chip.TESTADC, 0),
)
"""libcaer's DAVIS346 chip configuration, in its write order (139 is DAVIS240-only and
142 is written with APS GLOBAL_SHUTTER), reference §3.6 and §4.2."""


class SysInfo(enum.IntEnum):
    """SYSINFO (module 6, read-only) parameters, reference §3.7."""

    LOGIC_VERSION = 0
    CHIP_IDENTIFIER = 1
    DEVICE_IS_MASTER = 2
    LOGIC_CLOCK = 3
    ADC_CLOCK = 4
    USB_CLOCK = 5
    CLOCK_DEVIATION = 6
    LOGIC_PATCH = 7


class UsbParam(enum.IntEnum):
    """USB FIFO (module 9) parameters, reference §3.8."""

    RUN = 0
    EARLY_PACKET_DELAY = 1


CHIP_NAMES = {
    0: "DAVIS240A", 1: "DAVIS240B", 2: "DAVIS240C", 3: "DAVIS128", 4: "DAVIS346A",
    5: "DAVIS346B", 6: "DAVIS640", 7: "DAVIS640H", 8: "DAVIS208", 9: "DAVIS346C",
}
"""SYSINFO chip identifiers, reference §1.3."""
DAVIS346_CHIP_IDS = (4, 5, 9)
"""libcaer treats DAVIS346A, B and C (BSI) identically."""

IMU_TYPES = {0: "none", 1: "InvenSense MPU-6050/6150", 2: "InvenSense MPU-9250"}
COLOR_FILTERS = COLOR_FILTER_CODES
"""APS COLOR_FILTER values (libcaer ``frame.h``), reference §6.6."""

DAVIS346_COLUMNS = 260
"""Raw chip columns the FPGA reports (DVS/APS SIZE_COLUMNS); output Y after invert-XY."""
DAVIS346_ROWS = 346
"""Raw chip rows the FPGA reports (DVS/APS SIZE_ROWS); output X after invert-XY."""

ORIENTATION_INVERT_XY = 0b100
"""Orientation bit 2: the host swaps axes (set on every DAVIS346)."""
APS_ORIENTATION_FLIP_X = 0b010
APS_ORIENTATION_FLIP_Y = 0b001
IMU_ORIENTATION_FLIP_X = 0b100
IMU_ORIENTATION_FLIP_Y = 0b010
IMU_ORIENTATION_FLIP_Z = 0b001

# --- the word stream (reference §5) ------------------------------------------------------

WORD_TIMESTAMP_FLAG = 0x8000
"""Bit 15 set: bits 14..0 are a 15-bit µs timestamp."""
TIMESTAMP_BITS = 15
TIMESTAMP_WRAP_US = 1 << TIMESTAMP_BITS
"""One timestamp wrap word adds this many µs per count."""
BIG_WRAP_US = 1 << 31
"""libcaer's 64-bit time is (epochs << 31) | 31-bit value; a TIMESTAMP_WRAP special
marks each 2^31 µs (~35.8 min) epoch."""


class Code(enum.IntEnum):
    """Event codes, bits 14..12 of a word whose bit 15 is clear (reference §5.1)."""

    SPECIAL = 0
    DVS_ROW = 1
    DVS_COLUMN_OFF = 2
    DVS_COLUMN_ON = 3
    APS_ADC = 4
    MISC8 = 5
    MISC10 = 6
    TIMESTAMP_WRAP = 7


class Special(enum.IntEnum):
    """Data of code-0 words (device numbering, reference §5.2)."""

    TIMESTAMP_RESET = 1
    EXT_INPUT_FALLING = 2
    EXT_INPUT_RISING = 3
    EXT_INPUT_PULSE = 4
    IMU_START_6 = 5
    IMU_START_9 = 6
    IMU_END = 7
    APS_FRAME_START_GS = 8
    APS_FRAME_START_RS = 9
    APS_FRAME_END = 10
    APS_RESET_COLUMN_START = 11
    APS_SIGNAL_COLUMN_START = 12
    APS_COLUMN_END = 13
    APS_EXPOSURE_START = 14
    APS_EXPOSURE_END = 15
    EXT_GENERATOR_FALLING = 16
    EXT_GENERATOR_RISING = 17


class Misc8(enum.IntEnum):
    """Sub-codes (bits 11..8) of code-5 words (reference §5.3)."""

    IMU_DATA = 0
    APS_ROI_HIGH = 1
    APS_ROI_LOW = 2
    IMU_SCALE = 3


MISC10_APS_EXPOSURE = 0
"""Sub-code (bits 11..10) 0 of code-6 words: a 10-bit piece of the exposure register."""

APS_ADC_BITS = 10
APS_ADC_MAX = (1 << APS_ADC_BITS) - 1
APS_RESET_MIN = 384
"""A reset sample below this marks a saturated pixel, forced white (reference §6.2)."""
APS_PIXEL_SHIFT = 16 - APS_ADC_BITS
"""Frames store the 10-bit value in the top bits of a uint16."""

IMU_SAMPLE_BYTES = 14
"""All sensors on: accel X/Y/Z, temperature, gyro X/Y/Z, big-endian int16 each."""
STANDARD_GRAVITY = 9.80665
"""m/s² per g (the IMU reports g; recordings store SI units)."""

# --- host-side timing of libcaer's start sequence (reference §2.5) -----------------------

START_DRAIN_S = 0.010
"""Wait after stopping everything, so FPGA FIFOs drain before the bulk reads start."""
START_BIAS_SETTLE_S = 0.200
"""Wait after RUN_CHIP so the biases stabilise."""
START_MUX_SETTLE_S = 0.050
"""Wait after enabling the USB FIFO, timestamps and multiplexer."""
EARLY_PACKET_DELAY_125US = 8
"""libcaer's default short-packet commit period, in 125 µs units (1 ms)."""
