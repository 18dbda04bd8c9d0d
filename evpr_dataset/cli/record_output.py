"""Where ``evpr-dataset record`` writes: one file or a split set, and the disk guard.

``--split-size`` / ``--split-duration`` make OUT a recording set's folder (rosbag2's
split-bag layout, :mod:`evpr_dataset.recording.split`); ``--min-free`` is the margin the
:class:`~evpr_dataset.recording.disk_guard.DiskGuard` keeps free on OUT's disk.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from evpr_dataset.events import SensorSize
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.recording.disk_guard import DEFAULT_MIN_FREE_BYTES
from evpr_dataset.recording.split import (
    SplitRecordingWriter,
    parse_duration_us,
    parse_size,
)

DISK_GUARD_EXIT = 3
"""Exit status of ``record`` stopped by the disk guard (the recording is complete)."""

_F = TypeVar("_F", bound=Callable[..., Any])


def _size(ctx: click.Context, param: click.Parameter, value: str | None) -> int | None:
    if value is None:
        return None
    try:
        return parse_size(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param=param) from None


def _positive_size(ctx: click.Context, param: click.Parameter, value: str | None) -> int | None:
    size = _size(ctx, param, value)
    if size == 0:
        raise click.BadParameter("0 bytes would give empty parts; give e.g. 4GiB", ctx=ctx,
                                 param=param)
    return size


def _duration(ctx: click.Context, param: click.Parameter, value: str | None) -> int | None:
    if value is None:
        return None
    try:
        us = parse_duration_us(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param=param) from None
    if us <= 0:
        raise click.BadParameter("give a positive duration, e.g. 10m", ctx=ctx, param=param)
    return us


def output_options(func: _F) -> _F:
    """Add ``--split-size``, ``--split-duration`` and ``--min-free`` to a command."""
    func = click.option(
        "--min-free", "min_free", default=f"{DEFAULT_MIN_FREE_BYTES // 1024**2}MiB",
        show_default=True, callback=_size,
        help="Stop cleanly (file finished, exit 3) when OUT's disk has less free space "
             "than this; 0 turns the guard off.")(func)
    func = click.option(
        "--split-duration", "split_us", default=None, callback=_duration,
        help="Start a new part after this much recording time (10m, 90s, 1h): OUT becomes "
             "a folder OUT/OUT_0.mcap, OUT_1.mcap, ... with metadata.yaml.")(func)
    return click.option(
        "--split-size", "split_bytes", default=None, callback=_positive_size,
        help="Start a new part when the open one reaches this size (4GiB, 500MB): OUT "
             "becomes a folder OUT/OUT_0.mcap, OUT_1.mcap, ... with metadata.yaml.")(func)


def output_path(out: Path, *, split: bool) -> Path:
    """OUT as written: a split set's folder drops a ``.mcap`` suffix (``drive/``)."""
    return out.with_suffix("") if split and out.suffix == ".mcap" else out


def open_output(out: Path, *, sensor_size: SensorSize, overwrite: bool,
                split_bytes: int | None, split_us: int | None
                ) -> RecordingWriter | SplitRecordingWriter:
    """Open the recording's writer: one file, or a set split by size and/or duration."""
    if split_bytes is None and split_us is None:
        return RecordingWriter(out, sensor_size=sensor_size, overwrite=overwrite)
    return SplitRecordingWriter(out, split_bytes=split_bytes, split_us=split_us,
                                overwrite=overwrite, sensor_size=sensor_size)


