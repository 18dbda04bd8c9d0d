"""From matched landmarks to place correspondences (DESIGN §7, Brisbane-Event-VPR's method).

Landmarks with the same id in the query and the reference traverse are *matched*.
Between consecutive matched landmarks the vehicle's progress is assumed proportional to
its **moving time** – clock time with the stationary periods cut out – in both traverses,
so the map from query time to reference time is piecewise linear in moving time.  Places
are sampled every ``dt_s`` (1 s) of moving query time from the first to the last matched
landmark; stationary query time contributes no places.

Conventions at the edges, all exact in integer µs:

* a matched query landmark maps exactly onto its reference landmark;
* a reference stop inside an interval maps to the instant the reference vehicle stopped;
* a place whose moving time falls exactly on a query stop sits at that stop's start (or
  its end, where the stop begins before the interval), never strictly inside it;
* an interval in which one traverse does not move at all is interpolated in clock time
  and reported by :meth:`LandmarkMap.problems`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth.landmarks import (
    LandmarkFile,
    LandmarkFileError,
    LandmarkProblem,
    StationaryPeriod,
    find_problems,
)
from evpr_dataset.groundtruth.table import GroundTruth

I64 = npt.NDArray[np.int64]
DEFAULT_DT_S = 1.0
MAX_SPEED_RATIO = 3.0
"""Intervals whose reference/query moving-time ratio exceeds this (or its inverse) are
flagged as implausible: two drives of the same street rarely differ that much in speed."""


class MovingClock:
    """Moving time of one traverse: clock time minus the stationary time before it.

    ``moving_us(t)`` is continuous and non-decreasing with slope 1 outside stops and 0
    inside them; all values are exact integers (µs).

    Args:
        stationary: stationary periods (any order; overlapping or touching ones merge).

    """

    def __init__(self, stationary: Sequence[StationaryPeriod] = ()) -> None:
        spans = sorted((p.start_us, p.end_us) for p in stationary if p.end_us > p.start_us)
        merged: list[list[int]] = []
        for a, b in spans:
            if merged and a <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        self.starts: I64 = np.array([m[0] for m in merged], dtype=np.int64)
        self.ends: I64 = np.array([m[1] for m in merged], dtype=np.int64)
        durations = self.ends - self.starts
        # cum[j] = total stationary time of the stops before stop j.
        self._cum: I64 = np.concatenate(([0], np.cumsum(durations))).astype(np.int64)
        self._m_start: I64 = self.starts - self._cum[:-1]

    @property
    def periods(self) -> tuple[tuple[int, int], ...]:
        """The merged stops as ``(start_us, end_us)`` pairs."""
        return tuple(zip(self.starts.tolist(), self.ends.tolist(), strict=True))

    def moving_us(self, t_us: npt.ArrayLike) -> I64:
        """Return the moving time at ``t_us`` (µs; an arbitrary but fixed origin)."""
        t = np.asarray(t_us, dtype=np.int64)
        if self.starts.size == 0:
            return t.copy()
        k = np.searchsorted(self.starts, t, side="right") - 1
        kk = np.clip(k, 0, None)
        inside = np.clip(t - self.starts[kk], 0, self.ends[kk] - self.starts[kk])
        stopped = np.where(k >= 0, self._cum[kk] + inside, 0)
        return np.asarray(t - stopped, dtype=np.int64)

    def first_clock_us(self, m_us: npt.ArrayLike) -> I64:
        """Earliest clock time whose moving time is ``m_us`` (a stop's start on a plateau)."""
        m = np.asarray(m_us, dtype=np.int64)
        k = np.searchsorted(self._m_start, m, side="left")
        return np.asarray(m + self._cum[k], dtype=np.int64)

    def last_clock_us(self, m_us: npt.ArrayLike) -> I64:
        """Latest clock time whose moving time is ``m_us`` (a stop's end on a plateau)."""
        m = np.asarray(m_us, dtype=np.int64)
        k = np.searchsorted(self._m_start, m, side="right")
        return np.asarray(m + self._cum[k], dtype=np.int64)

    def strictly_inside_stop(self, t_us: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether each time lies strictly inside a stationary period."""
        t = np.asarray(t_us, dtype=np.int64)
        if self.starts.size == 0:
            return np.zeros(t.shape, dtype=bool)
        k = np.searchsorted(self.starts, t, side="right") - 1
        kk = np.clip(k, 0, None)
        return np.asarray((k >= 0) & (t > self.starts[kk]) & (t < self.ends[kk]))


@dataclass(frozen=True)
class Interval:
    """The stretch between two consecutive matched landmarks, in both traverses."""

    from_id: str
    to_id: str
    query_start_us: int
    query_end_us: int
    reference_start_us: int
    reference_end_us: int
    query_moving_us: int
    reference_moving_us: int

    @property
    def speed_ratio(self) -> float:
        """Reference moving time over query moving time (>1: the query drove faster here)."""
        if self.query_moving_us == 0:
            return float("inf") if self.reference_moving_us else float("nan")
        return self.reference_moving_us / self.query_moving_us


def _stationary_of(
    lf: LandmarkFile, given: Sequence[StationaryPeriod] | None
) -> tuple[StationaryPeriod, ...]:
    if given is not None:
        return tuple(given)
    return tuple(lf.stationary or ())


def match_problems(
    query: LandmarkFile, reference: LandmarkFile, *, allow_unmatched: bool = False,
    require_matched: bool = True,
) -> list[LandmarkProblem]:
    """Problems of a query/reference pair: unmatched ids, crossing order, too few matches.

    Landmarks present in only one file are errors unless ``allow_unmatched`` (then
    warnings).  Matched landmarks must come in the same order in both files; a crossing
    is reported on the reference row of the later one, with the landmark it crosses in
    ``related_ids``.  Fewer than two matched landmarks is an error unless
    ``require_matched`` is False (a pair still being annotated).
    """
    out: list[LandmarkProblem] = []
    qids, rids = set(query.ids), set(reference.ids)
    severity = "warning" if allow_unmatched else "error"
    hint = "" if allow_unmatched else " (pass --allow-unmatched to ignore it)"
    for lf, other, name in ((query, rids, "reference"), (reference, qids, "query")):
        for i, lm in enumerate(lf.landmarks):
            if lm.id not in other:
                out.append(lf.problem(severity, (
                    f"landmark {lm.id!r} is not in the {name} file "
                    f"{(reference if name == 'reference' else query).source or name}: mark it "
                    f"there too, or fix a mistyped id{hint}"), index=i))
    matched = [lm for lm in query.landmarks if lm.id in rids]
    r_index = {lm.id: i for i, lm in enumerate(reference.landmarks)}
    last_r = -1
    last_id = ""
    for lm in matched:
        ri = r_index[lm.id]
        if ri < last_r:
            out.append(dataclasses.replace(reference.problem("error", (
                f"landmark {lm.id!r} comes before {last_id!r} here but after it in the query "
                f"file {query.source or 'query'}; matched landmarks must be in the same order in "
                "both traverses — one of the two ids is probably wrong"), index=ri),
                related_ids=(last_id,)))
        else:
            last_r, last_id = ri, lm.id
    if require_matched and len(matched) < 2:
        out.append(LandmarkProblem("error", (
            f"only {len(matched)} landmark id(s) are in both files "
            f"({', '.join(repr(m.id) for m in matched) or 'none'}); interpolation needs at least "
            f"two matched landmarks (query has {len(query.landmarks)}, reference has "
            f"{len(reference.landmarks)})"), source=f"{query.source or 'query'} + "
                                                    f"{reference.source or 'reference'}"))
    return out


class LandmarkMap:
    """The piecewise-linear map from query time to reference time defined by two files.

    Build it with :meth:`build`.  :meth:`reference_time` evaluates it;
    :meth:`sample` gives the ground-truth table.
    """

    def __init__(
        self, query: LandmarkFile, reference: LandmarkFile, matched: Sequence[str],
        query_clock: MovingClock, reference_clock: MovingClock,
        unmatched_query: Sequence[str], unmatched_reference: Sequence[str],
    ) -> None:
        self.query = query
        self.reference = reference
        self.matched: tuple[str, ...] = tuple(matched)
        self.query_clock = query_clock
        self.reference_clock = reference_clock
        self.unmatched_query = tuple(unmatched_query)
        self.unmatched_reference = tuple(unmatched_reference)
        qt = {lm.id: lm.t_us for lm in query.landmarks}
        rt = {lm.id: lm.t_us for lm in reference.landmarks}
        self.query_knots_us: I64 = np.array([qt[i] for i in self.matched], dtype=np.int64)
        self.reference_knots_us: I64 = np.array([rt[i] for i in self.matched], dtype=np.int64)
        self._mq: I64 = query_clock.moving_us(self.query_knots_us)
        self._mr: I64 = reference_clock.moving_us(self.reference_knots_us)

    @classmethod
    def build(
        cls, query: LandmarkFile, reference: LandmarkFile, *,
        query_stationary: Sequence[StationaryPeriod] | None = None,
        reference_stationary: Sequence[StationaryPeriod] | None = None,
        allow_unmatched: bool = False,
    ) -> LandmarkMap:
        """Check both files and the pair, and build the map.

        Args:
            query: the query traverse's landmark file.
            reference: the reference traverse's landmark file.
            query_stationary: stationary periods of the query to cut out; None uses
                those listed in its file (none if it lists none).
            reference_stationary: the same for the reference.
            allow_unmatched: ignore landmarks marked in one file only instead of failing.

        Raises:
            LandmarkFileError: naming the file and row of the first error.

        """
        problems: list[LandmarkProblem] = []
        for lf in (query, reference):
            problems += [p for p in find_problems(lf) if p.severity == "error"]
        if not problems:
            pair = match_problems(query, reference, allow_unmatched=allow_unmatched)
            problems += [p for p in pair if p.severity == "error"]
        if problems:
            raise LandmarkFileError(problems[0], problems)
        rids = set(reference.ids)
        qids = set(query.ids)
        matched = [i for i in query.ids if i in rids]
        out = cls(
            query, reference, matched,
            MovingClock(_stationary_of(query, query_stationary)),
            MovingClock(_stationary_of(reference, reference_stationary)),
            [i for i in query.ids if i not in rids], [i for i in reference.ids if i not in qids],
        )
        if out._mq[-1] == out._mq[0]:
            raise LandmarkFileError(LandmarkProblem("error", (
                f"the query does not move between its first and last matched landmark "
                f"({out.matched[0]!r}, {out.matched[-1]!r}): they lie in one stationary period; "
                "check the stationary periods"), source=query.source or "query"))
        return out

    # --- the map ------------------------------------------------------------------------

    @property
    def query_range_us(self) -> tuple[int, int]:
        """Query times the map covers: first to last matched landmark."""
        return int(self.query_knots_us[0]), int(self.query_knots_us[-1])

    @property
    def intervals(self) -> tuple[Interval, ...]:
        """The intervals between consecutive matched landmarks."""
        q, r = self.query_knots_us.tolist(), self.reference_knots_us.tolist()
        mq, mr = self._mq.tolist(), self._mr.tolist()
        return tuple(
            Interval(self.matched[i], self.matched[i + 1], q[i], q[i + 1], r[i], r[i + 1],
                     mq[i + 1] - mq[i], mr[i + 1] - mr[i])
            for i in range(len(self.matched) - 1)
        )

    def covers(self, query_t_us: int) -> bool:
        """Whether ``query_t_us`` lies between the first and last matched landmark."""
        lo, hi = self.query_range_us
        return lo <= query_t_us <= hi

    def _segments(self, t: I64) -> npt.NDArray[np.intp]:
        seg = np.searchsorted(self.query_knots_us, t, side="right") - 1
        return np.clip(seg, 0, len(self.matched) - 2)

    def reference_time(self, query_t_us: npt.ArrayLike) -> I64:
        """Return the reference time (µs) matching each query time (µs).

        Raises:
            AnnotationError: a time lies outside :attr:`query_range_us`.

        """
        t = np.atleast_1d(np.asarray(query_t_us, dtype=np.int64))
        lo, hi = self.query_range_us
        bad = (t < lo) | (t > hi)
        if bad.any():
            v = int(t[np.argmax(bad)])
            raise AnnotationError(
                f"query time {v} µs is outside the annotated stretch {lo} … {hi} µs "
                f"(landmarks {self.matched[0]!r} … {self.matched[-1]!r}); the map is not "
                "extrapolated")
        return self._map(t, self._segments(t))

    def _map(self, t: I64, seg: npt.NDArray[np.intp]) -> I64:
        q0, q1 = self.query_knots_us[seg], self.query_knots_us[seg + 1]
        r0, r1 = self.reference_knots_us[seg], self.reference_knots_us[seg + 1]
        mq0, mq1 = self._mq[seg], self._mq[seg + 1]
        mr0, mr1 = self._mr[seg], self._mr[seg + 1]
        dq = mq1 - mq0
        mq = self.query_clock.moving_us(t)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(dq > 0, (mq - mq0) / np.where(dq > 0, dq, 1),
                         (t - q0) / (q1 - q0))
        u = np.clip(u, 0.0, 1.0)
        dr = mr1 - mr0
        # Target in reference moving time; rint keeps µs exact at u = 0 and u = 1.
        v = mr0 + np.rint(u * dr).astype(np.int64)
        moved = np.clip(self.reference_clock.first_clock_us(v), r0, r1)
        moved = np.where(v >= mr1, r1, moved)
        still = r0 + np.rint(u * (r1 - r0)).astype(np.int64)
        return np.asarray(np.where(dr > 0, moved, still), dtype=np.int64)

    # --- sampling -----------------------------------------------------------------------

    def sample(self, dt_s: float = DEFAULT_DT_S) -> GroundTruth:
        """Places every ``dt_s`` of moving query time, first to last matched landmark."""
        dt_us = round(dt_s * 1e6)
        if not dt_us > 0:
            raise AnnotationError(f"dt_s={dt_s} must be at least 1e-6 s")
        m0, m1 = int(self._mq[0]), int(self._mq[-1])
        m = m0 + np.arange((m1 - m0) // dt_us + 1, dtype=np.int64) * dt_us
        seg = np.searchsorted(self._mq, m, side="right") - 1
        seg = np.clip(seg, 0, len(self.matched) - 2)
        dq = self._mq[seg + 1] - self._mq[seg]
        alt = np.clip(np.searchsorted(self._mq, m, side="left") - 1, 0, len(self.matched) - 2)
        alt_ok = (self._mq[alt + 1] - self._mq[alt]) > 0
        seg = np.where((dq == 0) & alt_ok, alt, seg)
        q0, q1 = self.query_knots_us[seg], self.query_knots_us[seg + 1]
        first = self.query_clock.first_clock_us(m)
        last = self.query_clock.last_clock_us(m)
        t = np.clip(np.where(first >= q0, first, last), q0, q1)
        ref = self._map(t, seg)
        names = np.array(self.matched, dtype=np.str_)
        return GroundTruth(
            place=np.arange(t.size, dtype=np.int64), query_t_us=t, reference_t_us=ref,
            from_landmark=names[seg], to_landmark=names[seg + 1], method="landmarks",
            query=self.query.recording, reference=self.reference.recording, dt_s=dt_s,
            params=self.describe(),
        )

    # --- reporting ----------------------------------------------------------------------

    def describe(self) -> dict[str, object]:
        """JSON-ready summary: matched/unmatched ids, stationary periods, moving times."""
        def periods(clock: MovingClock) -> list[list[int]]:
            return [list(p) for p in clock.periods]

        return {
            "matched_landmarks": len(self.matched),
            "unmatched_query": list(self.unmatched_query),
            "unmatched_reference": list(self.unmatched_reference),
            "first_landmark": self.matched[0], "last_landmark": self.matched[-1],
            "query_moving_s": (int(self._mq[-1]) - int(self._mq[0])) / 1e6,
            "reference_moving_s": (int(self._mr[-1]) - int(self._mr[0])) / 1e6,
            "query_stationary_us": periods(self.query_clock),
            "reference_stationary_us": periods(self.reference_clock),
        }

    def problems(self, *, max_speed_ratio: float = MAX_SPEED_RATIO) -> list[LandmarkProblem]:
        """Plausibility warnings per interval: implied speed ratio and intervals without motion."""
        out: list[LandmarkProblem] = []
        for iv in self.intervals:
            where = self.query.problem("warning", "", index=self.query.index_of(iv.to_id))
            ratio = iv.speed_ratio
            text = None
            if iv.query_moving_us == 0 or iv.reference_moving_us == 0:
                who = "query" if iv.query_moving_us == 0 else "reference"
                text = (f"interval {iv.from_id!r} → {iv.to_id!r}: the {who} does not move "
                        "(both landmarks in one stationary period); check the landmarks or the "
                        "stationary periods")
            elif not (1 / max_speed_ratio <= ratio <= max_speed_ratio):
                text = (f"interval {iv.from_id!r} → {iv.to_id!r}: implied speed ratio {ratio:.2f} "
                        f"(query {iv.query_moving_us / 1e6:.1f} s vs reference "
                        f"{iv.reference_moving_us / 1e6:.1f} s of moving time) is outside "
                        f"1/{max_speed_ratio:g} … {max_speed_ratio:g}; a landmark is probably "
                        "marked at the wrong time or a stop was missed")
            if text is not None:
                out.append(LandmarkProblem("warning", text, index=where.index, line=where.line,
                                           landmark_id=iv.to_id, source=where.source))
        return out


def interpolate_landmarks(
    query: LandmarkFile, reference: LandmarkFile, *, dt_s: float = DEFAULT_DT_S,
    query_stationary: Sequence[StationaryPeriod] | None = None,
    reference_stationary: Sequence[StationaryPeriod] | None = None,
    allow_unmatched: bool = False,
) -> GroundTruth:
    """Ground truth from two landmark files: one place per ``dt_s`` of moving query time.

    See :class:`LandmarkMap` and the module notes for the conventions; raises
    :class:`~evpr_dataset.groundtruth.LandmarkFileError` naming the row of a bad file.
    """
    return LandmarkMap.build(
        query, reference, query_stationary=query_stationary,
        reference_stationary=reference_stationary, allow_unmatched=allow_unmatched,
    ).sample(dt_s)


def preview_reference_time(
    query: LandmarkFile, reference: LandmarkFile, query_t_us: int, *,
    query_stationary: Sequence[StationaryPeriod] | None = None,
    reference_stationary: Sequence[StationaryPeriod] | None = None,
) -> int | None:
    """Return the reference time an annotation tool shows next to query time ``query_t_us``.

    Unmatched landmarks (work in progress) are ignored.  Returns None while fewer than two
    landmarks are matched or when ``query_t_us`` lies outside the matched stretch; raises
    :class:`~evpr_dataset.groundtruth.LandmarkFileError` (naming the row) when either file
    has an error such as landmarks out of order.
    """
    rids = set(reference.ids)
    if sum(1 for i in query.ids if i in rids) < 2:
        return None
    lmap = LandmarkMap.build(query, reference, query_stationary=query_stationary,
                             reference_stationary=reference_stationary, allow_unmatched=True)
    if not lmap.covers(int(query_t_us)):
        return None
    return int(lmap.reference_time(int(query_t_us))[0])
