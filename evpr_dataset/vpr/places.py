"""The places of a traverse pair: its ground-truth times, checked against its recordings.

Row ``i`` of the ground-truth table is reference place ``i`` (at ``reference_t_us[i]``)
and query place ``i`` (at ``query_t_us[i]``), so the ground truth is the diagonal and the
tolerance counts rows of the table (1 s each at 1 Hz).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError, EvprError
from evpr_dataset.vpr.config import TraversePair


def _recording_span(path: Path, key: str) -> tuple[int, int] | None:
    from evpr_dataset.recording import RecordingReader

    try:
        with RecordingReader(path) as reader:
            summary = reader.summary()
    except EvprError as exc:
        raise EvalError(f"{key}: {exc}") from exc
    if summary.start_us is None or summary.end_us is None:
        return None
    return int(summary.start_us), int(summary.end_us)


def _check_against_recordings(pair: TraversePair, table: Any, q: npt.NDArray[np.int64],
                              r: npt.NDArray[np.int64]) -> None:
    """Refuse a ground truth that does not fit the pair's recordings.

    Places outside a recording would silently take its first or last window; a table made
    for the pair with reference and query swapped is recognised by the recording start
    times it states.
    """
    spans = {"reference": _recording_span(pair.reference, f"{pair.key}.reference"),
             "query": _recording_span(pair.query, f"{pair.key}.query")}
    stated_ref = getattr(table, "reference", None)
    stated_qry = getattr(table, "query", None)
    ref_span, qry_span = spans["reference"], spans["query"]
    if (ref_span and qry_span and stated_ref is not None and stated_qry is not None
            and stated_ref.start_us == qry_span[0] and stated_qry.start_us == ref_span[0]
            and ref_span[0] != qry_span[0]):
        raise EvalError(
            f"{pair.key}: {pair.gt} was made with {pair.query.name} as reference and "
            f"{pair.reference.name} as query (recording start times); swap reference and "
            "query"
        )
    for role, times in (("reference", r), ("query", q)):
        span = spans[role]
        if span is None:
            raise EvalError(f"{pair.key}.{role}: recording {getattr(pair, role)} is empty")
        outside = np.flatnonzero((times < span[0]) | (times > span[1]))
        if outside.size:
            i = int(outside[0])
            raise EvalError(
                f"{pair.key}.gt: {outside.size} {role} place time(s) lie outside the "
                f"{role} recording {getattr(pair, role).name} ({span[0]}..{span[1]} µs), "
                f"the first at place {i} (t={int(times[i])} µs); check that the ground truth "
                "belongs to these recordings"
            )


def pair_place_times(pair: TraversePair, *, check_recordings: bool = True,
                     ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Return the pair's ``(query, reference)`` place times, µs, checked against its files.

    ``check_recordings=False`` leaves out the check against the recordings' time spans
    (a cluster's client that does not hold the recordings its workers read).

    Raises:
        EvalError: the ground truth cannot be read, holds no place, holds fewer places
            than ``places`` asks for, or does not fit the recordings (naming the key).

    """
    from evpr_dataset.groundtruth import read_ground_truth

    try:
        table = read_ground_truth(pair.gt)
    except EvprError as exc:
        raise EvalError(f"{pair.key}.gt: {exc}") from exc
    q = np.asarray(table.query_t_us, dtype=np.int64)
    r = np.asarray(table.reference_t_us, dtype=np.int64)
    if q.shape != r.shape or q.size == 0:
        raise EvalError(
            f"{pair.key}.gt: {pair.gt} has {q.size} query and {r.size} reference place "
            "times; the table needs one of each per place and at least one place"
        )
    if pair.places is not None:
        if pair.places > q.size:
            raise EvalError(
                f"{pair.key}.places: {pair.places} places asked for but {pair.gt} holds "
                f"{q.size}; lower `places` or remove it"
            )
        q, r = q[: pair.places], r[: pair.places]
    if check_recordings:
        _check_against_recordings(pair, table, q, r)
    return q, r
