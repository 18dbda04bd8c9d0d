"""The rpg / E2VID text layouts: ``t x y p`` lines, t in seconds, optional ``W H`` header.

Three shapes of the same format are read:

* a text file (rpg_e2vid's ``extract_events_from_rosbag.py`` output, the RPG Event-Camera
  Dataset's ``events.txt``): an optional first line ``width height``, then one event per
  line, ``t x y p`` separated by blanks, t in seconds (float), p in {0, 1} (or -1/+1);
* a zip archive holding one such text file (rpg_e2vid's ``.zip`` input);
* a dataset folder as the RPG Event-Camera Dataset ships it: ``events.txt`` plus, when
  present, ``images.txt`` (``t path`` per line, PNG frames), ``imu.txt``
  (``t ax ay az gx gy gz``, m/s² and rad/s) and ``calib.txt`` (kept as metadata).

Seconds are rounded to the nearest microsecond.  Text files often count time from the
start of the sequence; such times must be given their absolute start (``t0_us``) or be
kept as they are on purpose (``t0_us=0``).

The E2VID exporter writes the same layout (:mod:`evpr_dataset.exporters.e2vid`).
"""

from __future__ import annotations

import io
import os
import re
import zipfile
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from evpr_dataset.errors import EvprError
from evpr_dataset.events import EVENT_DTYPE, EventArray, SensorSize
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
from evpr_dataset.samples import IMU_DTYPE

CHUNK_ROWS = 1 << 20
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


@dataclass(frozen=True)
class TextSource:
    """Where the parts of a text dataset are: the event text and optional extras."""

    events: Path
    member: str | None = None  # inside a zip archive
    images: Path | None = None
    imu: Path | None = None
    calib: Path | None = None
    kind: str = "e2vid-text"


def locate(source: Path) -> TextSource:
    """Find the event text (and the extras of a dataset folder) behind ``source``."""
    if source.is_dir():
        candidates = [source / "events.txt", source / "events.zip"]
        found = [p for p in candidates if p.is_file()]
        if not found:
            found = sorted(p for p in source.glob("events*.txt") if p.is_file())
        if len(found) != 1:
            names = ", ".join(p.name for p in found) or "none"
            raise ImporterError(
                f"{source} is a folder but holds {len(found)} event files ({names}); it must "
                "hold exactly one events.txt (or events.zip); pass the event file itself"
            )
        inner = locate(found[0])

        def extra(name: str) -> Path | None:
            path = source / f"{name}.txt"
            return path if path.is_file() else None

        return TextSource(inner.events, inner.member, extra("images"), extra("imu"),
                          extra("calib"), kind="rpg-folder")
    if not source.is_file():
        raise ImporterError(f"{source} does not exist")
    is_zip = zipfile.is_zipfile(source)
    if not is_zip and source.suffix.lower() == ".zip":
        why = "it is empty" if source.stat().st_size == 0 else "no zip directory"
        raise ImporterError(f"{source} is not a zip archive ({why}); pass an E2VID text "
                            "file or a zip holding one")
    if is_zip:
        with zipfile.ZipFile(source) as zf:
            members = [m.filename for m in zf.infolist() if not m.is_dir()]
        texts = [m for m in members if m.endswith(".txt")] or members
        if len(texts) != 1:
            raise ImporterError(
                f"{source} holds {len(texts)} candidate event files "
                f"({', '.join(texts) or 'none'}); an E2VID zip holds exactly one .txt"
            )
        return TextSource(source, texts[0], kind="e2vid-zip")
    return TextSource(source)


def _open(src: TextSource, stack: ExitStack) -> IO[bytes]:
    if src.member is None:
        return stack.enter_context(open(src.events, "rb"))
    zf = stack.enter_context(zipfile.ZipFile(src.events))
    return stack.enter_context(zf.open(src.member))


_SHOWN_CHARS = 60
"""Longest piece of a bad line quoted in an error message."""


def _read_header(fh: IO[bytes], name: str) -> tuple[SensorSize | None, int, bytes]:
    """Return ``(W, H) or None``, the count of lines before the data, the first data line."""
    skipped = 0
    while True:
        raw = fh.readline()
        if not raw:
            return None, skipped, b""
        line = raw.strip()
        if not line or line.startswith(b"#"):
            skipped += 1
            continue
        tokens = line.split()
        if len(tokens) == 2 and all(t.isdigit() for t in tokens):
            return (int(tokens[0]), int(tokens[1])), skipped + 1, b""
        if len(tokens) == 4:
            return None, skipped, raw
        text = line.decode("utf-8", errors="replace")
        if "\ufffd" in text or not text.isprintable():  # never echo binary data
            raise ImporterError(f"{name} is not a text file (it holds non-text bytes); pass "
                                "E2VID text, 't x y p' per line")
        shown = text if len(text) <= _SHOWN_CHARS else text[: _SHOWN_CHARS - 3] + "..."
        raise ImporterError(
            f"{name}, line {skipped + 1}: {shown!r} is neither a "
            "'width height' header nor an event 't x y p'; this is not an E2VID text file"
        )


