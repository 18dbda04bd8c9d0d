"""From a receiver's bytes to NMEA sentences, fixes and clock pairs.

:class:`LineFramer` cuts the byte stream into lines and keeps only well-formed sentences
(``$`` or ``!``, printable ASCII, a correct checksum where one is given); everything
else — noise on the line, what a wrong baud rate makes of the data, a cut-off sentence —
is counted in bytes and dropped.  :class:`SentenceReader` reads the sentences that matter
(GGA, RMC, ZDA) with ``pynmea2``:

* a **fix** per GGA of a valid quality (RMC instead for receivers that send no GGA),
  with altitude above the WGS 84 ellipsoid (GGA's height above the geoid plus its geoid
  separation; NaN when the separation is not given) and a position covariance from
  HDOP: σ = HDOP × the user-equivalent range error of the fix quality
  (:data:`UERE_M`), σ² east and north, (2σ)² up, since vertical dilution is about twice
  the horizontal.  Void fixes (GGA quality 0, 6, 7; RMC status V or mode N/E) give no fix:
  receivers repeat their last position in them.
* a **clock pair** (GPS time, host receive time) per timed sentence once the date is
  known (RMC, ZDA); GGA times take the date of the last RMC/ZDA, across midnight too.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pynmea2

from evpr_dataset.gps.clock import EpochClock, utc_us
from evpr_dataset.samples import GPS_DTYPE

MAX_LINE = 256
"""Longest line kept (NMEA's limit is 82 characters; proprietary sentences run longer)."""

UERE_M = {1: 4.0, 2: 1.0, 3: 4.0, 4: 0.02, 5: 0.5, 8: 4.0, 9: 1.0}
"""User-equivalent range error (m) per GGA fix quality: GPS, DGPS, PPS, RTK fixed, RTK
float, simulation, SBAS (WAAS/EGNOS)."""

_STATUS = {1: 0, 2: 1, 3: 0, 4: 2, 5: 2, 8: 0, 9: 1}
"""GGA quality → ``NavSatStatus.status``: 0 fix, 1 satellite-, 2 ground-based augmentation."""

_SERVICE = {"GP": 1, "GL": 2, "GA": 8, "GB": 4, "BD": 4, "GN": 1}
"""Talker → ``NavSatStatus.service`` (GN, several systems, names none: GPS is assumed)."""

_HALF_DAY_US = 12 * 3600 * 1_000_000
_DAY_US = 2 * _HALF_DAY_US


def checksum_ok(line: bytes) -> bool:
    """Whether a sentence's ``*HH`` checksum (if it has one) matches its body."""
    star = line.rfind(b"*")
    if star < 0:
        return True
    given = line[star + 1:star + 3]
    if len(given) != 2 or star + 3 != len(line):
        return False
    body = line[1:star]
    total = 0
    for byte in body:
        total ^= byte
    try:
        return total == int(given, 16)
    except ValueError:
        return False


class LineFramer:
    """Cut received bytes into sentences; count the bytes that are none."""

    def __init__(self) -> None:
        self._partial = b""
        self.bad_bytes = 0

    def feed(self, chunk: bytes) -> list[str]:
        """Return the complete, well-formed sentences in ``chunk`` (after earlier bytes)."""
        data = self._partial + chunk
        lines = data.split(b"\n")
        self._partial = lines.pop()
        if len(self._partial) > MAX_LINE:  # no line end in sight: noise, or a wrong baud
            self.bad_bytes += len(self._partial)
            self._partial = b""
        out = []
        for raw in lines:
            line = raw.strip(b"\r\x00 ")
            if not line:
                continue
            if _well_formed(line):
                out.append(line.decode("ascii"))
            else:
                self.bad_bytes += len(raw) + 1
        return out


def _well_formed(line: bytes) -> bool:
    if len(line) > MAX_LINE or line[:1] not in (b"$", b"!") or b"," not in line[:12]:
        return False
    if any(b < 0x20 or b > 0x7E for b in line):
        return False
    return checksum_ok(line)


@dataclass(frozen=True)
class Fix:
    """One position fix: a ``GPS_DTYPE`` row's values and its covariance (None: unknown)."""

    t_us: int
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    status: int
    service: int
    covariance: tuple[float, ...] | None

    def row(self) -> np.void:
        """Return the fix as one ``GPS_DTYPE`` record."""
        out = np.zeros(1, dtype=GPS_DTYPE)
        out[0] = (self.t_us, self.latitude_deg, self.longitude_deg, self.altitude_m,
                  self.status, self.service)
        record: np.void = out[0]
        return record


class SentenceReader:
    """The state of one receiver's sentences: date, last fix, clock pairs."""

    def __init__(self) -> None:
        self.clock = EpochClock()
        self.date: tuple[_dt.date, int] | None = None  # last RMC/ZDA date, its time of day
        self.saw_gga = False
        self.last_fix_us: int | None = None
        self.satellites: int | None = None
        self.hdop: float | None = None
        self.unparsable = 0

    def take(self, t_us: int, sentence: str) -> Fix | None:
        """Read one well-formed sentence received at host time ``t_us``; return its fix."""
        kind = sentence[3:6]
        if kind not in ("GGA", "RMC", "ZDA"):
            return None
        try:
            msg = pynmea2.parse(sentence)
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            self.unparsable += 1
            return None
        stamp = getattr(msg, "timestamp", None)
        if not isinstance(stamp, _dt.time):
            return None
        tod = ((stamp.hour * 60 + stamp.minute) * 60 + stamp.second) * 1_000_000 \
            + stamp.microsecond
        if kind == "ZDA":
            self._zda(msg, tod, t_us)
            return None
        if kind == "RMC":
            return self._rmc(msg, tod, t_us, sentence[1:3])
        return self._gga(msg, tod, t_us, sentence[1:3])

    def _pair(self, tod: int, t_us: int) -> None:
        if self.date is None:
            return
        day, day_tod = self.date
        gps = utc_us(day, tod)
        if day_tod - tod > _HALF_DAY_US:
            gps += _DAY_US  # midnight passed since the date was given
        elif tod - day_tod > _HALF_DAY_US:
            gps -= _DAY_US
        self.clock.add(gps, t_us)

    def _zda(self, msg: Any, tod: int, t_us: int) -> None:
        try:
            day = _dt.date(int(msg.year), int(msg.month), int(msg.day))
        except (TypeError, ValueError):
            self.unparsable += 1
            return
        self.date = (day, tod)
        self._pair(tod, t_us)

    def _rmc(self, msg: Any, tod: int, t_us: int, talker: str) -> Fix | None:
        if isinstance(msg.datestamp, _dt.date):
            self.date = (msg.datestamp, tod)
        self._pair(tod, t_us)
        mode = getattr(msg, "mode_indicator", None)
        if msg.status != "A" or mode in ("N", "E") or not msg.lat or not msg.lon:
            return None
        self.last_fix_us = t_us
        if self.saw_gga:
            return None  # the epoch's GGA gives the fix, with altitude and HDOP
        return Fix(t_us, float(msg.latitude), float(msg.longitude), math.nan,
                   1 if mode == "D" else 0, _SERVICE.get(talker, 1), None)

    def _gga(self, msg: Any, tod: int, t_us: int, talker: str) -> Fix | None:
        self.saw_gga = True
        self._pair(tod, t_us)
        self.satellites = _int(msg.num_sats)
        self.hdop = _float(msg.horizontal_dil)
        quality = _int(msg.gps_qual)
        if quality not in _STATUS or not msg.lat or not msg.lon:
            return None
        self.last_fix_us = t_us
        alt, sep = _float(msg.altitude), _float(msg.geo_sep)
        altitude = alt + sep if alt is not None and sep is not None else math.nan
        cov = None
        if self.hdop is not None and self.hdop > 0:
            sigma = self.hdop * UERE_M[quality]
            h, v = sigma * sigma, 4 * sigma * sigma
            cov = (h, 0.0, 0.0, 0.0, h, 0.0, 0.0, 0.0, v)
        return Fix(t_us, float(msg.latitude), float(msg.longitude), altitude, _STATUS[quality],
                   _SERVICE.get(talker, 1), cov)


def _float(value: Any) -> float | None:
    try:
        return None if value in (None, "") else float(value)
    except (TypeError, ValueError):
        return None


def _int(value: Any) -> int | None:
    try:
        return None if value in (None, "") else int(value)
    except (TypeError, ValueError):
        return None

