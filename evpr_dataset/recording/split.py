"""Long recordings as a rosbag2-style set of parts: :class:`SplitRecordingWriter`.

A set is a folder ``NAME/`` holding ``NAME_0.mcap``, ``NAME_1.mcap``, … and the
``metadata.yaml`` that rosbag2 writes beside its split bags (``rosbag2_bagfile_information``
listing every part under ``relative_file_paths`` and ``files``).  Each part is a complete
recording of its own, written by a :class:`~evpr_dataset.recording.RecordingWriter`: it
carries every metadata record set so far, so any part opens alone, and a crash loses at
most the end of the part being written.  :class:`~evpr_dataset.recording.RecordingReader`
opens the folder as one recording (:mod:`evpr_dataset.recording.recording_set`).

A part spans at most ``split_us`` of recording time: parts by time lie on a grid that starts
at the set's first message, and an event or IMU batch that crosses a line of that grid is
cut there, so where a part ends does not depend on how the camera's data was batched (a
recorder behind its camera writes bigger batches).  A gap in the data skips the empty grid
cells.  A part full by ``split_bytes`` on disk ends before the next write, and the grid
starts again at that write.  No message is lost or written twice, and every channel's
messages stay in time order across the parts.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.atomic import atomic_write_text
from evpr_dataset.errors import RecordingError, RecordingExistsError
from evpr_dataset.events import EventArray
from evpr_dataset.recording.writer import RecordingWriter, rosbag2_info, rosbag2_metadata_yaml
from evpr_dataset.samples import CameraInfo, Frame, RecordingStats

SET_METADATA = "metadata.yaml"
"""The file that makes a folder a rosbag2 bag (and one of our recording sets)."""
SPLIT_METADATA = "evpr.split"
"""Metadata record in every part: the set's name, the part's number, the split limits."""

_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([kKmMgGtT]i?[bB]?|[bB])?\s*$")
_SIZE_FACTORS = {"": 1, "b": 1, "k": 1000, "m": 1000**2, "g": 1000**3, "t": 1000**4,
                 "ki": 1024, "mi": 1024**2, "gi": 1024**3, "ti": 1024**4}
_DURATION = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(ms|s|m|min|h)?\s*$")
_DURATION_US = {"ms": 1000, "": 1_000_000, "s": 1_000_000, "m": 60_000_000,
                "min": 60_000_000, "h": 3_600_000_000}


def parse_size(text: str) -> int:
    """Return the bytes of ``text``: ``4GiB``, ``500MB``, ``2M``, ``1048576`` (ValueError else).

    ``k``/``M``/``G``/``T`` are powers of 1000 and ``Ki``/``Mi``/``Gi``/``Ti`` powers of
    1024; a trailing ``B`` is optional.
    """
    m = _SIZE.match(text)
    if m is None:
        raise ValueError(f"{text!r} is not a size; write e.g. 4GiB, 500MB or 1048576 (bytes)")
    unit = (m.group(2) or "").lower().removesuffix("b")
    return int(float(m.group(1)) * _SIZE_FACTORS[unit])


def parse_duration_us(text: str) -> int:
    """Return the µs of ``text``: ``10m``, ``90s``, ``1.5h``, ``500ms``, ``600`` (seconds)."""
    m = _DURATION.match(text)
    if m is None:
        raise ValueError(f"{text!r} is not a duration; write e.g. 10m, 90s, 1h or 600 (seconds)")
    return round(float(m.group(1)) * _DURATION_US[m.group(2) or ""])


def part_name(folder: Path, index: int) -> str:
    """Return the file name of part ``index`` of the set in ``folder``: ``NAME_index.mcap``."""
    return f"{folder.name}_{index}.mcap"


class SplitRecordingWriter:
    """Write a recording as a set of parts in a folder; the sink methods of RecordingWriter.

    Args:
        folder: the set's folder ``NAME/`` (created; its parts are ``NAME_0.mcap``, …).
        split_bytes: start a new part once the open one holds this many bytes on disk
            (parts come out up to one chunk and the reorder window larger).
        split_us: start a new part once the open one spans this much event time, µs.
        overwrite: replace an existing set in ``folder`` (its parts and metadata.yaml).
        writer_options: passed to each part's :class:`RecordingWriter` (``sensor_size``,
            ``compression``, ``chunk_bytes``, …).

    """

    def __init__(self, folder: str | os.PathLike[str], *, split_bytes: int | None = None,
                 split_us: int | None = None, overwrite: bool = False,
                 **writer_options: Any) -> None:
        if split_bytes is not None and split_bytes <= 0:
            raise RecordingError(f"split size {split_bytes} bytes must be positive")
        if split_us is not None and split_us <= 0:
            raise RecordingError(f"split duration {split_us} µs must be positive")
        self.path = Path(folder)
        self.split_bytes = split_bytes
        self.split_us = split_us
        self._options = dict(writer_options)
        prepare_set_folder(self.path, overwrite=overwrite)
        self._metadata: dict[str, dict[str, Any]] = {}
        self._closed_parts: list[str] = []
        self._part_infos: list[dict[str, Any]] = []
        self._topic_counts: dict[str, tuple[str, int]] = {}
        self._span = PartSpan(split_us=split_us, split_bytes=split_bytes)
        self._closed = False
        self._writer = self._open_part()

    # --- context manager ----------------------------------------------------------------

    def __enter__(self) -> SplitRecordingWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # --- parts --------------------------------------------------------------------------

    @property
    def parts(self) -> list[Path]:
        """The part files written so far, the open one last (once closed, each part once)."""
        closed = [self.path / name for name in self._closed_parts]
        return closed if self._closed else [*closed, self._writer.path]

    @property
    def current_part(self) -> Path:
        """The part being written."""
        return self._writer.path

    def _open_part(self) -> RecordingWriter:
        index = len(self._closed_parts)
        writer = RecordingWriter(self.path / part_name(self.path, index), **self._options)
        if index:
            writer.continue_numbering(self._writer)
        writer.set_metadata(SPLIT_METADATA, {
            "set": self.path.name, "part": index, "split_bytes": self.split_bytes,
            "split_us": self.split_us})
        # Every part carries the metadata set so far: each one opens alone.
        for name, data in self._metadata.items():
            writer.set_metadata(name, data)
        return writer

    def _rotate(self, t_us: int) -> None:
        """Close the open part and open the next, whose first message is at ``t_us``."""
        self._finish_part()
        self._writer = self._open_part()
        self._span.begin(t_us)

    def _path(self) -> Path:
        return self._writer.path

    def _finish_part(self) -> None:
        """Close the open part and list it in metadata.yaml (rosbag2 opens the set by it)."""
        writer = self._writer
        writer.close()
        self._closed_parts.append(writer.path.name)
        self._account(writer.path)
        self._write_set_metadata()

    def _account(self, part: Path) -> None:
        info, counts = _part_info(part)
        for topic, (msgtype, n) in counts.items():
            self._topic_counts[topic] = (msgtype, self._topic_counts.get(topic, (msgtype, 0))[1]
                                         + n)
        self._part_infos.append(info)

    def _write_set_metadata(self) -> None:
        _write_set_metadata(self.path, self._closed_parts, self._part_infos, self._topic_counts)

    # --- the sink ----------------------------------------------------------------------

    def write_events(self, events: EventArray) -> None:
        """Append events (as :meth:`RecordingWriter.write_events`), in a new part if due."""
        self._span.write(events["t"], self._path,
                         lambda lo, hi: self._writer.write_events(events[lo:hi]), self._rotate)

    def write_event_words(self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32], *,
                          words_checked: bool = False) -> None:
        """Append events as times and libcaer words (:meth:`RecordingWriter.write_event_words`)."""
        self._span.write(t, self._path, lambda lo, hi: self._writer.write_event_words(
            t[lo:hi], data[lo:hi], words_checked=words_checked), self._rotate)

    def write_frame(self, image: Frame) -> None:
        """Append one APS frame, in a new part if due."""
        self._span.write(np.array([image.t_us], np.int64), self._path,
                         lambda lo, hi: self._writer.write_frame(image), self._rotate)

    def write_imu(self, samples: npt.NDArray[np.void]) -> None:
        """Append IMU samples, in a new part if due."""
        self._span.write(samples["t"], self._path,
                         lambda lo, hi: self._writer.write_imu(samples[lo:hi]), self._rotate)

    def write_special(self, specials: npt.NDArray[np.void]) -> None:
        """Append special events to the open part."""
        self._writer.write_special(specials)

    def write_stats(self, stats: RecordingStats) -> None:
        """Append one interval of recording health to the open part."""
        self._writer.write_stats(stats)

    def write_gps(self, fixes: npt.NDArray[np.void], *,
                  covariance: npt.NDArray[np.float64] | None = None,
                  frame_id: str | None = None) -> None:
        """Append GNSS fixes to the open part (:meth:`RecordingWriter.write_gps`)."""
        self._writer.write_gps(fixes, covariance=covariance, frame_id=frame_id)

    def write_nmea(self, t_us: int, sentence: str, *, frame_id: str | None = None) -> None:
        """Append one raw NMEA sentence to the open part (:meth:`RecordingWriter.write_nmea`)."""
        self._writer.write_nmea(t_us, sentence, frame_id=frame_id)

    def write_localization(self, t_us: int, answer: Mapping[str, Any]) -> None:
        """Append one live localisation answer to the open part."""
        self._writer.write_localization(t_us, answer)

    def write_camera_info(self, info: CameraInfo, *, t_us: int) -> None:
        """Write the camera calibration to the open part."""
        self._writer.write_camera_info(info, t_us=t_us)

    def write_signal(self, name: str, t_us: npt.ArrayLike, values: npt.ArrayLike, *,
                     unit: str) -> None:
        """Append vehicle-signal samples to the open part."""
        self._writer.write_signal(name, t_us, values, unit=unit)

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Store a metadata record in the open part and in every part after it."""
        self._writer.set_metadata(name, data)
        self._metadata[name] = dict(data)

    def flush(self) -> None:
        """Hand the open part's messages to the OS (:meth:`RecordingWriter.flush`)."""
        self._writer.flush()

    def close(self) -> None:
        """Finish the open part and write metadata.yaml; calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        self._finish_part()


def prepare_set_folder(folder: Path, *, overwrite: bool) -> None:
    """Create the set's folder, or empty an earlier set there when ``overwrite``."""
    if folder.exists() or folder.is_symlink():
        if not overwrite:
            raise RecordingExistsError(folder)
        if not folder.is_dir():
            folder.unlink()
        else:
            own = re.compile(rf"^{re.escape(folder.name)}_\d+\.mcap$")
            others = [p.name for p in folder.iterdir()
                      if p.name != SET_METADATA and not own.match(p.name)]
            if others:
                raise RecordingError(
                    f"{folder} holds files that are not parts of a recording set "
                    f"({', '.join(sorted(others)[:3])}); choose another name or move them")
            for p in folder.iterdir():
                p.unlink()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"cannot create {folder}: {exc.strerror}") from exc


