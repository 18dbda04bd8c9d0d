"""The annotation index of a recording: built once, stored beside it, loaded in a moment.

Opening a traverse for annotation needs its frame times, an event-rate timeline, small
thumbnails along the drive and the stationary periods detected in it.  All of them take
a pass over every event and frame, which for a 20-minute drive is minutes, so they are
built once and stored in a folder beside the recording (``<recording>.annotate/``; in
the user's cache folder when the recording's folder cannot be written).  The folder is
keyed by the recording's identity (:func:`evpr_dataset.groundtruth.recording_identity`:
start and end time, camera serial) together with the file's size and modification time,
so a recording that changes is indexed again; an index that cannot be read is rebuilt,
never trusted.  The thumbnails are memory-mapped and read only when the page asks for
them.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth import StationaryPeriod, recording_identity
from evpr_dataset.groundtruth import detect_stationary as detect_stationary_periods
from evpr_dataset.progress import Progress
from evpr_dataset.recording import RecordingReader

INDEX_VERSION = 1
"""Bumped whenever what the index holds changes, so older indexes are rebuilt."""

THUMB_WIDTH = 96
"""Thumbnail width in pixels (height keeps the image's aspect)."""

MAX_THUMBS = 1_200
"""At most this many thumbnails per recording: one a second up to 20 minutes."""

_MIN_THUMB_US = 1_000_000
_THUMB_WINDOW_US = 30_000
_SUFFIX = ".annotate"

OnProgress = Callable[[str, float, float], None]
"""Called as the index is built: what is being done, how much of it is done, of how much."""
_REPORT_FRAMES = 250


def index_folder(recording: Path) -> Path:
    """Where the index of ``recording`` is stored beside it."""
    return recording.with_name(recording.name + _SUFFIX)


def fallback_folder(recording: Path) -> Path:
    """Where it is stored when the recording's folder cannot be written (the user's cache)."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    digest = hashlib.sha256(str(recording.resolve()).encode()).hexdigest()[:16]
    return base / "evpr-dataset" / "annotate" / f"{recording.name}-{digest}"


def recording_key(recording: Path) -> dict[str, Any]:
    """Return what the index is keyed by: the recording's identity, size and mtime."""
    ident = recording_identity(recording)
    st = recording.stat()
    return {"version": INDEX_VERSION, "identity": ident.to_dict(), "size": st.st_size,
            "mtime_ns": st.st_mtime_ns}


def thumb_step_us(span_us: int) -> int:
    """Time between thumbnails: a whole second or more, at most :data:`MAX_THUMBS` of them."""
    raw = max(_MIN_THUMB_US, -(-span_us // MAX_THUMBS))
    return -(-raw // _MIN_THUMB_US) * _MIN_THUMB_US


@dataclass
class RecordingIndex:
    """What the workbench needs of a recording without reading it again.

    Attributes:
        frame_times: APS frame timestamps, sorted (µs).
        frame_shape: ``(height, width)`` of the frames, or None without frames.
        bin_us: width of each timeline bin (µs).
        counts: events per timeline bin.
        thumb_times: time each thumbnail shows (µs).
        stationary: stationary periods detected in the recording.
        stationary_note: why none could be detected ('' when they could).
        gps: ``(n, 3)`` GPS fixes: time (µs), latitude, longitude (degrees); may be empty.
        folder: where the index is stored.
        built: whether it was built now (False: loaded).

    """

    frame_times: npt.NDArray[np.int64]
    frame_shape: tuple[int, int] | None
    bin_us: int
    counts: npt.NDArray[np.int64]
    thumb_times: npt.NDArray[np.int64]
    stationary: tuple[StationaryPeriod, ...]
    stationary_note: str
    gps: npt.NDArray[np.float64]
    folder: Path
    built: bool = False
    _thumbs: npt.NDArray[np.uint8] | None = field(default=None, repr=False)

    def thumbnail(self, i: int) -> npt.NDArray[np.uint8]:
        """Thumbnail ``i`` (8-bit grey), read from the stored index on first use."""
        if self._thumbs is None:
            path = self.folder / "thumbs.npy"
            try:
                self._thumbs = np.load(path, mmap_mode="r")
            except (OSError, ValueError) as exc:
                raise AnnotationError(f"cannot read the thumbnails in {path}: {exc}; delete "
                                      f"the folder {self.folder} to build them again") from exc
        thumbs = self._thumbs
        if not 0 <= i < thumbs.shape[0]:
            raise AnnotationError(f"no thumbnail {i}: there are {thumbs.shape[0]}")
        return np.asarray(thumbs[i])


def _thumb_size(width: int, height: int) -> tuple[int, int]:
    if width <= 0 or height <= 0:
        return THUMB_WIDTH, THUMB_WIDTH * 3 // 4
    return THUMB_WIDTH, max(1, round(THUMB_WIDTH * height / width))


class _Builder:
    """One pass over frames, one over events; each keeps only small per-bin sums."""

    def __init__(self, reader: RecordingReader, role: str, name: str,
                 progress: bool | None, on_progress: OnProgress | None = None) -> None:
        self.reader = reader
        self.role = role
        self.name = name
        self.progress = progress
        self.on_progress = on_progress
        s = reader.summary()
        if s.start_us is None or s.end_us is None:
            raise AnnotationError(f"the {role} recording {name} holds no messages")
        self.start_us, self.end_us = int(s.start_us), int(s.end_us)
        self.n_frames, self.n_events = int(s.frames), int(s.events)
        span = self.end_us - self.start_us + 1
        self.thumb_us = thumb_step_us(span)
        self.n_thumbs = -(-span // self.thumb_us)

    def frames(self, to_uint8: Any) -> tuple[npt.NDArray[np.int64], tuple[int, int] | None,
                                             npt.NDArray[np.uint8] | None]:
        if self.n_frames == 0:
            return np.empty(0, dtype=np.int64), None, None
        times: list[int] = []
        thumbs: npt.NDArray[np.uint8] | None = None
        shape: tuple[int, int] | None = None
        filled = np.zeros(self.n_thumbs, dtype=bool)
        desc = f"indexing the {self.role}'s frames ({self.name}), once"
        with Progress(desc, total=self.n_frames, unit="frames", enabled=self.progress) as bar:
            for frame in self.reader.iter_frames():
                times.append(frame.t_us)
                bar.update(1)
                if self.on_progress is not None and len(times) % _REPORT_FRAMES == 1:
                    self.on_progress(desc, len(times), self.n_frames)
                k = min(max((frame.t_us - self.start_us) // self.thumb_us, 0), self.n_thumbs - 1)
                if filled[k]:
                    continue
                img = to_uint8(frame)
                if thumbs is None:
                    shape = (int(img.shape[0]), int(img.shape[1]))
                    tw, th = _thumb_size(shape[1], shape[0])
                    thumbs = np.full((self.n_thumbs, th, tw), 0, dtype=np.uint8)
                grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                thumbs[k] = cv2.resize(grey, (thumbs.shape[2], thumbs.shape[1]),
                                       interpolation=cv2.INTER_AREA)
                filled[k] = True
        out = np.asarray(times, dtype=np.int64)
        out.sort(kind="stable")
        if thumbs is not None:
            # A second without a frame shows the last frame before it.
            last = np.maximum.accumulate(np.where(filled, np.arange(self.n_thumbs), 0))
            thumbs = thumbs[last]
        return out, shape, thumbs

    def events(self, bin_us: int, want_thumbs: bool
               ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint8] | None]:
        span = self.end_us - self.start_us + 1
        n_bins = -(-span // bin_us)
        counts = np.zeros(n_bins, dtype=np.int64)
        width, height = self.reader.sensor_size
        want_thumbs = want_thumbs and width > 0 and height > 0
        tw, th = _thumb_size(width, height)
        net = np.zeros((self.n_thumbs, th * tw), dtype=np.int32) if want_thumbs else None
        if self.n_events:
            desc = f"indexing the {self.role}'s events ({self.name}), once"
            with Progress(desc, total=self.n_events, unit="ev", unit_scale=True,
                          enabled=self.progress) as bar:
                for batch in self.reader.iter_events(batch_us=max(bin_us, 1_000_000)):
                    if self.on_progress is not None:
                        self.on_progress(desc, bar.n, self.n_events)
                    rel = batch["t"] - self.start_us
                    idx = rel // bin_us
                    np.clip(idx, 0, n_bins - 1, out=idx)
                    counts += np.bincount(idx, minlength=n_bins)
                    if net is not None:
                        self._event_thumbs(batch, rel, net, (width, height), (tw, th))
                    bar.update(int(batch.size))
        if net is None:
            return counts, None
        # Each thumbnail pixel sums several sensor pixels, so it saturates later.
        sat = 3.0 * max(1.0, (width / tw) * (height / th)) ** 0.5
        level = 128.0 + net * (127.0 / sat)
        img = np.clip(level, 0, 255).astype(np.uint8).reshape(self.n_thumbs, th, tw)
        return counts, img

    def _event_thumbs(self, batch: Any, rel: npt.NDArray[np.int64],
                      net: npt.NDArray[np.int32], sensor: tuple[int, int],
                      thumb: tuple[int, int]) -> None:
        k = rel // self.thumb_us
        sel = ((rel - k * self.thumb_us) < _THUMB_WINDOW_US) & (k >= 0) & (k < self.n_thumbs)
        if not sel.any():
            return
        k = k[sel]
        x = batch["x"][sel].astype(np.int64) * thumb[0] // sensor[0]
        y = batch["y"][sel].astype(np.int64) * thumb[1] // sensor[1]
        np.clip(x, 0, thumb[0] - 1, out=x)
        np.clip(y, 0, thumb[1] - 1, out=y)
        sign = batch["p"][sel].astype(np.int64) * 2 - 1
        k0, k1 = int(k.min()), int(k.max()) + 1
        pix = thumb[0] * thumb[1]
        flat = (k - k0) * pix + y * thumb[0] + x
        sums = np.bincount(flat, weights=sign, minlength=(k1 - k0) * pix)
        net[k0:k1] += sums.reshape(k1 - k0, pix).astype(np.int32)


def build_index(reader: RecordingReader, recording: Path, *, role: str, bin_us: int,
                to_uint8: Any, progress: bool | None, on_progress: OnProgress | None = None
                ) -> tuple[RecordingIndex, dict[str, Any]]:
    """Index ``recording`` (open in ``reader``) in full; returns it unsaved, with its metadata.

    ``on_progress`` hears how far it is now and then (for the page; ``progress`` is the
    terminal's).
    """
    b = _Builder(reader, role, recording.name, progress, on_progress)
    frame_times, shape, frame_thumbs = b.frames(to_uint8)
    counts, event_thumbs = b.events(bin_us, frame_thumbs is None)
    thumbs = frame_thumbs if frame_thumbs is not None else event_thumbs
    if thumbs is None:
        thumbs = np.zeros((0, 1, 1), dtype=np.uint8)
    thumb_times = b.start_us + np.arange(thumbs.shape[0], dtype=np.int64) * b.thumb_us
    if on_progress is not None:
        on_progress(f"finding the stops in the {role} ({recording.name}), once", 0, 0)
    try:
        stationary, note = detect_stationary_periods(reader).periods, ""
    except AnnotationError as exc:
        stationary, note = (), str(exc)
    fixes = reader.read_gps()
    ok = np.isfinite(fixes["latitude_deg"]) & np.isfinite(fixes["longitude_deg"])
    gps = np.stack([fixes["t"][ok].astype(np.float64), fixes["latitude_deg"][ok],
                    fixes["longitude_deg"][ok]], axis=1) if ok.any() else np.zeros((0, 3))
    idx = RecordingIndex(frame_times, shape, bin_us, counts, thumb_times, tuple(stationary),
                         note, gps, index_folder(recording), built=True, _thumbs=thumbs)
    return idx, {"thumb_us": b.thumb_us}


def save_index(idx: RecordingIndex, key: dict[str, Any], recording: Path) -> Path:
    """Write ``idx`` beside ``recording`` (else in the user's cache); returns the folder.

    Written into a fresh folder renamed into place, so a reader never sees half an index.
    Returns the folder, or the one it would have gone to when neither can be written (the
    index is then rebuilt on the next start, which costs time but loses nothing).
    """
    assert idx._thumbs is not None
    meta = {"key": key, "frame_shape": idx.frame_shape, "bin_us": idx.bin_us,
            "stationary": [[p.start_us, p.end_us, p.note, p.source] for p in idx.stationary],
            "stationary_note": idx.stationary_note}
    for folder in (index_folder(recording), fallback_folder(recording)):
        try:
            folder.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
        except OSError:
            continue
        try:
            np.save(tmp / "frames.npy", idx.frame_times)
            np.save(tmp / "counts.npy", idx.counts)
            np.save(tmp / "thumb_times.npy", idx.thumb_times)
            np.save(tmp / "thumbs.npy", idx._thumbs)
            np.save(tmp / "gps.npy", idx.gps)
            (tmp / "index.json").write_text(json.dumps(meta))
            if folder.exists():
                shutil.rmtree(folder, ignore_errors=True)
            tmp.rename(folder)
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            continue
        idx.folder = folder
        idx._thumbs = None  # read back lazily from the stored file
        return folder
    return idx.folder


def load_index(recording: Path, key: dict[str, Any]) -> RecordingIndex | None:
    """Return the stored index of ``recording`` if one matches ``key``, else None."""
    for folder in (index_folder(recording), fallback_folder(recording)):
        try:
            meta = json.loads((folder / "index.json").read_text())
            if meta.get("key") != key:
                continue
            shape = meta["frame_shape"]
            return RecordingIndex(
                frame_times=np.load(folder / "frames.npy").astype(np.int64),
                frame_shape=None if shape is None else (int(shape[0]), int(shape[1])),
                bin_us=int(meta["bin_us"]),
                counts=np.load(folder / "counts.npy").astype(np.int64),
                thumb_times=np.load(folder / "thumb_times.npy").astype(np.int64),
                stationary=tuple(StationaryPeriod(int(a), int(b), str(n), str(s))
                                 for a, b, n, s in meta["stationary"]),
                stationary_note=str(meta["stationary_note"]),
                gps=np.load(folder / "gps.npy").astype(np.float64).reshape(-1, 3),
                folder=folder,
            )
        except (OSError, ValueError, KeyError, TypeError):
            continue  # missing or damaged: the caller builds it again
    return None


def has_index(recording: Path) -> bool:
    """Whether a stored index matches ``recording`` (False: the next start builds one).

    Reads only the index's key, so asking costs nothing next to loading it.
    """
    try:
        key = recording_key(recording)
    except (OSError, AnnotationError, ValueError):
        return False
    for folder in (index_folder(recording), fallback_folder(recording)):
        try:
            if json.loads((folder / "index.json").read_text()).get("key") == key:
                return True
        except (OSError, ValueError, AttributeError):
            continue
    return False
