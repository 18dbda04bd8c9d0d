"""What a DAVIS346 is and how it is set up: identity, settings, and the registers they mean.

:class:`DeviceInfo` is what the camera reports when opened; :class:`DeviceConfig` the
settings asked for, checked when made; :func:`bias_registers` and :func:`fpga_registers`
turn them into the register writes of libcaer's set-up (reference §3).  No I/O here:
:class:`~evpr_dataset.davis.device.Davis346` sends them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.biases import BiasSet
from evpr_dataset.davis.errors import DeviceConfigError
from evpr_dataset.davis.words import StreamLayout
from evpr_dataset.events import SensorSize

M = k.Module


@dataclass(frozen=True)
class DeviceInfo:
    """Identity and capabilities read from the camera when it is opened."""

    serial: str
    product_id: int
    firmware_version: int
    logic_version: int
    logic_patch: int
    chip_id: int
    is_master: bool
    logic_clock_mhz: int
    adc_clock_mhz: int
    usb_clock_mhz: int
    clock_deviation: int
    dvs_columns: int
    dvs_rows: int
    dvs_orientation: int
    aps_columns: int
    aps_rows: int
    aps_orientation: int
    color_filter: int
    has_global_shutter: bool
    imu_type: int
    imu_orientation: int
    features: Mapping[str, bool] = field(default_factory=dict)
    usb_speed: str = "unknown"
    bus: int | None = None
    address: int | None = None

    @property
    def chip_name(self) -> str:
        """e.g. ``DAVIS346B``."""
        return k.CHIP_NAMES.get(self.chip_id, f"unknown chip {self.chip_id}")

    @property
    def layout(self) -> StreamLayout:
        """What the decoder needs."""
        return StreamLayout(self.dvs_columns, self.dvs_rows, self.dvs_orientation,
                            self.aps_columns, self.aps_rows, self.aps_orientation,
                            self.imu_type, self.imu_orientation)

    @property
    def sensor_size(self) -> SensorSize:
        """Output ``(width, height)``: 346 x 260 for a DAVIS346."""
        return self.layout.sensor_size

    def clock_mhz(self, which: str) -> float:
        """Actual clock in MHz: the register value times the deviation factor (§2.4)."""
        base = {"logic": self.logic_clock_mhz, "adc": self.adc_clock_mhz,
                "usb": self.usb_clock_mhz}[which]
        return base * self.clock_deviation / 1000.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form."""
        d = asdict(self)
        d["features"] = dict(self.features)
        d.update(chip_name=self.chip_name, product_id=f"0x{self.product_id:04X}",
                 color=k.COLOR_FILTERS.get(self.color_filter, str(self.color_filter)),
                 imu=k.IMU_TYPES.get(self.imu_type, str(self.imu_type)),
                 sensor_size=list(self.sensor_size))
        return d


