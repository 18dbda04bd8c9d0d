"""A mocked DAVIS346 whose chip runs in a process of its own.

On a real camera the FPGA renders nothing on the host: it time-stamps events, encodes the
word stream and buffers it while the host reads.  A mock in the recording process does
that work on the host's CPU, and in Python the scene and the encoder hold the global
interpreter lock, so at the DAVIS346's top rate (12 Mev/s) they compete with the driver's
reader and decoder and the writer for one core's worth of interpreter time.
:class:`ProcessCamera` moves the whole :class:`~evpr_dataset.mock.camera.MockCamera` into
a child process, where its producer thread (:meth:`MockCamera.start_pump`) makes the
stream on the wall clock whatever the host does; the backend's calls reach it over pipes
(one per kind of call, so a bulk read that waits for data does not hold up a control
transfer).  A bulk read's bytes go through memory the two processes share: the child
reads into it, the pipe only says how many, and the parent copies them into pyusb's
buffer.

The child is forked, so it starts with the camera object as built (scenes registered at
run time included).  It ignores Ctrl-C, SIGTERM and SIGHUP, which are the recorder's to
handle, and ends when :meth:`ProcessCamera.shutdown` closes its pipes or the parent exits.
"""

from __future__ import annotations

import contextlib
import mmap
import multiprocessing
import signal
import sys
import threading
import weakref
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

import usb.core

from evpr_dataset.davis.errors import DeviceIOError
from evpr_dataset.mock.camera import MockCamera
from evpr_dataset.mock.faults import usb_error
from evpr_dataset.mock.registers import MockIdentity
from evpr_dataset.mock.registry import MockError
from evpr_dataset.mock.transfers import Completion, TransferQueue

_CHANNELS = ("control", "bulk", "debug", "stream")
"""One pipe each: control transfers and the rest, bulk reads, debug (interrupt) reads, and
the queued bulk transfers of :meth:`ProcessCamera.open_stream`."""

_SHUTDOWN_S = 2.0

_STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)
"""Signals that ask a recording to stop; the child leaves them to the recorder."""

_SWITCH_INTERVAL_S = 0.0005

_SLOT_BYTES = 4 * 1024 * 1024
"""Shared memory for one bulk read; larger reads go through the pipe itself."""

_STREAM_BYTES = 64 * 1024 * 1024
"""Shared memory for the queued transfers (reserved, not touched until used)."""


def process_mode_available() -> bool:
    """Whether this platform can fork (the child must inherit the camera as built)."""
    return "fork" in multiprocessing.get_all_start_methods()


def _describe(exc: BaseException) -> tuple[Any, ...]:
    """Turn an exception raised in the child into plain values for the pipe."""
    if isinstance(exc, usb.core.USBError):
        timeout = isinstance(exc, usb.core.USBTimeoutError)
        return ("usb", timeout, exc.strerror, exc.backend_error_code, exc.errno)
    if isinstance(exc, MockError):
        return ("mock", str(exc))
    return ("other", type(exc).__name__, str(exc))


def _rebuild(desc: tuple[Any, ...]) -> Exception:
    """Rebuild in the parent an exception the child described."""
    if desc[0] == "usb":
        _, timeout, text, code, err = desc
        cls = usb.core.USBTimeoutError if timeout else usb.core.USBError
        exc: Exception = cls(text, code, err)
        return exc
    if desc[0] == "mock":
        return MockError(desc[1])
    # Anything else is the camera misbehaving, not a setting to fix: a device error.
    return DeviceIOError(f"the mocked camera failed ({desc[1]}: {desc[2]})")


def _serve(camera: MockCamera, conn: Connection, slot: mmap.mmap) -> None:
    """Answer one pipe's calls until the parent closes it."""
    while True:
        try:
            name, args = conn.recv()
        except (EOFError, OSError):
            return
        data: bytes | None = None
        try:
            if name == "bulk_read":
                size, timeout_ms = args
                if size <= len(slot):
                    with memoryview(slot) as view:
                        reply: tuple[Any, ...] = ("slot", camera.bulk_read_into(view[:size],
                                                                               timeout_ms))
                else:
                    data = camera.bulk_read(size, timeout_ms)
                    reply = ("ok", len(data))
            elif name == "@get":
                reply = ("ok", getattr(camera, args[0]))
            else:
                reply = ("ok", getattr(camera, name)(*args))
        except Exception as exc:  # every failure goes back to the caller
            # (usb.core.USBError is an OSError: it must not be taken for a closed pipe)
            reply = ("error", _describe(exc))
        try:
            conn.send(reply)
            if data is not None:
                conn.send_bytes(data)
        except (EOFError, OSError):
            return


