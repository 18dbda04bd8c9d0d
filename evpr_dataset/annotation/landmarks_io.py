"""The workbench's view of landmark files, over :mod:`evpr_dataset.groundtruth`.

The file format, its validation, the recording identity check, the query→reference
time map and stationary-period detection all belong to :mod:`evpr_dataset.groundtruth`;
this module only converts between its objects and the JSON rows the page edits, and
runs on the pair the same checks as ``evpr-dataset gt check`` (:func:`pair_check`), so
the page shows the messages that command gives.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth import (
    Landmark,
    LandmarkFile,
    LandmarkFileError,
    LandmarkProblem,
    RecordingIdentity,
    StationaryPeriod,
    landmark_template,
    pair_problems,
    read_landmarks,
    recording_identity,
    validate_landmarks,
    write_landmarks,
)
from evpr_dataset.groundtruth import detect_stationary as detect_stationary_periods

__all__ = [
    "Landmark",
    "LandmarkFile",
    "LandmarkFileError",
    "RecordingIdentity",
    "StationaryPeriod",
    "detect_stationary",
    "load_or_create",
    "meta_of",
    "pair_check",
    "parse_meta",
    "parse_rows",
    "problem_rows",
    "recording_identity",
    "rows_of",
    "save",
    "validate_landmarks",
]

_ROW_KEYS = frozenset({"id", "t_us", "label", "note"})


def load_or_create(
    path: Path, recording: Path, role: str
) -> tuple[LandmarkFile, RecordingIdentity, bool]:
    """Read the landmark file of the ``role`` traverse, or start an empty one.

    Returns the file, the identity of ``recording`` and whether the file existed.  An
    existing file is validated in full against the recording (start time, serial, and
    the SHA-256 when the file pins one), so a file made for another recording is refused
    rather than silently re-used.

    Raises:
        AnnotationError: the file is unreadable or invalid (the message names the row) or
            belongs to another recording.

    """
    if path.exists():
        if not path.is_file():
            raise AnnotationError(f"{role} landmark file {path} is not a file")
        try:
            lf = read_landmarks(path, validate=False)
            identity = recording_identity(recording, with_hash=lf.recording.sha256 is not None)
            validate_landmarks(lf, recording=identity)
        except AnnotationError as exc:
            raise AnnotationError(f"{role} landmark file: {exc}") from exc
        return lf, identity, True
    if not path.parent.is_dir():
        raise AnnotationError(
            f"{role} landmark file {path}: folder {path.parent} does not exist; create it or "
            f"pass another --{role}-landmarks path"
        )
    identity = recording_identity(recording)
    return landmark_template(identity).replace(source=str(path)), identity, False


def rows_of(lf: LandmarkFile) -> list[dict[str, Any]]:
    """Return the landmarks of ``lf`` as the page's JSON rows."""
    return [{"id": lm.id, "t_us": lm.t_us, "label": lm.label, "note": lm.note}
            for lm in lf.landmarks]


def _field(row: Mapping[str, Any], key: str, where: str) -> str:
    value = row.get(key, "")
    if not isinstance(value, str):
        raise AnnotationError(f"{where}: {key} must be text, got {value!r}")
    return value


def parse_rows(rows: Any, role: str) -> tuple[Landmark, ...]:
    """Turn the page's rows for one traverse into landmarks, sorted by time.

    Raises:
        AnnotationError: a row is not ``{id, t_us, label?, note?}`` with the right types
            (the message names the row).

    """
    if not isinstance(rows, Sequence) or isinstance(rows, str | bytes):
        raise AnnotationError(f"{role} landmarks must be a list of rows, got {type(rows).__name__}")
    out: list[Landmark] = []
    for i, row in enumerate(rows):
        where = f"{role} row {i}"
        if not isinstance(row, Mapping):
            raise AnnotationError(f"{where}: expected an object, got {row!r}")
        unknown = set(row) - _ROW_KEYS
        if unknown:
            raise AnnotationError(f"{where}: unknown keys {sorted(unknown)}; rows hold "
                                  "id, t_us, label and note")
        lid = row.get("id")
        if not isinstance(lid, str) or not lid:
            raise AnnotationError(f"{where}: id must be non-empty text, got {lid!r}")
        t_us = row.get("t_us")
        if isinstance(t_us, bool) or not isinstance(t_us, int):
            raise AnnotationError(
                f"{where} (landmark {lid!r}): t_us must be an integer number of µs since the "
                f"Unix epoch, got {t_us!r}"
            )
        out.append(Landmark(lid, t_us, _field(row, "label", where), _field(row, "note", where)))
    out.sort(key=lambda lm: lm.t_us)
    return tuple(out)


_META_KEYS = frozenset({"traverse", "annotator", "stationary"})


