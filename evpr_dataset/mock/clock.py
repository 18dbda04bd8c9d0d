"""Time in the mocked DAVIS346: the host's clock it paces on, and its own µs counter.

The camera's device clock counts µs since power-on and advances only in whole steps of
data (:class:`DeviceClock`).  With ``speed = 0`` that is all there is: the camera runs as
fast as the host reads, and no wall clock is involved.  With ``speed > 0`` a step may
only be made once the host's clock (a :class:`MockClock`, the wall clock by default) has
reached its end, ``speed`` device seconds per clock second counted from the moment the
camera started streaming.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Protocol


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


@dataclass
class DeviceClock:
    """The camera's µs counter, its timestamp base, and its anchor on the host's clock.

    Attributes:
        speed: device seconds per ``clock`` second; 0 = virtual time (never waits).
        clock: the host's clock a real-time camera paces on.
        device_us: device µs since power-on: the end of the last step made.
        ts_base_us: device time of the last timestamp reset; the stream's timestamps
            count from it.
        scene_origin_us: device time at which the scene started (the first start of
            streaming); None before.
        wall0: ``clock`` time of the last start of streaming (None before).
        wall0_device_us: device time at ``wall0``.

    """

    speed: float = 0.0
    clock: MockClock = field(default_factory=WallClock)
    device_us: int = 0
    ts_base_us: int = 0
    scene_origin_us: int | None = None
    wall0: float | None = None
    wall0_device_us: int = 0

    def start_streaming(self) -> None:
        """Anchor device time on the host's clock (the USB FIFO and the MUX now run)."""
        if self.scene_origin_us is None:
            self.scene_origin_us = self.device_us
        self.wall0 = self.clock.now()
        self.wall0_device_us = self.device_us

    @property
    def paced(self) -> bool:
        """Whether steps wait for the host's clock: real time, and streaming has started."""
        return self.speed > 0 and self.wall0 is not None

    def allowed_us(self, now: float) -> float:
        """Device time the host's clock has reached at ``now`` (only while :attr:`paced`)."""
        assert self.wall0 is not None
        return self.wall0_device_us + (now - self.wall0) * self.speed * 1e6

    def seconds(self, device_us: float) -> float:
        """``device_us`` of device time in seconds of the host's clock."""
        return device_us / (self.speed * 1e6)

    def reset_timestamps(self) -> None:
        """Timestamps count from now (a timestamp reset)."""
        self.ts_base_us = self.device_us
