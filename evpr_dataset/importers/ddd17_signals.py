"""DDD-17's vehicle signals: units, state codes, channel names, GPS fixes, merged writing.

The DDD-17 recorder logs each OpenXC vehicle signal as its own HDF5 group (``data``
``(M, 2)`` float rows ``[host µs, value]`` and ``timestamp`` ``(M,)``, the host's Unix time
when the message arrived); :func:`~evpr_dataset.importers.ddd17.import_ddd17` writes each
to its channel ``/vehicle/<name>`` through :class:`VehicleSignals`, which also joins
latitude and longitude into ``/gps/fix`` fixes (:func:`pair_gps`).
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvprError
from evpr_dataset.importers.common import ImporterError, time_range
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.recording.channels import SIGNAL_NAME, SIGNAL_PREFIX
from evpr_dataset.recording.merge import TimeMerge, time_pieces
from evpr_dataset.samples import empty_gps

SIGNAL_ROWS_PER_READ = 65536
DEFAULT_GPS_PAIR_US = 250_000
"""Largest gap between a latitude and its longitude sample that still makes one fix.

OpenXC sends the two as back-to-back messages about once a second, so a pair is a few ms
apart and the neighbouring fix about 1 s away."""

# OpenXC units of the signals the DDD-17 recorder stores (openxcplatform.com data set
# page).  The recorder (ddd20-utils record.py) stores every value as float64: booleans as
# 0/1, and the text states through its own tables (STATE_CODES); a state missing from
# its table was stored as NaN, its text lost.
SIGNAL_UNITS = {
    "accelerator_pedal_position": "%", "brake_pedal_status": "bool",
    "engine_speed": "rpm", "fine_odometer_since_restart": "km",
    "fuel_consumed_since_restart": "L", "fuel_level": "%", "headlamp_status": "bool",
    "high_beam_status": "bool", "ignition_status": "state code",
    "lateral_acceleration": "m/s^2", "latitude": "deg", "longitude": "deg",
    "longitudinal_acceleration": "m/s^2", "odometer": "km", "parking_brake_status": "bool",
    "steering_wheel_angle": "deg", "torque_at_transmission": "N m",
    "transmission_gear_position": "state code", "gear_lever_position": "state code",
    "vehicle_speed": "km/h", "windshield_wiper_status": "bool",
}
_GEAR_CODES = {"park": -2, "reverse": -1, "neutral": 0, "first": 1, "second": 2, "third": 3,
               "fourth": 4, "fifth": 5, "sixth": 6, "seventh": 7, "eighth": 8}
STATE_CODES: dict[str, dict[str, int]] = {
    "ignition_status": {"off": 0, "accessory": 1, "run": 2, "start": 3},
    "transmission_gear_position": _GEAR_CODES,
    "gear_lever_position": _GEAR_CODES,
}
"""The DDD-17 recorder's numbers for OpenXC's text states (kept in the metadata)."""


def is_signal_group(group: h5py.Group) -> bool:
    """Whether ``group`` has a signal's layout: ``data`` (M, 2) and ``timestamp`` (M,)."""
    data, ts = group.get("data"), group.get("timestamp")
    return (
        isinstance(data, h5py.Dataset) and isinstance(ts, h5py.Dataset)
        and data.ndim == 2 and data.shape[1] == 2 and ts.ndim == 1
        and data.shape[0] == ts.shape[0] and set(group.keys()) == {"data", "timestamp"}
    )


def signal_rows(f: h5py.File, name: str) -> int:
    """Rows of a signal that were written (the rest of the grown dataset is zero)."""
    ts = f[name]["timestamp"]
    return sum(int(np.count_nonzero(ts[lo : lo + 65536])) for lo in range(0, ts.shape[0], 65536))


def default_signals_path(target: Path) -> Path:
    """Where ``signals_csv=True`` puts the CSV copy: ``OUT.vehicle.csv`` beside ``OUT.mcap``."""
    return target.with_name(target.stem + ".vehicle.csv")


def signal_channel_name(group: str) -> str | None:
    """Return the ``/vehicle/<name>`` channel name of a signal group (``None``: none fits).

    DDD-17's group names already are OpenXC's lower-case names; others are lower-cased,
    with every other character turned into ``_`` and ``s_`` put before a leading digit.
    """
    name = re.sub(r"[^a-z0-9_]", "_", group.lower())
    if name and not name[0].isalpha():
        name = "s_" + name
    name = name[:64]
    return name if SIGNAL_NAME.match(name) else None


def signal_blocks(
    f: h5py.File, name: str
) -> Iterator[tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]]:
    """Yield ``(host µs, value)`` blocks of the rows of a signal that were written."""
    ts_ds, data_ds = f[name]["timestamp"], f[name]["data"]
    for lo in range(0, ts_ds.shape[0], SIGNAL_ROWS_PER_READ):
        ts = np.asarray(ts_ds[lo : lo + SIGNAL_ROWS_PER_READ], dtype=np.int64)
        values = np.asarray(data_ds[lo : lo + SIGNAL_ROWS_PER_READ, 1], dtype=np.float64)
        keep = ts != 0  # rows past the last one written
        if np.any(keep):
            yield ts[keep], values[keep]


