"""The DAVIS sync connector between mocked cameras: :class:`SyncCable`.

Real cameras (reference, "Multiple cameras"): the timestamp master drives a 10 kHz clock
on its sync output; a camera that sees it on its sync input becomes a slave (SYSINFO 2
reads 0), resets its timestamp and from then on counts the master's clock, so both
counters read the same at the same instant.  A timestamp reset the host writes to the
master also resets every slave (the master holds its output high for 200 µs); one
written to a slave resets only that slave.  When the clock stops coming (the cable is
pulled) a slave becomes master again and resets its timestamp.

The mock models exactly that.  Cameras whose URLs name the same cable (``sync=NAME``)
are connected: the first one opened is the master, later ones slaves.  A slave makes no
data of its own: each step of device time the master makes, the cable makes on every
slave too, for the same device interval, so their counters are the master's.  The
master's timestamp resets reach the slaves in the same step.  :meth:`SyncCable.unplug`
pulls the cable: each slave becomes a master on its own clock.
"""

from __future__ import annotations

import threading
import weakref
from typing import TYPE_CHECKING

from evpr_dataset.davis import constants as k
from evpr_dataset.mock.registry import MockError

if TYPE_CHECKING:
    from evpr_dataset.mock.camera import MockCamera

# Weak: a cable lasts as long as a camera plugged into it (each holds its cable).
_CABLES: weakref.WeakValueDictionary[str, SyncCable] = weakref.WeakValueDictionary()
_CABLES_LOCK = threading.Lock()


class SyncCable:
    """A sync cable: one master camera and the slaves that follow its timestamp counter."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.master: MockCamera | None = None
        self.slaves: list[MockCamera] = []
        self.plugged = True

    def connect(self, camera: MockCamera) -> None:
        """Plug ``camera`` in: the first one drives the cable, later ones follow it."""
        if self.master is None:
            self.master = camera
            return
        if camera.step_us != self.master.step_us:
            raise MockError(f"sync cable {self.name!r}: cameras stepping by different times "
                            f"({camera.step_us} and {self.master.step_us} µs) cannot share "
                            "a clock; give them the same loop_s (or none)")
        self.slaves.append(camera)
        camera.registers.set_status(k.Module.SYSINFO, k.SysInfo.DEVICE_IS_MASTER, 0)
        # The slave's counter is the master's from now on.
        camera.device_clock.device_us = self.master.device_clock.device_us

    def follows(self, camera: MockCamera) -> bool:
        """Whether ``camera`` is a slave of a plugged-in cable (it makes no data itself)."""
        return self.plugged and camera in self.slaves

    def step(self, master: MockCamera, t1: int, *, drop_dvs: bool) -> None:
        """Make the step just made by ``master`` (ending at ``t1``) on every slave."""
        if not self.plugged or master is not self.master:
            return
        for slave in self.slaves:
            # Cameras side by side see the same world at the same instant.
            slave.follow_step(t1, drop_dvs=drop_dvs,
                              scene_origin_us=master.device_clock.scene_origin_us)

    def reset(self, master: MockCamera) -> None:
        """Pass the master's timestamp reset on: every slave resets with it."""
        if not self.plugged or master is not self.master:
            return
        for slave in self.slaves:
            slave.follow_reset()

    def unplug(self) -> None:
        """Pull the cable: each slave becomes master of its own clock and resets it."""
        self.plugged = False
        for slave in self.slaves:
            slave.lose_sync()


def cable(name: str) -> SyncCable:
    """Return the cable called ``name`` (made on first use; cameras on it share a clock)."""
    with _CABLES_LOCK:
        found = _CABLES.get(name)
        if found is None or not found.plugged:
            found = _CABLES[name] = SyncCable(name)
        return found
