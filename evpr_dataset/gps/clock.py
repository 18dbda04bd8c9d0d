"""The GPS clock against the host's: offset and drift, fitted over a drive.

Every NMEA sentence is stamped with the host time it was received at; the ones that say
what time it is (GGA, RMC, ZDA: a time of day, with the date from RMC or ZDA) pair GPS
time with host time.  Per GPS epoch only the earliest host stamp is kept: the receiver
sends an epoch's sentences one after the other over a slow line, so the first is the
one least delayed after the epoch itself.

The fit is ``host = gps + offset + drift * (gps - reference)``, a straight line through
those pairs, made robust by trimming: least squares, then points farther than
:data:`TRIM_SIGMAS` robust standard deviations (1.4826 MAD) from the line are left out
and the line fitted again, until nothing changes (at most :data:`MAX_ROUNDS` times).
Outliers are real: a USB hub or a busy host delays a sentence by many milliseconds now
and then, never makes one early.  The offset includes the receiver's mean output delay
(tens of ms for a 9600-baud receiver); what it corrects is the host clock's difference
from UTC and its drift, which NTP-less field laptops show as seconds and ppm.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.groundtruth.nmea import GpsTrack

TRIM_SIGMAS = 4.0
MAX_ROUNDS = 10
_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class ClockFit:
    """GPS time to host (recording) time: ``host = gps + offset_us + drift_ppm·1e-6·(gps − ref)``.

    Attributes:
        offset_us: host minus GPS time at ``reference_gps_us``, µs.
        drift_ppm: how fast the host clock runs against GPS time, parts per million.
        reference_gps_us: the GPS time (µs since the Unix epoch, UTC) the offset holds at,
            the first epoch's.
        epochs: GPS epochs paired with a host time.
        used: those the trimmed fit kept.
        residual_rms_us, residual_max_us: of the kept epochs around the line.
        span_s: GPS time from the first epoch to the last.

    """

    offset_us: float
    drift_ppm: float
    reference_gps_us: int
    epochs: int
    used: int
    residual_rms_us: float
    residual_max_us: float
    span_s: float

    def to_host_us(self, gps_us: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Map GPS times (µs since the Unix epoch) to host times, rounded to the µs."""
        g = np.asarray(gps_us, dtype=np.int64)
        dx = (g - np.int64(self.reference_gps_us)).astype(np.float64)
        return g + np.rint(self.offset_us + self.drift_ppm * 1e-6 * dx).astype(np.int64)

    def apply(self, track: GpsTrack) -> GpsTrack:
        """Return a track whose times are GPS (UTC) times, moved onto the host clock."""
        return GpsTrack(self.to_host_us(track.t_us), track.lat_deg, track.lon_deg,
                        track.speed_mps, track.source)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the recording's ``evpr.gps`` metadata keeps it as ``clock``)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ClockFit:
        """Read the form :meth:`to_dict` writes."""
        return cls(offset_us=float(data["offset_us"]), drift_ppm=float(data["drift_ppm"]),
                   reference_gps_us=int(data["reference_gps_us"]), epochs=int(data["epochs"]),
                   used=int(data["used"]), residual_rms_us=float(data["residual_rms_us"]),
                   residual_max_us=float(data["residual_max_us"]), span_s=float(data["span_s"]))


def fit_clock(gps_us: npt.ArrayLike, host_us: npt.ArrayLike) -> ClockFit | None:
    """Fit host time against GPS time (module notes); None without any pair.

    One epoch gives the offset alone (drift 0); so do epochs that span less than a
    second, over which a drift cannot be told from the receiver's jitter.
    """
    g = np.asarray(gps_us, dtype=np.int64)
    h = np.asarray(host_us, dtype=np.int64)
    if g.size == 0:
        return None
    order = np.argsort(g, kind="stable")
    g, h = g[order], h[order]
    ref = int(g[0])
    x = (g - ref).astype(np.float64)
    y = (h - g).astype(np.float64)  # host minus GPS: the offset at each epoch
    span_s = float(x[-1]) / 1e6
    keep = np.ones(g.size, dtype=bool)
    with_drift = span_s >= 1.0 and g.size >= 3
    a, b = _line(x, y, keep, with_drift)
    for _ in range(MAX_ROUNDS):
        r = y - (a + b * x)
        # Around the median: the first line, pulled by the outliers, misses the others.
        centre = float(np.median(r[keep]))
        mad = float(np.median(np.abs(r[keep] - centre)))
        # A MAD of 0 (most points exactly on the line) keeps only those: 1 µs floor.
        limit = TRIM_SIGMAS * _MAD_TO_SIGMA * max(mad, 1.0)
        new = np.abs(r - centre) <= limit
        if new.sum() < 2 or np.array_equal(new, keep):
            break
        keep = new
        a, b = _line(x, y, keep, with_drift)
    r = (y - (a + b * x))[keep]
    return ClockFit(offset_us=a, drift_ppm=b * 1e6, reference_gps_us=ref, epochs=int(g.size),
                    used=int(keep.sum()), residual_rms_us=float(np.sqrt(np.mean(r * r))),
                    residual_max_us=float(np.max(np.abs(r))), span_s=span_s)


def _line(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64], keep: npt.NDArray[np.bool_],
          with_drift: bool) -> tuple[float, float]:
    """Least-squares ``y = a + b x`` over ``keep`` (``b = 0`` without drift)."""
    xs, ys = x[keep], y[keep]
    if not with_drift:
        return float(np.mean(ys)), 0.0
    xm = float(np.mean(xs))
    dx = xs - xm
    b = float(np.dot(dx, ys - np.mean(ys)) / np.dot(dx, dx))
    return float(np.mean(ys)) - b * xm, b


class EpochClock:
    """Collects (GPS epoch, earliest host receive time) pairs from timed sentences."""

    def __init__(self) -> None:
        self._first_host: dict[int, int] = {}

    def add(self, gps_us: int, host_us: int) -> None:
        """Pair one sentence's GPS time with the host time it arrived at."""
        known = self._first_host.get(gps_us)
        if known is None or host_us < known:
            self._first_host[gps_us] = host_us

    def __len__(self) -> int:
        return len(self._first_host)

    def fit(self) -> ClockFit | None:
        """Fit the clock over every epoch so far (:func:`fit_clock`)."""
        g = np.fromiter(self._first_host.keys(), dtype=np.int64, count=len(self._first_host))
        h = np.fromiter(self._first_host.values(), dtype=np.int64, count=len(self._first_host))
        return fit_clock(g, h)


def fit_sentences(sentences: Iterable[tuple[int, str]]) -> ClockFit | None:
    """Fit the clock from ``(host_us, sentence)`` pairs, e.g. a recording's ``/gps/nmea``."""
    from evpr_dataset.gps.sentences import SentenceReader

    reader = SentenceReader()
    for t_us, text in sentences:
        reader.take(t_us, text)
    return reader.clock.fit()


def utc_us(day: _dt.date, tod_us: int) -> int:
    """µs since the Unix epoch of a UTC date and a time of day in µs."""
    midnight = _dt.datetime(day.year, day.month, day.day, tzinfo=_dt.UTC)
    return int(midnight.timestamp()) * 1_000_000 + tod_us
