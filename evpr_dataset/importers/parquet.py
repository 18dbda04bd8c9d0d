"""Import event tables stored as Apache Parquet: columns ``t`` (µs), ``x``, ``y``, ``p``.

This is the layout of the later, cleaned versions of Brisbane-Event-VPR
(``*_no_hot_pixels_nobursts_denoised.parquet``, one file per traverse, read by the
sparse-event-vpr code with ``pandas.read_parquet``): one row per event, ``t`` in µs since
the Unix epoch, ``x`` and ``y`` pixel indices, ``p`` the polarity as a bool, 0/1 or -1/+1.
The file carries no sensor size, so it is given (default: the DAVIS346's 346x260).

The file is read with pyarrow (the optional ``parquet`` extra) one record batch at a time,
so memory holds one row group's decoded columns, never the whole table.  Every batch is
checked: no missing values, whole numbers, pixels inside the sensor, polarities that are
polarities, times in order (or sorted within a window: ``unsorted="sort"``).  Other
columns are not imported and are listed in the report.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvprError
from evpr_dataset.events import DAVIS346_SENSOR_SIZE, EVENT_DTYPE, EventArray, SensorSize
from evpr_dataset.importers.common import (
    DEFAULT_SORT_WINDOW_US,
    IMPORTER,
    UNIX_2000_US,
    EventOrderer,
    ImporterError,
    ImportReport,
    check_color_filter,
    check_policy,
    progress,
    staged_output,
    store_color_filter,
    time_range,
)
from evpr_dataset.recording import RecordingWriter

BATCH_ROWS = 1 << 20
"""Rows per record batch read from the file."""
COLUMNS = ("t", "x", "y", "p")
_LAYOUT = "columns t (µs), x, y (pixels) and p (bool, 0/1 or -1/+1)"


def _pyarrow() -> tuple[Any, Any]:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ImporterError(
            "reading parquet needs pyarrow; install it with "
            "`pip install 'evpr-dataset[parquet]'` (or `pip install pyarrow`)") from None
    return pa, pq


def _open(path: Path) -> Any:
    pa, pq = _pyarrow()
    if path.is_file() and path.stat().st_size == 0:
        raise ImporterError(f"{path} is empty; pass a parquet file with {_LAYOUT}")
    try:
        return pq.ParquetFile(path)
    except (pa.ArrowException, OSError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ImporterError(f"{path} is not a readable parquet file ({why}); pass a "
                            f"parquet file with {_LAYOUT}") from None


def _check_schema(path: Path, schema: Any) -> list[str]:
    """Check the four columns' types; return the names of the other columns."""
    pa, _ = _pyarrow()
    names = list(schema.names)
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise ImporterError(
            f"{path} has no column {', '.join(missing)} (its columns: "
            f"{', '.join(names) or 'none'}); an event table has {_LAYOUT}")
    for col in COLUMNS:
        kind = schema.field(col).type
        numeric = pa.types.is_integer(kind) or pa.types.is_floating(kind)
        if not (numeric or (col == "p" and pa.types.is_boolean(kind))):
            raise ImporterError(f"{path}: column {col} holds {kind}, not numbers; an event "
                                f"table has {_LAYOUT}")
    return [n for n in names if n not in COLUMNS]


def _bad(name: str, row: int, col: str, value: Any, why: str) -> ImporterError:
    return ImporterError(f"{name}, row {row + 1}: {col} = {value!r} {why}; an event table "
                         f"has {_LAYOUT}")


def _whole(values: npt.NDArray[Any], name: str, first_row: int, col: str,
           low: int, high: int, why: str) -> npt.NDArray[np.int64]:
    """``values`` as int64, refusing non-whole numbers and values outside [low, high]."""
    if values.dtype.kind == "f":
        bad = ~np.isfinite(values) | (values != np.floor(values))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise _bad(name, first_row + i, col, float(values[i]), "is not a whole number")
        bad = (values < low) | (values > high)
    elif values.dtype.kind == "u":
        bad = values > np.uint64(high)  # low is never above 0
    else:
        bad = (values < low) | (values > high)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise _bad(name, first_row + i, col, values[i].item(), why)
    return values.astype(np.int64)


