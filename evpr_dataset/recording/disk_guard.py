"""Stopping a recording before its disk is full: :class:`DiskGuard`.

A recorder that runs until the disk is full finds out when a write fails, in the middle
of a chunk: the file is then unfinished and the summary cannot be written.  The guard
reads the free space of the recording's file system every time the capture polls it
(once per batch: one ``statvfs`` call, about a microsecond) and asks for a stop while a
margin is still free, so the capture ends as it does on Ctrl-C: everything received is
written and the file finished, with room for the last chunk and the summary.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

from evpr_dataset.errors import RecordingError

DEFAULT_MIN_FREE_BYTES = 256 * 1024**2
"""Default margin: seconds of the camera's highest rate, its queue, a chunk and the summary."""


def free_bytes(path: str | os.PathLike[str]) -> int:
    """Bytes free for an unprivileged writer on the file system holding ``path``."""
    return shutil.disk_usage(path).free


def _existing(path: Path) -> Path:
    """``path`` or its nearest existing ancestor (a recording's file may not exist yet)."""
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _mib(n: int) -> str:
    return f"{n / 1024**2:.1f} MiB"


class DiskGuard:
    """Ask a capture to stop while ``min_free_bytes`` are still free beside ``path``.

    Pass :meth:`requested` as (part of) :func:`~evpr_dataset.davis.capture`'s
    ``stop_requested``.  ``min_free_bytes = 0`` turns the guard off.  ``free`` (free bytes
    of a path) is injectable for tests.
    """

    def __init__(self, path: str | os.PathLike[str], min_free_bytes: int, *,
                 free: Callable[[Path], int] = free_bytes) -> None:
        if min_free_bytes < 0:
            raise RecordingError(f"the free-space margin {min_free_bytes} bytes is negative")
        self.path = Path(path)
        self.min_free_bytes = int(min_free_bytes)
        self._free = free
        self.tripped = False
        self.free_at_stop: int | None = None

    def free_now(self) -> int:
        """Free bytes on the recording's file system now."""
        return int(self._free(_existing(self.path)))

    def check_start(self) -> None:
        """Refuse to start (RecordingError) when less than the margin is free already."""
        if self.min_free_bytes == 0:
            return
        free = self.free_now()
        if free < self.min_free_bytes:
            raise RecordingError(
                f"only {_mib(free)} free on the disk of {self.path}, less than the "
                f"{_mib(self.min_free_bytes)} the recording keeps free; free some space, "
                "record elsewhere, or lower --min-free")

    def requested(self) -> bool:
        """Whether the recording must stop now (free space under the margin); stays true."""
        if self.tripped:
            return True
        if self.min_free_bytes == 0:
            return False
        free = self.free_now()
        if free < self.min_free_bytes:
            self.tripped = True
            self.free_at_stop = free
        return self.tripped

    def message(self) -> str:
        """Say what happened, for stderr, once the guard has tripped."""
        free = self.free_at_stop if self.free_at_stop is not None else self.free_now()
        return (f"the disk of {self.path} is nearly full ({_mib(free)} free, margin "
                f"{_mib(self.min_free_bytes)}): stopped recording; {self.path} is complete")
