"""The GPS ground truth of Brisbane-Event-VPR's public code (Fischer & Milford, RA-L 2020).

The dataset's public code does not use the paper's hand-made correspondences; it reads
the consumer camera's NMEA log and matches fixes between traverses.  This module
implements those published rules (``reference/vpr.md`` §1.1, ``ecosystem.md`` §1.13),
which differ from the project's own GPS ground truth (:mod:`.nmea`, :mod:`.gps`: void
fixes dropped, RMC and GGA merged, fractional seconds, a projection onto the reference
track).  Use these to reproduce the published numbers and the project's own otherwise.

**Reader** (:func:`read_fischer_gps`), line by line, in file order:

* GSV, VTG and GSA sentences are skipped; so are lines that do not parse as NMEA or
  whose checksum is wrong, and sentences without a position (choice: the published
  rules name only GSV/VTG/GSA; any other sentence without latitude and longitude, e.g.
  ZDA or TXT, cannot give a fix and is skipped too).  Every sentence with a position
  counts, whatever its kind (RMC, GGA, GLL) and whatever its fix status: the rules
  look at the position only, so a void RMC that repeats a position is a fix like any
  other (and usually dropped by the next rule).
* a fix is dropped when its latitude or its longitude is zero;
* it is kept only when **both** its latitude and its longitude differ from the last
  kept fix's **and** the step from that fix, ``hypot(Δlat, Δlon)`` in degrees, is
  greater than :data:`MIN_STEP_DEG` (1e-4°, about 11 m); the first non-zero fix is
  kept (there is no previous one);
* its time is the whole seconds of its UTC time of day minus those of the first kept
  fix (fractions of a second are truncated, as ``hour·3600 + minute·60 + second`` does;
  choice: a time of day earlier than the previous kept fix's by more than 12 h is read
  as the next day, so a log that crosses midnight UTC keeps counting up).

**Matching** (:func:`match_fixes`): each query fix gets the nearest reference fix
(Euclidean distance in degrees) inside a search window: for the first
:data:`FIRST_QUERIES` (6) query fixes the window is the first quarter of the reference
fixes (``ref[: max(1, n_ref // 4)]``); for every later query fix ``i`` it starts at the
match of query fix ``i - BACK_STEPS`` (5 steps back) and, a choice where the published
description says only where it starts, runs to the end of the reference.  Ties go to the
earliest reference fix.

**Times.** A fix's time on the bag's clock is its time plus the traverse's
``video_beginning`` (the time of the consumer video's first frame on the bag's clock),
from one of the catalog's offset tables.  Query fix ``i`` and its reference match make
place ``i`` of the :class:`~evpr_dataset.groundtruth.table.GroundTruth` (method
``"gps"``).
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pynmea2

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth.geo import haversine_m
from evpr_dataset.groundtruth.identity import RecordingIdentity
from evpr_dataset.groundtruth.nmea import read_nmea_text
from evpr_dataset.groundtruth.table import GroundTruth

RULES = "fischer2020"
"""Name of this rule set in ground-truth parameters and reports."""
SOURCE = ("Tobias-Fischer/ensemble-event-vpr @ fa42784: read_gps.get_gps and the "
          "notebook's windowed nearest-fix matching (rules as published; reimplemented)")
SKIPPED_SENTENCES = ("GSV", "VTG", "GSA")
MIN_STEP_DEG = 1e-4
FIRST_QUERIES = 6
BACK_STEPS = 5
_DAY_S = 86_400


@dataclass(frozen=True, eq=False)
class FischerFixes:
    """The fixes the published reader keeps: degrees and whole seconds from the first.

    Attributes:
        lat, lon: degrees (south and west negative).
        t_s: whole seconds since the first kept fix (non-decreasing).
        source: the log read.
        lines: lines read; skipped: sentences skipped by kind (``GSV``, ``zero``,
            ``unchanged``, ``near``, ``unparsable``, ``no_position``).

    """

    lat: npt.NDArray[np.float64]
    lon: npt.NDArray[np.float64]
    t_s: npt.NDArray[np.int64]
    source: str = ""
    lines: int = 0
    skipped: dict[str, int] | None = None

    def __len__(self) -> int:
        return int(self.t_s.size)

    def event_times_us(self, video_beginning_s: float) -> npt.NDArray[np.int64]:
        """Return the fixes' times on the bag's clock, µs: ``t_s + video_beginning``."""
        base = round(video_beginning_s * 1e6)
        return self.t_s * np.int64(1_000_000) + np.int64(base)


def _position(msg: Any) -> tuple[float, float, _dt.time] | None:
    """Latitude, longitude and time of a sentence that carries them (else None)."""
    if not hasattr(msg, "latitude") or not hasattr(msg, "longitude"):
        return None
    stamp = getattr(msg, "timestamp", None)
    if not isinstance(stamp, _dt.time):
        return None
    try:
        return float(msg.latitude), float(msg.longitude), stamp
    except (TypeError, ValueError):
        return None


def parse_fischer_gps(text: str, *, source: str = "<nmea>") -> FischerFixes:
    """Apply the published reader's rules (module notes) to NMEA text."""
    lat: list[float] = []
    lon: list[float] = []
    secs: list[int] = []
    skipped = dict.fromkeys((*SKIPPED_SENTENCES, "unparsable", "no_position", "zero",
                             "unchanged", "near"), 0)
    prev: tuple[float, float] | None = None
    day = 0
    last_tod: int | None = None
    n_lines = 0
    for raw in text.splitlines():
        n_lines += 1
        line = raw.strip()
        if not line.startswith("$"):
            continue
        try:
            msg = pynmea2.parse(line, check="*" in line)
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            skipped["unparsable"] += 1
            continue
        kind = getattr(msg, "sentence_type", "")
        if kind in SKIPPED_SENTENCES:
            skipped[kind] += 1
            continue
        fix = _position(msg)
        if fix is None:
            skipped["no_position"] += 1
            continue
        la, lo, stamp = fix
        if la == 0.0 or lo == 0.0:
            skipped["zero"] += 1
            continue
        if prev is not None:
            if la == prev[0] or lo == prev[1]:
                skipped["unchanged"] += 1
                continue
            if math.hypot(la - prev[0], lo - prev[1]) <= MIN_STEP_DEG:
                skipped["near"] += 1
                continue
        tod = stamp.hour * 3600 + stamp.minute * 60 + stamp.second
        if last_tod is not None and last_tod - tod > _DAY_S // 2:
            day += 1
        last_tod = tod
        prev = (la, lo)
        lat.append(la)
        lon.append(lo)
        secs.append(day * _DAY_S + tod)
    t = np.asarray(secs, dtype=np.int64)
    return FischerFixes(np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64),
                        t - t[0] if t.size else t, source, n_lines,
                        {k: v for k, v in skipped.items() if v})


