"""The E2VID text layout: ``W H``, then ``t x y p`` per line, t in seconds; or a zip of it.

rpg_e2vid reads this text (or a zip holding one ``.txt`` member), and ``import text``
reads it back: times are written from the integer microseconds, so reading them back and
rounding to the µs gives the recording's times exactly.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import IO

import numpy as np
import numpy.typing as npt

from evpr_dataset.events import EventArray
from evpr_dataset.exporters._common import (
    BATCH_US,
    ExporterError,
    ExportReport,
    left_out,
    open_reader,
    origin_name,
    resolve_origin,
    staged_output,
)
from evpr_dataset.progress import Progress


def _digits(values: npt.NDArray[np.int64], *, fixed: int = 0) -> tuple[
        npt.NDArray[np.uint8], npt.NDArray[np.bool_]]:
    """ASCII digits of non-negative integers, right-aligned, and the mask of those to keep.

    With ``fixed`` the numbers are zero-padded to that many digits; otherwise each keeps
    its own length (at least one digit).
    """
    top = int(values.max()) if values.size else 0
    width = max(fixed, len(str(top)))
    powers = 10 ** np.arange(width - 1, -1, -1, dtype=np.int64)
    chars = ((values[:, None] // powers) % 10 + 48).astype(np.uint8)
    if fixed:
        return chars, np.ones(chars.shape, dtype=bool)
    n_digits = 1 + (values[:, None] >= powers[None, :-1]).sum(axis=1)
    mask = np.arange(width)[None, :] >= (width - n_digits)[:, None]
    return chars, mask


class _Line:
    """Rows of fixed-width text being assembled column block by column block.

    Each field is looked up in a small table of its possible renderings (viewed as one
    opaque item per row, which numpy gathers far faster than a 2-D fancy index).
    """

    def __init__(self, n: int, width: int) -> None:
        self.chars = np.empty((n, width), dtype=np.uint8)
        self.keep = np.empty((n, width), dtype=bool)
        self.col = 0

    def field(self, table: npt.NDArray[np.uint8], mask: npt.NDArray[np.bool_],
              index: npt.NDArray[np.intp]) -> None:
        w = table.shape[1]
        items = np.ascontiguousarray(table).view(f"V{w}").ravel()
        keeps = np.ascontiguousarray(mask).view(f"V{w}").ravel()
        self.chars[:, self.col : self.col + w] = items[index].view(np.uint8).reshape(-1, w)
        self.keep[:, self.col : self.col + w] = keeps[index].view(np.bool_).reshape(-1, w)
        self.col += w

    def literal(self, char: bytes) -> None:
        self.chars[:, self.col] = char[0]
        self.keep[:, self.col] = True
        self.col += 1

    def text(self) -> bytes:
        return self.chars[:, : self.col][self.keep[:, : self.col]].tobytes()


def _table(top: int, *, fixed: int = 0) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.bool_]]:
    return _digits(np.arange(top + 1, dtype=np.int64), fixed=fixed)


def format_event_lines(events: EventArray, *, time_origin_us: int = 0) -> bytes:
    """Return ``events`` as E2VID text lines ``t x y p``, t in seconds with 6 decimals.

    ``t`` is ``(t_us - time_origin_us) / 1e6`` written from the integer microseconds, so
    reading it back and rounding to the µs gives the same time exactly.
    """
    n = events.size
    if n == 0:
        return b""
    rel = events["t"] - np.int64(time_origin_us)
    if int(rel.min()) < 0:
        raise ExporterError(
            f"an event at t={int(events['t'][int(rel.argmin())])} µs lies before the time "
            f"origin {time_origin_us} µs; choose an earlier origin"
        )
    sec, frac = np.divmod(rel, 1_000_000)
    # Seconds change rarely in sorted times: render each run once.
    starts = np.concatenate(([0], np.flatnonzero(sec[1:] != sec[:-1]) + 1))
    if starts.size * 16 <= n:
        sec_table, sec_mask = _digits(sec[starts])
        sec_index: npt.NDArray[np.intp] = np.repeat(np.arange(starts.size),
                                                    np.diff(np.append(starts, n)))
    else:
        unique_sec = np.unique(sec)
        sec_table, sec_mask = _digits(unique_sec)
        sec_index = np.searchsorted(unique_sec, np.asarray(sec))
    x, y = events["x"], events["y"]
    x_table, x_mask = _table(int(x.max()))
    y_table, y_mask = _table(int(y.max()))
    k_table, k_mask = _table(999, fixed=3)
    p_table, p_mask = _table(1)
    line = _Line(n, sec_table.shape[1] + x_table.shape[1] + y_table.shape[1] + 12)
    line.field(sec_table, sec_mask, sec_index)
    line.literal(b".")
    hi, lo = np.divmod(frac, 1000)
    line.field(k_table, k_mask, hi)
    line.field(k_table, k_mask, lo)
    line.literal(b" ")
    line.field(x_table, x_mask, x)
    line.literal(b" ")
    line.field(y_table, y_mask, y)
    line.literal(b" ")
    line.field(p_table, p_mask, events["p"])
    line.literal(b"\n")
    return line.text()


def export_e2vid(
    recording: str | os.PathLike[str], target: str | os.PathLike[str], *,
    time_origin: str = "unix", overwrite: bool = False, show_progress: bool = False,
) -> ExportReport:
    """Write the events as an E2VID text file, or a zip holding one (``target`` ``.zip``).

    The first line is ``width height``; each further line ``t x y p`` with ``t`` in
    seconds (6 decimals, from ``time_origin``), ``p`` 1 = ON, 0 = OFF.
    """
    src, dst = Path(recording), Path(target)
    with open_reader(src) as reader:
        origin = resolve_origin(reader, time_origin)
        total = reader.count_events()
        width, height = reader.sensor_size
        kept_out = left_out(reader, ("/dvs/events",))
        n = 0
        with staged_output(dst, overwrite=overwrite) as path, _text_sink(path, dst) as sink:
            sink.write(f"{width} {height}\n".encode())
            with Progress(f"export {dst.name}", total=total, unit="ev", unit_scale=True,
                          enabled=show_progress) as bar:
                for batch in reader.iter_events(batch_us=BATCH_US):
                    sink.write(format_event_lines(batch, time_origin_us=origin))
                    n += batch.size
                    bar.update(batch.size)
    kind = "e2vid-zip" if _is_zip(dst) else "e2vid-text"
    return ExportReport(str(src), str(dst), kind, events=n, time_unit="s",
                        notes=(f"t = seconds since {origin_name(origin)}", *kept_out))


def _is_zip(path: Path) -> bool:
    return path.suffix.lower() == ".zip"


class _text_sink:  # noqa: N801 - used as a context manager like open()
    """A binary sink: a plain file, or one deflated text member of a zip archive."""

    def __init__(self, path: Path, named: Path) -> None:
        self._zip: zipfile.ZipFile | None = None
        if _is_zip(named):
            self._zip = zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED,
                                        compresslevel=6)
            self._fh: IO[bytes] = self._zip.open(named.stem + ".txt", "w", force_zip64=True)
        else:
            self._fh = open(path, "wb")  # noqa: SIM115 - closed in __exit__

    def __enter__(self) -> IO[bytes]:
        return self._fh

    def __exit__(self, *exc: object) -> None:
        self._fh.close()
        if self._zip is not None:
            self._zip.close()
