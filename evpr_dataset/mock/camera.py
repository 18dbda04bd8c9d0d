"""The mocked DAVIS346: register file, word-stream generator and fault injection.

:class:`MockCamera` behaves like the camera's FX3 + FPGA as the reference describes them
(§8): it answers the 0xBF/0xC2 vendor requests from a register file holding the FPGA's
reset values, streams only while the USB FIFO and the multiplexer run, produces DVS
events, frames, IMU samples and external inputs only while their producers run, and
turns a scene's data into the 16-bit word stream with the project's own encoder, so the
real decoder runs against it.

Time.  The camera has a device clock in µs that advances in steps of ``step_us``
(10 ms) as bulk reads consume data.  With ``speed = 0`` it runs as
fast as the host reads and stands still while no producer runs (deterministic, no wall
clock at all); with ``speed > 0`` a read
only gets data whose device time has come on ``clock`` (``speed`` = device seconds per
clock second), so ``speed = 1`` is real time.  The stream depends only on the scene, the
seed and the register writes, never on how the host cuts its reads.
"""

from __future__ import annotations

import heapq
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, cast

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.encoder import Encoder, FrameToEncode, ImuEncoding
from evpr_dataset.davis.words import StreamLayout
from evpr_dataset.events import empty_events
from evpr_dataset.mock.registry import MockError
from evpr_dataset.mock.stream_loop import LOOP_STEP_US, StreamLoop, render_loop
from evpr_dataset.samples import Frame, Scene

U16 = npt.NDArray[np.uint16]

FIFO_BYTES = 512 * 1024
"""What the camera can hold while the host does not read (the FX3 has 512 KiB of RAM; an
assumption, the firmware's buffer layout is not in the reference).  When a real-time mock
falls further behind, it drops DVS events as the FPGA does (MUX DROP_DVS_ON_TRANSFER_STALL)
and counts them in the MUX statistics registers 83/84."""

FX3_BUFFER_BYTES = 16 * 1024
"""Bytes per 1 ms below which the FX3's buffer does not fill before the early-packet
timer (1 ms) commits a short packet; an assumption, the firmware's buffer size is not in
the reference."""


_YIELD_S = 0.0002
"""How long a producer thread that runs behind lets go of the camera between steps."""


class MockClock(Protocol):
    """Where a real-time mock gets its time, and how it waits (injectable for tests)."""

    def now(self) -> float:
        """Seconds on a monotonic clock."""
        ...

    def wait(self, cond: threading.Condition, seconds: float) -> None:
        """Wait up to ``seconds`` on ``cond`` (whose lock the caller holds)."""
        ...


class WallClock:
    """The real monotonic clock; waits release the camera's lock."""

    def now(self) -> float:
        """``time.monotonic()``."""
        return time.monotonic()

    def wait(self, cond: threading.Condition, seconds: float) -> None:
        """Block on the condition for up to ``seconds``."""
        cond.wait(max(0.0, seconds))


class ManualClock:
    """A clock that only moves when waited on: each wait advances it instantly."""

    def __init__(self, start: float = 0.0) -> None:
        self.t = float(start)

    def now(self) -> float:
        """Return the fake time, seconds."""
        return self.t

    def wait(self, cond: threading.Condition, seconds: float) -> None:
        """Advance the fake time by ``seconds`` without blocking."""
        self.t += max(0.0, seconds)


