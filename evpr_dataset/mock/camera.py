"""The mocked DAVIS346 as USB sees it: device state, EP0, the bulk and debug endpoints.

:class:`MockCamera` behaves like the camera's FX3 + FPGA as the reference describes them
(§8).  It is the FX3's side, built from parts that each hold one concern, as pyftdi's
virtual FTDI is built under its virtual USB device:

* :class:`~evpr_dataset.mock.registers.RegisterFile`: the FPGA registers behind the
  0xBF/0xC2 vendor requests, with the real reset values;
* :class:`~evpr_dataset.mock.clock.DeviceClock`: device µs, and how a real-time camera
  paces on the host's :class:`~evpr_dataset.mock.clock.MockClock`;
* :class:`~evpr_dataset.mock.source.StreamSource` (or a rendered loop,
  :class:`~evpr_dataset.mock.stream_loop.LoopSource`): the DVS, APS, IMU and
  external-input producers, encoding the scene with the project's own encoder so the
  real decoder runs;
* :class:`~evpr_dataset.mock.fifo.Fifo`: what was made and not yet read;
* :class:`~evpr_dataset.mock.faults.FaultTable`: when the injected faults strike;
* :class:`~evpr_dataset.mock.pump.Pump`: the producer thread of a real-time camera.

What is left here is the device as the host drives it: open, claim, configuration,
halts and the cable; control requests and string descriptors; bulk reads, which make the
data they wait for unless the pump makes it; and what a register write sets off.

Time.  The device clock advances in steps of ``step_us`` (10 ms) as data is made.  With
``speed = 0`` it runs as fast as the host reads and stands still while no producer runs
(deterministic, no wall clock at all); with ``speed > 0`` a read only gets data whose
device time has come on ``clock`` (``speed`` = device seconds per clock second), so
``speed = 1`` is real time.  The stream depends only on the scene, the seed and the
register writes, never on how the host cuts its reads.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from evpr_dataset.davis import constants as k
from evpr_dataset.mock.clock import DeviceClock, MockClock, WallClock
from evpr_dataset.mock.faults import Faults, FaultTable, usb_error
from evpr_dataset.mock.fifo import FIFO_BYTES, Fifo, is_light
from evpr_dataset.mock.pump import Pump
from evpr_dataset.mock.registers import MockIdentity, RegisterFile
from evpr_dataset.mock.registry import MockError
from evpr_dataset.mock.source import StreamSource
from evpr_dataset.mock.stream_loop import LoopSource, StreamLoop
from evpr_dataset.mock.sync import SyncCable
from evpr_dataset.mock.transfers import OnDemandStream, TransferQueue
from evpr_dataset.samples import Scene

_IDLE_WAIT_S = 0.1
"""How long a read without a timeout waits at a time for something to change."""

_DEBUG_MESSAGE = b"System started."

_FILTER_STATISTICS = {87: "pixel", 88: "pixel", 89: "background_activity",
                      90: "background_activity", 91: "refractory", 92: "refractory"}
"""DVS statistics registers (upper, lower 32 bits) of the events each filter dropped."""
"""What the FX3 says on its debug endpoint after power-on."""


@dataclass
class ControlRecord:
    """One control request the camera received (for tests and debugging)."""

    request_type: int
    request: int
    value: int
    index: int
    data: bytes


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

    Attributes:
        registers: the FPGA's register file.
        device_clock: the device's µs counter and its anchor on ``clock``.
        source: the producers that turn the scene into words.
        connected, opened, claimed, halted, configuration: the USB device's state.
        bulk_reads, bytes_sent: bulk IN transfers so far, and the bytes they carried.
        control_log: every control request received.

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
        self.loop_us = loop_us
        self.registers = RegisterFile(self.identity)
        self.device_clock = DeviceClock(self.speed, self.clock)
        self._faults = FaultTable(self.faults, seed)
        self._fifo = Fifo()
        parts = (scene, self.identity, self.registers, self.device_clock, self._faults,
                 self._fifo)
        self.source: StreamSource = (StreamSource(*parts, int(step_us)) if loop_us is None
                                     else LoopSource(*parts, loop_us))
        if len(self.identity.serial) > k.SERIAL_MAX_CHARS:
            raise MockError(f"serial {self.identity.serial!r} is longer than "
                            f"{k.SERIAL_MAX_CHARS} characters")
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._pump = Pump(self._cond, self.source, self._live)
        self.connected = True
        self.opened = False
        self.claimed = False
        self.halted = False
        self.configuration = 0
        self.bulk_reads = 0
        self.bytes_sent = 0
        self.control_log: list[ControlRecord] = []
        self._backlog = 0
        self._debug_sent = False
        self.cable: SyncCable | None = None
        """The sync cable this camera is plugged into (:mod:`evpr_dataset.mock.sync`)."""

    @property
    def step_us(self) -> int:
        """Device time per step of data, µs."""
        return self.source.step_us

    @property
    def dvs_dropped(self) -> int:
        """DVS events dropped because the host read too late (MUX registers 83/84)."""
        return self.source.dvs_dropped

    @property
    def loop(self) -> StreamLoop | None:
        """The rendered loop a looping camera replays (None before it is rendered)."""
        return self.source.loop if isinstance(self.source, LoopSource) else None

    # -- USB-level state -------------------------------------------------------------------

    def _live(self) -> bool:
        return self.connected and self.opened

    def _check(self, *, need_open: bool = True) -> None:
        if not self.connected:
            raise usb_error("nodev")
        if need_open and not self.opened:
            raise usb_error("io", "Input/output error (device not opened)")

    def open(self) -> None:
        """Open the device (libusb_open)."""
        with self._lock:
            self._check(need_open=False)
            if self.faults.access_denied:
                raise usb_error("access")
            self.opened = True
            self._debug_sent = False

    def close(self) -> None:
        """Close the handle (never fails, as libusb_close)."""
        with self._cond:
            self.opened = False
            self.claimed = False
            self._cond.notify_all()
            self._fifo.wake()

    def set_configuration(self, value: int) -> None:
        """SET_CONFIGURATION."""
        with self._lock:
            self._check()
            if value not in (0, k.CONFIGURATION):
                raise usb_error("pipe")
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
                raise usb_error("busy")
            if interface != k.INTERFACE:
                raise usb_error("pipe", "Entity not found")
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
            self._fifo.wake()

    # -- control requests ------------------------------------------------------------------

    def register(self, module: int, param: int) -> int:
        """Return a register as a host read sees it (unknown addresses read 0)."""
        with self._lock:
            if (module, param) == (k.Module.MUX, k.Mux.STATISTICS_DVS_DROPPED):
                return (self.dvs_dropped >> 32) & 0xFF
            if (module, param) == (k.Module.MUX, k.Mux.STATISTICS_DVS_DROPPED + 1):
                return self.dvs_dropped & 0xFFFFFFFF
            if module == k.Module.DVS and param in _FILTER_STATISTICS:
                count = self.source.dvs_filters.filtered[_FILTER_STATISTICS[param]]
                return (count >> 32) & 0xFF if param % 2 else count & 0xFFFFFFFF
            return self.registers.read(module, param)

    def _write(self, module: int, param: int, value: int) -> None:
        """Store a host write and do what the FPGA does on it."""
        regs = self.registers
        was_streaming = regs.streaming()
        stored = regs.write(module, param, value)
        if stored is None:
            return  # the FPGA ignores writes it does not know (reference §2.3)
        if (module, param) == (k.Module.MUX, k.Mux.TIMESTAMP_RESET) and stored:
            self.source.timestamp_reset()
            if self.cable is not None:
                self.cable.reset(self)  # a master's reset pulse resets its slaves
        if (module, param) == (k.Module.USB, k.UsbParam.RUN) and not stored:
            self._fifo.clear()  # a stopped USB FIFO discards what it held
        if (module, param) == (k.Module.MUX, k.Mux.RUN) and not stored:
            self.source.dvs_dropped = 0  # statistics clear while the module is stopped
        if not was_streaming and regs.streaming():
            self.device_clock.start_streaming()
        self._cond.notify_all()
        self._fifo.wake()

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
                    raise usb_error("pipe")
                return self.register(value, index).to_bytes(4, "big")
            if request_type == k.REQUEST_TYPE_VENDOR_OUT and request == k.VR_FPGA_CONFIG:
                if len(payload) != 4 or value > 127 or index > 255:
                    raise usb_error("pipe")
                self._write(value, index, int.from_bytes(payload, "big"))
                return 4
            if request_type == k.REQUEST_TYPE_VENDOR_OUT and request == k.VR_FPGA_CONFIG_MULTIPLE:
                if (value == 0 or value > k.MAX_MULTIPLE_ENTRIES or len(payload) != 6 * value
                        or index != 0):
                    raise usb_error("pipe")
                for i in range(0, len(payload), 6):
                    self._write(payload[i], payload[i + 1],
                                int.from_bytes(payload[i + 2: i + 6], "big"))
                return len(payload)
            raise usb_error("pipe")  # the FX3 stalls EP0 on anything else

    def _descriptor(self, value: int, langid: int, length: int) -> bytes:
        kind, index = value >> 8, value & 0xFF
        if kind != 3:
            raise usb_error("pipe")
        if index == 0:
            body = (0x0409).to_bytes(2, "little")
        else:
            strings = {1: self.identity.manufacturer, 2: self.identity.product,
                       3: self.identity.serial}
            if index not in strings:
                raise usb_error("pipe")
            body = strings[index].encode("utf-16-le")
        return (bytes((2 + len(body), 3)) + body)[:length]

    # -- streaming -------------------------------------------------------------------------

    def device_time_us(self) -> int:
        """Device µs since power-on (only advances while streaming)."""
        return self.device_clock.device_us

    @property
    def scene_over(self) -> bool:
        """True once a scene of finite length has ended and all its data was sent.

        A real camera never runs out of scene; a mocked one streaming a finite scene (a
        simulated traverse, ``duration_s=``) sends nothing more after its end, and says
        so here so that a recording of it can finish by itself.
        """
        with self._lock:
            return (self.source.scene_done() and not len(self._fifo)
                    and not self._fifo.undelivered)

    def bulk_read(self, size: int, timeout_ms: int) -> bytes:
        """One bulk IN transfer on 0x82: up to ``size`` bytes, fewer on a short packet."""
        buffer = bytearray(size)
        n = self.bulk_read_into(memoryview(buffer), timeout_ms)
        return bytes(buffer[:n])

    def open_stream(self, size: int, count: int) -> TransferQueue | OnDemandStream:
        """Queue ``count`` bulk transfers of ``size`` bytes on 0x82 (libusb's async reads).

        A real-time camera fills them one after the other as data comes
        (:class:`~evpr_dataset.mock.transfers.TransferQueue`); one on virtual time reads
        when the host reaps, since it makes data only when asked.
        """
        with self._lock:
            self._check()
        if self.speed <= 0:
            return OnDemandStream(self, size)
        return TransferQueue(self, size, count)

    @property
    def filled_transfers(self) -> int:
        """Queued transfers filled that the host has not taken yet."""
        with self._fifo.cond:
            return self._fifo.undelivered

    def queue_state(self, room: int, undelivered: int) -> None:
        """Say how much room the host's queued transfers have, and how many hold data.

        ``undelivered``: transfers filled that the host has not taken yet (see :class:`Fifo`).
        """
        with self._fifo.cond:
            self._fifo.queued = room
            self._fifo.undelivered = undelivered

    def bulk_read_into(self, buffer: memoryview, timeout_ms: int) -> int:
        """:meth:`bulk_read` into ``buffer`` (bytes); returns how many were written."""
        with self._read_lock():
            n = self._transfer(len(buffer), timeout_ms)
            self._fifo.take_into(buffer, n)
            return n

    def _read_lock(self) -> threading.Condition:
        # With the producer thread on, reads only touch the FIFO (and the fault counters,
        # which only the reading thread changes).
        return self._fifo.cond if self._pump.running else self._cond

    def _transfer(self, size: int, timeout_ms: int) -> int:
        """Apply the faults and wait for data; return how many of the FIFO's bytes go."""
        self._check()
        if not self.claimed:
            raise usb_error("io", "Input/output error (interface not claimed)")
        self.bulk_reads += 1
        fault = self._faults.on_read(self.bulk_reads)
        if fault == "nodev":
            self.connected = False
            self._read_lock().notify_all()  # the lock this read holds
            raise usb_error("nodev")
        if self.halted:
            raise usb_error("pipe")
        if fault == "stall":
            self.halted = True
            raise usb_error("pipe")
        if fault == "timeout":
            raise usb_error("timeout")
        if self.cable is not None and self.cable.follows(self):
            self._await_master(timeout_ms)
        else:
            self._fill(size, timeout_ms)
        n = self._faults.cut(min(size, len(self._fifo)))
        self.bytes_sent += n
        return n

    def _step(self, *, drop_dvs: bool) -> int:
        """Make one step of data (and the same step on the slaves of a master's cable)."""
        produced = self.source.step(drop_dvs=drop_dvs)
        if self.cable is not None:
            self.cable.step(self, self.device_clock.device_us, drop_dvs=drop_dvs)
        return produced

    def _await_master(self, timeout_ms: int) -> None:
        """Wait for a slave's data: it is made as the master steps (``SyncCable.step``)."""
        deadline = None if timeout_ms <= 0 else self.clock.now() + timeout_ms / 1000.0
        while not len(self._fifo):
            if not self._live():
                raise usb_error("nodev")
            remaining = None if deadline is None else deadline - self.clock.now()
            if remaining is not None and remaining <= 0:
                raise usb_error("timeout")
            self.clock.wait(self._cond, _IDLE_WAIT_S if remaining is None else remaining)
            if self.cable is None or not self.cable.follows(self):
                self._fill(1, timeout_ms)  # the cable was pulled: on its own clock now
                return

    def _fill(self, size: int, timeout_ms: int) -> None:
        deadline = None if timeout_ms <= 0 else self.clock.now() + timeout_ms / 1000.0
        if self._pump.running:
            self._pump.await_data(size, deadline)
            return
        fifo, regs, c = self._fifo, self.registers, self.device_clock
        light = False
        changes = regs.changes
        woken = False
        while len(fifo) < size:
            if light and len(fifo):
                # Traffic too light to fill the FX3's DMA buffer before its early-packet
                # timer fires: a short packet ends the transfer.
                return
            if not self._live():
                raise usb_error("nodev")
            now = self.clock.now()
            remaining = None if deadline is None else deadline - now
            if not regs.streaming() or (self.speed == 0 and not regs.producing()):
                # Idle; a camera running on virtual time also waits while nothing
                # produces data, so the stream does not depend on how fast the host
                # configures it.
                if len(fifo):
                    return
                if (remaining is not None and remaining <= 0) or woken:
                    # Time is up, or the host changed a register while the camera stayed
                    # idle (it is stopping): the transfer ends without data.
                    raise usb_error("timeout")
                self.clock.wait(self._cond, _IDLE_WAIT_S if remaining is None else remaining)
                woken = regs.changes != changes
                continue
            if self.source.scene_done():
                # The scene is over: what is buffered goes out, then nothing more comes.
                if len(fifo):
                    return
                raise usb_error("timeout")
            late = False
            if c.paced:
                need = c.device_us + self.step_us - c.allowed_us(now)
                late = need < -self.step_us
                if need > 0:
                    if len(fifo):
                        return
                    wait_s = c.seconds(need)
                    if remaining is not None:
                        if remaining <= 0:
                            raise usb_error("timeout")
                        wait_s = min(wait_s, remaining)
                    self.clock.wait(self._cond, wait_s)
                    continue
            # Data of a step that is already past waited in the camera; beyond what it
            # can hold, the FPGA drops DVS events.
            produced = self._step(drop_dvs=late and self._backlog > FIFO_BYTES)
            self._backlog = self._backlog + produced if late else 0
            light = is_light(produced, self.step_us)

    # -- a slave on a sync cable ----------------------------------------------------------

    def follow_step(self, t1: int, *, drop_dvs: bool, scene_origin_us: int | None = None
                    ) -> None:
        """Make the step to ``t1`` that the master made (a slave counts the master's clock).

        ``scene_origin_us``: the master's scene origin, so both see the scene's same instant.
        """
        with self._cond:
            if self.registers.streaming() and self.device_clock.device_us < t1:
                if scene_origin_us is not None:
                    self.device_clock.scene_origin_us = scene_origin_us
                # A slave read too late drops DVS events as any camera does.
                self.source.step(drop_dvs=drop_dvs or self._fifo.held() > FIFO_BYTES)
            self.device_clock.device_us = t1
            self._cond.notify_all()
            self._fifo.wake()

    def follow_reset(self) -> None:
        """Reset the timestamp with the master (its reset pulse on the sync cable)."""
        with self._cond:
            self.source.timestamp_reset()
            self._cond.notify_all()
            self._fifo.wake()

    def lose_sync(self) -> None:
        """Lose the master's clock: become a master and reset the timestamp."""
        with self._cond:
            self.registers.set_status(k.Module.SYSINFO, k.SysInfo.DEVICE_IS_MASTER, 1)
            self.source.timestamp_reset()
            if self.registers.streaming():
                self.device_clock.start_streaming()  # a real-time camera paces from now
            self._cond.notify_all()
            self._fifo.wake()

    # -- the chip on a thread of its own -------------------------------------------------

    @property
    def pumped(self) -> bool:
        """Whether a producer thread makes the data (:meth:`start_pump`)."""
        return self._pump.running

    def start_pump(self) -> None:
        """Produce the stream on the clock in a thread of its own, read or not.

        See :mod:`evpr_dataset.mock.pump`.  Only for ``speed > 0``: a camera on virtual
        time has no clock to run on.
        """
        if self.speed <= 0:
            raise MockError("the producer thread needs a real-time camera (speed > 0)")
        self._pump.start()

    def stop_pump(self) -> None:
        """Stop the producer thread (reads then make the data again)."""
        self._pump.stop()

    # -- the debug endpoint ----------------------------------------------------------------

    def debug_read(self, size: int, timeout_ms: int) -> bytes:
        """Interrupt IN on 0x81: "System started." once after open, then nothing."""
        with self._cond:
            self._check()
            if self.faults.debug_message and not self._debug_sent:
                self._debug_sent = True
                return (bytes((0, 0)) + (0).to_bytes(4, "little") + _DEBUG_MESSAGE)[:size]
            deadline = self.clock.now() + (timeout_ms / 1000.0 if timeout_ms > 0 else 0.1)
            while self.connected and self.opened and self.clock.now() < deadline:
                self.clock.wait(self._cond, deadline - self.clock.now())
            self._check()
            raise usb_error("timeout")