def _serve_stream(camera: MockCamera, conn: Connection, memory: mmap.mmap) -> None:
    """Keep the host's queued transfers filled; completions go back as they happen.

    The parent sends ``open``, ``submit``, ``resume`` and ``close``; the child answers
    ``opened`` (or ``error``), one ``done`` per completed transfer (its bytes are in the
    shared memory) and ``closed``.
    """
    lock = threading.Lock()  # the filling thread and this one both send

    def send(message: tuple[Any, ...]) -> None:
        with lock, contextlib.suppress(EOFError, OSError):
            conn.send(message)

    def complete(done: Completion) -> None:
        slot, n, error = done
        send(("done", slot, n, None if error is None else _describe(error)))

    queue: TransferQueue | None = None
    try:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):
                return
            kind = message[0]
            if kind == "submit" and queue is not None:
                queue.submit(message[1])
            elif kind == "resume" and queue is not None:
                queue.resume()
            elif kind == "open":
                size, count = message[1], message[2]
                if queue is not None:
                    queue.close()
                    queue = None
                try:
                    if size * count > len(memory):
                        raise usb_error("io", f"{count} transfers of {size} bytes do not "
                                        f"fit the mock's {len(memory)} bytes of buffers")
                    queue = TransferQueue(camera, size, count, on_complete=complete,
                                          slots=memoryview(memory)[: size * count])
                except Exception as exc:
                    send(("error", _describe(exc)))
                else:
                    send(("opened",))
            elif kind == "close":
                if queue is not None:
                    queue.close()
                    queue = None
                send(("closed",))
    finally:
        if queue is not None:
            queue.close()


def _child_main(camera: MockCamera, conns: list[Connection],
                parent_ends: list[Connection], slot: mmap.mmap, streams: mmap.mmap) -> None:
    # The fork copied the parent's ends of the pipes; closed here, so that the pipes reach
    # end-of-file when the parent closes its own or exits.
    for conn in parent_ends:
        conn.close()
    # Ctrl-C reaches the whole process group, as do `timeout`'s SIGTERM, a shutdown's and
    # a hang-up; a camera's FPGA gets none of them.  Stopping is the recorder's decision,
    # and it stops the camera through its registers.  (The parent forked with these
    # signals blocked, so none can arrive before this.)
    for sig in _STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, set(_STOP_SIGNALS))
    # The producer thread holds the interpreter for whole steps; a bulk read that waits
    # the default 5 ms for its turn each time caps what the host can take.
    sys.setswitchinterval(_SWITCH_INTERVAL_S)
    camera.start_pump()
    threads = [threading.Thread(target=_serve, args=(camera, c, slot), daemon=True)
               for c in conns[:-1]]
    threads.append(threading.Thread(target=_serve_stream, args=(camera, conns[-1], streams),
                                    daemon=True))
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    camera.unplug()
    camera.stop_pump()


def _shutdown(conns: dict[str, Connection], process: BaseProcess) -> None:
    for conn in conns.values():
        conn.close()
    process.join(_SHUTDOWN_S)
    if process.is_alive():
        process.terminate()
        process.join(_SHUTDOWN_S)


