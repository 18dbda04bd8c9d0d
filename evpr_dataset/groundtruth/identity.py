"""Which recording a landmark file or ground-truth table belongs to.

A traverse's identity is the start time of its recording (first message, µs since the
Unix epoch), optionally its end time, the camera serial from the ``device`` metadata
record and the SHA-256 of the file.  Start time and serial survive cleaning and
re-export of the same traverse; the SHA-256 pins one exact file.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evpr_dataset.errors import AnnotationError, RecordingError
from evpr_dataset.progress import Progress
from evpr_dataset.recording import RecordingReader
from evpr_dataset.recording.recording_set import set_parts

_HASH_BLOCK = 8 << 20


def format_utc(t_us: int) -> str:
    """Render µs since the Unix epoch as ISO 8601 UTC with microseconds (``...Z``)."""
    dt = _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC) + _dt.timedelta(microseconds=t_us)
    return dt.strftime("%Y-%m-%dT%H:%M:%S.%fZ")


@dataclass(frozen=True)
class RecordingIdentity:
    """What identifies the recording of one traverse.

    Attributes:
        start_us: time of the recording's first message, µs since the Unix epoch.
        end_us: time of its last message (µs), when known.
        name: the recording's file name (informational only, never compared).
        serial: camera serial number, when known.
        sha256: SHA-256 hex digest of the recording file, when pinned.

    """

    start_us: int
    end_us: int | None = None
    name: str = ""
    serial: str | None = None
    sha256: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON form (keys with no value are left out), as in the schemas."""
        out: dict[str, Any] = {"start_us": self.start_us}
        if self.name:
            out["name"] = self.name
        if self.end_us is not None:
            out["end_us"] = self.end_us
        if self.serial is not None:
            out["serial"] = self.serial
        if self.sha256 is not None:
            out["sha256"] = self.sha256
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RecordingIdentity:
        """Inverse of :meth:`to_dict` (the dict is assumed schema-valid)."""
        end = data.get("end_us")
        return cls(
            start_us=int(data["start_us"]),
            end_us=None if end is None else int(end),
            name=str(data.get("name", "")),
            serial=None if data.get("serial") is None else str(data["serial"]),
            sha256=None if data.get("sha256") is None else str(data["sha256"]),
        )

    def describe(self) -> str:
        """One-line human description: name, start time, serial."""
        parts = [self.name or "recording", f"starting {format_utc(self.start_us)}"]
        parts.append(f"({self.start_us} µs)")
        if self.serial:
            parts.append(f"serial {self.serial}")
        return " ".join(parts)

    def contains(self, t_us: int) -> bool:
        """Whether ``t_us`` lies within ``[start_us, end_us]`` (end open when unknown)."""
        return t_us >= self.start_us and (self.end_us is None or t_us <= self.end_us)


def file_sha256(path: str | os.PathLike[str], *, progress: bool | None = None) -> str:
    """SHA-256 hex digest of a file, read in 8 MiB blocks.

    ``progress=False`` shows no progress; otherwise a bar on a terminal and a line now and
    then elsewhere (:mod:`evpr_dataset.progress`).  A recording set's folder hashes as
    its parts' bytes one after the other, in reading order.
    """
    p = Path(path)
    digest = hashlib.sha256()
    files = set_parts(p) if p.is_dir() else [p]
    size = sum(f.stat().st_size for f in files)
    with Progress(f"sha256 {p.name}", total=size, unit="B", unit_scale=True,
                  enabled=progress) as bar:
        for f in files:
            with open(f, "rb") as fh:
                while block := fh.read(_HASH_BLOCK):
                    digest.update(block)
                    bar.update(len(block))
    return digest.hexdigest()


def _serial(metadata: Mapping[str, Mapping[str, Any]]) -> str | None:
    # The driver stores the camera configuration in the "device" record; other writers
    # (importers) may use another record name, so any record with a serial is accepted.
    names = ["device", *sorted(n for n in metadata if n != "device")]
    for name in names:
        record = metadata.get(name)
        if record is not None and record.get("serial") not in (None, ""):
            return str(record["serial"])
    return None


def recording_identity(
    path: str | os.PathLike[str], *, with_hash: bool = False, progress: bool | None = None
) -> RecordingIdentity:
    """Read the identity of the recording at ``path``.

    Args:
        path: a recording (``.mcap``).
        with_hash: also compute the file's SHA-256 (reads the whole file once).
        progress: progress while hashing (False: none; see :func:`file_sha256`).

    Raises:
        AnnotationError: the recording cannot be read or holds no messages.

    """
    p = Path(path)
    try:
        with RecordingReader(p) as reader:
            summary = reader.summary()
            serial = _serial(reader.metadata)
    except RecordingError as exc:
        raise AnnotationError(f"cannot read recording {p}: {exc}") from exc
    if summary.start_us is None:
        raise AnnotationError(f"recording {p} holds no messages, so it has no start time")
    return RecordingIdentity(
        start_us=int(summary.start_us),
        end_us=None if summary.end_us is None else int(summary.end_us),
        name=p.name, serial=serial,
        sha256=file_sha256(p, progress=progress) if with_hash else None,
    )


def identity_mismatches(
    expected: RecordingIdentity, actual: RecordingIdentity
) -> list[tuple[str, str]]:
    """Compare a file's stated identity with a recording's; return ``(field, message)`` pairs.

    ``start_us`` must be equal; ``serial`` must be equal when both are known; ``sha256`` is
    compared when the file states one (``actual.sha256`` must then have been computed).
    """
    out: list[tuple[str, str]] = []
    if expected.start_us != actual.start_us:
        delta_s = (actual.start_us - expected.start_us) / 1e6
        out.append(("start_us", (
            f"recording_start_us={expected.start_us} ({format_utc(expected.start_us)}) but "
            f"{actual.name or 'the recording'} starts at {actual.start_us} "
            f"({format_utc(actual.start_us)}, {delta_s:+.6f} s)"
        )))
    if expected.serial is not None and actual.serial is not None and (
        expected.serial != actual.serial
    ):
        out.append(("serial", (
            f"serial={expected.serial} but {actual.name or 'the recording'} was made with camera "
            f"{actual.serial}"
        )))
    if expected.sha256 is not None and actual.sha256 is not None and (
        expected.sha256 != actual.sha256
    ):
        out.append(("sha256", (
            f"sha256={expected.sha256[:16]}… but {actual.name or 'the recording'} hashes to "
            f"{actual.sha256[:16]}… (a cleaned or re-exported copy has another hash: drop the "
            "sha256 line to match by start time and serial only)"
        )))
    return out