def _signal_series(f: h5py.File, name: str) -> tuple[npt.NDArray[np.int64],
                                                     npt.NDArray[np.float64]]:
    blocks = list(signal_blocks(f, name))
    if not blocks:
        return np.zeros(0, np.int64), np.zeros(0, np.float64)
    return (np.concatenate([b[0] for b in blocks]), np.concatenate([b[1] for b in blocks]))


def _nearest(t: npt.NDArray[np.int64], other: npt.NDArray[np.int64]) -> npt.NDArray[np.intp]:
    """Index in sorted ``other`` of the sample nearest each of ``t`` (ties: the earlier)."""
    right = np.clip(np.searchsorted(other, t, side="left"), 0, other.size - 1)
    left = np.clip(right - 1, 0, other.size - 1)
    take_left = np.abs(t - other[left]) <= np.abs(other[right] - t)
    return np.where(take_left, left, right)


def pair_gps(
    lat_t: npt.ArrayLike, lat: npt.ArrayLike, lon_t: npt.ArrayLike, lon: npt.ArrayLike, *,
    max_gap_us: int = DEFAULT_GPS_PAIR_US,
) -> tuple[npt.NDArray[np.void], int, int]:
    """Join DDD-17's separate latitude and longitude samples into GNSS fixes.

    The recorder logs OpenXC's ``latitude`` and ``longitude`` as two messages, each stamped
    with the host time it arrived.  A latitude and a longitude sample form one fix when
    each is the other's nearest sample in time (ties go to the earlier one) and they are
    at most ``max_gap_us`` apart.  The fix is stamped with the later of the two (the fix
    is complete when its second half arrives); altitude is unknown (NaN); status is 0
    (fix) when both values are finite, else -1 (no fix); service 1 (GPS).

    Returns ``(fixes sorted by time, unpaired latitudes, unpaired longitudes)``.
    """
    if max_gap_us < 0:
        raise ImporterError(
            f"GPS pairing gap {max_gap_us} µs must not be negative; pass e.g. 250000"
        )
    at, av = np.asarray(lat_t, np.int64), np.asarray(lat, np.float64)
    bt, bv = np.asarray(lon_t, np.int64), np.asarray(lon, np.float64)
    oa, ob = np.argsort(at, kind="stable"), np.argsort(bt, kind="stable")
    at, av, bt, bv = at[oa], av[oa], bt[ob], bv[ob]
    if at.size == 0 or bt.size == 0:
        return empty_gps(), int(at.size), int(bt.size)
    near_b = _nearest(at, bt)
    near_a = _nearest(bt, at)
    ia = np.flatnonzero((near_a[near_b] == np.arange(at.size))
                        & (np.abs(bt[near_b] - at) <= max_gap_us))
    ib = near_b[ia]
    fixes = empty_gps(ia.size)
    fixes["t"] = np.maximum(at[ia], bt[ib])
    fixes["latitude_deg"] = av[ia]
    fixes["longitude_deg"] = bv[ib]
    fixes["status"] = np.where(np.isfinite(av[ia]) & np.isfinite(bv[ib]), 0, -1)
    fixes["service"] = 1
    fixes = fixes[np.argsort(fixes["t"], kind="stable")]
    return fixes, int(at.size - ia.size), int(bt.size - ia.size)


