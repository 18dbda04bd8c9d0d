"""The camera's data endpoint read with several bulk transfers in flight.

A camera does not wait for the host: between the moment a transfer completes and the
moment the next one is submitted, only the camera's FIFO holds what the sensor makes.  A
synchronous read (pyusb's ``read``) leaves exactly that gap after every transfer, and a
Python thread can be kept from closing it for tens of milliseconds on a busy machine.
libcaer therefore keeps 8 asynchronous bulk transfers submitted and resubmits each one as
it completes (reference §2.1): while the host handles one, the camera streams into the
next.  :class:`BulkStream` is that for this driver, three ways:

* :class:`LibusbStream`: libusb-1.0's asynchronous API through pyusb's own ctypes binding
  of the library (``libusb_submit_transfer``, ``libusb_handle_events_timeout_completed``);
  pyusb itself offers only synchronous reads.
* :class:`BackendStream`: a backend that queues transfers itself (``open_bulk_stream``,
  as :class:`~evpr_dataset.mock.MockUsbBackend` does).
* :class:`SyncStream`: one synchronous read at a time, for ``transfers=1`` and for
  backends with neither (libusb-0.1, OpenUSB).

Bulk transfers on one endpoint complete in the order they were submitted, so the bytes
come out in stream order whichever way they are read.  This module and
:mod:`~evpr_dataset.davis.transport` are the only driver modules that import ``usb``.
"""

from __future__ import annotations

import ctypes
import threading
import time
from typing import Any, Protocol

import usb.backend.libusb1 as libusb1
import usb.core

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.errors import CameraError, DeviceIOError
from evpr_dataset.davis.transport import usb_error

_CLOSE_WAIT_S = 1.0
"""How long closing waits for cancelled transfers to come back."""


class BulkStream(Protocol):
    """Bulk IN transfers on 0x82, read in stream order."""

    def read(self, timeout_ms: int) -> bytes:
        """Return the next completed transfer's bytes; ``b""`` when none completed in time.

        Raises :class:`~evpr_dataset.davis.errors.CameraError` subclasses (a stall is a
        :class:`~evpr_dataset.davis.errors.DeviceStallError`: call :meth:`clear_halt`).
        """
        ...

    def clear_halt(self) -> None:
        """Clear a stalled endpoint and queue the transfers again."""
        ...

    def close(self) -> None:
        """Cancel the transfers still in flight (calling it again does nothing)."""
        ...


class _Transport(Protocol):
    def read_data(self, size: int, timeout_ms: int) -> bytes: ...

    def clear_halt(self) -> None: ...


class SyncStream:
    """One synchronous bulk read at a time (no transfer is in flight between reads)."""

    def __init__(self, transport: _Transport, size: int) -> None:
        self._transport = transport
        self._size = size

    def read(self, timeout_ms: int) -> bytes:
        """One bulk read of up to the transfer size."""
        return self._transport.read_data(self._size, timeout_ms)

    def clear_halt(self) -> None:
        """Clear the halt; the next read submits a new transfer."""
        self._transport.clear_halt()

    def close(self) -> None:
        """Nothing is in flight between reads."""


class BackendStream:
    """Transfers a pyusb backend queues itself (its ``open_bulk_stream``)."""

    def __init__(self, model: Any, transport: _Transport) -> None:
        self._model = model
        self._transport = transport
        self._closed = False

    def read(self, timeout_ms: int) -> bytes:
        """Return the next completed transfer (see :meth:`BulkStream.read`)."""
        try:
            data: bytes = self._model.read(timeout_ms)
        except usb.core.USBError as exc:
            raise usb_error(exc, "reading event data") from exc
        return data

    def clear_halt(self) -> None:
        """Clear the halt on the device, then let the queued transfers fill again."""
        self._transport.clear_halt()
        try:
            self._model.resume()
        except usb.core.USBError as exc:
            raise usb_error(exc, "queueing transfers after a stall") from exc

    def close(self) -> None:
        """Cancel the queued transfers."""
        if not self._closed:
            self._closed = True
            self._model.close()