EXPOSURE_US_RANGE = (1, 4_194_303)
"""The APS exposures :class:`DeviceConfig` accepts, µs (the command line's range too)."""
FRAME_INTERVAL_US_MAX = 8_388_607
"""The longest APS frame interval :class:`DeviceConfig` accepts, µs."""
PIXEL_MASK_SLOTS = 8
"""Pixels the camera's pixel filter can silence (DVS params 11..26)."""
_DAVIS346_SIZE = (k.DAVIS346_ROWS, k.DAVIS346_COLUMNS)
"""Output ``(width, height)``: the chip's 346 rows are x, its 260 columns y (invert XY)."""


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class DeviceConfig:
    """How to set the camera up.  Defaults are libcaer's (reference §3), except where noted.

    Ranges are checked here, with a message naming the value, its unit and the range.
    ``pixel_mask`` lists up to :data:`PIXEL_MASK_SLOTS` ``(x, y)`` pixels the camera's
    pixel filter silences; ``dvs_roi`` is ``(x0, y0, x1, y1)``, inclusive: only events
    inside pass the camera's ROI filter (None: the whole array).
    """

    biases: BiasSet = field(default_factory=BiasSet.defaults)
    dvs: bool = True
    aps: bool = True
    imu: bool = True
    external_input: bool = True
    exposure_us: int = 4000
    frame_interval_us: int = 40_000
    global_shutter: bool = True
    accel_full_scale: int = 1
    gyro_full_scale: int = 1
    imu_low_pass: int = 1
    imu_rate_divider: int = 0
    background_activity_filter: bool = True
    background_activity_us: int = 2000
    refractory_filter: bool = False
    refractory_us: int = 250
    early_packet_delay_us: int = 1000
    pixel_mask: tuple[tuple[int, int], ...] = ()
    dvs_roi: tuple[int, int, int, int] | None = None

    def __post_init__(self) -> None:
        checks = (
            ("exposure_us", self.exposure_us, *EXPOSURE_US_RANGE, "µs"),
            ("frame_interval_us", self.frame_interval_us, 0, FRAME_INTERVAL_US_MAX, "µs"),
            ("accel_full_scale", self.accel_full_scale, 0, 3, "(0..3 = ±2/4/8/16 g)"),
            ("gyro_full_scale", self.gyro_full_scale, 0, 3, "(0..3 = ±250/500/1000/2000 °/s)"),
            ("imu_low_pass", self.imu_low_pass, 0, 6, "(DLPF setting)"),
            ("imu_rate_divider", self.imu_rate_divider, 0, 255, ""),
            ("background_activity_us", self.background_activity_us, 250, 4095 * 250, "µs"),
            ("refractory_us", self.refractory_us, 250, 4095 * 250, "µs"),
            ("early_packet_delay_us", self.early_packet_delay_us, 125, 8_000_000, "µs"),
        )
        for name, value, lo, hi, unit in checks:
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise DeviceConfigError(
                    f"{name} = {value!r} {unit} is out of range; use {lo}..{hi}")
        self._check_dvs_filters()
        if not isinstance(self.biases, BiasSet):
            raise DeviceConfigError("DeviceConfig.biases must be a BiasSet (see load_preset)")

    def _check_dvs_filters(self) -> None:
        width, height = _DAVIS346_SIZE
        mask = self.pixel_mask
        if len(mask) > PIXEL_MASK_SLOTS:
            raise DeviceConfigError(
                f"pixel_mask lists {len(mask)} pixels; the camera's pixel filter holds "
                f"{PIXEL_MASK_SLOTS}: mask the hottest {PIXEL_MASK_SLOTS} and remove the "
                "rest afterwards (evpr-dataset clean)")
        for pixel in mask:
            if (len(pixel) != 2 or not all(_is_int(v) for v in pixel)
                    or not (0 <= pixel[0] < width and 0 <= pixel[1] < height)):
                raise DeviceConfigError(
                    f"pixel_mask pixel {pixel!r} is not an (x, y) pixel of the {width}x"
                    f"{height} sensor; use x 0..{width - 1}, y 0..{height - 1}")
        roi = self.dvs_roi
        if roi is not None and (
                len(roi) != 4 or not all(_is_int(v) for v in roi)
                or not (0 <= roi[0] <= roi[2] < width and 0 <= roi[1] <= roi[3] < height)):
            raise DeviceConfigError(
                f"dvs_roi = {roi!r} is not a box (x0, y0, x1, y1) of the {width}x{height} "
                f"sensor; use 0 <= x0 <= x1 <= {width - 1} and 0 <= y0 <= y1 <= {height - 1}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form, biases as preset keys."""
        d = {f: getattr(self, f) for f in self.__dataclass_fields__ if f != "biases"}
        d["pixel_mask"] = [list(p) for p in self.pixel_mask]
        d["dvs_roi"] = None if self.dvs_roi is None else list(self.dvs_roi)
        d["biases"] = self.biases.to_mapping()
        d["bias_preset"] = self.biases.name
        d["bias_source"] = self.biases.source
        return d


@dataclass(frozen=True)
class ClockAnchor:
    """Device time 0 on the host clock (µs since the Unix epoch)."""

    host_time_us: int
    uncertainty_us: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form."""
        return {"device_zero_unix_us": self.host_time_us, "uncertainty_us": self.uncertainty_us,
                "method": "host clock read around the timestamp-reset request (midpoint)"}


def bias_registers(biases: BiasSet) -> list[tuple[int, int, int]]:
    """Return the (module, param, value) entries of a bias set, in libcaer's order."""
    return [(M.BIAS, addr, value) for addr, value in biases.registers()]


def fpga_registers(info: DeviceInfo, config: DeviceConfig) -> list[tuple[int, int, int]]:
    """Return the (module, param, value) entries of the FPGA set-up (reference §3)."""
    adc = info.clock_mhz("adc")
    logic = info.clock_mhz("logic")
    usbc = info.clock_mhz("usb")
    f = info.features
    out: list[tuple[int, int, int]] = [
        (M.MUX, k.Mux.TIMESTAMP_RESET, 0),
        (M.MUX, k.Mux.DROP_EXTINPUT_ON_TRANSFER_STALL, 1),
        (M.MUX, k.Mux.DROP_DVS_ON_TRANSFER_STALL, 1),
        (M.DVS, k.Dvs.WAIT_ON_TRANSFER_STALL, 0),
        (M.DVS, k.Dvs.EXTERNAL_AER_CONTROL, 0),
    ]
    width, height = info.sensor_size
    _check_filters_exist(info, config)
    if f.get("pixel_filter"):
        mask = list(config.pixel_mask)
        for n in range(PIXEL_MASK_SLOTS):  # user coordinates: a value equal to the size disables
            x, y = mask[n] if n < len(mask) else (width, height)
            out += [(M.DVS, k.Dvs.FILTER_PIXEL_0_ROW + 2 * n, y),
                    (M.DVS, k.Dvs.FILTER_PIXEL_0_ROW + 2 * n + 1, x)]
    if f.get("background_activity_filter"):
        out += [
            (M.DVS, k.Dvs.FILTER_BACKGROUND_ACTIVITY, int(config.background_activity_filter)),
            (M.DVS, k.Dvs.FILTER_BACKGROUND_ACTIVITY_TIME,
             round(config.background_activity_us / 250)),
            (M.DVS, k.Dvs.FILTER_REFRACTORY_PERIOD, int(config.refractory_filter)),
            (M.DVS, k.Dvs.FILTER_REFRACTORY_PERIOD_TIME, round(config.refractory_us / 250)),
        ]
    if f.get("roi_filter"):
        x0, y0, x1, y1 = config.dvs_roi or (0, 0, width - 1, height - 1)
        out += [(M.DVS, k.Dvs.FILTER_ROI_START_COLUMN, x0),
                (M.DVS, k.Dvs.FILTER_ROI_START_ROW, y0),
                (M.DVS, k.Dvs.FILTER_ROI_END_COLUMN, x1),
                (M.DVS, k.Dvs.FILTER_ROI_END_ROW, y1)]
    if f.get("skip_filter"):
        out += [(M.DVS, k.Dvs.FILTER_SKIP_EVENTS, 0),
                (M.DVS, k.Dvs.FILTER_SKIP_EVENTS_EVERY, 5)]
    if f.get("polarity_filter"):
        out += [(M.DVS, p, 0) for p in (61, 62, 63)]
    aps_w, aps_h = info.layout.aps_size
    gs = int(config.global_shutter and info.has_global_shutter)
    out += [
        (M.APS, k.Aps.WAIT_ON_TRANSFER_STALL, 1),
        (M.APS, k.Aps.GLOBAL_SHUTTER, gs),
        (M.BIAS, k.Chip.GLOBAL_SHUTTER, gs),
        (M.APS, k.Aps.START_COLUMN_0, 0), (M.APS, k.Aps.START_ROW_0, 0),
        (M.APS, k.Aps.END_COLUMN_0, aps_w - 1), (M.APS, k.Aps.END_ROW_0, aps_h - 1),
        (M.APS, k.Aps.EXPOSURE, round(config.exposure_us * adc)),
        (M.APS, k.Aps.FRAME_INTERVAL, round(config.frame_interval_us * adc)),
        (M.IMU, k.Imu.SAMPLE_RATE_DIVIDER, config.imu_rate_divider),
        (M.IMU, k.Imu.ACCEL_DLPF, config.imu_low_pass),
        (M.IMU, k.Imu.ACCEL_FULL_SCALE, config.accel_full_scale),
    ]
    if info.imu_type == 2:
        out.append((M.IMU, k.Imu.GYRO_DLPF, config.imu_low_pass))
    out += [
        (M.IMU, k.Imu.GYRO_FULL_SCALE, config.gyro_full_scale),
        (M.EXTINPUT, k.ExtInput.DETECT_RISING_EDGES, 0),
        (M.EXTINPUT, k.ExtInput.DETECT_FALLING_EDGES, 0),
        (M.EXTINPUT, k.ExtInput.DETECT_PULSES, 1),
        (M.EXTINPUT, k.ExtInput.DETECT_PULSE_POLARITY, 1),
        (M.EXTINPUT, k.ExtInput.DETECT_PULSE_LENGTH, round(10 * logic)),
    ]
    if f.get("ext_input_generator"):
        out += [(M.EXTINPUT, k.ExtInput.RUN_GENERATOR, 0), (M.EXTINPUT, 12, 1),
                (M.EXTINPUT, 13, round(10 * logic)), (M.EXTINPUT, 14, round(5 * logic)),
                (M.EXTINPUT, 15, 0), (M.EXTINPUT, 16, 0)]
    out.append((M.USB, k.UsbParam.EARLY_PACKET_DELAY,
                round(config.early_packet_delay_us * usbc)))
    return out


def _check_filters_exist(info: DeviceInfo, config: DeviceConfig) -> None:
    """Refuse a mask or ROI the camera's logic cannot apply (its HAS_* flags say)."""
    f = info.features
    if config.pixel_mask and not f.get("pixel_filter"):
        raise DeviceConfigError(
            f"camera {info.serial}'s logic has no pixel filter (DVS HAS_PIXEL_FILTER is 0), "
            "so it cannot mask pixels; record without the mask and remove them afterwards "
            "(evpr-dataset clean --hot-pixels-file)")
    if config.dvs_roi is not None and not f.get("roi_filter"):
        raise DeviceConfigError(
            f"camera {info.serial}'s logic has no DVS ROI filter (DVS HAS_ROI_FILTER is 0); "
            "record the whole array and crop afterwards")
    width, height = info.sensor_size
    outside = [p for p in config.pixel_mask if p[0] >= width or p[1] >= height]
    if outside:
        raise DeviceConfigError(f"pixel_mask pixel {outside[0]} lies outside camera "
                                f"{info.serial}'s {width}x{height} sensor")


def with_config(config: DeviceConfig, **changes: Any) -> DeviceConfig:
    """Return a copy of ``config`` with fields changed (validated again)."""
    return replace(config, **changes)


__all__ = ["PIXEL_MASK_SLOTS", "ClockAnchor", "DeviceConfig", "DeviceInfo", "bias_registers",
           "fpga_registers", "with_config"]