def read_fischer_gps(path: str | os.PathLike[str]) -> FischerFixes:
    """Read an NMEA log with the published reader's rules (see the module notes).

    Raises :class:`AnnotationError` naming the file when it cannot be read or gives no fix.
    """
    p, text = read_nmea_text(path)
    fixes = parse_fischer_gps(text, source=str(p))
    if len(fixes) == 0:
        raise AnnotationError(
            f"{p}: no GPS fix survives the published reader's rules (non-zero, moving "
            f"more than {MIN_STEP_DEG:g}° between fixes); is it the traverse's NMEA log?")
    return fixes


def match_fixes(reference: FischerFixes, query: FischerFixes) -> npt.NDArray[np.int64]:
    """Index of the matched reference fix for every query fix (module notes, "Matching")."""
    n_ref = len(reference)
    if n_ref == 0:
        raise AnnotationError(f"{reference.source}: the reference has no GPS fix to match")
    ref = np.stack([reference.lat, reference.lon], axis=1)
    qry = np.stack([query.lat, query.lon], axis=1)
    first_end = max(1, n_ref // 4)
    matches = np.zeros(len(query), dtype=np.int64)
    for i in range(len(query)):
        start, end = (0, first_end) if i < FIRST_QUERIES else (
            int(matches[i - BACK_STEPS]), n_ref)
        d = np.hypot(ref[start:end, 0] - qry[i, 0], ref[start:end, 1] - qry[i, 1])
        matches[i] = start + int(np.argmin(d))
    return matches


def fischer_ground_truth(
    reference: FischerFixes, query: FischerFixes, *, reference_offset_s: float,
    query_offset_s: float, reference_identity: RecordingIdentity | None = None,
    query_identity: RecordingIdentity | None = None, params: dict[str, Any] | None = None,
) -> GroundTruth:
    """Build the ground truth of one (reference, query) pair by the published rules.

    ``*_offset_s`` are the traverses' ``video_beginning`` (Unix s on the bag's clock).
    Place ``i`` is query fix ``i`` and its matched reference fix, at their bag times.
    """
    m = match_fixes(reference, query)
    r_lat, r_lon = reference.lat[m], reference.lon[m]
    return GroundTruth(
        place=np.arange(len(query), dtype=np.int64),
        query_t_us=query.event_times_us(query_offset_s),
        reference_t_us=reference.event_times_us(reference_offset_s)[m],
        query_lat=query.lat, query_lon=query.lon, reference_lat=r_lat, reference_lon=r_lon,
        dist_m=np.asarray(haversine_m(query.lat, query.lon, r_lat, r_lon), dtype=np.float64),
        method="gps", query=query_identity, reference=reference_identity,
        params={"rules": RULES, "source": SOURCE, "min_step_deg": MIN_STEP_DEG,
                "first_queries": FIRST_QUERIES, "first_window": "first quarter of the "
                "reference", "back_steps": BACK_STEPS, "window_end": "end of the reference",
                **(params or {})},
    )
