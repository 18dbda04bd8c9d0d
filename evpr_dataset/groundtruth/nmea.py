"""GPS tracks from NMEA-0183 logs (consumer dash cameras, USB receivers), via ``pynmea2``.

Only RMC and GGA sentences carry what we need (time, position, fix status, speed); the
others (GSV, GSA, VTG, proprietary) are counted and skipped.  Rules:

* **Void fixes** are dropped: RMC status ``V`` or mode ``N``/``E`` (no fix, dead
  reckoning), GGA quality 0 (invalid) or 6 (estimated), empty positions.  Receivers
  repeat their last position in void fixes, so keeping them would invent a stationary car.
* **Fractional seconds** (``095304.802``) are kept to the µs.
* **Duplicates**: RMC and GGA of the same epoch are merged into one fix (a fix is void if
  either sentence says so); repeated identical sentences are counted and dropped.
* **Dates** come from RMC; GGA-only logs need ``date``.  Times that jump back by more than
  12 h without a new date are taken as a midnight rollover.
* Lines with a wrong checksum are dropped and counted; lines without one are accepted.

Time on the recording clock is ``utc + offset_s`` (the offset between the GPS clock and
the recording clock), or — Brisbane-Event-VPR's convention, where a log is aligned by the
consumer video's start — ``first_fix_us + (utc - utc of the log's first epoch)``.
"""

from __future__ import annotations

import calendar
import datetime as _dt
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pynmea2

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth.geo import haversine_m

KNOT_MPS = 1852.0 / 3600.0
"""One knot in m/s (the international nautical mile is 1852 m)."""

_VOID_RMC_MODES = {"N", "E"}
_VOID_GGA_QUALITY = {0, 6}
_HALF_DAY_US = 12 * 3600 * 1_000_000


