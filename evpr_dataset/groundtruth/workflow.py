"""The steps behind ``evpr-dataset gt``: files and recordings in, tables and reports out."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth.identity import RecordingIdentity, recording_identity
from evpr_dataset.groundtruth.interpolate import (
    DEFAULT_DT_S,
    MAX_SPEED_RATIO,
    LandmarkMap,
    match_problems,
)
from evpr_dataset.groundtruth.landmarks import (
    LandmarkFile,
    LandmarkFileError,
    LandmarkProblem,
    StationaryPeriod,
    find_problems,
    read_landmarks,
    validate_landmarks,
)
from evpr_dataset.groundtruth.nmea import GpsTrack
from evpr_dataset.groundtruth.stationary import (
    StationaryParams,
    StationaryReport,
    detect_stationary,
    merge_periods,
)
from evpr_dataset.groundtruth.table import GroundTruth, read_ground_truth

STATIONARY_MODES = ("auto", "file", "detect", "both", "none")
"""How stationary periods are chosen: ``auto`` uses the file's if it lists any, else
detects them when a recording is given; ``file``, ``detect``, ``both`` (union) and
``none`` force a choice."""


@dataclass(frozen=True)
class Traverse:
    """One traverse ready for interpolation: its landmarks and the stops to cut out."""

    landmarks: LandmarkFile
    recording: RecordingIdentity | None
    stationary: tuple[StationaryPeriod, ...]
    stationary_source: str
    detection: StationaryReport | None = None


def load_traverse(
    landmarks: str | os.PathLike[str], *, recording: str | os.PathLike[str] | None = None,
    gps: GpsTrack | None = None, stationary: str = "auto",
    params: StationaryParams | None = None, progress: bool | None = None,
) -> Traverse:
    """Read a landmark file, check it against its recording, and settle its stationary periods.

    Args:
        landmarks: the landmark file.
        recording: its recording; its identity must match the file's (SHA-256 too when the
            file states one), and every landmark must lie inside it.
        gps: the traverse's GPS track (recording clock), used for stop detection.
        stationary: one of :data:`STATIONARY_MODES`.
        params: stop-detection thresholds.
        progress: progress (False: none; otherwise a bar on a terminal, a line now and
            then elsewhere: :mod:`evpr_dataset.progress`).

    """
    if stationary not in STATIONARY_MODES:
        raise AnnotationError(f"stationary mode {stationary!r} is not one of {STATIONARY_MODES}")
    lf = read_landmarks(landmarks, validate=False)
    ident = None
    if recording is not None:
        ident = recording_identity(recording, with_hash=lf.recording.sha256 is not None,
                                   progress=progress)
    validate_landmarks(lf, recording=ident)
    wants_detect = stationary in ("detect", "both") or (
        stationary == "auto" and lf.stationary is None and recording is not None)
    detection = None
    if wants_detect:
        if recording is None:
            raise AnnotationError(
                f"stationary mode {stationary!r} needs the recording of {lf.source} to detect "
                "stops in (--query-recording/--reference-recording)")
        detection = detect_stationary(recording, gps=gps, params=params, progress=progress)
    file_periods = tuple(lf.stationary or ())
    periods: tuple[StationaryPeriod, ...]
    if stationary == "none":
        periods, source = (), "none"
    elif stationary == "file" or (stationary == "auto" and lf.stationary is not None):
        periods, source = file_periods, "file"
    elif stationary == "both":
        assert detection is not None
        periods, source = merge_periods(file_periods, detection.periods), "file+detected"
    elif detection is not None:
        periods, source = detection.periods, "detected"
    else:
        periods, source = (), "none"
    return Traverse(lf, ident, tuple(periods), source, detection)


def landmark_ground_truth(
    query: Traverse, reference: Traverse, *, dt_s: float = DEFAULT_DT_S,
    allow_unmatched: bool = False,
) -> tuple[GroundTruth, LandmarkMap]:
    """Interpolate the table of two loaded traverses; also returns the map for reports."""
    lmap = LandmarkMap.build(
        query.landmarks, reference.landmarks, query_stationary=query.stationary,
        reference_stationary=reference.stationary, allow_unmatched=allow_unmatched,
    )
    gt = lmap.sample(dt_s)
    params = {**gt.params, "query_stationary_source": query.stationary_source,
              "reference_stationary_source": reference.stationary_source}
    return dataclasses.replace(gt, params=params), lmap


@dataclass(frozen=True)
class CheckResult:
    """What ``gt check`` found: the kind of input and every problem (errors and warnings)."""

    kind: str
    problems: tuple[LandmarkProblem, ...]
    summary: dict[str, object]

    @property
    def errors(self) -> list[LandmarkProblem]:
        """The problems that make the input unusable."""
        return [p for p in self.problems if p.severity == "error"]

    @property
    def warnings(self) -> list[LandmarkProblem]:
        """The implausible but usable findings."""
        return [p for p in self.problems if p.severity == "warning"]


def _is_ground_truth(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise AnnotationError(f"cannot read {path}: {exc.strerror or exc}") from exc
    return "evpr-ground-truth" in head or "reference_t_us" in head


def check_files(
    paths: Sequence[str | os.PathLike[str]],
    recordings: Sequence[str | os.PathLike[str] | None] = (), *,
    max_speed_ratio: float = MAX_SPEED_RATIO, allow_unmatched: bool = False,
) -> CheckResult:
    """Check one landmark file, a query/reference pair of them, or a ground-truth table.

    Landmark files: schema, order, duplicates, range (against the recording when given,
    identity included); a pair adds matching, order across files and the implied speed
    ratio per interval.  Tables: schema and monotonic order.
    """
    ps = [Path(p) for p in paths]
    if not 1 <= len(ps) <= 2:
        raise AnnotationError(f"check takes one or two files, got {len(ps)}")
    recs = list(recordings) + [None] * (len(ps) - len(recordings))
    if len(recs) > len(ps):
        raise AnnotationError(f"{len(recs)} recordings for {len(ps)} files; give at most one each")
    if len(ps) == 1 and _is_ground_truth(ps[0]):
        gt = read_ground_truth(ps[0])
        found = tuple(LandmarkProblem("warning", m, source=str(ps[0])) for m in gt.problems())
        return CheckResult("ground-truth", found, {"places": len(gt), "method": gt.method})
    problems: list[LandmarkProblem] = []
    files: list[LandmarkFile] = []
    for path, rec in zip(ps, recs, strict=True):
        try:
            lf = read_landmarks(path, validate=False)
        except LandmarkFileError as exc:
            problems.extend(exc.problems)
            continue
        ident = None
        if rec is not None:
            ident = recording_identity(rec, with_hash=lf.recording.sha256 is not None)
        problems.extend(find_problems(lf, recording=ident))
        files.append(lf)
    summary: dict[str, object] = {"files": [str(p) for p in ps],
                                  "landmarks": [len(f.landmarks) for f in files]}
    kind = "landmarks" if len(ps) == 1 else "landmark pair"
    if len(files) == 2 and not any(p.severity == "error" for p in problems):
        pair, lmap = pair_problems(files[0], files[1], allow_unmatched=allow_unmatched,
                                   max_speed_ratio=max_speed_ratio)
        problems.extend(pair)
        if lmap is not None:
            ratios = [iv.speed_ratio for iv in lmap.intervals]
            summary.update({"matched": len(lmap.matched), "intervals": len(ratios),
                            "speed_ratio_min": min(ratios), "speed_ratio_max": max(ratios)})
    return CheckResult(kind, tuple(problems), summary)


def pair_problems(
    query: LandmarkFile, reference: LandmarkFile, *, allow_unmatched: bool = False,
    max_speed_ratio: float = MAX_SPEED_RATIO, require_matched: bool = True,
) -> tuple[list[LandmarkProblem], LandmarkMap | None]:
    """Run the checks ``gt check`` runs on a query/reference pair of valid landmark files.

    First matching and the order of matched landmarks across the files
    (:func:`~evpr_dataset.groundtruth.interpolate.match_problems`); when those find no
    error, the implied speed ratio of every interval (:meth:`LandmarkMap.problems`).
    ``require_matched=False`` is for a pair still being annotated (the workbench): fewer
    than two matched landmarks is then no error, just no map yet.

    Returns:
        the problems, and the map when it could be built (None otherwise).

    Raises:
        LandmarkFileError: the map cannot be built although the pair passed, e.g. the
            query does not move between its first and last matched landmark.

    """
    problems = match_problems(query, reference, allow_unmatched=allow_unmatched,
                              require_matched=require_matched)
    if any(p.severity == "error" for p in problems):
        return problems, None
    if len(set(query.ids) & set(reference.ids)) < 2:
        return problems, None
    lmap = LandmarkMap.build(query, reference, allow_unmatched=True)
    problems.extend(lmap.problems(max_speed_ratio=max_speed_ratio))
    return problems, lmap
