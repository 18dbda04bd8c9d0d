"""The mocked camera's USB FIFO: words made and not yet read by the host.

It has a lock of its own, taken inside the camera's lock and never around it: with the
producer thread on (:mod:`evpr_dataset.mock.pump`), bulk reads take only this one, so
that they are not held up for the whole of a step the producer makes under the camera's
lock.
"""

from __future__ import annotations

import threading

FIFO_BYTES = 512 * 1024
"""What the camera can hold while the host does not read (the FX3 has 512 KiB of RAM; an
assumption, the firmware's buffer layout is not in the reference).  When a real-time mock
falls further behind, it drops DVS events as the FPGA does (MUX DROP_DVS_ON_TRANSFER_STALL)
and counts them in the MUX statistics registers 83/84."""

FX3_BUFFER_BYTES = 16 * 1024
"""Bytes per 1 ms below which the FX3's buffer does not fill before the early-packet
timer (1 ms) commits a short packet; an assumption, the firmware's buffer size is not in
the reference."""


def is_light(produced: int, step_us: int) -> bool:
    """Whether a step of ``step_us`` that made ``produced`` bytes ends in a short packet.

    Traffic that light does not fill the FX3's DMA buffer before its early-packet timer
    fires, so the transfer under way ends with what it has.
    """
    return produced < FX3_BUFFER_BYTES * step_us / 1000


class Fifo:
    """Bytes waiting for the host, with the condition that readers wait on.

    Attributes:
        data: the bytes, oldest first (guarded by ``cond``).
        cond: the FIFO's own condition (an ``RLock`` underneath).
        light: whether the producer thread's last step was light (:func:`is_light`).
        awaited: bytes a waiting bulk read has room for: a transfer the camera streams
            into as data comes, so that room is not the FIFO's to fill.
        queued: bytes of room in every transfer the host has queued on the endpoint
            (:class:`~evpr_dataset.mock.transfers.TransferQueue`): the camera streams
            into them one after the other, so that room is not the FIFO's either.
        undelivered: queued transfers that were filled and not yet taken by the host.

    """

    def __init__(self) -> None:
        self.data = bytearray()
        self.cond = threading.Condition(threading.RLock())
        self.light = False
        self.awaited = 0
        self.queued = 0
        self.undelivered = 0

    def __len__(self) -> int:
        return len(self.data)

    def append(self, data: bytes) -> None:
        """Queue ``data`` for the host."""
        with self.cond:
            self.data += data

    def clear(self) -> None:
        """Drop everything (a stopped USB FIFO discards what it held)."""
        with self.cond:
            self.data.clear()

    def held(self) -> int:
        """Bytes waiting beyond what the waiting or queued transfers will take."""
        with self.cond:
            return len(self.data) - max(self.awaited, self.queued)

    def take_into(self, buffer: memoryview, n: int) -> None:
        """Move the oldest ``n`` bytes into ``buffer``."""
        with self.cond:
            with memoryview(self.data) as view:
                buffer[:n] = view[:n]
            del self.data[:n]

    def wake(self) -> None:
        """Wake every read that waits on the FIFO (something it waits for changed)."""
        with self.cond:
            self.cond.notify_all()
