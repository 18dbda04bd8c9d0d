"""``Davis346``: open → check versions → configure → start → read batches → stop → close.

The device object owns a :class:`~evpr_dataset.davis.transport.UsbTransport` and a reader
thread that does the bulk reads, stamps each transfer with the host's clock, decodes them
in batches (at least every 10 ms, so decoding runs beside the consumer's writing) and puts
the result in a queue bounded in transfers; :meth:`Davis346.read` drains it and converts
the times.  A full queue drops the newest batch and counts its transfers, bytes and events
(a camera cannot be paused; the loss is reported in every batch and in the recording's
health channel), or, for a simulated camera that can wait (``block_when_full``), makes the
reader wait.  The FPGA's own drop counter, which sees what the camera lost when the host
read too late, is read when streaming stops.  When the camera goes away the reader stops;
:meth:`read` still returns everything received before raising
:class:`~evpr_dataset.davis.errors.DeviceDisconnectedError`.

Time.  Right after the multiplexer starts and before any producer runs, the driver resets
the device timestamp with one 0xC2 request and reads the host clock just before and after
it; the midpoint anchors device time 0 to µs since the Unix epoch (the half round trip is
the anchor's uncertainty).  Every output time is that anchor plus the decoder's device
timeline.  (libcaer resets only on request; resetting before the producers start means
no event predates the anchor.)

Long because :class:`Davis346` is one object: its life cycle (open, configure, start,
stop, close) and its reader and decoding threads share the transport, the queue, the
clock anchor and the loss counters.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.biases import BiasSet
from evpr_dataset.davis.config import (
    EXPOSURE_US_RANGE,
    ClockAnchor,
    DeviceConfig,
    DeviceInfo,
    bias_registers,
    fpga_registers,
)
from evpr_dataset.davis.decoder import ApsFrame, Decoded, Decoder, DecoderStats
from evpr_dataset.davis.errors import (
    CameraError,
    DeviceConfigError,
    DeviceStallError,
    DeviceStateError,
    FirmwareVersionError,
    UnsupportedDeviceError,
)
from evpr_dataset.davis.streaming import StreamingSettings
from evpr_dataset.davis.transport import UsbTransport
from evpr_dataset.davis.usb_stream import BulkStream
from evpr_dataset.events import EventArray, empty_events, join_events
from evpr_dataset.samples import Frame, empty_imu, empty_special

M = k.Module

DEFAULT_TRANSFER_BYTES = 128 * 1024
"""Bulk transfer size (jAER's for the DAVIS346).  Large transfers cost Python less per
byte; the camera's early-packet timer still ends one within ~1 ms when traffic is light."""
DEFAULT_TRANSFERS = 8
"""Bulk transfers kept in flight (libcaer's number; :mod:`~evpr_dataset.davis.usb_stream`).
With 128 KiB each, 1 MiB of host memory takes the stream while the reader thread is kept
from running: about 20 ms of a saturated DAVIS346, on top of the camera's own FIFO."""
STOP_DRAIN_MS = 20
"""How long the stopped reader waits for each transfer still in flight."""
MAX_TRANSFERS = 64
"""The most transfers :class:`Davis346` keeps in flight."""
DEFAULT_QUEUE_TRANSFERS = 256
"""Queue bound: 256 reads of up to 128 KiB, about 0.9 s of a saturated DAVIS346 (more
when traffic is lighter, as reads then return sooner with less)."""
DECODE_PIECE_BYTES = 256 * 1024
"""The decoder's numpy passes run fastest on pieces that stay in the CPU cache."""
DECODE_WAIT_S = 0.010
"""The decoder thread decodes what it has at least this often (seconds)."""
DECODE_BATCH_BYTES = 4 * 1024 * 1024
"""The most raw data one queued batch holds.  A decoder that fell behind catches up in
batches this size, decoded piece by piece, so no single copy or merge (which hold the
interpreter, and so keep the reader thread from submitting its next read) grows with
how far behind it was."""


def _host_clock_us() -> int:
    return time.time_ns() // 1000



@dataclass(frozen=True)
class DeviceBatch:
    """What one :meth:`Davis346.read` returned; all times in µs since the Unix epoch.

    Counters named ``dropped_*``, ``stalls`` and ``decoder`` are cumulative since start;
    ``transfers``/``bytes`` and the lags describe this batch.  Queue depth and capacity
    count USB transfers.
    """

    events: EventArray
    frames: tuple[Frame, ...]
    imu: npt.NDArray[np.void]
    special: npt.NDArray[np.void]
    end_time_us: int
    transfers: int
    bytes: int
    dropped_transfers: int
    dropped_bytes: int
    dropped_events: int
    stalls: int
    queue_depth: int
    queue_capacity: int
    max_lag_us: int
    mean_lag_us: float
    decoder: DecoderStats
    resets: tuple[int, ...] = ()


@dataclass
class _Item:
    """Decoded transfers waiting in the queue (times on the device timeline)."""

    first_mono: float
    last_unix: int
    transfers: int
    bytes: int
    decoded: Decoded
    stats: DecoderStats
    synced: bool


class _RawQueue:
    """The transfers the reader thread received and the decoder thread has not taken."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.items: list[tuple[float, int, bytes]] = []
        self.cv = threading.Condition()
        self.done = False
        self.flush = False
        self.error: CameraError | None = None


class _Queue:
    """Bounded FIFO of decoded transfers, bounded in transfers, with overflow counters."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.items: deque[_Item] = deque()
        self.depth = 0
        self.cv = threading.Condition()
        self.dropped_transfers = 0
        self.dropped_bytes = 0
        self.dropped_events = 0
        self.max_depth = 0
        self.done = False
        self.error: CameraError | None = None


# --- the device ---------------------------------------------------------------------------


class Davis346:
    """A DAVIS346 camera (real, or mocked through its USB backend).

    Args:
        transport: an opened :class:`UsbTransport`.
        host_clock_us: Unix time in µs (injectable for tests).
        monotonic: seconds on a monotonic clock, for queue lags.
        sleep: the waits of the start sequence (a mock that runs faster than real time
            passes a no-op).
        transfer_bytes: bulk transfer size.
        transfers: bulk transfers kept in flight (1: one synchronous read at a time).
        queue_transfers: queue bound, in transfers.
        block_when_full: make the reader wait instead of dropping (simulated cameras only).
        read_timeout_ms: how long one bulk read may wait before the reader checks for stop.
        end_of_stream: asked after a read that brought nothing; True ends the stream (a
            simulated camera whose scene is over; a real camera streams until stopped).
        on_close: called once the camera is closed (a simulated camera ends its process).

    """

    def __init__(self, transport: UsbTransport, *,
                 host_clock_us: Callable[[], int] = _host_clock_us,
                 monotonic: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep,
                 transfer_bytes: int = DEFAULT_TRANSFER_BYTES,
                 transfers: int = DEFAULT_TRANSFERS,
                 queue_transfers: int = DEFAULT_QUEUE_TRANSFERS,
                 block_when_full: bool = False, read_timeout_ms: int = 100,
                 end_of_stream: Callable[[], bool] | None = None,
                 on_close: Callable[[], None] | None = None,
                 url: str = "") -> None:
        self.transport = transport
        self.url = url
        self._host_clock_us = host_clock_us
        self._monotonic = monotonic
        self._sleep = sleep
        self.transfer_bytes = transfer_bytes
        self.transfers = transfers
        self.block_when_full = block_when_full
        self.read_timeout_ms = read_timeout_ms
        self._end_of_stream = end_of_stream
        self._on_close = on_close
        self.config: DeviceConfig | None = None
        self.anchor: ClockAnchor | None = None
        self._queue = _Queue(queue_transfers)
        self._thread: threading.Thread | None = None
        self._decode_thread: threading.Thread | None = None
        self._raw = _RawQueue(queue_transfers)
        self._stop = threading.Event()
        self._decoder: Decoder | None = None
        self._running = False
        self._closed = False
        self._stalls = 0
        self._frames = 0
        self.device_statistics: dict[str, int] = {}
        self._offset_first: list[tuple[int, int]] = []
        self._offset_last: deque[tuple[int, int]] = deque()
        self._resets: list[int] = []
        self._settings = StreamingSettings()
        try:  # the camera is released whatever refuses it
            if transfer_bytes < 512 or transfer_bytes % 512:
                raise DeviceConfigError(f"transfer_bytes = {transfer_bytes} must be a positive "
                                        "multiple of 512 (the bulk packet size)")
            if not 1 <= transfers <= MAX_TRANSFERS:
                raise DeviceConfigError(f"transfers = {transfers} must be 1 to "
                                        f"{MAX_TRANSFERS} (bulk transfers in flight)")
            if queue_transfers < 1:
                raise DeviceConfigError(
                    f"queue_transfers = {queue_transfers} must be at least 1")
            self.info = self._identify()
        except BaseException:
            self.transport.close()
            if on_close is not None:
                on_close()
            raise

    @classmethod
    def open(cls, url: str = "usb://", **options: Any) -> Davis346:
        """Open the camera a device URL names (see :func:`evpr_dataset.davis.open_device`)."""
        # Imported here: the URL registry builds Davis346 objects, so it imports this module.
        from evpr_dataset.davis.urls import open_device

        return open_device(url, **options)

    # -- context manager -------------------------------------------------------------------

    def __enter__(self) -> Davis346:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- open: versions and capabilities (reference §1.1, §2.6) ----------------------------

    def _identify(self) -> DeviceInfo:
        t = self.transport
        info = t.info
        required = k.REQUIRED_FIRMWARE.get(info.product_id, 6)
        fw = info.firmware_version
        if fw < required:
            raise FirmwareVersionError(
                f"camera {info.serial} has firmware {fw}, older than the firmware {required} "
                "this driver speaks; update it with iniVation's Flashy tool (firmware "
                f"{required}, logic 18.1)")
        if fw > required:
            raise FirmwareVersionError(
                f"camera {info.serial} runs firmware {fw}, newer than firmware {required}, "
                "the libcaer 3.3 protocol this driver speaks: iniVation's DV software updates "
                "cameras to a firmware with a different protocol; flash firmware "
                f"{required} and logic 18.1 back with iniVation's Flashy tool, or record with DV")
        logic = t.read_register(M.SYSINFO, k.SysInfo.LOGIC_VERSION)
        patch = t.read_register(M.SYSINFO, k.SysInfo.LOGIC_PATCH)
        if logic != k.REQUIRED_LOGIC_VERSION:
            age = "older" if logic < k.REQUIRED_LOGIC_VERSION else "newer"
            raise FirmwareVersionError(
                f"camera {info.serial} has FPGA logic version {logic}, {age} than the "
                f"required {k.REQUIRED_LOGIC_VERSION} (its register map differs); flash logic "
                "18.1 with iniVation's Flashy tool ('Flash Logic')")
        if patch < k.REQUIRED_LOGIC_PATCH:
            raise FirmwareVersionError(
                f"camera {info.serial} has logic 18 patch level {patch}, but patch "
                f"{k.REQUIRED_LOGIC_PATCH} is required; flash logic 18.1 with Flashy")
        chip = t.read_register(M.SYSINFO, k.SysInfo.CHIP_IDENTIFIER)
        if chip not in k.DAVIS346_CHIP_IDS:
            raise UnsupportedDeviceError(
                f"camera {info.serial} has chip {k.CHIP_NAMES.get(chip, chip)} (ID {chip}); "
                "this driver supports the DAVIS346 (chip IDs 4, 5, 9)")
        is_master = bool(t.read_register(M.SYSINFO, k.SysInfo.DEVICE_IS_MASTER) & 1)
        features = {
            "pixel_filter": t.read_register(M.DVS, k.Dvs.HAS_PIXEL_FILTER),
            "background_activity_filter": t.read_register(M.DVS,
                                                          k.Dvs.HAS_BACKGROUND_ACTIVITY_FILTER),
            "roi_filter": t.read_register(M.DVS, k.Dvs.HAS_ROI_FILTER),
            "skip_filter": t.read_register(M.DVS, k.Dvs.HAS_SKIP_FILTER),
            "polarity_filter": t.read_register(M.DVS, k.Dvs.HAS_POLARITY_FILTER),
            "dvs_statistics": t.read_register(M.DVS, k.Dvs.HAS_STATISTICS),
        }
        color = t.read_register(M.APS, k.Aps.COLOR_FILTER)
        has_gs = bool(t.read_register(M.APS, k.Aps.HAS_GLOBAL_SHUTTER))
        features["ext_input_generator"] = t.read_register(M.EXTINPUT, k.ExtInput.HAS_GENERATOR)
        features["mux_statistics"] = t.read_register(M.MUX, k.Mux.HAS_STATISTICS)
        dvs = [t.read_register(M.DVS, p) for p in (0, 1, 2)]
        aps = [t.read_register(M.APS, p) for p in (0, 1, 2)]
        imu_type = t.read_register(M.IMU, k.Imu.TYPE)
        clocks = [t.read_register(M.SYSINFO, p) for p in (3, 4, 5, 6)]
        imu_orientation = t.read_register(M.IMU, k.Imu.ORIENTATION_INFO)
        if min(dvs[0], dvs[1], aps[0], aps[1]) <= 0 or 0 in clocks:
            raise UnsupportedDeviceError(
                f"camera {info.serial} reports sizes DVS {dvs[:2]} / APS {aps[:2]} and clocks "
                f"{clocks[:3]} MHz; a DAVIS346 reports 260/346 and non-zero clocks; replug it")
        return DeviceInfo(
            serial=info.serial or "", product_id=info.product_id, firmware_version=fw,
            logic_version=logic, logic_patch=patch, chip_id=chip, is_master=is_master,
            logic_clock_mhz=clocks[0], adc_clock_mhz=clocks[1], usb_clock_mhz=clocks[2],
            clock_deviation=clocks[3], dvs_columns=dvs[0], dvs_rows=dvs[1],
            dvs_orientation=dvs[2], aps_columns=aps[0], aps_rows=aps[1],
            aps_orientation=aps[2], color_filter=color, has_global_shutter=has_gs,
            imu_type=imu_type, imu_orientation=imu_orientation,
            features={name: bool(v) for name, v in features.items()},
            usb_speed=info.speed, bus=info.bus, address=info.address,
        )

    # -- configuration ---------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise DeviceStateError("the camera is closed; open it again")

    def configure(self, config: DeviceConfig | None = None, *, verify: bool = True) -> None:
        """Send biases (one 0xC2), chip configuration and FPGA settings (reference §2.5).

        With ``verify``, reads the biases back and raises if the camera holds other values.
        Allowed only while stopped.
        """
        self._check_open()
        if self._running:
            raise DeviceStateError("configure() while the camera streams; call stop() first")
        config = config or DeviceConfig()
        t = self.transport
        t.write_registers(bias_registers(config.biases))
        t.write_registers([(M.BIAS, param, value) for param, value in k.CHIP_CONFIG_DEFAULTS])
        t.write_registers(fpga_registers(self.info, config))
        if verify:
            wrong = []
            for module, param, value in bias_registers(config.biases):
                got = t.read_register(module, param)
                if got != value:
                    wrong.append(f"{param}: wrote 0x{value:04X}, read 0x{got:04X}")
            if wrong:
                raise CameraError("the camera did not keep the biases written ("
                                  + "; ".join(wrong[:4]) + "); replug it and try again")
        self.config = config

    def read_biases(self) -> BiasSet:
        """Read back the bias values the camera holds now."""
        from evpr_dataset.davis.biases import DAVIS346_BIASES

        regs = {s.address: self.transport.read_register(M.BIAS, s.address)
                for s in DAVIS346_BIASES}
        return BiasSet.from_registers(regs)

    def set_exposure(self, exposure_us: int) -> int:
        """Set the APS exposure now, also while streaming; return the µs the camera will use.

        The register counts ADC-clock cycles (reference §2.4); the FPGA takes it up
        between frames, so the frame being exposed keeps the old value.  Out of range
        (:data:`~evpr_dataset.davis.config.EXPOSURE_US_RANGE`) raises
        :class:`~evpr_dataset.davis.errors.DeviceConfigError`.
        """
        self._check_open()
        lo, hi = EXPOSURE_US_RANGE
        if isinstance(exposure_us, bool) or not isinstance(exposure_us, int) or not (
                lo <= exposure_us <= hi):
            raise DeviceConfigError(f"exposure {exposure_us!r} µs is out of range; use "
                                    f"{lo}..{hi}")
        adc = self.info.clock_mhz("adc")
        cycles = round(exposure_us * adc)
        self.transport.write_register(M.APS, k.Aps.EXPOSURE, cycles)
        return round(cycles / adc)

    # -- start / stop ----------------------------------------------------------------------

    def _stop_writes(self) -> list[tuple[int, int]]:
        return [(M.DVS, k.Dvs.RUN), (M.APS, k.Aps.RUN), (M.IMU, k.Imu.RUN_ACCELEROMETER),
                (M.IMU, k.Imu.RUN_GYROSCOPE), (M.IMU, k.Imu.RUN_TEMPERATURE),
                (M.EXTINPUT, k.ExtInput.RUN_DETECTOR), (M.MUX, k.Mux.RUN),
                (M.MUX, k.Mux.TIMESTAMP_RUN), (M.USB, k.UsbParam.RUN), (M.MUX, k.Mux.RUN_CHIP)]

    def start(self) -> ClockAnchor:
        """Start streaming in libcaer's order (reference §2.5) and anchor the clock."""
        self._check_open()
        if self._running:
            raise DeviceStateError("the camera is already streaming")
        if self.config is None:
            self.configure()
        config = self.config
        assert config is not None
        t = self.transport
        for module, param in self._stop_writes():
            t.write_register(module, param, 0)
        self._sleep(k.START_DRAIN_S)
        t.clear_halt()
        self._decoder = Decoder(self.info.layout, wait_for_reset=True)
        self._queue = _Queue(self._queue.capacity)
        self._stop.clear()
        self._offset_first = []
        self._offset_last = deque()
        self._resets = []
        self._raw = _RawQueue(self._queue.capacity)
        self._thread = threading.Thread(target=self._reader, name="davis346-reader", daemon=True)
        self._decode_thread = threading.Thread(target=self._decode_loop, name="davis346-decoder",
                                               daemon=True)
        # The reader must get the interpreter back quickly (see davis.streaming).
        self._settings.apply()
        self._decode_thread.start()
        self._thread.start()
        self._running = True
        try:
            t.write_register(M.MUX, k.Mux.RUN_CHIP, 1)
            self._sleep(k.START_BIAS_SETTLE_S)
            t.write_register(M.USB, k.UsbParam.RUN, 1)
            t.write_register(M.MUX, k.Mux.TIMESTAMP_RUN, 1)
            t.write_register(M.MUX, k.Mux.RUN, 1)
            self._sleep(k.START_MUX_SETTLE_S)
            self.anchor = self.reset_timestamps()
            # libcaer's producer order, in one request so that they start together.
            t.write_registers([
                (M.DVS, k.Dvs.RUN, int(config.dvs)),
                (M.APS, k.Aps.RUN, int(config.aps)),
                (M.IMU, k.Imu.RUN_ACCELEROMETER, int(config.imu)),
                (M.IMU, k.Imu.RUN_GYROSCOPE, int(config.imu)),
                (M.IMU, k.Imu.RUN_TEMPERATURE, int(config.imu)),
                (M.EXTINPUT, k.ExtInput.RUN_DETECTOR, int(config.external_input)),
            ])
        except BaseException:
            self.stop()
            raise
        return self.anchor

    def reset_timestamps(self) -> ClockAnchor:
        """Pulse MUX TIMESTAMP_RESET in one 0xC2 request and anchor device time 0 there."""
        before = self._host_clock_us()
        self.transport.write_registers([(M.MUX, k.Mux.TIMESTAMP_RESET, 1),
                                        (M.MUX, k.Mux.TIMESTAMP_RESET, 0)])
        after = self._host_clock_us()
        return ClockAnchor((before + after) // 2, max(0, (after - before + 1) // 2))

    def stop(self) -> None:
        """Stop the producers, the multiplexer and the chip (reverse order), then the reader.

        Data already queued stays readable with :meth:`read`.  A camera that is gone is
        only noted; stopping never raises for it.
        """
        if not self._running:
            # A camera that went away stopped streaming by itself (read() raised).
            self._settings.restore()
            return
        self._running = False
        if self._queue.error is None and not self.transport.closed:
            try:
                # The FPGA clears its statistics when the multiplexer stops: read first.
                self.device_statistics = self.read_statistics()
                for module, param in self._stop_writes():
                    self.transport.write_register(module, param, 0)
            except CameraError:
                pass  # unplugged while stopping: the reader has recorded why
        self._stop.set()
        with self._queue.cv:
            self._queue.cv.notify_all()
        with self._raw.cv:
            self._raw.cv.notify_all()
        for thread in (self._thread, self._decode_thread):
            if thread is not None:
                thread.join(timeout=5.0)
        self._thread = self._decode_thread = None
        self._settings.restore()

    def read_statistics(self) -> dict[str, int]:
        """Read the FPGA's drop counters (MUX 81/82, 83/84) when the logic has them.

        ``dvs_dropped`` counts DVS events the FPGA dropped because the host did not read
        fast enough (its FIFO was full); nothing on the host side can see them otherwise.
        """
        if not self.info.features.get("mux_statistics"):
            return {}
        return {"dvs_dropped": self._read_40bit(M.MUX, k.Mux.STATISTICS_DVS_DROPPED),
                "extinput_dropped": self._read_40bit(M.MUX, k.Mux.STATISTICS_EXTINPUT_DROPPED)}

    def _read_40bit(self, module: int, param: int) -> int:
        # libcaer's protocol: upper, lower, upper again; retry if the upper part moved.
        t = self.transport
        for _ in range(3):
            high = t.read_register(module, param)
            low = t.read_register(module, param + 1)
            if t.read_register(module, param) == high:
                break
        return (high << 32) | low

    def close(self) -> None:
        """Stop if needed and release the camera; calling it again does nothing."""
        if self._closed:
            return
        try:
            self.stop()
        finally:
            self._closed = True
            try:
                self.transport.close()
            finally:
                if self._on_close is not None:
                    self._on_close()

    @property
    def running(self) -> bool:
        """Whether the camera streams."""
        return self._running

    @property
    def stream_ended(self) -> bool:
        """True once the reader has stopped and every transfer it queued was read."""
        q = self._queue
        with q.cv:
            return q.done and not q.items and q.error is None

    # -- the reader thread -----------------------------------------------------------------

    def _reader(self) -> None:
        """Read the USB stream and hand each transfer to the decoder thread.

        Reading is all this thread does, with :attr:`transfers` transfers in flight, so
        that while it hands one over the camera streams into the next (a pending transfer
        is where the camera's buffer drains).  The raw hand-over is
        bounded; when the decoder falls that far behind, the reader waits, and the camera
        drops DVS events and counts them, as it does for a host that reads too late.
        """
        raw = self._raw
        stream: BulkStream | None = None
        try:
            stream = self.transport.open_stream(self.transfer_bytes, self.transfers)
            while not self._stop.is_set():
                try:
                    data = stream.read(self.read_timeout_ms)
                except DeviceStallError:
                    # A stalled endpoint is recoverable: clear it and go on (counted).
                    self._stalls += 1
                    stream.clear_halt()
                    continue
                if data:
                    self._hand_over(data)
                elif self._end_of_stream is not None and self._end_of_stream():
                    break
                else:
                    with raw.cv:  # a read that brought nothing: decode what waits now
                        raw.flush = True
                        raw.cv.notify_all()
            else:
                # Stopped: the transfers that completed before the camera stopped still
                # hold its last data; take them rather than cancel them.
                self._drain_stopped(stream)
        except CameraError as exc:
            raw.error = exc
        except Exception as exc:  # a failure must not pass for the end of the stream
            raw.error = DeviceStateError(
                f"the reader thread failed ({type(exc).__name__}: {exc}); the data "
                "received before it is kept")
        finally:
            if stream is not None:
                with contextlib.suppress(CameraError):
                    stream.close()
            with raw.cv:
                raw.done = True
                raw.cv.notify_all()

    def _drain_stopped(self, stream: BulkStream) -> None:
        """Take the transfers that completed before the camera stopped (stop() asked).

        A transfer that fails now (a stall, an unplugged cable) ends the draining
        quietly: the recording was stopped on purpose, and what came before is kept.
        """
        for _ in range(self.transfers if self.transfers > 1 else 0):
            try:
                data = stream.read(STOP_DRAIN_MS)
            except CameraError:
                return
            if not data:
                return
            self._hand_over(data)

    def _hand_over(self, data: bytes) -> None:
        """Queue one transfer for the decoder (waiting while the hand-over is full)."""
        raw = self._raw
        item = (self._monotonic(), self._host_clock_us(), data)
        with raw.cv:
            while len(raw.items) >= raw.capacity and not self._stop.is_set():
                raw.cv.wait(0.1)
            raw.items.append(item)
            raw.cv.notify_all()

    def _decode_loop(self) -> None:
        """Decode what the reader received, in batches, into the bounded queue.

        One numpy pass over many small transfers is cheaper, so transfers are gathered
        up to DECODE_PIECE_BYTES; a batch waits at most DECODE_WAIT_S.
        """
        raw = self._raw
        pending: list[tuple[float, int, bytes]] = []
        size = 0
        since = 0.0  # when the oldest pending transfer was taken (for the batch wait)
        try:
            while True:
                with raw.cv:
                    while not raw.items and not raw.done and not raw.flush:
                        wait = 0.1 if not pending else DECODE_WAIT_S - (time.monotonic() - since)
                        if wait <= 0:
                            break
                        raw.cv.wait(wait)
                    got, raw.items = raw.items, []
                    flush, raw.flush = raw.flush, False
                    done = raw.done
                    raw.cv.notify_all()
                if got and not pending:
                    since = time.monotonic()
                for item in got:
                    pending.append(item)
                    size += len(item[2])
                if pending and (done or flush or size >= DECODE_PIECE_BYTES
                                or time.monotonic() - since >= DECODE_WAIT_S):
                    self._enqueue(pending, size)
                    pending, size = [], 0
                if done:
                    break
        except Exception as exc:  # a decoder failure must not pass for the end either
            raw.error = raw.error or DeviceStateError(
                f"the decoder thread failed ({type(exc).__name__}: {exc}); the data "
                "decoded before it is kept")
        finally:
            with self._queue.cv:
                self._queue.error = raw.error
                self._queue.done = True
                self._queue.cv.notify_all()

    def _enqueue(self, pending: list[tuple[float, int, bytes]], size: int) -> None:
        """Decode ``pending`` transfers and queue them, in batches of DECODE_BATCH_BYTES."""
        lo = 0
        while lo < len(pending):
            hi, batch_size = lo, 0
            while hi < len(pending) and (hi == lo or batch_size + len(pending[hi][2])
                                         <= DECODE_BATCH_BYTES):
                batch_size += len(pending[hi][2])
                hi += 1
            self._enqueue_batch(pending[lo:hi], batch_size)
            lo = hi

    def _enqueue_batch(self, pending: list[tuple[float, int, bytes]], size: int) -> None:
        dec = self._decoder
        assert dec is not None
        # Transfers are joined into pieces of about DECODE_PIECE_BYTES, never all at once
        # (the decoder's output does not depend on where the stream is cut).
        parts: list[Decoded] = []
        group: list[bytes] = []
        group_size = 0
        for _, _, data in pending:
            group.append(data)
            group_size += len(data)
            if group_size >= DECODE_PIECE_BYTES:
                parts.extend(self._decode_piece(group))
                group, group_size = [], 0
        if group:
            parts.extend(self._decode_piece(group))
        item = _Item(pending[0][0], pending[-1][1], len(pending), size, _merge(parts),
                     dec.stats, not dec.waiting_for_reset)
        q = self._queue
        with q.cv:
            if q.depth + item.transfers > q.capacity and q.depth:
                if not self.block_when_full:
                    q.dropped_transfers += item.transfers
                    q.dropped_bytes += item.bytes
                    q.dropped_events += int(item.decoded.events.size)
                    return
                while q.depth + item.transfers > q.capacity and q.depth and (
                        not self._stop.is_set()):
                    q.cv.wait(0.5)
            q.items.append(item)
            q.depth += item.transfers
            q.max_depth = max(q.max_depth, q.depth)
            q.cv.notify_all()

    def _decode_piece(self, group: list[bytes]) -> list[Decoded]:
        """Decode consecutive transfers (one that is larger than a piece, piece by piece)."""
        dec = self._decoder
        assert dec is not None
        raw = b"".join(group) if len(group) > 1 else group[0]
        if len(raw) <= 2 * DECODE_PIECE_BYTES:
            return [dec.decode(raw)]
        return [dec.decode(raw[lo: lo + DECODE_PIECE_BYTES])
                for lo in range(0, len(raw), DECODE_PIECE_BYTES)]

    # -- reading ---------------------------------------------------------------------------

    def read(self, timeout_s: float | None = 1.0, *, max_transfers: int = 64
             ) -> DeviceBatch | None:
        """Return what has arrived (waiting up to ``timeout_s`` for something).

        Returns None when nothing came in time, or when the camera stopped and everything
        was delivered.  Raises the reader's error (e.g. a disconnect) only once all data
        received before it has been returned.
        """
        if self._decoder is None:
            raise DeviceStateError("read() before start(); call start() first")
        q = self._queue
        with q.cv:
            if not q.items and not q.done:
                q.cv.wait_for(lambda: bool(q.items) or q.done, timeout_s)
            if not q.items:
                if q.done and q.error is not None:
                    err, q.error = q.error, None
                    self._running = False
                    raise err
                return None
            taken: list[_Item] = []
            n = 0
            while q.items and n < max_transfers:
                item = q.items.popleft()
                q.depth -= item.transfers
                taken.append(item)
                n += item.transfers
            depth = q.depth
            q.cv.notify_all()
            dropped = (q.dropped_transfers, q.dropped_bytes, q.dropped_events)
        now = self._monotonic()
        lags = [now - item.first_mono for item in taken]
        weights = [item.transfers for item in taken]
        return self._batch(taken, depth, dropped, int(max(lags) * 1e6),
                           float(np.average(lags, weights=weights) * 1e6))

    def _batch(self, taken: list[_Item], depth: int, dropped: tuple[int, int, int],
               max_lag: int, mean_lag: float) -> DeviceBatch:
        assert self.anchor is not None
        anchor = self.anchor.host_time_us
        merged = _merge([item.decoded for item in taken])
        events = merged.events
        if events.size:
            events["t"] += anchor
        frames = tuple(self._frame(f, anchor) for f in merged.frames)
        imu = merged.imu
        imu["t"] += anchor
        special = merged.special
        special["t"] += anchor
        resets = tuple(anchor + r for r in merged.resets)
        self._resets.extend(resets)
        end = anchor + merged.end_time_us
        last = taken[-1]
        if last.synced:
            self._note_offset(last.last_unix, last.last_unix - end)
        return DeviceBatch(events, frames, imu, special, end,
                           sum(i.transfers for i in taken), sum(i.bytes for i in taken),
                           *dropped, self._stalls, depth, self._queue.capacity, max_lag,
                           mean_lag, last.stats, resets)

    def _note_offset(self, host_us: int, offset_us: int) -> None:
        first = self._offset_first
        if not first or host_us - first[0][0] <= 1_000_000:
            first.append((host_us, offset_us))
        last = self._offset_last
        last.append((host_us, offset_us))
        while host_us - last[0][0] > 1_000_000:
            last.popleft()

    def _frame(self, f: ApsFrame, anchor: int) -> Frame:
        width, height = self.info.layout.aps_size
        img = f.image
        if img.shape != (height, width):
            # A region-of-interest frame is placed where it belongs in a full frame.
            full = np.zeros((height, width), dtype=np.uint16)
            full[f.position_y: f.position_y + img.shape[0],
                 f.position_x: f.position_x + img.shape[1]] = img
            img = full
        # COLOR_FILTER 1 (RGBG) is an RGGB mosaic with red top-left (reference §6.6); the
        # other mosaics are not confirmed for the DAVIS346 and stay marked mono16.
        encoding = "bayer_rggb16" if self.info.color_filter == 1 else "mono16"
        self._frames += 1
        return Frame(anchor + f.exposure_start_us, img, anchor + f.exposure_start_us,
                     anchor + f.exposure_end_us, encoding, self._frames - 1)

    # -- reporting -------------------------------------------------------------------------

    @property
    def queue_max_depth(self) -> int:
        """The deepest the queue has been since start."""
        return self._queue.max_depth

    def clock_report(self) -> dict[str, Any]:
        """Host↔device clock: the anchor, resets seen, and the offset at start and end.

        ``host_minus_device_us`` is the host clock at the arrival of a transfer minus the
        device time of its last timestamp: USB latency plus clock drift.  Its minimum over
        the first and over the last second estimates the drift across the recording.
        """
        out: dict[str, Any] = {}
        if self.anchor is not None:
            out.update(self.anchor.to_dict())
        if self._offset_first and self._offset_last:
            first = min(v for _, v in self._offset_first)
            last = min(v for _, v in self._offset_last)
            out.update(host_minus_device_us_first_s=first, host_minus_device_us_last_s=last,
                       drift_us=last - first)
        out["timestamp_resets_unix_us"] = list(self._resets)
        return out

    def metadata(self) -> dict[str, Any]:
        """Everything about the camera and its set-up, for a recording's metadata."""
        out: dict[str, Any] = {"url": self.url, "device": self.info.to_dict(),
                               "transfer_bytes": self.transfer_bytes,
                               "transfers": self.transfers,
                               "queue_transfers": self._queue.capacity}
        if self.config is not None:
            out["config"] = self.config.to_dict()
        out["clock"] = self.clock_report()
        if self.device_statistics:
            out["device_statistics"] = dict(self.device_statistics)
        return out


def _merge(parts: list[Decoded]) -> Decoded:
    """One :class:`Decoded` from consecutive ones (arrays joined, copies owned)."""
    if len(parts) == 1:
        p = parts[0]
        return Decoded(p.events, p.frames, p.imu.copy(), p.special.copy(), p.words, p.resets,
                       p.end_time_us)
    ev = [p.events for p in parts if p.events.size]
    imu = [p.imu for p in parts if p.imu.size]
    sp = [p.special for p in parts if p.special.size]
    return Decoded(
        join_events(ev) if ev else empty_events(),
        tuple(f for p in parts for f in p.frames),
        np.concatenate(imu) if imu else empty_imu(),
        np.concatenate(sp) if sp else empty_special(),
        sum(p.words for p in parts), tuple(r for p in parts for r in p.resets),
        parts[-1].end_time_us,
    )




__all__ = ["Davis346", "DeviceBatch"]