@dataclass(frozen=True, eq=False)
class GpsTrack:
    """GPS fixes in time order: ``t_us`` (recording clock), degrees, speed (m/s, NaN unknown)."""

    t_us: npt.NDArray[np.int64]
    lat_deg: npt.NDArray[np.float64]
    lon_deg: npt.NDArray[np.float64]
    speed_mps: npt.NDArray[np.float64]
    source: str = ""

    def __post_init__(self) -> None:
        n = len(self.t_us)
        for name in ("lat_deg", "lon_deg", "speed_mps"):
            if len(getattr(self, name)) != n:
                raise AnnotationError(f"GpsTrack.{name} has {len(getattr(self, name))} values "
                                      f"for {n} fixes")
        if n > 1 and np.any(np.diff(self.t_us) <= 0):
            raise AnnotationError("GpsTrack times must be strictly increasing")

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    def shifted(self, offset_us: int) -> GpsTrack:
        """Return the same track with ``offset_us`` added to every time."""
        return GpsTrack(self.t_us + np.int64(offset_us), self.lat_deg, self.lon_deg,
                        self.speed_mps, self.source)

    def select(self, mask: npt.NDArray[np.bool_]) -> GpsTrack:
        """Return the fixes where ``mask`` is true."""
        return GpsTrack(self.t_us[mask], self.lat_deg[mask], self.lon_deg[mask],
                        self.speed_mps[mask], self.source)

    def between(self, start_us: int | None, end_us: int | None) -> GpsTrack:
        """Return the fixes with ``start_us <= t <= end_us`` (None: open)."""
        mask = np.ones(len(self), dtype=bool)
        if start_us is not None:
            mask &= self.t_us >= start_us
        if end_us is not None:
            mask &= self.t_us <= end_us
        return self.select(mask)

    def positions_at(
        self, t_us: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Interpolate latitude and longitude linearly at ``t_us`` (NaN outside the track)."""
        t = np.asarray(t_us, dtype=np.int64)
        if len(self) == 0:
            nan = np.full(t.shape, np.nan)
            return nan, nan.copy()
        x = (self.t_us - self.t_us[0]).astype(np.float64)
        xt = (t - self.t_us[0]).astype(np.float64)
        lat = np.interp(xt, x, self.lat_deg, left=np.nan, right=np.nan)
        lon = np.interp(xt, x, np.unwrap(self.lon_deg, period=360.0), left=np.nan, right=np.nan)
        lon = (lon + 180.0) % 360.0 - 180.0
        return lat, lon

    def speeds(self) -> npt.NDArray[np.float64]:
        """Speed per fix: the receiver's where known, else from neighbouring fixes (m/s)."""
        out = self.speed_mps.copy()
        missing = ~np.isfinite(out)
        if missing.any() and len(self) > 1:
            d = haversine_m(self.lat_deg[:-1], self.lon_deg[:-1],
                            self.lat_deg[1:], self.lon_deg[1:])
            v = d / (np.diff(self.t_us) / 1e6)
            derived = np.empty(len(self))
            derived[0], derived[-1] = v[0], v[-1]
            derived[1:-1] = (v[:-1] + v[1:]) / 2
            out[missing] = derived[missing]
        return out


@dataclass(frozen=True)
class NmeaReport:
    """What parsing a log found (counts of lines and sentences)."""

    lines: int = 0
    rmc: int = 0
    gga: int = 0
    other_sentences: dict[str, int] = field(default_factory=dict)
    bad_checksum: int = 0
    unparsable: int = 0
    repeated: int = 0
    epochs: int = 0
    void: int = 0
    fixes: int = 0
    first_utc_us: int | None = None
    last_utc_us: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view."""
        return dict(self.__dict__)


@dataclass
class _Epoch:
    t_us: int
    lat: float | None = None
    lon: float | None = None
    speed_mps: float = float("nan")
    void: bool = False
    rmc_pos: bool = False


def _utc_us(date: _dt.date, time: _dt.time) -> int:
    seconds = calendar.timegm((date.year, date.month, date.day, time.hour, time.minute,
                               time.second, 0, 0, 0))
    return seconds * 1_000_000 + time.microsecond


def _time_of_day_us(time: _dt.time) -> int:
    return ((time.hour * 60 + time.minute) * 60 + time.second) * 1_000_000 + time.microsecond


def _day_near(rmc: tuple[_dt.date, int], tod: int) -> _dt.date:
    """Date of a GGA at time of day ``tod`` near an RMC of ``(date, time of day)``."""
    day, rmc_tod = rmc
    if rmc_tod - tod > _HALF_DAY_US:
        return day + _dt.timedelta(days=1)  # midnight passed since the RMC
    if tod - rmc_tod > _HALF_DAY_US:
        return day - _dt.timedelta(days=1)  # the GGA came before midnight
    return day


class _NmeaParser:
    """The state of one pass over an NMEA log: epochs by UTC time, counts, the date so far."""

    def __init__(self, date: _dt.date | None) -> None:
        self.counts: Counter[str] = Counter()
        self.seen: set[str] = set()
        self.epochs: dict[int, _Epoch] = {}
        self.pending_gga: list[Any] = []
        self.last_rmc: tuple[_dt.date, int] | None = None
        self.gga_day: tuple[_dt.date, int] | None = None if date is None else (date, 0)
        self.n_lines = 0

    def epoch(self, t_us: int) -> _Epoch:
        """Return the epoch at UTC ``t_us``, made on first use."""
        ep = self.epochs.get(t_us)
        if ep is None:
            ep = self.epochs[t_us] = _Epoch(t_us)
        return ep

    def add_gga(self, msg: Any, day: _dt.date) -> None:
        """Take one GGA fix of ``day`` (an RMC position at the same epoch wins)."""
        ep = self.epoch(_utc_us(day, msg.timestamp))
        quality = msg.gps_qual
        if quality is None or int(quality) in _VOID_GGA_QUALITY or not msg.lat or not msg.lon:
            ep.void = True
        elif not ep.rmc_pos:
            ep.lat, ep.lon = float(msg.latitude), float(msg.longitude)

    def sentence(self, raw: str) -> tuple[str, Any] | None:
        """Return one line's new RMC or GGA sentence and its kind; count everything else."""
        start = raw.find("$")
        if start < 0:
            return None
        line = raw[start:].strip()
        try:
            msg = pynmea2.parse(line, check="*" in line)
        except pynmea2.ChecksumError:
            self.counts["bad_checksum"] += 1
            return None
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            self.counts["unparsable"] += 1
            return None
        kind = getattr(msg, "sentence_type", type(msg).__name__)
        if kind not in ("RMC", "GGA"):
            self.counts[f"other:{kind}"] += 1
            return None
        self.counts[kind.lower()] += 1
        if line in self.seen:
            self.counts["repeated"] += 1
            return None
        self.seen.add(line)
        if not isinstance(getattr(msg, "timestamp", None), _dt.time):
            self.counts["unparsable"] += 1
            return None
        return kind, msg

    def line(self, raw: str) -> None:
        """Take one line of the log."""
        self.n_lines += 1
        found = self.sentence(raw)
        if found is None:
            return
        kind, msg = found
        tod = _time_of_day_us(msg.timestamp)
        if kind == "RMC":
            self.rmc(msg, tod)
        elif self.last_rmc is not None:
            self.add_gga(msg, _day_near(self.last_rmc, tod))
        elif self.gga_day is not None:
            # GGA-only log: the given date, advanced when the time of day wraps.
            day, prev = self.gga_day
            if prev - tod > _HALF_DAY_US:
                day += _dt.timedelta(days=1)
            self.gga_day = (day, tod)
            self.add_gga(msg, day)
        else:
            self.pending_gga.append(msg)

    def rmc(self, msg: Any, tod: int) -> None:
        """Take one RMC: its fix and speed, and the date for the GGAs waiting for one."""
        if not isinstance(msg.datestamp, _dt.date):
            self.counts["unparsable"] += 1
            return
        self.last_rmc = (msg.datestamp, tod)
        ep = self.epoch(_utc_us(msg.datestamp, msg.timestamp))
        mode = getattr(msg, "mode_indicator", None)
        if msg.status != "A" or mode in _VOID_RMC_MODES or not msg.lat or not msg.lon:
            ep.void = True
        else:
            ep.lat, ep.lon, ep.rmc_pos = float(msg.latitude), float(msg.longitude), True
            if msg.spd_over_grnd is not None:
                ep.speed_mps = float(msg.spd_over_grnd) * KNOT_MPS
        for gga in self.pending_gga:  # GGA lines seen before the first date
            self.add_gga(gga, _day_near(self.last_rmc, _time_of_day_us(gga.timestamp)))
        self.pending_gga.clear()

    def result(self, offset_s: float, first_fix_us: int | None,
               source: str) -> tuple[GpsTrack, NmeaReport]:
        """Return the track of valid fixes in recording time, and the report."""
        epochs, counts = self.epochs, self.counts
        times = sorted(epochs)
        valid = [epochs[t] for t in times if not epochs[t].void and epochs[t].lat is not None]
        t_utc = np.array([e.t_us for e in valid], dtype=np.int64)
        if first_fix_us is not None:
            # Anchored on the log's first epoch, valid or void, as Brisbane-Event-VPR does.
            t_rec = t_utc - np.int64(times[0] if times else 0) + np.int64(first_fix_us)
        else:
            t_rec = t_utc + np.int64(round(offset_s * 1e6))
        track = GpsTrack(
            t_rec, np.array([e.lat for e in valid], dtype=np.float64),
            np.array([e.lon for e in valid], dtype=np.float64),
            np.array([e.speed_mps for e in valid], dtype=np.float64), source,
        )
        report = NmeaReport(
            lines=self.n_lines, rmc=counts["rmc"], gga=counts["gga"],
            other_sentences={k.split(":", 1)[1]: v for k, v in sorted(counts.items())
                             if k.startswith("other:")},
            bad_checksum=counts["bad_checksum"], unparsable=counts["unparsable"],
            repeated=counts["repeated"], epochs=len(epochs), void=len(epochs) - len(valid),
            fixes=len(valid), first_utc_us=times[0] if times else None,
            last_utc_us=times[-1] if times else None,
        )
        return track, report


def parse_nmea(
    text: str, *, offset_s: float = 0.0, first_fix_us: int | None = None,
    date: _dt.date | None = None, source: str = "<nmea>",
) -> tuple[GpsTrack, NmeaReport]:
    """Parse NMEA text into a :class:`GpsTrack` of valid fixes and a :class:`NmeaReport`.

    Args:
        text: the log (one sentence per line; other lines are ignored).
        offset_s: recording time minus GPS (UTC) time, seconds.
        first_fix_us: alternatively, the recording time (µs) of the log's first epoch,
            valid or void (Brisbane-Event-VPR's ``video_beginning``).
        date: UTC date for logs without RMC sentences.
        source: name for messages.

    """
    if first_fix_us is not None and offset_s:
        raise AnnotationError("give either offset_s or first_fix_us, not both")
    parser = _NmeaParser(date)
    for raw in text.splitlines():
        parser.line(raw)
    if parser.pending_gga:
        raise AnnotationError(
            f"{source}: {len(parser.pending_gga)} GGA sentence(s) but no RMC sentence gives "
            "the date; pass the UTC date of the log (--date YYYY-MM-DD)")
    return parser.result(offset_s, first_fix_us, source)


def read_nmea_text(path: str | os.PathLike[str]) -> tuple[Path, str]:
    """Return an NMEA log's path and text (bytes that are not ASCII replaced).

    Raises :class:`AnnotationError` naming the file when it is missing or unreadable.
    """
    p = Path(path)
    if not p.is_file():
        raise AnnotationError(f"NMEA log {p} does not exist or is not a file")
    try:
        return p, p.read_text(encoding="ascii", errors="replace")
    except OSError as exc:
        raise AnnotationError(f"cannot read {p}: {exc.strerror or exc}") from exc


def read_nmea(
    path: str | os.PathLike[str], *, offset_s: float = 0.0, first_fix_us: int | None = None,
    date: _dt.date | None = None,
) -> tuple[GpsTrack, NmeaReport]:
    """Read an NMEA log file; see :func:`parse_nmea`.

    Raises:
        AnnotationError: unreadable file, or a log without any valid fix.

    """
    p, text = read_nmea_text(path)
    track, report = parse_nmea(text, offset_s=offset_s, first_fix_us=first_fix_us, date=date,
                               source=str(p))
    if len(track) == 0:
        raise AnnotationError(
            f"{p}: no valid GPS fix among {report.rmc} RMC and {report.gga} GGA sentences "
            f"({report.void} void, {report.bad_checksum} with a wrong checksum); is it an NMEA "
            "log?")
    return track, report