class ProcessCamera:
    """A :class:`MockCamera` run in a child process, with the same methods.

    Args:
        camera: the camera to move; it must run in real time (``speed > 0``) on the wall
            clock.  The parent must not use it afterwards: the child has the live copy.

    Raises:
        MockError: the camera runs on virtual time or an injected clock, or this platform
            cannot fork.

    """

    def __init__(self, camera: MockCamera) -> None:
        if camera.speed <= 0:
            raise MockError("a mocked camera in its own process must run in real time "
                            "(speed > 0); use the in-process MockCamera for speed=0")
        if not process_mode_available():
            raise MockError("this platform cannot fork; use process=0")
        self.identity: MockIdentity = camera.identity
        self.speed = camera.speed
        ctx = multiprocessing.get_context("fork")
        pipes = {name: ctx.Pipe() for name in _CHANNELS}
        self._conns = {name: pair[0] for name, pair in pipes.items()}
        self._locks = {name: threading.Lock() for name in _CHANNELS}
        # An anonymous mapping is shared with the forked child (MAP_SHARED); only bulk
        # reads use it, one at a time under the bulk lock.
        self._slot = mmap.mmap(-1, _SLOT_BYTES)
        self._streams = mmap.mmap(-1, _STREAM_BYTES)
        self._process = ctx.Process(target=_child_main, name="mock-davis346", daemon=True,
                                    args=(camera, [pair[1] for pair in pipes.values()],
                                          list(self._conns.values()), self._slot,
                                          self._streams))
        # Blocked across the fork, so that a Ctrl-C or SIGTERM cannot reach the child before
        # it has set itself to ignore them; the parent gets any that came meanwhile
        # afterwards.
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, set(_STOP_SIGNALS))
        try:
            self._process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        for pair in pipes.values():
            pair[1].close()
        self._finalizer = weakref.finalize(self, _shutdown, self._conns, self._process)

    @property
    def pid(self) -> int | None:
        """The child's process ID (for CPU accounting)."""
        return self._process.pid

    def shutdown(self) -> None:
        """End the child process (the camera is unplugged); calling it again does nothing."""
        self._finalizer()

    def _call(self, channel: str, name: str, *args: Any) -> Any:
        with self._locks[channel]:
            conn = self._conns[channel]
            try:
                conn.send((name, args))
                status, value = conn.recv()
            except (EOFError, OSError) as exc:
                raise usb_error("nodev", "No such device (the mocked camera's process has "
                                 "ended)") from exc
        if status == "ok":
            return value
        raise _rebuild(value)

    # -- the MockCamera methods the backend uses --------------------------------------------

    @property
    def connected(self) -> bool:
        """Whether the cable is in (False once the child has ended)."""
        if not self._process.is_alive():
            return False
        try:
            return bool(self._call("control", "@get", "connected"))
        except usb.core.USBError:
            return False

    @property
    def scene_over(self) -> bool:
        """See :attr:`MockCamera.scene_over`."""
        return bool(self._call("control", "@get", "scene_over"))

    @property
    def filled_transfers(self) -> int:
        """See :attr:`MockCamera.filled_transfers`."""
        return int(self._call("control", "@get", "filled_transfers"))

    @property
    def dvs_dropped(self) -> int:
        """DVS events the camera dropped while the host read too late."""
        return int(self._call("control", "@get", "dvs_dropped"))

    def open(self) -> None:
        """libusb_open."""
        self._call("control", "open")

    def close(self) -> None:
        """libusb_close (the child keeps running; :meth:`shutdown` ends it)."""
        with contextlib.suppress(usb.core.USBError):  # closing never fails (libusb_close)
            self._call("control", "close")

    def set_configuration(self, value: int) -> None:
        """SET_CONFIGURATION."""
        self._call("control", "set_configuration", value)

    def active_configuration(self) -> int:
        """GET_CONFIGURATION."""
        return int(self._call("control", "active_configuration"))

    def claim(self, interface: int) -> None:
        """Claim an interface."""
        self._call("control", "claim", interface)

    def release(self, interface: int) -> None:
        """Release an interface."""
        self._call("control", "release", interface)

    def clear_halt(self, endpoint: int) -> None:
        """CLEAR_FEATURE(ENDPOINT_HALT)."""
        self._call("control", "clear_halt", endpoint)

    def unplug(self) -> None:
        """Pull the cable."""
        self._call("control", "unplug")

    def register(self, module: int, param: int) -> int:
        """Return a register as a host read sees it."""
        return int(self._call("control", "register", module, param))

    def control(self, request_type: int, request: int, value: int, index: int,
                data: bytes | int) -> bytes | int:
        """Send a control transfer (see :meth:`MockCamera.control`)."""
        reply: bytes | int = self._call("control", "control", request_type, request, value,
                                        index, data)
        return reply

    def bulk_read(self, size: int, timeout_ms: int) -> bytes:
        """One bulk IN transfer (see :meth:`MockCamera.bulk_read`)."""
        buffer = bytearray(size)
        n = self.bulk_read_into(memoryview(buffer), timeout_ms)
        return bytes(buffer[:n])

    def bulk_read_into(self, buffer: memoryview, timeout_ms: int) -> int:
        """One bulk IN transfer straight into ``buffer``; returns the byte count."""
        with self._locks["bulk"]:
            conn = self._conns["bulk"]
            try:
                conn.send(("bulk_read", (len(buffer), timeout_ms)))
                status, value = conn.recv()
                if status == "slot":
                    with memoryview(self._slot) as view:
                        buffer[:value] = view[:value]
                    return int(value)
                if status == "ok":
                    return conn.recv_bytes_into(buffer)
            except (EOFError, OSError) as exc:
                raise usb_error("nodev", "No such device (the mocked camera's process has "
                                 "ended)") from exc
        raise _rebuild(value)

    def open_stream(self, size: int, count: int) -> ProcessStream:
        """Queue ``count`` bulk transfers of ``size`` bytes (see :meth:`MockCamera.open_stream`).

        The child fills them into shared memory; the stream's reads reap them in order.
        """
        with self._locks["stream"]:
            conn = self._conns["stream"]
            try:
                conn.send(("open", size, count))
                reply = conn.recv()
                while reply[0] in ("done", "closed"):
                    reply = conn.recv()  # left by a stream that was never closed
            except (EOFError, OSError) as exc:
                raise usb_error("nodev", "No such device (the mocked camera's process has "
                                 "ended)") from exc
        if reply[0] == "error":
            raise _rebuild(reply[1])
        return ProcessStream(conn, self._locks["stream"], self._streams, size)

    def debug_read(self, size: int, timeout_ms: int) -> bytes:
        """Interrupt IN on 0x81 (see :meth:`MockCamera.debug_read`)."""
        data: bytes = self._call("debug", "debug_read", size, timeout_ms)
        return data

    def __repr__(self) -> str:
        state = "running" if self._process.is_alive() else "ended"
        return f"ProcessCamera(serial={self.identity.serial!r}, pid={self.pid}, {state})"