def meta_of(lf: LandmarkFile) -> dict[str, Any]:
    """Return the header fields of ``lf`` the page edits: traverse, annotator, stops.

    ``stationary`` is None when the file lists none (they are then detected), else rows
    ``{start_us, end_us, note}``.
    """
    return {"traverse": lf.traverse, "annotator": lf.annotator,
            "stationary": None if lf.stationary is None else [
                {"start_us": p.start_us, "end_us": p.end_us, "note": p.note}
                for p in lf.stationary]}


def parse_meta(meta: Any, role: str, lf: LandmarkFile) -> LandmarkFile:
    """``lf`` with the header fields the page sent (absent keys are kept).

    Raises:
        AnnotationError: ``meta`` is not ``{traverse?, annotator?, stationary?}`` with the
            right types (the message names the field).

    """
    if meta is None:
        return lf
    if not isinstance(meta, Mapping):
        raise AnnotationError(f"{role} details must be an object, got {meta!r}")
    unknown = set(meta) - _META_KEYS
    if unknown:
        raise AnnotationError(f"{role} details: unknown keys {sorted(unknown)}; use traverse, "
                              "annotator and stationary")
    out = lf
    for key in ("traverse", "annotator"):
        if key in meta:
            value = meta[key]
            if not isinstance(value, str) or "\n" in value or "\r" in value:
                raise AnnotationError(f"{role} {key} must be one line of text, got {value!r}")
            out = out.replace(**{key: value.strip()})
    if "stationary" in meta:
        rows = meta["stationary"]
        if rows is None:
            return out.replace(stationary=None)
        if not isinstance(rows, Sequence) or isinstance(rows, str | bytes):
            raise AnnotationError(f"{role} stationary periods must be a list, got {rows!r}")
        periods: list[StationaryPeriod] = []
        for i, row in enumerate(rows):
            where = f"{role} stationary period {i + 1}"
            if not isinstance(row, Mapping):
                raise AnnotationError(f"{where}: expected an object, got {row!r}")
            a, b = row.get("start_us"), row.get("end_us")
            if any(isinstance(v, bool) or not isinstance(v, int) for v in (a, b)):
                raise AnnotationError(f"{where}: start_us and end_us must be integer µs")
            assert isinstance(a, int) and isinstance(b, int)
            periods.append(StationaryPeriod(a, b, _field(row, "note", where)))
        out = out.replace(stationary=tuple(sorted(periods, key=lambda p: p.start_us)))
    return out


def save(lf: LandmarkFile, landmarks: tuple[Landmark, ...], path: Path,
         recording: RecordingIdentity) -> LandmarkFile:
    """Validate ``landmarks`` against the recording and write them atomically to ``path``.

    Everything else the file holds (traverse name, annotator, stationary periods, the
    recording identity) is kept as it was.  Nothing is written when validation fails.

    Raises:
        LandmarkFileError: the landmarks break a rule of the format (the message names the row).
        AnnotationError: the file cannot be written.

    """
    new = lf.replace(landmarks=landmarks, source=str(path))
    validate_landmarks(new, recording=recording)
    write_landmarks(new, path)
    # What was written, read back: its landmarks carry their CSV lines, so the checks name
    # the line `gt check` names for this file.
    try:
        return read_landmarks(path, validate=False)
    except AnnotationError:
        return new


def pair_check(query: LandmarkFile, reference: LandmarkFile) -> list[LandmarkProblem]:
    """Return what ``evpr-dataset gt check Q R`` finds in a valid pair still being annotated.

    The same function that command runs on a pair
    (:func:`~evpr_dataset.groundtruth.workflow.pair_problems`), with the two allowances
    of work in progress: a landmark marked in one traverse only is a warning (as with
    ``--allow-unmatched``), and fewer than two paired landmarks is no error yet.  Errors
    left, such as matched landmarks in a different order in the two files, make
    ``gt check`` and ``gt interpolate`` refuse the files.
    """
    try:
        return pair_problems(query, reference, allow_unmatched=True, require_matched=False)[0]
    except LandmarkFileError as exc:
        return list(exc.problems)


def problem_rows(problems: Sequence[LandmarkProblem],
                 roles: Mapping[str, str]) -> list[dict[str, Any]]:
    """Return ``problems`` as the page's JSON; ``roles`` maps each file's source to its role.

    ``text`` is the line ``gt check`` prints after the severity; ``traverse`` is the file
    the problem was found in (None for a problem of the pair as a whole), and
    ``landmark_id`` with ``related_ids`` are the rows it concerns.
    """
    return [{"severity": p.severity, "message": p.message, "text": str(p),
             "traverse": roles.get(p.source), "landmark_id": p.landmark_id,
             "related_ids": list(p.related_ids), "line": p.line, "index": p.index}
            for p in problems]


def detect_stationary(recording: Path) -> tuple[tuple[StationaryPeriod, ...], str]:
    """Stationary periods detected in ``recording``, and why there are none if it cannot tell.

    The timelines show these where a landmark file lists no stationary periods of its
    own, as ``evpr-dataset gt`` uses them then.
    """
    try:
        return detect_stationary_periods(recording).periods, ""
    except AnnotationError as exc:
        return (), str(exc)
