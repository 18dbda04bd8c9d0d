"""Finishing a split recording set whose writer was killed: :func:`recover_set`.

A killed :class:`~evpr_dataset.recording.split.SplitRecordingWriter` leaves every part
but the last finished; the last has no summary, and ``metadata.yaml`` does not list it
(or is missing, when the writer died in its first part).  :func:`recover_set` writes a
new set: the finished parts copied byte for byte, the unfinished one rewritten by
:func:`~evpr_dataset.recording.recover` up to its last complete chunk, and a
``metadata.yaml`` that lists them all.  The source folder is only read.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording.reader import recording_is_finished
from evpr_dataset.recording.recording_set import RecordingSet, set_is_finished, set_parts
from evpr_dataset.recording.recover import recover
from evpr_dataset.recording.split import part_name, prepare_set_folder, write_set_metadata


@dataclass(frozen=True)
class SetRecoveryResult:
    """What :func:`recover_set` kept: the whole set's counts and what it did per part."""

    events: int
    frames: int
    imu_samples: int
    special_events: int
    was_complete: bool
    stop_reason: str
    parts: int
    recovered_parts: list[str] = field(default_factory=list)
    dropped_parts: list[str] = field(default_factory=list)


def recover_set(source: str | os.PathLike[str], target: str | os.PathLike[str], *,
                overwrite: bool = False) -> SetRecoveryResult:
    """Rewrite the set in folder ``source`` (possibly unfinished) as a finished set ``target``.

    The parts of ``target`` are named after it (``TARGET_0.mcap``, …).  A last part that
    holds no complete chunk (the writer died as it opened it) is left out and named in
    :attr:`SetRecoveryResult.dropped_parts`; an earlier part that is unreadable is an error.

    Raises:
        RecordingError: ``source`` is not a recording set, ``target`` is ``source`` or
            exists (without ``overwrite``), or a part cannot be read.

    """
    src, dst = Path(source), Path(target)
    if src.resolve() == dst.resolve():
        raise RecordingError("recover writes a new set; give an output folder other than the "
                             "input")
    parts = set_parts(src)
    was_complete = set_is_finished(src)
    prepare_set_folder(dst, overwrite=overwrite)
    reasons: list[str] = []
    written: list[Path] = []
    recovered: list[str] = []
    dropped: list[str] = []
    for index, part in enumerate(parts):
        out = dst / part_name(dst, len(written))
        if recording_is_finished(part):
            shutil.copyfile(part, out)
        else:
            try:
                kept = recover(part, out, overwrite=True)
            except RecordingError as exc:
                if index != len(parts) - 1 or not written:
                    raise
                out.unlink(missing_ok=True)
                dropped.append(part.name)  # killed as it opened the part: nothing in it
                reasons.append(f"{part.name}: {exc}")
                continue
            recovered.append(part.name)
            reasons.append(f"{part.name}: {kept.stop_reason}")
        written.append(out)
    write_set_metadata(dst, written)
    with RecordingSet(dst) as result:
        summary = result.summary()
    return SetRecoveryResult(
        events=summary.events, frames=summary.frames, imu_samples=summary.imu_samples,
        special_events=summary.special_events, was_complete=was_complete,
        stop_reason="; ".join(reasons), parts=len(written), recovered_parts=recovered,
        dropped_parts=dropped)