class ProcessStream:
    """The host's end of transfers a child process fills (:meth:`ProcessCamera.open_stream`)."""

    def __init__(self, conn: Connection, lock: threading.Lock, memory: mmap.mmap,
                 size: int) -> None:
        self._conn = conn
        self._lock = lock
        self._memory = memory
        self._size = size
        self._closed = False

    def _gone(self, exc: BaseException) -> Exception:
        return usb_error("nodev", f"No such device (the mocked camera's process has ended: "
                         f"{exc})")

    def read(self, timeout_ms: int) -> bytes:
        """Reap the oldest transfer, take its bytes and submit it again (``b""``: none)."""
        with self._lock:
            conn = self._conn
            try:
                if not conn.poll(timeout_ms / 1000.0):
                    return b""
                message = conn.recv()
                if message[0] != "done":
                    raise usb_error("io", f"Input/output error (unexpected {message[0]!r})")
                _, slot, n, error = message
                start = slot * self._size
                with memoryview(self._memory) as view:
                    data = view[start: start + n].tobytes()
                conn.send(("submit", slot))
            except (EOFError, OSError) as exc:
                if isinstance(exc, usb.core.USBError):
                    raise
                raise self._gone(exc) from exc
        if error is not None:
            raise _rebuild(error)
        return data

    def resume(self) -> None:
        """Fill again after a failed transfer (the host cleared the halt)."""
        with self._lock:
            try:
                self._conn.send(("resume",))
            except (EOFError, OSError) as exc:
                raise self._gone(exc) from exc

    def close(self) -> None:
        """Cancel the transfers; completions still on the way are discarded."""
        if self._closed:
            return
        self._closed = True
        with self._lock, contextlib.suppress(EOFError, OSError):
            self._conn.send(("close",))
            deadline = _SHUTDOWN_S
            while self._conn.poll(deadline):
                if self._conn.recv()[0] == "closed":
                    return