def _bad_row(name: str, first_row: int, frame: pd.DataFrame, col: str, mask: Any,
             why: str) -> ImporterError:
    i = int(np.flatnonzero(np.asarray(mask))[0])
    value = frame[col].iloc[i]
    return ImporterError(
        f"{name}, event row {first_row + i + 1}: {col} = {value!r} {why}; each line must be "
        "'t x y p' with t in seconds, x and y whole pixels, p 0 or 1"
    )


def iter_text_events(
    fh: IO[bytes], *, name: str, first_line: bytes = b"", t0_us: int | None,
    sensor_size: SensorSize | None, chunk_rows: int = CHUNK_ROWS, line_offset: int = 0,
) -> Iterator[EventArray]:
    """Yield event batches parsed from an open text stream positioned at the data.

    ``first_line`` is a data line already read (by the header probe) and ``line_offset``
    the number of lines before the stream's first one, for error messages.  Raises
    :class:`ImporterError` naming the row for malformed lines, times before the epoch,
    relative times without ``t0_us``, polarities other than 0/1/-1 and events outside
    ``sensor_size``.
    """
    stream: IO[bytes] = io.BufferedReader(_Prepend(first_line, fh)) if first_line else fh
    try:
        reader = pd.read_csv(
            # A fifth column catches rows with one field too many (with four names pandas
            # would silently take a fifth field as the row index).
            stream, sep=r"\s+", header=None, names=["t", "x", "y", "p", "extra"], comment="#",
            chunksize=chunk_rows, engine="c", skip_blank_lines=True,
        )
        row = 0
        for frame in reader:
            if frame.empty:  # an empty stream gives one empty frame of text columns
                continue
            yield _convert(frame, name=name, first_row=row, t0_us=t0_us,
                           sensor_size=sensor_size)
            row += len(frame)
    except pd.errors.ParserError as exc:
        detail = str(exc).split("C error:")[-1].strip()
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", detail)
        if m:
            detail = f"line {int(m.group(2)) + line_offset} has {m.group(3)} fields, not 4"
        raise ImporterError(
            f"{name}: malformed line ({detail}); each line must be 't x y p'"
        ) from None
    except UnicodeDecodeError:
        raise ImporterError(f"{name} is not a text file (it holds non-text bytes)") from None


def _convert(
    frame: pd.DataFrame, *, name: str, first_row: int, t0_us: int | None,
    sensor_size: SensorSize | None,
) -> EventArray:
    cols: dict[str, npt.NDArray[Any]] = {}
    extra = frame["extra"].notna().to_numpy()
    if extra.any():
        i = int(np.flatnonzero(extra)[0])
        raise ImporterError(
            f"{name}, event row {first_row + i + 1} has 5 fields, not 4; each line must be "
            "'t x y p'"
        )
    for col in ("t", "x", "y", "p"):
        series = frame[col]
        if getattr(series.dtype, "kind", "O") not in "iufb":  # text (object or str dtype)
            numeric = pd.to_numeric(series, errors="coerce")
            raise _bad_row(name, first_row, frame, col, numeric.isna(), "is not a number")
        values = series.to_numpy(dtype=np.float64)
        missing = np.isnan(values)
        if missing.any():
            raise _bad_row(name, first_row, frame, col, missing,
                           "is missing (the line has fewer than 4 fields)")
        cols[col] = values
    t_us = np.rint(cols["t"] * 1e6).astype(np.int64)
    if t0_us is None:
        if t_us.size and int(t_us[0]) < UNIX_2000_US:
            raise ImporterError(
                f"{name}: times start at {cols['t'][0]:.6f} s, so they count from the start "
                "of the sequence, not from the Unix epoch; pass --t0-us with the absolute "
                "start (µs since 1970-01-01 UTC), or --t0-us 0 to keep them relative"
            )
    else:
        t_us += np.int64(t0_us)
    if (t_us < 0).any():
        raise _bad_row(name, first_row, frame, "t", t_us < 0,
                       "is before the Unix epoch once the time origin is added")
    for col in ("x", "y"):
        v = cols[col]
        bad = (v < 0) | (v != np.floor(v)) | (v > 0xFFFF)
        if bad.any():
            raise _bad_row(name, first_row, frame, col, bad, "is not a pixel index")
    p = cols["p"]
    bad_p = (p != 0) & (p != 1) & (p != -1)
    if bad_p.any():
        raise _bad_row(name, first_row, frame, "p", bad_p, "is not a polarity (0/1 or -1/+1)")
    if sensor_size is not None:
        width, height = sensor_size
        outside = (cols["x"] >= width) | (cols["y"] >= height)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            raise ImporterError(
                f"{name}, event row {first_row + i + 1}: pixel ({int(cols['x'][i])}, "
                f"{int(cols['y'][i])}) lies outside the {width}x{height} sensor; pass the "
                "right --sensor-size WxH"
            )
    out = np.empty(t_us.size, dtype=EVENT_DTYPE)
    out["t"] = t_us
    out["x"] = cols["x"]
    out["y"] = cols["y"]
    out["p"] = p > 0
    return out