@dataclass(frozen=True)
class MockIdentity:
    """What the mocked camera reports about itself (reference §8.1/§8.2 defaults).

    Clocks are UNCONFIRMED for a real FX3 DAVIS346; distinct values are used so that a
    host converting µs to cycles with the wrong clock is caught.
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


@dataclass(frozen=True)
class Faults:
    """Faults to inject.  Counts are per bulk read unless a unit says otherwise."""

    access_denied: bool = False
    busy: bool = False
    disconnect_after_reads: int | None = None
    stall_every: int = 0
    timeout_every: int = 0
    short_reads: bool = False
    odd_reads: bool = False
    garbage_per_s: float = 0.0
    wrap_storm_per_s: float = 0.0
    reset_storm_per_s: float = 0.0
    debug_message: bool = True


def _usb_error(kind: str, message: str) -> Exception:
    # Imported here so the model itself stays usable without pyusb installed.
    import errno

    import usb.core

    codes = {"access": (-3, errno.EACCES), "nodev": (-4, errno.ENODEV),
             "busy": (-6, errno.EBUSY), "pipe": (-9, errno.EPIPE),
             "io": (-1, errno.EIO), "timeout": (-7, errno.ETIMEDOUT)}
    code, err = codes[kind]
    cls = usb.core.USBTimeoutError if kind == "timeout" else usb.core.USBError
    exc: Exception = cls(message, code, err)
    return exc


_MSG = {
    "access": "Access denied (insufficient permissions)",
    "nodev": "No such device (it may have been disconnected)",
    "busy": "Resource busy",
    "pipe": "Pipe error",
    "timeout": "Operation timed out",
}


@dataclass
class _Register:
    width: int
    value: int
    read_only: bool = False


def _register_file(ident: MockIdentity) -> dict[tuple[int, int], _Register]:
    """Build the FPGA registers with their power-on values (reference §3, §8.2)."""
    m = k.Module
    adc = ident.adc_clock_mhz * ident.clock_deviation / 1000
    logic = ident.logic_clock_mhz * ident.clock_deviation / 1000
    usbc = ident.usb_clock_mhz * ident.clock_deviation / 1000
    r: dict[tuple[int, int], _Register] = {}

    def rw(module: int, params: list[int] | range, width: int, value: int = 0) -> None:
        for p in params:
            r[(module, p)] = _Register(width, value)

    def ro(module: int, param: int, value: int) -> None:
        r[(module, param)] = _Register(32, value, True)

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


@dataclass
class ControlRecord:
    """One control request the camera received (for tests and debugging)."""

    request_type: int
    request: int
    value: int
    index: int
    data: bytes


@dataclass
class _Stream:
    device_us: int = 0
    ts_base_us: int = 0
    scene_origin_us: int | None = None
    wall0: float | None = None
    wall0_device_us: int = 0
    pending: list[tuple[int, int, U16]] = field(default_factory=list)
    seq: int = 0


class MockCamera:
    """One mocked DAVIS346 (thread-safe: the driver's reader thread and main thread share it).

    Args:
        scene: what the sensor sees (any :class:`~evpr_dataset.samples.Scene`).
        identity: serial, versions, chip, clocks.
        faults: faults to inject.
        seed: seeds the fault injection (the scene has its own seed).
        speed: device seconds per clock second; 0 = as fast as the host reads.
        clock: time source when ``speed > 0`` (default: the wall clock).
        step_us: device-time step (µs) in which data is produced.
        loop_us: render this much of the stream once and replay it (a whole number of
            timestamp wraps; see :mod:`evpr_dataset.mock.stream_loop`); the step is then
            :data:`~evpr_dataset.mock.stream_loop.LOOP_STEP_US`.

    """

    def __init__(self, scene: Scene, *, identity: MockIdentity | None = None,
                 faults: Faults | None = None, seed: int = 0, speed: float = 0.0,
                 clock: MockClock | None = None, step_us: int = 10_000,
                 loop_us: int | None = None) -> None:
        self.scene = scene
        self.identity = identity or MockIdentity()
        self.faults = faults or Faults()
        self.speed = float(speed)
        self.clock: MockClock = clock or WallClock()
        self.step_us = int(step_us)
        self.loop_us = loop_us
        if loop_us is not None:
            if loop_us <= 0 or loop_us % k.TIMESTAMP_WRAP_US:
                raise MockError(f"loop_us = {loop_us} must be a whole number of timestamp "
                                f"wraps ({k.TIMESTAMP_WRAP_US} µs)")
            if getattr(scene, "duration_us", None) is not None:
                raise MockError("a looping mock needs a scene without an end (drop "
                                "duration_s)")
            self.step_us = LOOP_STEP_US
        if len(self.identity.serial) > k.SERIAL_MAX_CHARS:
            raise MockError(f"serial {self.identity.serial!r} is longer than "
                            f"{k.SERIAL_MAX_CHARS} characters")
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._regs = _register_file(self.identity)
        self._rng = np.random.default_rng([seed, 0xFA17])
        self._layout = StreamLayout(aps_orientation=self.identity.aps_orientation,
                                    imu_type=self.identity.imu_type,
                                    imu_orientation=self.identity.imu_orientation)
        self._encoder = Encoder(self._layout)
        self._out = bytearray()
        # Guards _out alone (taken inside _lock, never around it): with the producer
        # thread on, bulk reads take only this one, so that they are not held up for the
        # whole of a step the producer makes under _lock.
        self._out_cond = threading.Condition(threading.RLock())
        self._stream = _Stream()
        self.connected = True
        self.opened = False
        self.claimed = False
        self.halted = False
        self.configuration = 0
        self.bulk_reads = 0
        self.bytes_sent = 0
        self.dvs_dropped = 0
        self._backlog = 0
        self._changes = 0
        self.control_log: list[ControlRecord] = []
        self._debug_sent = False
        self._aps_timing: tuple[int, int] | None = None
        self._pump: threading.Thread | None = None
        self._pump_stop = False
        self._light = False
        self._awaited = 0
        self._loop: StreamLoop | None = None
        self._loop_key: tuple[int, ...] = ()
        self._loop_start: int | None = None

    # -- USB-level state -------------------------------------------------------------------

    def _check(self, *, need_open: bool = True) -> None:
        if not self.connected:
            raise _usb_error("nodev", _MSG["nodev"])
        if need_open and not self.opened:
            raise _usb_error("io", "Input/output error (device not opened)")

    def open(self) -> None:
        """Open the device (libusb_open)."""
        with self._lock:
            self._check(need_open=False)
            if self.faults.access_denied:
                raise _usb_error("access", _MSG["access"])
            self.opened = True
            self._debug_sent = False

    def close(self) -> None:
        """Close the handle (never fails, as libusb_close)."""
        with self._cond:
            self.opened = False
            self.claimed = False
            self._cond.notify_all()
            self._wake_readers()

    def set_configuration(self, value: int) -> None:
        """SET_CONFIGURATION."""
        with self._lock:
            self._check()
            if value not in (0, k.CONFIGURATION):
                raise _usb_error("pipe", _MSG["pipe"])
            self.configuration = value

    def active_configuration(self) -> int:
        """GET_CONFIGURATION (0 until the host sets one)."""
        with self._lock:
            self._check()
            return self.configuration

    def claim(self, interface: int) -> None:
        """Claim an interface (fails if another program holds it)."""
        with self._lock:
            self._check()
            if self.faults.busy:
                raise _usb_error("busy", _MSG["busy"])
            if interface != k.INTERFACE:
                raise _usb_error("pipe", "Entity not found")
            self.claimed = True

    def release(self, interface: int) -> None:
        """Release an interface."""
        with self._lock:
            self.claimed = False

    def clear_halt(self, endpoint: int) -> None:
        """CLEAR_FEATURE(ENDPOINT_HALT)."""
        with self._lock:
            self._check()
            self.halted = False

    def unplug(self) -> None:
        """Pull the cable: every later call fails with ENODEV."""
        with self._cond:
            self.connected = False
            self._cond.notify_all()
            self._wake_readers()

    # -- registers -------------------------------------------------------------------------

    def register(self, module: int, param: int) -> int:
        """Return a register as a host read sees it (unknown addresses read 0)."""
        with self._lock:
            reg = self._regs.get((module, param))
            if reg is None:
                return 0
            if (module, param) == (k.Module.MUX, k.Mux.TIMESTAMP_RESET):
                return 0
            if (module, param) == (k.Module.MUX, k.Mux.STATISTICS_DVS_DROPPED):
                return (self.dvs_dropped >> 32) & 0xFF
            if (module, param) == (k.Module.MUX, k.Mux.STATISTICS_DVS_DROPPED + 1):
                return self.dvs_dropped & 0xFFFFFFFF
            return reg.value

    def _write(self, module: int, param: int, value: int) -> None:
        reg = self._regs.get((module, param))
        if reg is None or reg.read_only:
            return  # the FPGA ignores writes it does not know (reference §2.3)
        old_streaming = self._streaming()
        reg.value = value & ((1 << reg.width) - 1)
        self._changes += 1
        if (module, param) == (k.Module.MUX, k.Mux.TIMESTAMP_RESET) and reg.value:
            self._timestamp_reset()
        if (module, param) == (k.Module.USB, k.UsbParam.RUN) and not reg.value:
            with self._out_cond:
                self._out.clear()  # a stopped USB FIFO discards what it held
        if (module, param) == (k.Module.MUX, k.Mux.RUN) and not reg.value:
            self.dvs_dropped = 0  # statistics clear while the module is stopped
        if not old_streaming and self._streaming():
            s = self._stream
            if s.scene_origin_us is None:
                s.scene_origin_us = s.device_us
            s.wall0 = self.clock.now()
            s.wall0_device_us = s.device_us
        self._cond.notify_all()
        self._wake_readers()

    def _wake_readers(self) -> None:
        with self._out_cond:
            self._out_cond.notify_all()

    def _timestamp_reset(self) -> None:
        self._loop_start = None  # a loop restarts right after the reset
        words = self._encoder.reset().tobytes()
        with self._out_cond:
            self._out += words
        self._stream.ts_base_us = self._stream.device_us

    def control(self, request_type: int, request: int, value: int, index: int,
                data: bytes | int) -> bytes | int:
        """Handle a control transfer: OUT returns bytes written, IN returns the reply."""
        with self._lock:
            self._check()
            payload = bytes(data) if not isinstance(data, int) else b""
            self.control_log.append(ControlRecord(request_type, request, value, index, payload))
            if request_type == 0x80 and request == 0x06:
                return self._descriptor(value, index, int(data) if isinstance(data, int) else 255)
            if request_type == k.REQUEST_TYPE_VENDOR_IN and request == k.VR_FPGA_CONFIG:
                if data != 4:
                    raise _usb_error("pipe", _MSG["pipe"])
                return self.register(value, index).to_bytes(4, "big")
            if request_type == k.REQUEST_TYPE_VENDOR_OUT and request == k.VR_FPGA_CONFIG:
                if len(payload) != 4 or value > 127 or index > 255:
                    raise _usb_error("pipe", _MSG["pipe"])
                self._write(value, index, int.from_bytes(payload, "big"))
                return 4
            if request_type == k.REQUEST_TYPE_VENDOR_OUT and request == k.VR_FPGA_CONFIG_MULTIPLE:
                if (value == 0 or value > k.MAX_MULTIPLE_ENTRIES or len(payload) != 6 * value
                        or index != 0):
                    raise _usb_error("pipe", _MSG["pipe"])
                for i in range(0, len(payload), 6):
                    self._write(payload[i], payload[i + 1],
                                int.from_bytes(payload[i + 2: i + 6], "big"))
                return len(payload)
            raise _usb_error("pipe", _MSG["pipe"])  # the FX3 stalls EP0 on anything else

    def _descriptor(self, value: int, langid: int, length: int) -> bytes:
        kind, index = value >> 8, value & 0xFF
        if kind != 3:
            raise _usb_error("pipe", _MSG["pipe"])
        if index == 0:
            body = (0x0409).to_bytes(2, "little")
        else:
            strings = {1: self.identity.manufacturer, 2: self.identity.product,
                       3: self.identity.serial}
            if index not in strings:
                raise _usb_error("pipe", _MSG["pipe"])
            body = strings[index].encode("utf-16-le")
        return (bytes((2 + len(body), 3)) + body)[:length]

    # -- streaming -------------------------------------------------------------------------

    def _on(self, module: int, param: int) -> bool:
        return bool(self._regs[(module, param)].value)

    def _streaming(self) -> bool:
        return self._on(k.Module.USB, k.UsbParam.RUN) and self._on(k.Module.MUX, k.Mux.RUN)

    def _producing(self) -> bool:
        m = k.Module
        return (self._on(m.DVS, k.Dvs.RUN) or self._on(m.APS, k.Aps.RUN)
                or self._on(m.IMU, k.Imu.RUN_ACCELEROMETER) or self._on(m.IMU, k.Imu.RUN_GYROSCOPE)
                or self._on(m.IMU, k.Imu.RUN_TEMPERATURE)
                or self._on(m.EXTINPUT, k.ExtInput.RUN_DETECTOR))

    def _adc_mhz(self) -> float:
        return self.identity.adc_clock_mhz * self.identity.clock_deviation / 1000

    def device_time_us(self) -> int:
        """Device µs since power-on (only advances while streaming)."""
        return self._stream.device_us

    @property
    def scene_over(self) -> bool:
        """True once a scene of finite length has ended and all its data was sent.

        A real camera never runs out of scene; a mocked one streaming a finite scene (a
        simulated traverse, ``duration_s=``) sends nothing more after its end, and says
        so here so that a recording of it can finish by itself.
        """
        with self._lock:
            return self._scene_done() and not self._out

    def _scene_done(self) -> bool:
        s = self._stream
        duration = getattr(self.scene, "duration_us", None)
        return (duration is not None and s.scene_origin_us is not None and not s.pending
                and s.device_us - s.scene_origin_us >= duration)

    def bulk_read(self, size: int, timeout_ms: int) -> bytes:
        """One bulk IN transfer on 0x82: up to ``size`` bytes, fewer on a short packet."""
        buffer = bytearray(size)
        n = self.bulk_read_into(memoryview(buffer), timeout_ms)
        return bytes(buffer[:n])

    def bulk_read_into(self, buffer: memoryview, timeout_ms: int) -> int:
        """:meth:`bulk_read` into ``buffer`` (bytes); returns how many were written."""
        with self._read_lock():
            n = self._transfer(len(buffer), timeout_ms)
            with self._out_cond:
                with memoryview(self._out) as view:
                    buffer[:n] = view[:n]
                del self._out[:n]
            return n

    def _read_lock(self) -> threading.Condition:
        # With the producer thread on, reads only touch _out (and the fault counters,
        # which only the reading thread changes).
        return self._out_cond if self._pump is not None else self._cond

    def _transfer(self, size: int, timeout_ms: int) -> int:
        """Apply the faults and wait for data; return how many of ``_out``'s bytes go."""
        self._check()
        if not self.claimed:
            raise _usb_error("io", "Input/output error (interface not claimed)")
        f = self.faults
        self.bulk_reads += 1
        if f.disconnect_after_reads is not None and self.bulk_reads > f.disconnect_after_reads:
            self.connected = False
            self._read_lock().notify_all()  # the lock this read holds
            raise _usb_error("nodev", _MSG["nodev"])
        if self.halted:
            raise _usb_error("pipe", _MSG["pipe"])
        if f.stall_every and self.bulk_reads % f.stall_every == 0:
            self.halted = True
            raise _usb_error("pipe", _MSG["pipe"])
        if f.timeout_every and self.bulk_reads % f.timeout_every == 0:
            raise _usb_error("timeout", _MSG["timeout"])
        self._fill(size, timeout_ms)
        n = min(size, len(self._out))
        if f.short_reads and n > 2:
            n = int(self._rng.integers(1, n // 2 + 1)) * 2
        if f.odd_reads and n > 1:
            n = int(self._rng.integers(0, (n - 1) // 2 + 1)) * 2 + 1
        self.bytes_sent += n
        return n

    def _fill(self, size: int, timeout_ms: int) -> None:
        deadline = None if timeout_ms <= 0 else self.clock.now() + timeout_ms / 1000.0
        if self._pump is not None:
            self._await_pump(size, deadline)
            return
        light = False
        changes = self._changes
        woken = False
        while len(self._out) < size:
            if light and self._out:
                # Traffic too light to fill the FX3's DMA buffer before its early-packet
                # timer fires: a short packet ends the transfer.
                return
            if not self.connected or not self.opened:
                raise _usb_error("nodev", _MSG["nodev"])
            now = self.clock.now()
            remaining = None if deadline is None else deadline - now
            if not self._streaming() or (self.speed == 0 and not self._producing()):
                # Idle; a camera running on virtual time also waits while nothing
                # produces data, so the stream does not depend on how fast the host
                # configures it.
                if self._out:
                    return
                if (remaining is not None and remaining <= 0) or woken:
                    # Time is up, or the host changed a register while the camera stayed
                    # idle (it is stopping): the transfer ends without data.
                    raise _usb_error("timeout", _MSG["timeout"])
                self.clock.wait(self._cond, 0.1 if remaining is None else remaining)
                woken = self._changes != changes
                continue
            if self._scene_done():
                # The scene is over: what is buffered goes out, then nothing more comes.
                if self._out:
                    return
                raise _usb_error("timeout", _MSG["timeout"])
            s = self._stream
            late = False
            if self.speed > 0 and s.wall0 is not None:
                allowed = s.wall0_device_us + (now - s.wall0) * self.speed * 1e6
                need = s.device_us + self.step_us - allowed
                late = need < -self.step_us
                if need > 0:
                    if self._out:
                        return
                    wait_s = need / (self.speed * 1e6)
                    if remaining is not None:
                        if remaining <= 0:
                            if self._out:
                                return
                            raise _usb_error("timeout", _MSG["timeout"])
                        wait_s = min(wait_s, remaining)
                    self.clock.wait(self._cond, wait_s)
                    continue
            # Data of a step that is already past waited in the camera; beyond what it
            # can hold, the FPGA drops DVS events.
            produced = self._step(drop_dvs=late and self._backlog > FIFO_BYTES)
            self._backlog = self._backlog + produced if late else 0
            light = produced < FX3_BUFFER_BYTES * self.step_us / 1000

    # -- the chip on a thread of its own -------------------------------------------------

    @property
    def pumped(self) -> bool:
        """Whether a producer thread makes the data (:meth:`start_pump`)."""
        return self._pump is not None

    def start_pump(self) -> None:
        """Produce the stream on the clock in a thread of its own, read or not.

        By default a real-time camera makes each step's data when a bulk read asks for
        it.  With the pump, a thread makes it as the device clock reaches each step, as a
        real camera's chip does whatever the host does; reads only take what is there.
        The camera then holds up to :data:`FIFO_BYTES`; while more than that waits, new
        DVS events are dropped (and counted) as the FPGA drops them.  Only for
        ``speed > 0``: a camera on virtual time has no clock to run on.
        """
        if self.speed <= 0:
            raise MockError("the producer thread needs a real-time camera (speed > 0)")
        with self._cond:
            if self._pump is not None:
                return
            self._pump_stop = False
            self._pump = threading.Thread(target=self._pump_loop, name="mock-davis346-chip",
                                          daemon=True)
            self._pump.start()

    def stop_pump(self) -> None:
        """Stop the producer thread (reads then make the data again)."""
        with self._cond:
            pump, self._pump_stop = self._pump, True
            self._cond.notify_all()
        if pump is not None:
            pump.join()
        with self._cond:
            self._pump = None

    def _pump_loop(self) -> None:
        with self._cond:
            while not self._pump_stop:
                s = self._stream
                if (not self.connected or not self.opened or not self._streaming()
                        or s.wall0 is None or self._scene_done()):
                    self.clock.wait(self._cond, 0.1)
                    continue
                now = self.clock.now()
                allowed = s.wall0_device_us + (now - s.wall0) * self.speed * 1e6
                need = s.device_us + self.step_us - allowed
                if need > 0:
                    self.clock.wait(self._cond, need / (self.speed * 1e6))
                    continue
                if self._loop_wanted():
                    self._render_outside_lock()
                    continue
                # A bulk read that waits is a transfer the camera streams into as data
                # comes: its room is not the FIFO's to fill.
                with self._out_cond:
                    held = len(self._out) - self._awaited
                produced = self._step(drop_dvs=held > FIFO_BYTES)
                with self._out_cond:
                    self._light = produced < FX3_BUFFER_BYTES * self.step_us / 1000
                    self._out_cond.notify_all()
                if need < -self.step_us:
                    # Behind the clock, the loop makes steps back to back: let the host's
                    # control requests in between (a lock has no queue).
                    self._cond.release()
                    try:
                        time.sleep(_YIELD_S)
                    finally:
                        self._cond.acquire()

    def _render_outside_lock(self) -> None:
        """Render the loop without holding the camera (the host's requests go on)."""
        assert self.loop_us is not None
        key = self._content_key()
        self._cond.release()
        try:
            loop = render_loop(self, self.loop_us)
        finally:
            self._cond.acquire()
        if key == self._content_key():
            self._install_loop(loop, key)

    def _await_pump(self, size: int, deadline: float | None) -> None:
        """Wait until the producer thread has ``size`` bytes, a short packet or nothing."""
        self._awaited = size
        try:
            self._await_data(size, deadline)
        finally:
            self._awaited = 0

    def _await_data(self, size: int, deadline: float | None) -> None:
        changes = self._changes
        while len(self._out) < size:
            if not self.connected or not self.opened:
                raise _usb_error("nodev", _MSG["nodev"])
            streaming = self._streaming()
            if self._out and (self._light or not streaming or self._scene_done()):
                return  # a short packet ends the transfer
            if not self._out and (self._scene_done()
                                  or (not streaming and self._changes != changes)):
                # Over, or the host changed a register while nothing streamed (it is
                # stopping): the transfer ends without data.
                raise _usb_error("timeout", _MSG["timeout"])
            remaining = None if deadline is None else deadline - self.clock.now()
            if remaining is not None and remaining <= 0:
                if self._out:
                    return
                raise _usb_error("timeout", _MSG["timeout"])
            self.clock.wait(self._out_cond, 0.1 if remaining is None else remaining)

    # -- a rendered loop ---------------------------------------------------------------

    def _content_key(self) -> tuple[int, ...]:
        """Return the registers a rendered loop depends on."""
        m = k.Module
        content = (m.MUX, m.DVS, m.APS, m.IMU, m.EXTINPUT)
        return tuple(reg.value for (module, _), reg in self._regs.items() if module in content)

    def _loop_wanted(self) -> bool:
        return (self.loop_us is not None and self._streaming() and self._producing()
                and (self._loop is None or self._loop_key != self._content_key()))

    def _install_loop(self, loop: StreamLoop, key: tuple[int, ...]) -> None:
        self._loop, self._loop_key, self._loop_start = loop, key, None

    def _loop_step(self, *, drop_dvs: bool) -> int:
        """One step of a looping camera: the loop's words, or timestamps until it starts."""
        s = self._stream
        step = self.step_us
        t0, t1 = s.device_us, s.device_us + step
        faults = self.faults
        if faults.reset_storm_per_s and self._rng.random() < faults.reset_storm_per_s * step / 1e6:
            self._timestamp_reset()
        if self._loop is not None and self._loop_key != self._content_key():
            self._loop = None  # the configuration changed: render again
        if self._pump is None and self._loop_wanted():
            assert self.loop_us is not None
            self._install_loop(render_loop(self, self.loop_us), self._content_key())
        rel0 = t0 - s.ts_base_us
        loop = self._loop
        if loop is not None and (self._loop_start is None or rel0 < self._loop_start):
            # Start on a wrap, on a step that is on time by a real-time clock: rendering
            # took time, and the steps a clock that ran on meanwhile missed carry only
            # timestamps (made back to back, events would flood the buffer).
            start, late = rel0, False
            if self.speed > 0 and s.wall0 is not None:
                allowed = s.wall0_device_us + (self.clock.now() - s.wall0) * self.speed * 1e6
                ahead = int(allowed) - s.ts_base_us
                late = ahead > rel0 + 3 * step
                start = max(start, ahead + step)
            if self._loop_start is None or late:
                wrap = k.TIMESTAMP_WRAP_US
                self._loop_start = -(-start // wrap) * wrap
        if loop is not None and self._loop_start is not None and rel0 >= self._loop_start:
            drop = (drop_dvs and self._on(k.Module.MUX, k.Mux.DROP_DVS_ON_TRANSFER_STALL))
            data, events = loop.step((rel0 - self._loop_start) // step, drop_dvs=drop)
            if drop:
                self.dvs_dropped += events
            if faults.garbage_per_s or faults.wrap_storm_per_s:
                data = self._inject(np.frombuffer(data, dtype=np.uint16), step).tobytes()
            self._encoder.resume_at(t1 - s.ts_base_us)
        else:
            data = self._encoder.encode(empty_events(), until_us=t1 - s.ts_base_us).tobytes()
        with self._out_cond:
            self._out += data
        s.device_us = t1
        return len(data)

    def _step(self, *, drop_dvs: bool = False) -> int:
        """Make one step's data; return how many bytes it added to the stream."""
        if self.loop_us is not None:
            return self._loop_step(drop_dvs=drop_dvs)
        s = self._stream
        step = self.step_us
        t0 = s.device_us
        t1 = t0 + step
        origin = s.scene_origin_us if s.scene_origin_us is not None else t0
        self._sync_aps_timing()
        chunk = self.scene.chunk(t0 - origin, t1 - origin)
        chip = self._on(k.Module.MUX, k.Mux.RUN_CHIP)
        faults = self.faults
        if faults.reset_storm_per_s and self._rng.random() < faults.reset_storm_per_s * step / 1e6:
            self._timestamp_reset()
        shift = origin - s.ts_base_us
        events = empty_events()
        if chip and self._on(k.Module.DVS, k.Dvs.RUN) and chunk.events.size:
            if drop_dvs and self._on(k.Module.MUX, k.Mux.DROP_DVS_ON_TRANSFER_STALL):
                self.dvs_dropped += int(chunk.events.size)
            else:
                events = chunk.events
        if chip and self._on(k.Module.APS, k.Aps.RUN):
            for frame in chunk.frames:
                self._queue_frame(frame, origin)
        imu = k.Module.IMU
        if (self._on(imu, k.Imu.RUN_ACCELEROMETER) or self._on(imu, k.Imu.RUN_GYROSCOPE)
                or self._on(imu, k.Imu.RUN_TEMPERATURE)):
            enc = ImuEncoding(
                accel=self._on(k.Module.IMU, k.Imu.RUN_ACCELEROMETER),
                gyro=self._on(k.Module.IMU, k.Imu.RUN_GYROSCOPE),
                temperature=self._on(k.Module.IMU, k.Imu.RUN_TEMPERATURE),
                accel_full_scale=self._regs[(k.Module.IMU, k.Imu.ACCEL_FULL_SCALE)].value,
                gyro_full_scale=self._regs[(k.Module.IMU, k.Imu.GYRO_FULL_SCALE)].value,
            )
            for t, words in self._encoder.imu_groups(chunk.imu, enc):
                self._push(t + origin, words)
        if self._on(k.Module.EXTINPUT, k.ExtInput.RUN_DETECTOR) and chunk.special.size:
            for t, words in self._encoder.special_groups(chunk.special):
                self._push(t + origin, words)
        due: list[tuple[int, U16]] = []
        while s.pending and s.pending[0][0] < t1:
            t_abs, _, words = heapq.heappop(s.pending)
            due.append((max(t_abs, t0) - s.ts_base_us, words))
        duration = getattr(self.scene, "duration_us", None)
        if (duration is not None and t0 < origin + duration <= t1
                and origin + duration - s.ts_base_us >= self._encoder.time_us):
            # The scene is over: a last timestamp word carries the stream's time to its end
            # (after the last event), so a host knows how long the scene was.
            due.append((origin + duration - s.ts_base_us, np.empty(0, dtype=np.uint16)))
        words = self._encoder.encode(events, groups=due, until_us=t1 - s.ts_base_us,
                                     time_offset_us=shift)
        words = self._inject(words, step)
        data = words.tobytes()
        with self._out_cond:
            self._out += data
        s.device_us = t1
        return len(data)

    def _push(self, t_abs: int, words: U16) -> None:
        s = self._stream
        s.seq += 1
        heapq.heappush(s.pending, (int(t_abs), s.seq, words))

    def _queue_frame(self, frame: Frame, origin: int) -> None:
        reg = self._regs
        width, height = self._layout.aps_size
        x0 = min(reg[(k.Module.APS, k.Aps.START_COLUMN_0)].value, width - 1)
        y0 = min(reg[(k.Module.APS, k.Aps.START_ROW_0)].value, height - 1)
        x1 = min(reg[(k.Module.APS, k.Aps.END_COLUMN_0)].value, width - 1)
        y1 = min(reg[(k.Module.APS, k.Aps.END_ROW_0)].value, height - 1)
        if x1 < x0 or y1 < y0:
            x0, y0, x1, y1 = 0, 0, width - 1, height - 1
        img = np.asarray(frame.image)
        if img.shape != (height, width):
            raise MockError(f"scene frame has shape {img.shape}; the mock's APS is "
                            f"{height}x{width} (height x width)")
        roi = np.ascontiguousarray(img[y0: y1 + 1, x0: x1 + 1]).astype(np.uint16)
        es = frame.exposure_start_us + origin
        ee = max(es, frame.exposure_end_us + origin)
        readout_us = 1 + roi.size // 100  # ~10 ns a pixel; the exact value does not matter
        shutter = self._on(k.Module.APS, k.Aps.GLOBAL_SHUTTER)
        enc = FrameToEncode(roi, es, es, ee, ee + readout_us,
                            exposure_cycles=reg[(k.Module.APS, k.Aps.EXPOSURE)].value,
                            position_x=x0, position_y=y0, global_shutter=shutter)
        rel = FrameToEncode(roi, 0, 0, ee - es, ee - es + readout_us,
                            enc.exposure_cycles, x0, y0, shutter)
        for t, words in self._encoder.frame_groups(rel):
            self._push(t + es, words)

    def _sync_aps_timing(self) -> None:
        timing = (self._regs[(k.Module.APS, k.Aps.EXPOSURE)].value,
                  self._regs[(k.Module.APS, k.Aps.FRAME_INTERVAL)].value)
        if timing != self._aps_timing:
            self._aps_timing = timing
            hook = cast("Callable[[int, int], None] | None",
                        getattr(self.scene, "set_aps_timing", None))
            if hook is not None:
                adc = self._adc_mhz()
                hook(round(timing[0] / adc), round(timing[1] / adc))

    def _inject(self, words: U16, step: int) -> U16:
        f = self.faults
        if not (f.garbage_per_s or f.wrap_storm_per_s):
            return words
        extra: list[tuple[int, int]] = []
        for rate, garbage in ((f.garbage_per_s, True), (f.wrap_storm_per_s, False)):
            if rate:
                for _ in range(int(self._rng.poisson(rate * step / 1e6))):
                    word = int(self._rng.integers(0, 1 << 16)) if garbage else 0x7001
                    extra.append((int(self._rng.integers(0, words.size + 1)), word))
        if not extra:
            return words
        extra.sort()
        pos = np.array([p for p, _ in extra], dtype=np.intp)
        vals = np.array([v for _, v in extra], dtype=np.uint16)
        return np.insert(words, pos, vals)

    def debug_read(self, size: int, timeout_ms: int) -> bytes:
        """Interrupt IN on 0x81: "System started." once after open, then nothing."""
        with self._cond:
            self._check()
            if self.faults.debug_message and not self._debug_sent:
                self._debug_sent = True
                text = b"System started."
                return (bytes((0, 0)) + (0).to_bytes(4, "little") + text)[:size]
            deadline = self.clock.now() + (timeout_ms / 1000.0 if timeout_ms > 0 else 0.1)
            while self.connected and self.opened and self.clock.now() < deadline:
                self.clock.wait(self._cond, deadline - self.clock.now())
            self._check()
            raise _usb_error("timeout", _MSG["timeout"])
