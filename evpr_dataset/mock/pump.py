"""The mocked camera's chip on a thread of its own: the stream made on the clock.

By default a real-time camera makes each step's data when a bulk read asks for it.
With a :class:`Pump`, a thread makes it as the device clock reaches each step, as a real
camera's chip does whatever the host does; reads only take what is there.  The camera
then holds up to :data:`~evpr_dataset.mock.fifo.FIFO_BYTES`; while more than that waits,
new DVS events are dropped (and counted) as the FPGA drops them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from evpr_dataset.mock.faults import usb_error
from evpr_dataset.mock.fifo import FIFO_BYTES, is_light
from evpr_dataset.mock.source import StreamSource
from evpr_dataset.mock.stream_loop import LoopSource

_YIELD_S = 0.0002
"""How long a producer thread that runs behind lets go of the camera between steps."""

_IDLE_WAIT_S = 0.1
"""How long the thread, or a read, waits at a time for something to change."""


class Pump:
    """The producer thread of one camera.

    Args:
        cond: the camera's lock (a condition), held while the thread makes a step.
        source: what the thread steps.
        live: whether the camera is connected and opened.

    """

    def __init__(self, cond: threading.Condition, source: StreamSource,
                 live: Callable[[], bool]) -> None:
        self._cond = cond
        self._source = source
        self._live = live
        self._thread: threading.Thread | None = None
        self._stop = False

    @property
    def running(self) -> bool:
        """Whether the thread runs (from :meth:`start` to the end of :meth:`stop`)."""
        return self._thread is not None

    def start(self) -> None:
        """Start the thread (nothing happens if it runs)."""
        with self._cond:
            if self._thread is not None:
                return
            self._stop = False
            self._thread = threading.Thread(target=self._run, name="mock-davis346-chip",
                                            daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop the thread and wait for it to end."""
        with self._cond:
            thread, self._stop = self._thread, True
            self._cond.notify_all()
        if thread is not None:
            thread.join()
        with self._cond:
            self._thread = None

    def _run(self) -> None:
        src = self._source
        c, fifo = src.clock, src.fifo
        with self._cond:
            while not self._stop:
                if (not self._live() or not src.registers.streaming() or c.wall0 is None
                        or src.scene_done()):
                    c.clock.wait(self._cond, _IDLE_WAIT_S)
                    continue
                now = c.clock.now()
                need = c.device_us + src.step_us - c.allowed_us(now)
                if need > 0:
                    c.clock.wait(self._cond, c.seconds(need))
                    continue
                if isinstance(src, LoopSource) and src.wants_render():
                    self._render_outside_lock(src)
                    continue
                # A bulk read that waits is a transfer the camera streams into as data
                # comes: its room is not the FIFO's to fill.
                produced = src.step(drop_dvs=fifo.held() > FIFO_BYTES)
                with fifo.cond:
                    fifo.light = is_light(produced, src.step_us)
                    fifo.cond.notify_all()
                if need < -src.step_us:
                    # Behind the clock, the loop makes steps back to back: let the host's
                    # control requests in between (a lock has no queue).
                    self._cond.release()
                    try:
                        time.sleep(_YIELD_S)
                    finally:
                        self._cond.acquire()

    def _render_outside_lock(self, src: LoopSource) -> None:
        """Render the loop without holding the camera (the host's requests go on)."""
        key = src.registers.content_key()
        self._cond.release()
        try:
            loop = src.render()
        finally:
            self._cond.acquire()
        if key == src.registers.content_key():
            src.install(loop, key)

    def await_data(self, size: int, deadline: float | None) -> None:
        """Wait until the thread has made ``size`` bytes, a short packet or nothing more.

        Called by a bulk read holding the FIFO's lock (not the camera's); ``deadline`` is
        on the camera's clock (None: no timeout).  Raises the ``usb.core.USBError`` the
        transfer ends with when it ends without data.
        """
        fifo = self._source.fifo
        fifo.awaited = size
        try:
            self._await(size, deadline)
        finally:
            fifo.awaited = 0

    def _await(self, size: int, deadline: float | None) -> None:
        src = self._source
        fifo, regs, clock = src.fifo, src.registers, src.clock.clock
        changes = regs.changes
        while len(fifo) < size:
            if not self._live():
                raise usb_error("nodev")
            streaming = regs.streaming()
            if len(fifo) and (fifo.light or not streaming or src.scene_done()):
                return  # a short packet ends the transfer
            if not len(fifo) and (src.scene_done()
                                  or (not streaming and regs.changes != changes)):
                # Over, or the host changed a register while nothing streamed (it is
                # stopping): the transfer ends without data.
                raise usb_error("timeout")
            remaining = None if deadline is None else deadline - clock.now()
            if remaining is not None and remaining <= 0:
                if len(fifo):
                    return
                raise usb_error("timeout")
            clock.wait(fifo.cond, _IDLE_WAIT_S if remaining is None else remaining)
