"""Reading a recording set (a folder of parts, rosbag2's split-bag layout) as one recording.

``RecordingReader(folder)`` gives a :class:`RecordingSet`: the parts listed in the folder's
``metadata.yaml`` (``relative_file_paths``), in that order, read one after the other.
A part the writer had not finished when it stopped (beyond the listed ones, named like
them) is read too, up to its last complete chunk, and the set then reads as unfinished.
A folder without ``metadata.yaml`` is read from its ``.mcap`` files in the order of their
``_N`` numbers.  Every channel reads across the parts as it would from one file: events
in batches on one grid, frames, IMU, special events and stats in time order.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Generator, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
import yaml

from evpr_dataset.errors import RecordingError
from evpr_dataset.events import EventArray
from evpr_dataset.recording.mcap_io import is_finished
from evpr_dataset.recording.reader import (
    RecordingReader,
    RecordingSummary,
    recording_is_finished,
)
from evpr_dataset.recording.split import SET_METADATA
from evpr_dataset.samples import VehicleSignal

_R = TypeVar("_R")
_NUMBERED = re.compile(r"^(.*)_(\d+)\.mcap$")


def _listed_parts(folder: Path) -> list[Path] | None:
    """Return the parts ``metadata.yaml`` lists, or None when the folder has no such file."""
    meta = folder / SET_METADATA
    if not meta.is_file():
        return None
    hint = "fix it, or delete it to read the folder's .mcap files in the order of their numbers"
    try:
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise RecordingError(f"{meta} cannot be read as YAML ({exc.__class__.__name__}); "
                             f"{hint}") from exc
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    paths = info.get("relative_file_paths") if isinstance(info, dict) else None
    if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        raise RecordingError(f"{meta} has no rosbag2_bagfile_information.relative_file_paths "
                             f"list; {hint}")
    storage = info.get("storage_identifier", "mcap") if isinstance(info, dict) else "mcap"
    if storage != "mcap":
        raise RecordingError(f"{folder} is a rosbag2 bag stored as {storage!r}, not MCAP; "
                             "convert it with `ros2 bag convert` or `evpr-dataset import`")
    parts = [folder / p for p in paths]
    for part in parts:
        if not part.is_file():
            raise RecordingError(f"{part}, a part {meta} lists, is missing; put it back, or "
                                 f"delete {meta.name} to read the parts that are there")
    return parts


def _number(path: Path) -> tuple[int, str]:
    m = _NUMBERED.match(path.name)
    return (int(m.group(2)) if m else -1, path.name)


def _unlisted_tail(folder: Path, listed: list[Path]) -> list[Path]:
    """Parts named like the listed ones, numbered after them (the writer had not finished)."""
    if not listed:
        return sorted(folder.glob(f"{folder.name}_*.mcap"), key=_number)
    m = _NUMBERED.match(listed[-1].name)
    if m is None:
        return []
    stem, last = m.group(1), int(m.group(2))
    tail = [p for p in folder.glob(f"{stem}_*.mcap")
            if (n := _NUMBERED.match(p.name)) and n.group(1) == stem and int(n.group(2)) > last]
    return sorted(tail, key=_number)


def set_parts(folder: str | os.PathLike[str]) -> list[Path]:
    """Return the part files of the recording set in ``folder``, in reading order.

    Raises:
        RecordingError: ``metadata.yaml`` is unreadable or names a missing part, or the
            folder holds no ``.mcap`` file.

    """
    folder = Path(folder)
    listed = _listed_parts(folder)
    if listed is None:
        parts = sorted(folder.glob("*.mcap"), key=_number)
    else:
        parts = listed + _unlisted_tail(folder, listed)
    if not parts:
        raise RecordingError(f"{folder} is a folder with no recording in it (no .mcap file); "
                             "give a recording (.mcap) or the folder of a recording set")
    return parts


def set_is_finished(folder: str | os.PathLike[str]) -> bool:
    """Whether ``folder`` is a finished set: listed in metadata.yaml, every part finished."""
    folder = Path(folder)
    try:
        listed = _listed_parts(folder)
        if not listed or _unlisted_tail(folder, listed):
            return False
        for part in listed:
            with open(part, "rb") as stream:
                if not is_finished(stream, str(part)):
                    return False
    except (RecordingError, OSError):
        return False
    return True


class _Part(RecordingReader):
    """A part of a set: a camera that wrote nothing in it yet (a slave starting) is no error."""

    _require_camera = False


class RecordingSet(RecordingReader):
    """A recording set read as one recording (made by ``RecordingReader(folder)``).

    Every method of :class:`RecordingReader` reads across the parts; :attr:`parts` are
    the readers of the parts themselves.
    """

    def __init__(self, path: str | os.PathLike[str], *, verify_crc: bool = True,
                 camera: str | None = None) -> None:
        # The parts do the reading: none of the one-file state is set up here.
        self.path = Path(path)
        self.verify_crc = verify_crc
        self.camera = camera
        self._what = str(self.path)
        self.parts: list[RecordingReader] = []
        self._empty_tail = ""  # why a last part with nothing readable in it was left out
        try:
            paths = set_parts(self.path)
            for i, part in enumerate(paths):
                try:
                    self.parts.append(_Part(part, verify_crc=verify_crc, camera=camera))
                except RecordingError as exc:
                    # A writer stopped just as it opened a new part leaves it without a
                    # complete chunk: the parts before it are the recording.
                    if (i == 0 or i != len(paths) - 1 or recording_is_finished(part)
                            or part in (_listed_parts(self.path) or [])):
                        raise
                    self._empty_tail = f"{part.name}: {exc}"
            if camera is not None and camera not in self.cameras:
                raise RecordingError(
                    f"{self._what} has no camera {camera!r}; it has "
                    f"{self.cameras or 'one camera, read without camera='}")
        except BaseException:
            self.close()
            raise
        # Without camera=, a set of several cameras reads camera 0, as its parts do.
        self.camera = next((r.camera for r in self.parts if r.camera is not None), camera)
        self._metadata: dict[str, dict[str, Any]] = {}
        self._topic_ids: dict[str, int] = {}
        for reader in self.parts:  # later parts' records supersede earlier ones
            self._metadata.update(reader.metadata)
            for key in reader.topics:
                self._topic_ids.setdefault(key, len(self._topic_ids))
        sizes = {tuple(r.sensor_size) for r in self.parts if r.sensor_size != (0, 0)}
        if len(sizes) > 1:
            self.close()
            raise RecordingError(f"{self.path}: its parts have different sensor sizes "
                                 f"({sorted(sizes)}); they are not one recording")
        self.sensor_size = next((r.sensor_size for r in self.parts if r.sensor_size != (0, 0)),
                                (0, 0))

    def close(self) -> None:
        """Close every part (idempotent)."""
        for reader in self.parts:
            reader.close()

    @property
    def complete(self) -> bool:
        """Whether every part is finished."""
        return not self._empty_tail and all(r.complete for r in self.parts)

    @property
    def stop_reason(self) -> str:
        """Why the scan of the first unfinished part stopped, naming it (empty if none)."""
        for r in self.parts:
            if not r.complete:
                return f"{r.path.name}: {r.stop_reason}"
        return self._empty_tail

    @property
    def cameras(self) -> list[str]:
        """The cameras of a set of several (``dvs0``, ``dvs1``…), in any part; [] for one."""
        return sorted({c for r in self.parts for c in r.cameras})

    @property
    def topics(self) -> dict[str, str]:
        """Topic of each channel present in any part, by channel key."""
        out: dict[str, str] = {}
        for r in self.parts:
            for key, topic in r.topics.items():
                out.setdefault(key, topic)
        return out

    def _payloads(self, keys: Iterable[str], start_ns: int | None, end_ns: int | None
                  ) -> Iterator[tuple[str, int, memoryview]]:
        keys = list(keys)
        for r in self.parts:
            yield from r._payloads(keys, start_ns, end_ns)

    def _event_pieces(self, start_us: int | None, end_us: int | None
                      ) -> Iterator[tuple[EventArray, npt.NDArray[np.int64], int]]:
        # Parts hold consecutive stretches of time, so their pieces chain in time order
        # (iter_events checks it) and batches are cut on one grid across the splits.
        for r in self.parts:
            yield from r._event_pieces(start_us, end_us)

    def map_event_chunks(self, func: Callable[[npt.NDArray[np.int64], npt.NDArray[np.uint32]], _R],
                         *, start_us: int | None = None, end_us: int | None = None
                         ) -> Generator[_R, None, None]:
        """Yield ``func(t, words)`` per chunk of every part, in time order."""
        for r in self.parts:
            yield from r.map_event_chunks(func, start_us=start_us, end_us=end_us)

    def count_events(self) -> int:
        """Count the events of every part."""
        return sum(r.count_events() for r in self.parts)

    def read_signal(self, name: str) -> VehicleSignal:
        """Return the vehicle signal ``name`` across the parts."""
        having = [r.read_signal(name) for r in self.parts if name in r.signal_names()]
        if not having:
            raise RecordingError(
                f"{self._what} has no vehicle signal {name!r}; it has {self.signal_names()}")
        t = np.concatenate([s.t_us for s in having])
        v = np.concatenate([s.values for s in having])
        order = np.argsort(t, kind="stable")
        return VehicleSignal(name, t[order], v[order], having[0].unit)

    def summary(self) -> RecordingSummary:
        """Return the set's duration, counts and metadata, summed over its parts."""
        parts = [r.summary() for r in self.parts]
        channels: dict[str, dict[str, Any]] = {}
        metadata: dict[str, dict[str, Any]] = {}
        for s in parts:
            metadata.update(s.metadata)
            for topic, info in s.channels.items():
                seen = channels.setdefault(topic, {"type": info["type"], "messages": 0})
                seen["messages"] += int(info["messages"])

        def low(values: Iterable[int | None]) -> int | None:
            known = [v for v in values if v is not None]
            return min(known) if known else None

        def high(values: Iterable[int | None]) -> int | None:
            known = [v for v in values if v is not None]
            return max(known) if known else None

        return RecordingSummary(
            path=str(self.path), complete=self.complete,
            file_bytes=sum(r.path.stat().st_size for r in self.parts),
            sensor_size=self.sensor_size, start_us=low(s.start_us for s in parts),
            end_us=high(s.end_us for s in parts), events=sum(s.events for s in parts),
            frames=sum(s.frames for s in parts), imu_samples=sum(s.imu_samples for s in parts),
            special_events=sum(s.special_events for s in parts),
            gps_fixes=sum(s.gps_fixes for s in parts),
            stats_records=sum(s.stats_records for s in parts), channels=dict(sorted(
                channels.items())), metadata=metadata,
            last_event_us=high(s.last_event_us for s in parts),
            last_message_us=high(s.last_message_us for s in parts))