class VehicleSignals:
    """A drive's vehicle signals and GNSS fixes, written merged by time with its camera data.

    Signals are read in blocks and cut into pieces spanning at most
    :data:`~evpr_dataset.recording.merge.MERGE_SPAN_US`; the caller calls
    :meth:`write_before` before writing camera data, so the recording is in log-time order
    whatever the drive's length, and :meth:`finish` at the end.
    """

    def __init__(self, f: h5py.File, groups: list[str], src: Path, writer: RecordingWriter,
                 *, signals: bool, gps: bool, gps_pair_us: int) -> None:
        self.src = src
        self.writer = writer
        self.signal_groups = groups if signals else []
        self.left_out: list[str] = [] if signals else list(groups)
        """Signal groups not written (all of them without ``signals``)."""
        self.notes: list[str] = []
        """What :meth:`finish` found worth saying (groups left out, NaN values, GPS)."""
        # group -> channel name, and [rows, NaN values, first µs, last µs] written;
        # group -> why it was left out.
        self._names: dict[str, str] = {}
        self._rows: dict[str, list[Any]] = {}
        self._why: dict[str, str] = {}
        self._gps_note = ""
        streams: list[Iterator[tuple[int, tuple[str, Any, Any]]]] = []
        for group in self.signal_groups:
            name = signal_channel_name(group)
            if name is None or name in self._names.values():
                self.left_out.append(group)
                same = [g for g, n in self._names.items() if n == name]
                self._why[group] = (f"its channel name would be {name!r}, as for group "
                                    f"{same[0]!r}" if same
                                    else "no channel name can be made of it")
                continue
            self._names[group] = name
            self._rows[group] = [0, 0, None, None]
            streams.append(self._signal_pieces(f, group))
        self.gps: dict[str, Any] | None = None
        """The ``gps`` entry of the ``vehicle_signals`` record (None: no fixes made)."""
        if gps and "latitude" in groups and "longitude" in groups:
            lat_t, lat = _signal_series(f, "latitude")
            lon_t, lon = _signal_series(f, "longitude")
            fixes, lone_lat, lone_lon = pair_gps(lat_t, lat, lon_t, lon, max_gap_us=gps_pair_us)
            self.gps = {
                "channel": "/gps/fix", "fixes": int(fixes.size),
                "unpaired_latitude": lone_lat, "unpaired_longitude": lone_lon,
                "max_gap_us": gps_pair_us,
                "rule": "a latitude and a longitude sample that are each other's "
                "nearest in time and at most max_gap_us apart form one fix, stamped "
                "with the later of the two; altitude unknown (NaN)",
            }
            if lone_lat or lone_lon:
                self._gps_note = (
                    f"GPS: {lone_lat} latitude and {lone_lon} longitude samples had no "
                    f"partner within {gps_pair_us} µs and made no fix"
                    + (" (they stay on the /vehicle/ channels)" if signals else ""))
            streams.append((int(fixes["t"][lo]), ("", fixes[lo:hi], None))
                           for lo, hi in time_pieces(fixes["t"]))
        self._merge = TimeMerge(streams)

    @staticmethod
    def _signal_pieces(f: h5py.File, group: str) -> Iterator[tuple[int, tuple[str, Any, Any]]]:
        for ts, values in signal_blocks(f, group):
            for lo, hi in time_pieces(ts):
                yield int(ts[lo]), (group, ts[lo:hi], values[lo:hi])

    @property
    def gps_fixes(self) -> int:
        """GNSS fixes made of latitude and longitude."""
        return 0 if self.gps is None else int(self.gps["fixes"])

    @property
    def signal_samples(self) -> int:
        """Signal samples written so far."""
        return sum(int(rows[0]) for rows in self._rows.values())

    def write_before(self, t_us: int | None) -> None:
        """Write the signal samples and fixes timed before ``t_us`` (``None``: all)."""
        for group, t, values in self._merge.before(t_us):
            if not group:
                self.writer.write_gps(t)
                continue
            try:
                self.writer.write_signal(self._names[group], t, values,
                                         unit=SIGNAL_UNITS.get(group, "unknown"))
            except EvprError as exc:
                raise ImporterError(f"{self.src}, signal {group!r}: {exc}") from None
            rows = self._rows[group]
            rows[0] += int(t.size)
            rows[1] += int(np.count_nonzero(np.isnan(values)))
            rows[2], rows[3] = time_range(rows[2], rows[3], t)

    def finish(self) -> dict[str, Any]:
        """Write what is left; return the ``signals`` and ``gps`` entries of the record.

        Also adds to :attr:`notes` a line per signal group left out or with NaN values, and
        one on unpaired GPS halves.
        """
        self.write_before(None)
        record: dict[str, Any] = {}
        if self.signal_groups:
            meta: dict[str, Any] = {}
            for group in self.signal_groups:
                if group in self._why:
                    self.notes.append(f"vehicle signal group {group!r} was not imported: "
                                      f"{self._why[group]}")
                    continue
                count, nans, first, last = self._rows[group]
                unit = SIGNAL_UNITS.get(group, "unknown")
                entry: dict[str, Any] = {"channel": SIGNAL_PREFIX + self._names[group],
                                         "rows": count, "first_us": first, "last_us": last,
                                         "unit": unit}
                if group in STATE_CODES:
                    entry["codes"] = STATE_CODES[group]
                if nans:
                    entry["nan_values"] = nans
                    self.notes.append(
                        f"signal {group}: {nans} values are NaN (states the recorder had no "
                        "code for; their text was not stored)" if unit == "state code" else
                        f"signal {group}: {nans} values are NaN in the source")
                meta[group] = entry
            record["signals"] = meta
        if self.gps is not None:
            record["gps"] = self.gps
            if self._gps_note:
                self.notes.append(self._gps_note)
        return record


def write_signals_csv(f: h5py.File, signals: list[str], path: Path) -> None:
    """Write the rows of the signal groups ``signals`` to ``path`` (``t_us,signal,value``)."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow(["t_us", "signal", "value"])
        for name in signals:
            for ts, values in signal_blocks(f, name):
                out.writerows(zip(ts.tolist(), [name] * ts.size,
                                  [repr(v) if math.isfinite(v) else str(v)
                                   for v in values.tolist()], strict=True))