class _Prepend(io.RawIOBase):
    """A byte stream that yields ``head`` and then the rest of ``tail``."""

    def __init__(self, head: bytes, tail: IO[bytes]) -> None:
        self._head = head
        self._tail = tail

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")
        if self._head:
            n = min(len(view), len(self._head))
            view[:n] = self._head[:n]
            self._head = self._head[n:]
            return n
        data = self._tail.read(len(view))
        view[: len(data)] = data
        return len(data)


def _read_table(path: Path, columns: int, what: str) -> list[list[str]]:
    rows = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for number, line in enumerate(fh, 1):
            tokens = line.split()
            if not tokens or tokens[0].startswith("#"):
                continue
            if len(tokens) != columns:
                raise ImporterError(
                    f"{path}, line {number}: {len(tokens)} fields, expected {columns} ({what})"
                )
            rows.append(tokens)
    return rows


def _seconds_to_us(token: str, path: Path, number: int, t0_us: int | None) -> int:
    if not _NUMBER.match(token):
        raise ImporterError(f"{path}, row {number}: time {token!r} is not a number of seconds")
    t = int(np.rint(float(token) * 1e6))
    if t0_us is None:
        if t < UNIX_2000_US:
            raise ImporterError(
                f"{path}: times start at {token} s, relative to the sequence start; pass "
                "--t0-us with the absolute start, or --t0-us 0 to keep them relative"
            )
        return t
    return t + t0_us


