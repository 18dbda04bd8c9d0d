"""A GPS receiver without hardware: NMEA written into a pseudo-terminal, for tests and benchmarks.

:class:`PtyReceiver` opens a pseudo-terminal pair; its slave is a serial port like a
USB receiver's (``serial://<path>``), and a thread writes sentences into the master at a
given pace.  :func:`synthetic_epochs` makes the sentences of a car driving a straight
line (GGA and RMC per epoch, with today's date and time, or any other), and
:meth:`PtyReceiver.unplug` closes the master, as pulling the receiver's cable does.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import threading
import time
import tty
from collections.abc import Iterable, Iterator
from contextlib import contextmanager

from evpr_dataset.gps.logger import GpsLogger, GpsState


def with_checksum(body: str) -> str:
    """``$BODY*HH``: a sentence with its XOR checksum."""
    total = 0
    for char in body.encode("ascii"):
        total ^= char
    return f"${body}*{total:02X}"


def _angle(deg: float, width: int, hemispheres: str) -> tuple[str, str]:
    a = abs(deg)
    whole = int(a)
    minutes = (a - whole) * 60
    return f"{whole:0{width}d}{minutes:07.4f}", hemispheres[0 if deg >= 0 else 1]


def synthetic_epochs(*, hz: float = 10.0, start: _dt.datetime | None = None,
                     lat_deg: float = -27.4698, lon_deg: float = 153.0251,
                     speed_mps: float = 10.0, hdop: float = 0.9) -> Iterator[list[str]]:
    """Yield, per epoch (``hz`` a second, from ``start``, default now), its GGA and RMC.

    The car drives due east at ``speed_mps``; altitude 30 m above the geoid, whose
    separation is 40 m.
    """
    t0 = start or _dt.datetime.now(_dt.UTC)
    k = 0
    while True:
        t = t0 + _dt.timedelta(seconds=k / hz)
        east_m = speed_mps * k / hz
        lon = lon_deg + math.degrees(east_m / (6_371_000 * math.cos(math.radians(lat_deg))))
        lat_s, ns = _angle(lat_deg, 2, "NS")
        lon_s, ew = _angle(lon, 3, "EW")
        hms = t.strftime("%H%M%S") + f".{t.microsecond // 10_000:02d}"
        yield [
            with_checksum(f"GPGGA,{hms},{lat_s},{ns},{lon_s},{ew},1,08,{hdop:.1f},30.0,M,"
                          "40.0,M,,"),
            with_checksum(f"GPRMC,{hms},A,{lat_s},{ns},{lon_s},{ew},"
                          f"{speed_mps / (1852 / 3600):.2f},90.0,{t.strftime('%d%m%y')},,,A"),
        ]
        k += 1


class PtyReceiver:
    """Write NMEA into a pseudo-terminal's master; read it at :attr:`path` (module notes).

    Args:
        chunks: what to send, one item (bytes, or lines joined with CR LF) per step.
        interval_s: wall time between steps.

    """

    def __init__(self, chunks: Iterable[bytes | list[str]], *, interval_s: float) -> None:
        self._master, self._slave = os.openpty()
        # Raw: no echo, no CR/LF translation, as a receiver's line is (pyserial sets the
        # same once it opens the port; before then, bytes must not come back as echo).
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._chunks = iter(chunks)
        self._interval_s = interval_s
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.sent = 0  # steps written
        self.done = threading.Event()  # set when every chunk was written
        self._thread = threading.Thread(target=self._run, name="fake-gps", daemon=True)

    def start(self) -> PtyReceiver:
        """Start writing."""
        self._thread.start()
        return self

    def _run(self) -> None:
        # Paced on the clock, not by sleeps alone: a receiver's epochs keep GPS time, so
        # on a busy host the steps come late, but their rate stays as given.
        due = time.monotonic()
        for chunk in self._chunks:
            data = chunk if isinstance(chunk, bytes) else \
                "".join(f"{line}\r\n" for line in chunk).encode("ascii")
            with self._lock:
                if self._master < 0:
                    return
                try:
                    os.write(self._master, data)
                except OSError:
                    return
            self.sent += 1
            due += self._interval_s
            if self._stop.wait(max(0.0, due - time.monotonic())):
                return
        self.done.set()

    def unplug(self) -> None:
        """Stop writing and close the master: reads of the port fail from now on."""
        self._stop.set()
        with self._lock:
            if self._master >= 0:
                os.close(self._master)
                self._master = -1

    def close(self) -> None:
        """Unplug and close the slave too."""
        self.unplug()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        if self._slave >= 0:
            os.close(self._slave)
            self._slave = -1


def log_lines(text: str) -> list[str]:
    """Return the sentences of an NMEA log (comment and blank lines left out)."""
    return [line.strip() for line in text.splitlines() if line.strip().startswith(("$", "!"))]


@contextmanager
def fake_receiver_logger(hz: float) -> Iterator[GpsLogger | None]:
    """Yield a started logger reading a :class:`PtyReceiver` at ``hz`` epochs/s (0: None).

    The receiver sends :func:`synthetic_epochs` from now on; ``record_mock.py --gps-hz``
    records with it.
    """
    if hz <= 0:
        yield None
        return
    rx = PtyReceiver(synthetic_epochs(hz=hz), interval_s=1 / hz)
    gps = GpsLogger(f"serial://{rx.path}?baud=115200").start()
    try:
        deadline = time.monotonic() + 30
        # pyserial empties the input as it opens the port: send only once it is open.
        while gps.state() is GpsState.DISCONNECTED and time.monotonic() < deadline:
            time.sleep(0.01)
        rx.start()
        yield gps
    finally:
        gps.close()
        rx.close()
