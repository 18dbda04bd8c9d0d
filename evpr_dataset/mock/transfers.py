"""Bulk IN transfers queued on the camera's data endpoint, as a host controller holds them.

A driver that keeps up with a DAVIS346 does not read one transfer at a time: libcaer
submits 8 asynchronous bulk transfers and resubmits each as it completes, jAER keeps 4
(reference §2.1).  While the host handles a completed transfer, the camera streams into
the next one already queued, so its FIFO fills only once every submitted transfer is
full.  :class:`TransferQueue` is that host controller for a mocked camera: transfers are
filled strictly in the order they were submitted (as the kernel completes a bulk
endpoint's URBs), each by one of the camera's own bulk reads, so every fault, short
packet and drop of the synchronous path applies to each transfer unchanged.

A camera on virtual time (``speed = 0``) makes data only when asked, so there is nothing
to lose by asking late: :class:`OnDemandStream` reads when the host reaps, which keeps
such a stream independent of thread scheduling.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

_POLL_MS = 50
"""How long one fill waits for data before the queue checks whether it was closed."""


class _Camera(Protocol):
    def bulk_read_into(self, buffer: memoryview, timeout_ms: int) -> int: ...

    def queue_state(self, room: int, undelivered: int) -> None: ...


def is_timeout(exc: BaseException) -> bool:
    """Whether a bulk read ended only because no data came in time."""
    import usb.core  # the model itself stays usable without pyusb

    return isinstance(exc, usb.core.USBTimeoutError)


Completion = tuple[int, int, BaseException | None]
"""A finished transfer: its slot, its byte count and the error it ended with (or None)."""


class TransferQueue:
    """``count`` transfers of ``size`` bytes, filled in submission order by a thread.

    Args:
        camera: the camera whose bulk reads fill the transfers.
        size: bytes per transfer.
        count: how many transfers exist (all submitted at the start).
        slots: memory for the transfers (``count * size`` bytes; default: private).
        on_complete: called from the filling thread with each completion (a child
            process forwards them); without it, completions wait for :meth:`reap`.

    After a transfer fails (a stall, an unplugged cable) the queue fills nothing more
    until :meth:`resume`, as a halted endpoint completes nothing until it is cleared.

    """

    def __init__(self, camera: _Camera, size: int, count: int, *,
                 slots: memoryview | None = None,
                 on_complete: Callable[[Completion], None] | None = None) -> None:
        self._camera = camera
        self.size = size
        self.count = count
        self._slots = slots if slots is not None else memoryview(bytearray(size * count))
        self._on_complete = on_complete
        self._cv = threading.Condition()
        self._submitted: deque[int] = deque(range(count))
        self._done: deque[Completion] = deque()
        self._halted = False
        self._closed = False
        self._tell()
        self._thread = threading.Thread(target=self._run, name="mock-davis346-transfers",
                                        daemon=True)
        self._thread.start()

    def _tell(self) -> None:
        # Room in the queued transfers, and transfers filled but not yet taken by the host
        # (a finished scene is not over while one of them still holds its last bytes).
        queued = 0 if self._closed else len(self._submitted)
        self._camera.queue_state(self.size * queued, 0 if self._closed else self.count - queued)

    def view(self, slot: int) -> memoryview:
        """Return the memory of transfer ``slot``."""
        return self._slots[slot * self.size: (slot + 1) * self.size]

    def submit(self, slot: int) -> None:
        """Queue transfer ``slot`` again (its data was taken)."""
        with self._cv:
            self._submitted.append(slot)
            self._tell()
            self._cv.notify_all()

    def resume(self) -> None:
        """Fill again after a failed transfer (the host cleared the halt)."""
        with self._cv:
            self._halted = False
            self._cv.notify_all()

    def reap(self, timeout_s: float) -> Completion | None:
        """Take the oldest completion, waiting up to ``timeout_s``; None when none came."""
        with self._cv:
            if not self._done:
                self._cv.wait_for(lambda: self._done or self._closed, timeout_s)
            return self._done.popleft() if self._done else None

    def read(self, timeout_ms: int) -> bytes:
        """Reap the oldest transfer, take its bytes and submit it again.

        Returns ``b""`` when none completed within ``timeout_ms``; raises the
        ``usb.core.USBError`` a transfer ended with.
        """
        done = self.reap(timeout_ms / 1000.0)
        if done is None:
            return b""
        slot, n, error = done
        data = self.view(slot)[:n].tobytes()
        self.submit(slot)
        if error is not None:
            raise error
        return data

    def close(self) -> None:
        """Cancel the queued transfers and stop the thread."""
        with self._cv:
            self._closed = True
            self._submitted.clear()
            self._cv.notify_all()
        self._thread.join(timeout=5.0)
        self._tell()

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._closed or (self._submitted and not self._halted))
                if self._closed:
                    return
                slot = self._submitted[0]
            error: BaseException | None = None
            began = time.monotonic()
            try:
                n = self._camera.bulk_read_into(self.view(slot), _POLL_MS)
            except Exception as exc:
                if is_timeout(exc):
                    # A submitted transfer waits for data as long as it takes; a read that
                    # gave up at once (the scene is over) is not asked again before the
                    # poll interval, as a transfer's own wait would not end sooner.
                    rest = _POLL_MS / 1000.0 - (time.monotonic() - began)
                    if rest > 0:
                        with self._cv:
                            self._cv.wait_for(lambda: self._closed, rest)
                    continue
                n, error = 0, exc
            with self._cv:
                if self._closed:
                    return
                self._submitted.popleft()
                self._tell()
                done = (slot, n, error)
                self._halted = error is not None
                if self._on_complete is None:
                    self._done.append(done)
                self._cv.notify_all()
            if self._on_complete is not None:
                self._on_complete(done)


class OnDemandStream:
    """A stream of a camera on virtual time: each read is one bulk read, when reaped."""

    def __init__(self, camera: Any, size: int) -> None:
        self._camera = camera
        self._buffer = bytearray(size)

    def read(self, timeout_ms: int) -> bytes:
        """One bulk read; ``b""`` when it timed out."""
        try:
            with memoryview(self._buffer) as view:
                n = self._camera.bulk_read_into(view, timeout_ms)
        except Exception as exc:
            if is_timeout(exc):
                return b""
            raise
        return bytes(self._buffer[:n])

    def resume(self) -> None:
        """Nothing is queued, so nothing waits for the halt to clear."""

    def close(self) -> None:
        """Nothing is queued."""
