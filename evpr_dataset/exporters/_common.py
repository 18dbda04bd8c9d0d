"""What every exporter shares: the error, the report, the time origin, the staged output."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from evpr_dataset.atomic import staged_path
from evpr_dataset.errors import EvprError, OutputExistsError
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import Frame

BATCH_US = 200_000
TIME_ORIGINS = ("unix", "first")


class ExporterError(EvprError, ValueError):
    """A recording cannot be exported (or the export cannot be written)."""


class ExportOutputExistsError(OutputExistsError, ExporterError):
    """The export to write exists; pass ``overwrite=True`` to replace it."""


@dataclass(frozen=True)
class ExportReport:
    """What an export wrote; ``time_unit`` says how the output counts time."""

    source: str
    output: str
    format: str
    events: int = 0
    frames: int = 0
    files: int = 1
    time_unit: str = "s"
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view (the ``export --json`` object)."""
        out = asdict(self)
        out["notes"] = list(self.notes)
        return out


def open_reader(recording: Path) -> RecordingReader:
    """Open ``recording`` for an export of its events (refused when it has none)."""
    reader = RecordingReader(recording)
    if not reader.has("events"):
        reader.close()
        raise ExporterError(f"{recording} has no events channel; there is nothing to export")
    return reader


def resolve_origin(reader: RecordingReader, time_origin: str) -> int:
    """Return the µs time that ``time_origin`` (``"unix"`` or ``"first"``) counts from."""
    if time_origin not in TIME_ORIGINS:
        raise ExporterError(
            f"time_origin={time_origin!r} is unknown; use 'unix' (seconds since 1970-01-01 "
            "UTC) or 'first' (seconds since the first event)"
        )
    if time_origin == "unix":
        return 0
    for batch in reader.iter_events(batch_us=1):
        return int(batch["t"][0])
    return 0


def origin_name(origin_us: int) -> str:
    """Say in words what a time origin is, for the report's notes."""
    return "the Unix epoch" if origin_us == 0 else f"the first event ({origin_us} µs)"


def left_out(reader: RecordingReader, kept: tuple[str, ...]) -> tuple[str, ...]:
    """Name the recording's channels an export does not carry, with their counts."""
    if not reader.complete:  # an unfinished recording has no message counts
        return ()
    summary = reader.summary()
    rest = [f"{topic} ({int(info['messages']):,})" for topic, info in summary.channels.items()
            if topic not in kept and int(info["messages"])]
    if not rest:
        return ()
    return ("not in this format (export ros2 keeps them): " + ", ".join(rest),)


def seconds(t_us: int, origin_us: int) -> str:
    """``t_us`` as seconds since ``origin_us``, 6 decimals, written from the integer µs."""
    sec, us = divmod(t_us - origin_us, 1_000_000)
    return f"{sec}.{us:06d}"


def frames_in_order(reader: RecordingReader) -> Iterator[Frame]:
    """Yield the recording's frames, refusing one that comes before the one before it."""
    last: int | None = None
    for frame in reader.iter_frames():
        if last is not None and frame.t_us < last:
            raise ExporterError(
                f"{reader.path}: frame {frame.index} at t={frame.t_us} µs comes after one at "
                f"t={last} µs; the recording's frames are out of order"
            )
        last = frame.t_us
        yield frame


def staged_output(target: Path, *, overwrite: bool) -> contextlib.AbstractContextManager[Path]:
    """Refuse an existing ``target`` unless ``overwrite``; else stage it as the importers do.

    See :func:`evpr_dataset.atomic.staged_path`: the block writes at a path beside
    ``target``, and ``target`` appears (or is replaced) only when the block succeeds.
    """
    if target.exists() and not overwrite:
        raise ExportOutputExistsError(target)
    return staged_path(target, error=ExporterError)
