"""Places every N metres travelled, from a recording's GNSS fixes (``/gps/fix``).

The travelled distance is the sum of the great-circle steps between successive fixes
(fixes with ``status < 0`` or without a position are skipped); place k (k = 1, 2, …)
is the time at which it reaches ``k·every_m``, linear in time between the two fixes
around it.  Standing still with a wandering fix adds its wander to the distance.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError
from evpr_dataset.groundtruth.geo import haversine_m

Int64Array = npt.NDArray[np.int64]


def valid_fixes(fixes: npt.NDArray[np.void]) -> npt.NDArray[np.void]:
    """Return the fixes with a position (``status >= 0``, finite latitude and longitude)."""
    ok: npt.NDArray[np.bool_] = ((fixes["status"] >= 0) & np.isfinite(fixes["latitude_deg"])
          & np.isfinite(fixes["longitude_deg"]))
    out: npt.NDArray[np.void] = fixes[ok]
    return out


def distance_place_times(fixes: npt.NDArray[np.void], every_m: float) -> Int64Array:
    """Return the times (µs) when the track of ``fixes`` passes each ``every_m`` metres."""
    if not every_m > 0:
        raise EvalError(f"place spacing {every_m} m must be positive")
    f = valid_fixes(fixes)
    if f.size < 2:
        return np.zeros(0, dtype=np.int64)
    t = f["t"].astype(np.float64)
    step = haversine_m(f["latitude_deg"][:-1], f["longitude_deg"][:-1],
                       f["latitude_deg"][1:], f["longitude_deg"][1:])
    travelled = np.concatenate([[0.0], np.cumsum(step)])
    k = np.arange(1, math.floor(travelled[-1] / every_m) + 1, dtype=np.float64)
    # np.interp on the monotone distance; a step of 0 m never holds a crossing.
    out: Int64Array = np.rint(np.interp(k * every_m, travelled, t)).astype(np.int64)
    return out


def recording_place_times(path: Path, every_m: float, *, role: str) -> Int64Array:
    """Places every ``every_m`` metres along recording ``path`` (its ``/gps/fix``).

    Raises:
        EvalError: the recording holds no fixes with a position, or too short a track
            for one place.

    """
    from evpr_dataset.recording import RecordingReader

    with RecordingReader(path) as reader:
        fixes = reader.read_gps()
    if valid_fixes(fixes).size == 0:
        raise EvalError(f"{role} {path} holds no GPS fixes (/gps/fix) to place every "
                        f"{every_m:g} m by; record it with --gps, or drop --every-m to "
                        "answer every --period seconds")
    times = distance_place_times(fixes, every_m)
    if times.size == 0:
        raise EvalError(f"{role} {path}: its GPS track is shorter than {every_m:g} m; "
                        "lower --every-m")
    return times


class DistanceClock:
    """Live places every ``every_m`` metres, from fixes as they arrive (:meth:`add_fix`).

    Has the interface of :class:`~evpr_dataset.localize.core.PlaceClock`; a place is
    known once the fix after its crossing has come, so :meth:`horizon_us` (the last fix's
    time) is the earliest any place still to come can be.
    """

    def __init__(self, every_m: float) -> None:
        if not every_m > 0:
            raise EvalError(f"place spacing {every_m} m must be positive")
        self.every_m = float(every_m)
        self._times: list[int] = []
        self._next = 0
        self._last: tuple[int, float, float] | None = None  # t, lat, lon
        self._travelled = 0.0

    def add_fix(self, t_us: int, latitude_deg: float, longitude_deg: float,
                status: int = 0) -> None:
        """Take the next fix (in time order); add the places its step crosses."""
        if status < 0 or not (math.isfinite(latitude_deg) and math.isfinite(longitude_deg)):
            return
        last = self._last
        self._last = (int(t_us), float(latitude_deg), float(longitude_deg))
        if last is None or t_us <= last[0]:
            return
        step = float(haversine_m(last[1], last[2], latitude_deg, longitude_deg))
        before, self._travelled = self._travelled, self._travelled + step
        k = math.floor(before / self.every_m) + 1
        while k * self.every_m <= self._travelled:
            # The same interpolation as distance_place_times, on this one step.
            frac = (k * self.every_m - before) / step
            self._times.append(round(last[0] + frac * (t_us - last[0])))
            k += 1

    def start(self, first_t_us: int) -> None:
        """Nothing to anchor: places come from the fixes."""

    def peek(self) -> tuple[int, int] | None:
        """``(place index, time)`` of the next place known, None when none is yet."""
        if self._next >= len(self._times):
            return None
        return self._next, self._times[self._next]

    def pop(self) -> None:
        """Move on to the place after."""
        self._next += 1

    def horizon_us(self) -> int | None:
        """Return the earliest time a place not known yet can have (None: no fix yet)."""
        return None if self._last is None else self._last[0]

    @property
    def total(self) -> int | None:
        """None: as many places as the drive lasts."""
        return None