def _frames(path: Path, t0_us: int | None) -> Iterator[tuple[int, str, npt.NDArray[Any]]]:
    import cv2

    for number, (t_text, rel) in enumerate(_read_table(path, 2, "t image_path"), 1):
        t = _seconds_to_us(t_text, path, number, t0_us)
        img_path = path.parent / rel
        img = cv2.imread(str(img_path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ImporterError(f"{path}, row {number}: cannot read image {img_path}")
        if img.ndim == 2:
            enc = "mono16" if img.dtype == np.uint16 else "mono8"
        elif img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8:
            enc = "bgr8"  # OpenCV's channel order
        else:
            raise ImporterError(
                f"{img_path}: images of shape {img.shape} and type {img.dtype} are not "
                "supported (grey 8/16-bit or 8-bit colour are)"
            )
        if enc == "mono8" and img.dtype != np.uint8:
            raise ImporterError(f"{img_path}: {img.dtype} images are not supported")
        yield t, enc, img


def _imu(path: Path, t0_us: int | None) -> npt.NDArray[np.void]:
    rows = _read_table(path, 7, "t ax ay az gx gy gz")
    out = np.zeros(len(rows), dtype=IMU_DTYPE)
    out["temperature_c"] = np.nan
    for i, row in enumerate(rows):
        out["t"][i] = _seconds_to_us(row[0], path, i + 1, t0_us)
        try:
            for name, value in zip(("ax", "ay", "az", "gx", "gy", "gz"), row[1:], strict=True):
                out[name][i] = float(value)
        except ValueError:
            raise ImporterError(f"{path}, row {i + 1}: {row[1:]} are not numbers") from None
    return out[np.argsort(out["t"], kind="stable")]


def import_text(
    source: str | os.PathLike[str], target: str | os.PathLike[str], *,
    sensor_size: SensorSize | None = None, t0_us: int | None = None,
    unsorted: str = "error", sort_window_us: int = DEFAULT_SORT_WINDOW_US,
    compression: str = "zstd", overwrite: bool = False, show_progress: bool = False,
    color_filter: str | None = None,
) -> ImportReport:
    """Import an E2VID text or zip file, or an RPG dataset folder, into ``target``.

    Args:
        source: a text file, a zip holding one, or a folder with ``events.txt``
            (and optionally ``images.txt``, ``imu.txt``, ``calib.txt``).
        target: the ``.mcap`` recording to write.
        sensor_size: ``(width, height)``; required when the file has no ``W H`` header,
            and it wins over the header when both are given.
        t0_us: µs since the Unix epoch added to every time; ``None`` requires the file's
            times to be absolute already (Unix seconds), ``0`` keeps them as they are.
        unsorted: ``"error"`` rejects times that go back; ``"sort"`` reorders them.
        sort_window_us: with ``"sort"``, how late (µs) an event may arrive and be placed.
        compression: chunk compression of the recording (``zstd``, ``lz4``, ``none``).
        overwrite: replace ``target`` if it exists.
        color_filter: the camera's colour filter layout (libcaer's name: ``RGBG``, ...,
            ``mono``), stored in the recording's metadata; None: not known.
        show_progress: show progress (a bar on a terminal, a line now and then elsewhere).

    """
    src_path = Path(source)
    policy = check_policy(unsorted)
    layout = check_color_filter(color_filter)
    src = locate(src_path)
    name = str(src.events) + (f":{src.member}" if src.member else "")
    notes: list[str] = []
    with ExitStack() as stack:
        fh = _open(src, stack)
        header, n_lines, first_line = _read_header(fh, name)
        if header is None and not first_line:
            raise ImporterError(f"{name} holds no events (no 't x y p' lines); there is "
                                "nothing to import")
        if sensor_size is not None:
            size: SensorSize = (int(sensor_size[0]), int(sensor_size[1]))
        elif header is not None:
            size = header
        else:
            raise ImporterError(
                f"{name} has no 'width height' header line; pass --sensor-size WxH "
                "(e.g. 240x180 for a DAVIS240, 346x260 for a DAVIS346)"
            )
        if header is not None and sensor_size is not None and header != tuple(sensor_size):
            notes.append(f"the file's header says {header[0]}x{header[1]}; "
                         f"{size[0]}x{size[1]} was used as asked")
        orderer = EventOrderer(policy, window_us=sort_window_us, source=name,
                               hint="--unsorted sort (or a larger --sort-window-ms)")
        first: int | None = None
        last: int | None = None
        n_frames = 0
        n_imu = 0
        with staged_output(Path(target), overwrite=overwrite) as path, RecordingWriter(
            path, sensor_size=size, overwrite=True, compression=compression,
            warm_messages=False,
        ) as writer:
            store_color_filter(writer, layout)
            writer.set_metadata("source", _source_metadata(src, header))

            def write(events: EventArray) -> None:
                nonlocal first, last
                if events.size:
                    try:
                        writer.write_events(events)
                    except EvprError as exc:
                        raise ImporterError(f"{name}: {exc}") from None
                    first, last = time_range(first, last, events["t"][[0, -1]])

            with progress(None, f"import {src.events.name}", "ev", enabled=show_progress) as bar:
                for batch in iter_text_events(fh, name=name, first_line=first_line,
                                              t0_us=t0_us, sensor_size=size,
                                              line_offset=n_lines):
                    write(orderer.push(batch))
                    bar.update(batch.size)
                write(orderer.flush())
            if orderer.count == 0:  # refused, not written as an empty recording
                raise ImporterError(f"{name} holds no events (no 't x y p' lines); there is "
                                    "nothing to import")
            if src.images is not None:
                for t, enc, img in _frames(src.images, t0_us):
                    writer.write_frame(img, t_us=t, encoding=enc)
                    n_frames += 1
            if src.imu is not None:
                samples = _imu(src.imu, t0_us)
                writer.write_imu(samples)
                n_imu = samples.size
            if orderer.reordered:
                notes.append(f"{orderer.reordered} events were out of time order (up to "
                             f"{orderer.max_backstep_us} µs back) and were sorted")
            report = ImportReport(
                source=str(src_path), output=str(target), format=src.kind, sensor_size=size,
                events=orderer.count, frames=n_frames, imu_samples=n_imu, start_us=first,
                end_us=last, reordered_events=orderer.reordered,
                max_backstep_us=orderer.max_backstep_us, notes=tuple(notes),
            )
            writer.set_metadata("import", {
                "importer": IMPORTER, "command": "import text",
                "options": {"sensor_size": list(size), "t0_us": t0_us, "unsorted": policy,
                            "sort_window_us": sort_window_us},
                "time_source": "text seconds rounded to the nearest µs"
                + ("" if t0_us is None else f", plus t0_us={t0_us}"),
                "events": report.events, "frames": n_frames, "imu_samples": n_imu,
                "reordered_events": report.reordered_events,
                "max_backstep_us": report.max_backstep_us, "notes": list(report.notes),
            })
    return report


def _source_metadata(src: TextSource, header: SensorSize | None) -> dict[str, Any]:
    meta: dict[str, Any] = {
        "format": src.kind, "file": src.events.name, "bytes": src.events.stat().st_size,
        "member": src.member, "header": list(header) if header else None,
        "time_unit": "s",
    }
    for key, path in (("images_file", src.images), ("imu_file", src.imu)):
        meta[key] = path.name if path else None
    if src.calib is not None:
        meta["calib_txt"] = src.calib.read_text(encoding="utf-8", errors="replace").strip()
    return meta
