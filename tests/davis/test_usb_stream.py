"""LibusbStream's bookkeeping, against a stand-in for libusb's asynchronous calls.

No camera is attached here, so libusb itself is replaced by a small model of its
asynchronous API (transfers complete in submission order, callbacks run inside the event
handler, cancelled transfers come back as cancelled); the ctypes structures are pyusb's
own.  What is checked is this driver's use of it: order, resubmission, a stall cleared by
cancelling and resubmitting everything, and closing.
"""

from __future__ import annotations

import ctypes
from collections import deque
from typing import Any

import pytest
import usb.backend.libusb1 as libusb1

from evpr_dataset.davis.errors import DeviceDisconnectedError, DeviceStallError
from evpr_dataset.davis.usb_stream import LibusbStream


class _Fn:
    """A function of the fake library that accepts ctypes' ``argtypes``/``restype``."""

    def __init__(self, fn: Any) -> None:
        self.fn = fn
        self.argtypes: Any = None
        self.restype: Any = None

    def __call__(self, *args: Any) -> Any:
        return self.fn(*args)


class _FakeLibusb:
    """Completes submitted transfers in order with scripted outcomes."""

    def __init__(self, outcomes: list[tuple[int, bytes]]) -> None:
        self.outcomes = deque(outcomes)  # (status, bytes) for each completion in turn
        self.flying: deque[Any] = deque()
        self.cancelled: set[int] = set()
        self.structs: list[Any] = []
        self.freed = 0
        self.submits = 0
        self.libusb_alloc_transfer = _Fn(self._alloc)
        self.libusb_submit_transfer = _Fn(self._submit)
        self.libusb_cancel_transfer = _Fn(self._cancel)
        self.libusb_free_transfer = _Fn(self._free)
        self.libusb_handle_events_timeout_completed = _Fn(self._events)

    def _alloc(self, iso: int) -> Any:
        s = libusb1._libusb_transfer()
        self.structs.append(s)
        return ctypes.pointer(s)

    def _submit(self, ptr: Any) -> int:
        self.submits += 1
        self.flying.append(ptr)
        return 0

    def _cancel(self, ptr: Any) -> int:
        self.cancelled.add(ctypes.addressof(ptr.contents))
        return 0

    def _free(self, ptr: Any) -> None:
        self.freed += 1

    def _events(self, ctx: Any, tv: Any, completed: Any) -> int:
        if not self.flying:
            return 0
        ptr = self.flying[0]
        t = ptr.contents
        if ctypes.addressof(t) in self.cancelled:
            self.cancelled.discard(ctypes.addressof(t))
            status, data = libusb1.LIBUSB_TRANSFER_CANCELLED, b""
        elif self.outcomes:
            status, data = self.outcomes.popleft()
        else:
            return 0  # nothing came: the wait times out
        self.flying.popleft()
        ctypes.memmove(t.buffer, data, len(data))
        t.actual_length = len(data)
        t.status = status
        t.callback(ptr)
        return 0


class _Backend:
    def __init__(self, lib: _FakeLibusb) -> None:
        self.lib = lib
        self.ctx = ctypes.c_void_p()


class _Handle:
    handle = libusb1._libusb_device_handle()


class _Transport:
    def __init__(self) -> None:
        self.halts_cleared = 0

    def read_data(self, size: int, timeout_ms: int) -> bytes:
        raise AssertionError("the stream must not read synchronously")

    def clear_halt(self) -> None:
        self.halts_cleared += 1


OK = libusb1.LIBUSB_TRANSFER_COMPLETED


def _stream(outcomes: list[tuple[int, bytes]], count: int = 3
            ) -> tuple[LibusbStream, _FakeLibusb, _Transport]:
    lib = _FakeLibusb(outcomes)
    transport = _Transport()
    return LibusbStream(_Backend(lib), _Handle(), transport, 64, count), lib, transport


def test_transfers_are_submitted_at_once_and_read_in_order() -> None:
    stream, lib, _ = _stream([(OK, b"a" * 10), (OK, b"b" * 64), (OK, b"c"), (OK, b"d")])
    assert lib.submits == 3  # all in flight before the first read
    assert [stream.read(100) for _ in range(4)] == [b"a" * 10, b"b" * 64, b"c", b"d"]
    assert lib.submits == 7  # each one submitted again once its bytes were taken
    assert stream.read(20) == b""  # nothing more came in time
    t = lib.structs[0]
    assert (t.endpoint, t.type, t.timeout, t.length) == (
        0x82, libusb1._LIBUSB_TRANSFER_TYPE_BULK, 0, 64)
    stream.close()
    assert lib.freed == 3 and not lib.flying  # cancelled, came back, freed
    stream.close()  # again: nothing happens
    assert lib.freed == 3


def test_a_stall_is_cleared_by_resubmitting_every_transfer() -> None:
    stream, lib, transport = _stream([(OK, b"1"), (libusb1.LIBUSB_TRANSFER_STALL, b""),
                                      (OK, b"2")])
    assert stream.read(100) == b"1"
    with pytest.raises(DeviceStallError):
        stream.read(100)
    stream.clear_halt()
    assert transport.halts_cleared == 1
    assert len(lib.flying) == 3  # the others were cancelled, then all three resubmitted
    assert stream.read(100) == b"2"
    stream.close()


def test_an_unplugged_camera_fails_the_read() -> None:
    stream, _, _ = _stream([(libusb1.LIBUSB_TRANSFER_NO_DEVICE, b"")])
    with pytest.raises(DeviceDisconnectedError):
        stream.read(100)
    stream.close()


def test_bytes_read_before_a_failed_resubmission_are_kept() -> None:
    stream, lib, _ = _stream([(OK, b"last")])

    def gone(ptr: Any) -> int:
        return int(libusb1.LIBUSB_ERROR_NO_DEVICE)

    lib.libusb_submit_transfer.fn = gone
    assert stream.read(100) == b"last"  # the camera went away after sending these
    with pytest.raises(DeviceDisconnectedError):
        stream.read(100)
    stream.close()
