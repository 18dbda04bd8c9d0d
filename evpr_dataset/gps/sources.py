"""Where NMEA comes from: a serial receiver (pyserial) or gpsd, named by a URL.

* ``serial:///dev/ttyUSB0?baud=9600`` — a receiver on a serial port or USB-serial
  adapter (baud default 9600, the NMEA 0183 standard rate; many receivers use 4800,
  38400 or 115200).
* ``gpsd://127.0.0.1:2947`` — the gpsd daemon (host and port default to these), asked for
  its devices' raw NMEA with ``?WATCH={"enable":true,"nmea":true}``.

A source's :meth:`~NmeaSource.read` returns the bytes that arrived (``b""`` when none
came within a fraction of a second) and raises ``OSError`` when the receiver is gone;
the logger then closes it and opens it again, once a second, for as long as it takes.
"""

from __future__ import annotations

import contextlib
import socket
from dataclasses import dataclass
from typing import Any, Protocol
from urllib.parse import parse_qs, urlsplit

from evpr_dataset.errors import GpsError

READ_TIMEOUT_S = 0.2
BAUD_RATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
GPSD_PORT = 2947
_FORMS = "serial:///dev/ttyUSB0?baud=9600 or gpsd://127.0.0.1:2947"


@dataclass(frozen=True)
class GpsUrl:
    """A parsed GPS URL: ``kind`` serial (``path``, ``baud``) or gpsd (``host``, ``port``)."""

    kind: str
    text: str
    path: str = ""
    baud: int = 9600
    host: str = "127.0.0.1"
    port: int = GPSD_PORT


def parse_gps_url(text: str) -> GpsUrl:
    """Parse a GPS URL; :class:`GpsError` says what is wrong and shows the accepted forms."""
    parts = urlsplit(text)
    if parts.scheme == "serial":
        return _serial_url(text, parts.path, parse_qs(parts.query))
    if parts.scheme == "gpsd":
        try:
            port = parts.port or GPSD_PORT
        except ValueError:
            raise GpsError(f"GPS URL {text!r}: the port is not a number 1..65535; use "
                           f"{_FORMS}") from None
        if parts.path not in ("", "/") or parts.query:
            raise GpsError(f"GPS URL {text!r}: gpsd URLs take a host and port only; use "
                           "gpsd://HOST:PORT (default gpsd://127.0.0.1:2947)")
        return GpsUrl("gpsd", text, host=parts.hostname or "127.0.0.1", port=port)
    raise GpsError(f"GPS URL {text!r} has an unknown scheme {parts.scheme or '(none)'!r}; "
                   f"use {_FORMS}")


def _serial_url(text: str, path: str, query: dict[str, list[str]]) -> GpsUrl:
    if not path or path == "/":
        raise GpsError(f"GPS URL {text!r} names no port; use serial:///dev/ttyUSB0?baud=9600 "
                       "(three slashes: the port's path follows serial://)")
    unknown = sorted(set(query) - {"baud"})
    if unknown:
        raise GpsError(f"GPS URL {text!r}: unknown option {unknown[0]!r}; serial URLs take "
                       "only ?baud=RATE")
    baud_text = query.get("baud", ["9600"])[-1]
    if not baud_text.isdigit() or int(baud_text) not in BAUD_RATES:
        raise GpsError(f"GPS URL {text!r}: baud={baud_text} is not a serial rate; use one of "
                       f"{', '.join(map(str, BAUD_RATES))}")
    return GpsUrl("serial", text, path=path, baud=int(baud_text))


class NmeaSource(Protocol):
    """A connection to a receiver (see the module notes)."""

    def open(self) -> None:
        """Connect; ``OSError`` when the receiver cannot be reached."""
        ...

    def read(self) -> bytes:
        """Bytes received since the last call (``b""`` after a short wait for none)."""
        ...

    def close(self) -> None:
        """Disconnect (also after a failed open or read)."""
        ...


def open_source(url: GpsUrl) -> NmeaSource:
    """Return the source a parsed URL names (not yet opened)."""
    if url.kind == "serial":
        return SerialSource(url.path, url.baud)
    return GpsdSource(url.host, url.port)


class SerialSource:
    """A receiver on a serial port, read with pyserial (the ``gps`` extra)."""

    def __init__(self, path: str, baud: int) -> None:
        self.path, self.baud = path, baud
        self._port: Any = None

    def open(self) -> None:
        """Open the port (raises ``OSError`` when it is missing or busy)."""
        try:
            import serial
        except ImportError as exc:
            raise GpsError("reading a serial GPS receiver needs pyserial: pip install "
                           "'evpr-dataset[gps]'") from exc
        # SerialException is an OSError: a missing or unplugged port is handled as one.
        self._port = serial.Serial(self.path, self.baud, timeout=READ_TIMEOUT_S)

    def read(self) -> bytes:
        """Return what arrived (waiting up to the read timeout)."""
        port = self._port
        if port is None:
            raise OSError(f"{self.path} is not open")
        data: bytes = port.read(max(1, port.in_waiting))
        return data

    def close(self) -> None:
        """Close the port; errors closing a vanished device are of no interest."""
        if self._port is not None:
            with contextlib.suppress(OSError):
                self._port.close()
            self._port = None


class GpsdSource:
    """gpsd's raw NMEA over its JSON protocol (its own JSON lines are dropped)."""

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self._sock: socket.socket | None = None
        self._partial = b""

    def open(self) -> None:
        """Connect and ask for raw NMEA."""
        sock = socket.create_connection((self.host, self.port), timeout=2.0)
        try:
            sock.sendall(b'?WATCH={"enable":true,"nmea":true}\n')
            sock.settimeout(READ_TIMEOUT_S)
        except OSError:
            sock.close()
            raise
        self._sock, self._partial = sock, b""

    def read(self) -> bytes:
        """Return the NMEA lines that arrived, without gpsd's JSON lines."""
        if self._sock is None:
            raise OSError(f"not connected to gpsd at {self.host}:{self.port}")
        try:
            data = self._sock.recv(65536)
        except TimeoutError:
            return b""
        if not data:
            raise ConnectionError(f"gpsd at {self.host}:{self.port} closed the connection")
        lines = (self._partial + data).split(b"\n")
        self._partial = lines.pop()
        keep = []
        for line in lines:
            if not line.startswith(b"{"):  # gpsd's own JSON reports are not the receiver's
                keep.append(line + b"\n")
        return b"".join(keep)

    def close(self) -> None:
        """Close the connection."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
