"""Several DAVIS346 on one clock over their sync connector: :func:`synchronise`, :func:`check_lock`.

The cameras' sync cable makes one of them the timestamp master (SYSINFO 2 reads 1) and
the others slaves (0), whose timestamp counters count the master's clock (reference,
"Multiple cameras").  :func:`synchronise` follows the recipe the reference gives: start
the master, then the slaves (each start resets only that camera's timestamp), then reset
the master's timestamp, which the cable passes to every slave at the same instant.
Each camera's stream then shows that reset (a ``TIMESTAMP_RESET`` special event); each
camera's clock anchor is moved so that its reset falls on the host time of the master's
reset request, which puts every camera on the master's clock.  What each camera sent
before it is left out.

:func:`check_lock` measures how well the clocks stayed together: it resets the master
once more and reads where that reset falls on each camera's timeline; the difference to
the master's is the slave's clock offset (0 µs while the counters stay locked).  A slave
whose stream shows no reset from the master (the cable is not plugged in, or it is not a
slave) is not locked.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.config import ClockAnchor
from evpr_dataset.davis.device import Davis346, DeviceBatch

M = k.Module
SYNC_METADATA = "evpr.sync"
"""Metadata record of a recording of several cameras: master, slaves, measured offsets."""


@dataclass
class SyncState:
    """The cameras put on one clock by :func:`synchronise`."""

    master: Davis346
    slaves: list[Davis346]
    reset_host_us: int
    """Host time of the master's reset request: every camera's clock counts from it."""
    locked: dict[str, bool] = field(default_factory=dict)
    """Per slave serial: whether its stream showed the master's reset."""
    masters_seen: int = 1
    """How many cameras said they were timestamp master (1 when the cable is plugged in)."""
    offsets_us: dict[str, int | None] = field(default_factory=dict)
    """Per slave serial: the clock offset measured by :func:`check_lock` (None: not seen)."""
    lost_lock_us: dict[str, int] = field(default_factory=dict)
    """Per slave serial: when it reset its timestamp without the master (lost the clock)."""

    @property
    def all_locked(self) -> bool:
        """Whether every slave follows the master's clock."""
        return (all(self.locked.values()) and not self.lost_lock_us
                and all(o == 0 for o in self.offsets_us.values()))

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form (the ``evpr.sync`` metadata record)."""
        return {"master": self.master.info.serial,
                "slaves": [s.info.serial for s in self.slaves],
                "reset_host_us": self.reset_host_us, "masters_seen": self.masters_seen,
                "locked": dict(self.locked), "offsets_us": dict(self.offsets_us),
                "lost_lock_us": dict(self.lost_lock_us), "all_locked": self.all_locked}

    def note_resets(self, resets: dict[str, list[int]]) -> None:
        """Take the timestamp resets each camera's stream showed while recording.

        The master's resets reach every slave at the same instant; a slave's reset the
        master did not make means it lost the master's clock (the cable came off).
        """
        master = set(resets.get(self.master.info.serial, []))
        for slave in self.slaves:
            own = [t for t in resets.get(slave.info.serial, []) if t not in master]
            if own:
                self.lost_lock_us[slave.info.serial] = min(own)


def _is_master(device: Davis346) -> bool:
    return bool(device.transport.read_register(M.SYSINFO, k.SysInfo.DEVICE_IS_MASTER) & 1)


def _await_reset(device: Davis346, count: int, timeout_s: float
                 ) -> tuple[int | None, list[DeviceBatch]]:
    """Read until the stream has shown ``count`` resets; the last one's time, and the batches."""
    seen: list[int] = []
    batches: list[DeviceBatch] = []
    deadline = time.monotonic() + timeout_s
    while len(seen) < count and time.monotonic() < deadline:
        batch = device.read(timeout_s=0.05)
        if batch is None:
            continue
        batches.append(batch)
        seen.extend(batch.resets)
    return (seen[count - 1] if len(seen) >= count else None), batches


def synchronise(devices: Sequence[Davis346], *, timeout_s: float = 5.0) -> SyncState:
    """Start configured cameras on one sync cable and put them on the master's clock.

    The master is the camera that says so (SYSINFO 2); when none or several do, the
    first one is used and the others are marked not locked.  Returns the state that
    :func:`check_lock` completes.
    """
    if not devices:
        raise ValueError("synchronise needs at least one camera")
    says_master = [_is_master(d) for d in devices]
    masters = [d for d, m in zip(devices, says_master, strict=True) if m]
    master = masters[0] if len(masters) == 1 else devices[0]
    slaves = [d for d in devices if d is not master]
    # The master first: its start resets its slaves too, before they stream; each
    # slave's own start then resets only itself.
    master.start()
    for slave in slaves:
        slave.start()
    anchor = master.reset_timestamps()
    state = SyncState(master, slaves, anchor.host_time_us, masters_seen=len(masters))
    for device, own_master in zip(devices, says_master, strict=True):
        # Its own start's reset, then the master's (not long for a camera that is no
        # slave: nothing is coming).
        wait = timeout_s if device is master or not own_master else min(timeout_s, 0.5)
        at, _dropped = _await_reset(device, 2, wait)
        if device is not master:
            state.locked[device.info.serial] = at is not None
        if at is not None and device.anchor is not None:
            device.anchor = ClockAnchor(device.anchor.host_time_us + anchor.host_time_us - at,
                                        anchor.uncertainty_us)
    return state


def check_lock(state: SyncState, *, timeout_s: float = 5.0) -> SyncState:
    """Reset the master once more and measure each slave's clock offset at that reset.

    Reads (and drops) what the cameras send until the reset shows in every stream, so
    call it at the end of a recording.  Fills ``state.offsets_us`` and returns ``state``.
    """
    state.master.reset_timestamps()
    at_master, _ = _await_reset(state.master, 1, timeout_s)
    for slave in state.slaves:
        serial = slave.info.serial
        at, _ = _await_reset(slave, 1, timeout_s if state.locked.get(serial) else 0.5)
        state.offsets_us[serial] = (None if at is None or at_master is None
                                    else at - at_master)
    return state