class PartSpan:
    """Where the open part of a set ends: the one rule both set writers follow.

    Args:
        split_us: a part spans at most this much time, µs (None: no limit).
        split_bytes: a part ends once it holds this many bytes on disk (None: no limit).

    """

    def __init__(self, *, split_us: int | None, split_bytes: int | None) -> None:
        self.split_us = split_us
        self.split_bytes = split_bytes
        self._start_us: int | None = None  # None: no message written yet
        self._fresh = True  # the open part holds no message yet, so it cannot be full
        self._by_size = False

    def cut(self, part: Path, t: npt.NDArray[np.int64]) -> int | None:
        """Where a batch of times ``t`` (non-decreasing) leaves the open part ``part``.

        Returns None when the whole batch goes into the open part, else the index of the
        first time that belongs to the next one (0: the whole batch does).
        """
        if not t.size:
            return None
        if self._start_us is None:
            self._start_us = int(t[0])
        if (not self._fresh and self.split_bytes is not None
                and _size(part) >= self.split_bytes):
            self._by_size = True
            return 0
        index = None
        if self.split_us is not None and int(t[-1]) >= self._start_us + self.split_us:
            index = int(np.argmax(t >= self._start_us + self.split_us))
        if index == 0 and self._fresh:  # a part always takes its first message
            index = None
        if index != 0:
            self._fresh = False
        return index

    def begin(self, t_us: int) -> None:
        """Start the span of a new part whose first message is at ``t_us`` (:meth:`cut`'s index)."""
        if self.split_us is None or self._start_us is None or self._by_size:
            self._start_us = t_us
        else:  # the grid cell holding t_us, so a gap in the data leaves no empty part
            self._start_us += max(1, (t_us - self._start_us) // self.split_us) * self.split_us
        self._fresh, self._by_size = True, False

    def write(self, t: npt.NDArray[np.int64], part: Callable[[], Path],
              write: Callable[[int, int], None], rotate: Callable[[int], None]) -> None:
        """Write a batch with times ``t`` across as many parts as it spans.

        ``part()`` is the open part's path, ``write(lo, hi)`` writes ``t[lo:hi]``'s messages
        to it and ``rotate(t_us)`` closes it and opens the next (which calls :meth:`begin`).
        """
        lo = 0
        while True:  # ends: a fresh part always takes at least one message
            index = self.cut(part(), t[lo:])
            if index is None:
                write(lo, t.size)
                return
            if index:
                write(lo, lo + index)
            lo += index
            rotate(int(t[lo]))


def _size(part: Path) -> int:
    try:
        return part.stat().st_size
    except OSError:
        return 0


def recording_bytes(out: Path) -> int:
    """Bytes of the recording on disk: the file, or every file of a set's folder."""
    try:
        if out.is_dir():
            return sum(p.stat().st_size for p in out.iterdir() if p.is_file())
        return out.stat().st_size
    except OSError:
        return 0


def _part_info(part: Path) -> tuple[dict[str, Any], dict[str, tuple[str, int]]]:
    """Return a part's entry in metadata.yaml's ``files`` and its message count per topic."""
    from evpr_dataset.recording.reader import RecordingReader

    with RecordingReader(part) as reader:
        summary = reader.summary()
    start_ns = (summary.start_us or 0) * 1000
    end_ns = (summary.last_message_us or 0) * 1000
    counts = {topic: (str(info["type"]), int(info["messages"]))
              for topic, info in summary.channels.items()}
    return {"path": part.name, "starting_time": {"nanoseconds_since_epoch": start_ns},
            "duration": {"nanoseconds": max(0, end_ns - start_ns)},
            "message_count": sum(n for _t, n in counts.values())}, counts


def _write_set_metadata(folder: Path, names: list[str], part_infos: list[dict[str, Any]],
                        topic_counts: dict[str, tuple[str, int]]) -> None:
    infos = [p for p in part_infos if p["message_count"]] or part_infos[:1]
    starts = [p["starting_time"]["nanoseconds_since_epoch"] for p in infos]
    ends = [s + p["duration"]["nanoseconds"] for s, p in zip(starts, infos, strict=True)]
    start = min(starts) if starts else 0
    info = rosbag2_info(
        file_name=names[0], starting_ns=start,
        duration_ns=(max(ends) if ends else 0) - start, counts=topic_counts,
        message_count=sum(n for _t, n in topic_counts.values()))
    info["relative_file_paths"] = list(names)
    info["files"] = list(part_infos)
    atomic_write_text(folder / SET_METADATA, rosbag2_metadata_yaml(info), error=RecordingError)


def write_set_metadata(folder: str | os.PathLike[str], parts: list[Path]) -> None:
    """Write ``folder``'s metadata.yaml listing ``parts`` (finished recordings in it), in order."""
    infos: list[dict[str, Any]] = []
    counts: dict[str, tuple[str, int]] = {}
    for part in parts:
        info, part_counts = _part_info(part)
        infos.append(info)
        for topic, (msgtype, n) in part_counts.items():
            counts[topic] = (msgtype, counts.get(topic, (msgtype, 0))[1] + n)
    _write_set_metadata(Path(folder), [p.name for p in parts], infos, counts)

