"""Fault injection for the mocked DAVIS346: what goes wrong, when, and how it looks.

:class:`Faults` says which faults to inject; :class:`FaultTable` decides, read by read
and step by step, when each one strikes.  Every random choice comes from the table's one
generator, seeded by the camera's seed, so a faulty stream is as reproducible as a clean
one.  USB-level failures surface as ``usb.core.USBError`` with libusb's codes and errno
values (:func:`usb_error`), as pyusb raises them from real hardware.
"""

from __future__ import annotations

import errno
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

U16 = npt.NDArray[np.uint16]

UsbFailure = Literal["access", "nodev", "busy", "pipe", "io", "timeout"]

_CODES: dict[UsbFailure, tuple[int, int]] = {
    "access": (-3, errno.EACCES), "nodev": (-4, errno.ENODEV), "busy": (-6, errno.EBUSY),
    "pipe": (-9, errno.EPIPE), "io": (-1, errno.EIO), "timeout": (-7, errno.ETIMEDOUT),
}
"""libusb's error code and the errno pyusb reports with it."""

_MESSAGES: dict[UsbFailure, str] = {
    "access": "Access denied (insufficient permissions)",
    "nodev": "No such device (it may have been disconnected)",
    "busy": "Resource busy",
    "pipe": "Pipe error",
    "io": "Input/output error",
    "timeout": "Operation timed out",
}
"""libusb's text for each failure."""

_WRAP_WORD = 0x7001
"""A timestamp-wrap word, as the storms insert it (reference §4)."""


def usb_error(kind: UsbFailure, message: str | None = None) -> Exception:
    """Return the ``usb.core.USBError`` libusb's ``kind`` gives (``USBTimeoutError``: timeouts).

    ``message`` replaces libusb's text where the mock knows more.
    """
    # Imported here so the model itself stays usable without pyusb installed.
    import usb.core

    code, err = _CODES[kind]
    cls = usb.core.USBTimeoutError if kind == "timeout" else usb.core.USBError
    exc: Exception = cls(_MESSAGES[kind] if message is None else message, code, err)
    return exc


@dataclass(frozen=True)
class Faults:
    """Faults to inject.  Counts are per bulk read unless a unit says otherwise."""

    access_denied: bool = False
    busy: bool = False
    disconnect_after_reads: int | None = None
    stall_every: int = 0
    timeout_every: int = 0
    short_reads: bool = False
    odd_reads: bool = False
    garbage_per_s: float = 0.0
    wrap_storm_per_s: float = 0.0
    reset_storm_per_s: float = 0.0
    debug_message: bool = True


class FaultTable:
    """When each of :class:`Faults` strikes, drawn from one seeded generator.

    The draws happen in the order the camera asks, which is the stream's order, so the
    same seed and the same host requests give the same faults.
    """

    def __init__(self, faults: Faults, seed: int) -> None:
        self.faults = faults
        self._rng = np.random.default_rng([seed, 0xFA17])

    def on_read(self, reads: int) -> Literal["nodev", "stall", "timeout"] | None:
        """How bulk read number ``reads`` (counting from 1) fails, if it does.

        ``"nodev"``: the cable is pulled from now on; ``"stall"``: the endpoint halts;
        ``"timeout"``: this one read times out.
        """
        f = self.faults
        if f.disconnect_after_reads is not None and reads > f.disconnect_after_reads:
            return "nodev"
        if f.stall_every and reads % f.stall_every == 0:
            return "stall"
        if f.timeout_every and reads % f.timeout_every == 0:
            return "timeout"
        return None

    def cut(self, n: int) -> int:
        """How many of ``n`` ready bytes a read returns (short and odd reads cut it)."""
        f = self.faults
        if f.short_reads and n > 2:
            n = int(self._rng.integers(1, n // 2 + 1)) * 2
        if f.odd_reads and n > 1:
            n = int(self._rng.integers(0, (n - 1) // 2 + 1)) * 2 + 1
        return n

    def reset_due(self, step_us: int) -> bool:
        """Whether the device resets its timestamps during a step of ``step_us``."""
        rate = self.faults.reset_storm_per_s
        return bool(rate) and bool(self._rng.random() < rate * step_us / 1e6)

    @property
    def corrupts_words(self) -> bool:
        """Whether words are inserted into the stream (garbage or wrap storms)."""
        return bool(self.faults.garbage_per_s or self.faults.wrap_storm_per_s)

    def inject(self, words: U16, step_us: int) -> U16:
        """Insert the garbage and extra wrap words a step of ``step_us`` carries."""
        f = self.faults
        if not self.corrupts_words:
            return words
        extra: list[tuple[int, int]] = []
        for rate, garbage in ((f.garbage_per_s, True), (f.wrap_storm_per_s, False)):
            if rate:
                for _ in range(int(self._rng.poisson(rate * step_us / 1e6))):
                    word = int(self._rng.integers(0, 1 << 16)) if garbage else _WRAP_WORD
                    extra.append((int(self._rng.integers(0, words.size + 1)), word))
        if not extra:
            return words
        extra.sort()
        pos = np.array([p for p, _ in extra], dtype=np.intp)
        vals = np.array([v for _, v in extra], dtype=np.uint16)
        return np.insert(words, pos, vals)