def _column(batch: Any, col: str, name: str, first_row: int) -> npt.NDArray[Any]:
    arr = batch.column(col)
    if arr.null_count:
        nulls = np.asarray(arr.is_null().to_numpy(zero_copy_only=False))
        i = int(np.flatnonzero(nulls)[0])
        raise _bad(name, first_row + i, col, None, "is missing")
    return np.asarray(arr.to_numpy(zero_copy_only=False))


def convert_batch(batch: Any, *, name: str, first_row: int, sensor_size: SensorSize,
                  t0_us: int | None) -> EventArray:
    """Turn a pyarrow record batch of ``t, x, y, p`` into an event array (checked).

    ``first_row`` is the batch's first row in the file (for error messages); ``t0_us`` as
    in :func:`import_parquet`.
    """
    width, height = sensor_size
    t = _whole(_column(batch, "t", name, first_row), name, first_row, "t",
               -(2**62), 2**62, "is beyond any date in µs")
    if t0_us is None:
        if first_row == 0 and t.size and int(t[0]) < UNIX_2000_US:
            raise ImporterError(
                f"{name}: times start at t = {int(t[0])} µs, so they count from the start of "
                "the sequence, not from the Unix epoch; pass --t0-us with the absolute start "
                "(µs since 1970-01-01 UTC), or --t0-us 0 to keep them relative")
    else:
        t = t + np.int64(t0_us)
    if t.size and int(t.min()) < 0:
        i = int(np.flatnonzero(t < 0)[0])
        raise _bad(name, first_row + i, "t", int(t[i]), "is before the Unix epoch")
    x = _whole(_column(batch, "x", name, first_row), name, first_row, "x", 0, width - 1,
               f"is outside the {width}x{height} sensor (pass the right --sensor-size WxH)")
    y = _whole(_column(batch, "y", name, first_row), name, first_row, "y", 0, height - 1,
               f"is outside the {width}x{height} sensor (pass the right --sensor-size WxH)")
    p = _column(batch, "p", name, first_row)
    if p.dtype.kind != "b":
        bad = (p != 0) & (p != 1) & (p != -1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise _bad(name, first_row + i, "p", p[i].item(),
                       "is not a polarity (bool, 0/1 or -1/+1)")
    out = np.empty(t.size, dtype=EVENT_DTYPE)
    out["t"] = t
    out["x"] = x
    out["y"] = y
    out["p"] = p > 0
    return out


def import_parquet(
    source: str | os.PathLike[str], target: str | os.PathLike[str], *,
    sensor_size: SensorSize = DAVIS346_SENSOR_SIZE, t0_us: int | None = None,
    unsorted: str = "error", sort_window_us: int = DEFAULT_SORT_WINDOW_US,
    compression: str = "zstd", overwrite: bool = False, show_progress: bool = False,
    batch_rows: int = BATCH_ROWS, color_filter: str | None = None,
) -> ImportReport:
    """Import a parquet event table (``t`` µs, ``x``, ``y``, ``p``) into the recording ``target``.

    Args:
        source: the ``.parquet`` file.
        target: the ``.mcap`` recording to write.
        sensor_size: ``(width, height)`` in pixels (the file does not say).
        t0_us: µs added to every time; ``None`` requires absolute times (µs since the
            Unix epoch, after 2000), ``0`` keeps relative ones as they are.
        unsorted: ``"error"`` rejects times that go back; ``"sort"`` reorders them.
        sort_window_us: with ``"sort"``, how late (µs) an event may arrive and be placed.
        compression: chunk compression of the recording (``zstd``, ``lz4``, ``none``).
        overwrite: replace ``target`` if it exists.
        show_progress: show progress (a bar on a terminal, a line now and then elsewhere).
        batch_rows: rows per record batch read (memory holds one batch and its row group).
        color_filter: the camera's colour filter layout (libcaer's name: ``RGBG``, ...,
            ``mono``), stored in the recording's metadata; None: not known.

    Raises:
        ImporterError: pyarrow is missing, the file is not parquet, lacks a column, holds
            a bad value (named by row and column), or times go back; ``target`` is then
            not written.

    """
    src = Path(source)
    policy = check_policy(unsorted)
    layout = check_color_filter(color_filter)
    if not src.is_file():
        raise ImporterError(f"{src} does not exist or is not a file")
    pf = _open(src)
    pa, _ = _pyarrow()
    other = _check_schema(src, pf.schema_arrow)
    rows = int(pf.metadata.num_rows)
    if rows == 0:
        raise ImporterError(f"{src} holds no events (0 rows); there is nothing to import")
    size: SensorSize = (int(sensor_size[0]), int(sensor_size[1]))
    name = str(src)
    orderer = EventOrderer(policy, window_us=sort_window_us, source=name,
                           hint="--unsorted sort (or a larger --sort-window-ms)")
    first: int | None = None
    last: int | None = None
    with staged_output(Path(target), overwrite=overwrite) as path, RecordingWriter(
        path, sensor_size=size, overwrite=True, compression=compression, warm_messages=False,
    ) as writer:
        writer.set_metadata("source", {
            "format": "parquet", "file": src.name, "bytes": src.stat().st_size,
            "rows": rows, "row_groups": int(pf.metadata.num_row_groups),
            "created_by": pf.metadata.created_by,
            "columns": {f.name: str(f.type) for f in pf.schema_arrow},
            "time_unit": "us",
        })
        store_color_filter(writer, layout)

        def write(events: EventArray) -> None:
            nonlocal first, last
            if events.size:
                try:
                    writer.write_events(events)
                except EvprError as exc:
                    raise ImporterError(f"{name}: {exc}") from None
                first, last = time_range(first, last, events["t"][[0, -1]])

        row = 0
        with progress(rows, f"import {src.name}", "ev", enabled=show_progress) as bar:
            try:
                for batch in pf.iter_batches(batch_size=batch_rows, columns=list(COLUMNS)):
                    events = convert_batch(batch, name=name, first_row=row, sensor_size=size,
                                           t0_us=t0_us)
                    write(orderer.push(events, f"rows {row + 1}-{row + batch.num_rows}"))
                    row += batch.num_rows
                    bar.update(batch.num_rows)
            except (pa.ArrowException, OSError) as exc:
                why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise ImporterError(f"{name}: cannot read the rows after row {row} ({why}); "
                                    "the file is damaged or truncated") from None
            write(orderer.flush())
        notes = []
        if orderer.reordered:
            notes.append(f"{orderer.reordered} events were out of time order (up to "
                         f"{orderer.max_backstep_us} µs back) and were sorted")
        report = ImportReport(
            source=str(src), output=str(target), format="parquet", sensor_size=size,
            events=orderer.count, start_us=first, end_us=last,
            reordered_events=orderer.reordered, max_backstep_us=orderer.max_backstep_us,
            skipped={f"column {c}": rows for c in other}, notes=tuple(notes),
        )
        writer.set_metadata("import", {
            "importer": IMPORTER, "command": "import parquet",
            "options": {"sensor_size": list(size), "t0_us": t0_us, "unsorted": policy,
                        "sort_window_us": sort_window_us},
            "time_source": "parquet column t, µs"
            + ("" if t0_us is None else f", plus t0_us={t0_us}"),
            "events": report.events, "reordered_events": report.reordered_events,
            "max_backstep_us": report.max_backstep_us, "skipped": report.skipped,
            "notes": list(report.notes),
        })
    return report