class _Timeval(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_usec", ctypes.c_long)]


def _declare(lib: Any) -> None:
    """Declare the asynchronous calls pyusb's binding leaves undeclared."""
    lib.libusb_cancel_transfer.argtypes = [ctypes.POINTER(libusb1._libusb_transfer)]
    lib.libusb_cancel_transfer.restype = ctypes.c_int
    lib.libusb_submit_transfer.restype = ctypes.c_int
    lib.libusb_handle_events_timeout_completed.argtypes = [
        ctypes.c_void_p, ctypes.POINTER(_Timeval), ctypes.POINTER(ctypes.c_int)]
    lib.libusb_handle_events_timeout_completed.restype = ctypes.c_int


_STATUS_ERRORS = {
    libusb1.LIBUSB_TRANSFER_ERROR: libusb1.LIBUSB_ERROR_IO,
    libusb1.LIBUSB_TRANSFER_STALL: libusb1.LIBUSB_ERROR_PIPE,
    libusb1.LIBUSB_TRANSFER_NO_DEVICE: libusb1.LIBUSB_ERROR_NO_DEVICE,
    libusb1.LIBUSB_TRANSFER_OVERFLOW: libusb1.LIBUSB_ERROR_OVERFLOW,
}
"""A failed transfer's status, as the libusb error a synchronous read would have raised."""


def _libusb_error(code: int) -> usb.core.USBError:
    return usb.core.USBError(libusb1._strerror(code), code, libusb1._libusb_errno[code])


class LibusbStream:
    """``count`` asynchronous bulk transfers of ``size`` bytes through libusb-1.0.

    Each is submitted with no timeout, as libcaer does, and submitted again as soon as
    :meth:`read` has taken its bytes.  Completions are handled in the reading thread
    (``libusb_handle_events_timeout_completed``); the callback only marks a transfer done.
    """

    def __init__(self, backend: Any, handle: Any, transport: _Transport, size: int,
                 count: int) -> None:
        self._lib = backend.lib
        self._ctx = backend.ctx
        self._transport = transport
        self.transfers = count
        _declare(self._lib)
        self._lock = threading.Lock()
        self._callback = libusb1._libusb_transfer_cb_fn_p(self._on_done)
        self._buffers = [(ctypes.c_ubyte * size)() for _ in range(count)]
        self._transfers: list[Any] = []
        self._index: dict[int, int] = {}
        self._done = [False] * count
        self._in_flight = [False] * count
        self._woken = ctypes.c_int(0)
        self._next = 0  # the oldest submitted transfer: completions come in this order
        self._failed: CameraError | None = None  # a resubmission that failed
        self._closed = False
        for i, buffer in enumerate(self._buffers):
            ptr = self._lib.libusb_alloc_transfer(0)
            if not ptr:
                self._free()
                raise DeviceIOError("libusb could not allocate a transfer (out of memory)")
            t = ptr.contents
            t.dev_handle = handle.handle
            t.flags = 0
            t.endpoint = k.EP_DATA_IN
            t.type = libusb1._LIBUSB_TRANSFER_TYPE_BULK
            t.timeout = 0
            t.length = size
            t.buffer = ctypes.cast(buffer, ctypes.c_void_p)
            t.num_iso_packets = 0
            t.callback = self._callback
            self._transfers.append(ptr)
            self._index[ctypes.addressof(t)] = i
        try:
            for i in range(count):
                self._submit(i)
        except BaseException:
            self.close()
            raise

    def _on_done(self, transfer: Any) -> None:
        i = self._index.get(ctypes.addressof(transfer.contents))
        if i is not None:
            with self._lock:
                self._done[i] = True
                self._in_flight[i] = False
        self._woken.value = 1

    def _submit(self, i: int) -> None:
        with self._lock:
            self._done[i] = False
            self._in_flight[i] = True
        rc = self._lib.libusb_submit_transfer(self._transfers[i])
        if rc < 0:
            with self._lock:
                self._in_flight[i] = False
            raise usb_error(_libusb_error(rc), "queueing a transfer")

    def _handle_events(self, seconds: float) -> None:
        tv = _Timeval(int(seconds), int((seconds % 1.0) * 1e6))
        self._woken.value = 0
        rc = self._lib.libusb_handle_events_timeout_completed(
            self._ctx, ctypes.byref(tv), ctypes.byref(self._woken))
        if rc < 0 and rc != libusb1.LIBUSB_ERROR_INTERRUPTED:
            raise usb_error(_libusb_error(rc), "waiting for event data")

    def read(self, timeout_ms: int) -> bytes:
        """Return the oldest transfer's bytes once it completes (see :meth:`BulkStream.read`)."""
        if self._failed is not None:
            raise self._failed
        i = self._next
        deadline = time.monotonic() + max(0, timeout_ms) / 1000.0
        while True:
            with self._lock:
                if self._done[i]:
                    break
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return b""
            self._handle_events(min(remaining, 0.1))
        t = self._transfers[i].contents
        status, n = int(t.status), int(t.actual_length)
        self._next = (i + 1) % self.transfers
        if status == libusb1.LIBUSB_TRANSFER_COMPLETED:
            data = ctypes.string_at(self._buffers[i], n)
            try:
                self._submit(i)
            except CameraError as exc:
                self._failed = exc  # the next read says so; these bytes still count
            return data
        if status in (libusb1.LIBUSB_TRANSFER_TIMED_OUT, libusb1.LIBUSB_TRANSFER_CANCELLED):
            self._submit(i)
            return b""
        code = _STATUS_ERRORS.get(status, libusb1.LIBUSB_ERROR_OTHER)
        raise usb_error(_libusb_error(code), "reading event data")

    def _cancel_all(self) -> None:
        """Cancel what is in flight and wait (bounded) for the cancellations to come back."""
        for i, ptr in enumerate(self._transfers):
            with self._lock:
                flying = self._in_flight[i]
            if flying:
                self._lib.libusb_cancel_transfer(ptr)
        deadline = time.monotonic() + _CLOSE_WAIT_S
        while time.monotonic() < deadline:
            with self._lock:
                if not any(self._in_flight):
                    return
            try:
                self._handle_events(0.05)
            except Exception:
                return

    def clear_halt(self) -> None:
        """Cancel every transfer, clear the halt, and submit them all again in order."""
        self._cancel_all()
        self._transport.clear_halt()
        self._next = 0
        for i in range(self.transfers):
            self._submit(i)

    def close(self) -> None:
        """Cancel the transfers and free them (a transfer that never came back is kept)."""
        if self._closed:
            return
        self._closed = True
        self._cancel_all()
        self._free()

    def _free(self) -> None:
        for i, ptr in enumerate(self._transfers):
            # Freeing a transfer libusb still holds would corrupt its memory: leak it.
            if not self._in_flight[i]:
                self._lib.libusb_free_transfer(ptr)
        self._transfers = []


def open_stream(device: Any, transport: _Transport, size: int, count: int) -> BulkStream:
    """Open the best stream ``device``'s pyusb backend offers (see the module docstring)."""
    if count <= 1:
        return SyncStream(transport, size)
    ctx = device._ctx  # pyusb's resource manager: the backend and the open handle
    backend, handle = ctx.backend, ctx.managed_open()
    opener = getattr(backend, "open_bulk_stream", None)
    if opener is not None:
        try:
            model = opener(handle, k.EP_DATA_IN, size, count)
        except usb.core.USBError as exc:
            raise usb_error(exc, "queueing transfers") from exc
        return BackendStream(model, transport)
    if isinstance(backend, libusb1._LibUSB):
        return LibusbStream(backend, handle, transport, size, count)
    return SyncStream(transport, size)
