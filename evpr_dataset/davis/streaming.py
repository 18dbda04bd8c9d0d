"""Interpreter settings while a camera streams: let the reader thread in quickly.

A camera does not wait for the host.  Between two bulk reads only the FPGA's FIFO holds
what the sensor makes, and the driver's reader thread needs the interpreter (the GIL)
to hand a finished transfer over and submit the next one.  Each time it blocks in I/O
another thread (the decoder, the writer packing chunks, an observer) takes the GIL, and
by CPython's default the reader then waits up to a whole switch interval (5 ms) for it
back, two or three times per read.  At the DAVIS346's top rate those waits add up to the
FIFO's few tens of milliseconds and the camera drops events.

:class:`StreamingSettings` is applied by :meth:`Davis346.start
<evpr_dataset.davis.device.Davis346.start>` and undone by ``stop``:

* the switch interval is cut to :data:`SWITCH_INTERVAL_S` (never raised), so a thread
  that asks for the GIL gets it within that long;
* :func:`gc.freeze` moves every object alive at the start (modules, the configuration)
  out of the collector's reach, so a full collection during the recording walks only
  what the recording made.

Both are process-wide and restored when the last streaming camera stops (two cameras of
one rig share them).
"""

from __future__ import annotations

import gc
import sys
import threading

SWITCH_INTERVAL_S = 0.0005
"""The interpreter's switch interval while a camera streams (CPython's default: 5 ms)."""

_lock = threading.Lock()
_users = 0
_saved_interval: float | None = None


class StreamingSettings:
    """The process-wide settings above, applied once and undone once (idempotent)."""

    def __init__(self) -> None:
        self._applied = False

    def apply(self) -> None:
        """Cut the switch interval and freeze the collector's current objects."""
        global _users, _saved_interval
        if self._applied:
            return
        with _lock:
            if _users == 0:
                _saved_interval = sys.getswitchinterval()
                sys.setswitchinterval(min(_saved_interval, SWITCH_INTERVAL_S))
                gc.freeze()
            _users += 1
        self._applied = True

    def restore(self) -> None:
        """Undo :meth:`apply` (when no other camera still streams)."""
        global _users, _saved_interval
        if not self._applied:
            return
        self._applied = False
        with _lock:
            _users -= 1
            if _users == 0:
                if _saved_interval is not None:
                    sys.setswitchinterval(_saved_interval)
                _saved_interval = None
                gc.unfreeze()


def streaming_cameras() -> int:
    """How many cameras have the settings applied now (for tests)."""
    return _users
