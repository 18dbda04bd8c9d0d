"""One traverse as the workbench shows it: frame times, an event-rate timeline, images.

A :class:`Traverse` opens a recording once, takes its index (frame times, events per
timeline bin, thumbnails, detected stops: :mod:`evpr_dataset.annotation.index`, built
on the first start and stored beside the recording) and then renders the image at any
time: the APS frame shown at that time, or, for recordings without frames, a polarity
image of the events around it.  Images are PNG bytes, ready to send to the browser.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from evpr_dataset.annotation.index import (
    OnProgress,
    RecordingIndex,
    build_index,
    load_index,
    recording_key,
    save_index,
)
from evpr_dataset.errors import AnnotationError, RecordingError
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.groundtruth import StationaryPeriod
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import Frame

DEFAULT_WINDOW_US = 30_000
"""Span of events (µs) around the current time in an event image: about one video frame."""

DEFAULT_STEP_US = 50_000
"""Step (µs) of the arrow keys in a traverse without frames."""

TIMELINE_BINS = 1_000
"""About this many bins per timeline: enough for a browser-wide strip, cheap to send."""

_MIN_BIN_US = 10_000
_CACHE_IMAGES = 64

# OpenCV's Bayer codes are named after the second row's first two pixels, so ROS's
# ``bayer_rggb`` (first row R G) is OpenCV's BG pattern; see cv2 docs "Bayer -> RGB".
_BAYER_TO_BGR = {
    "rggb": cv2.COLOR_BayerBG2BGR,
    "bggr": cv2.COLOR_BayerRG2BGR,
    "gbrg": cv2.COLOR_BayerGR2BGR,
    "grbg": cv2.COLOR_BayerGB2BGR,
}

# Grey levels of the event image: OFF darker, ON brighter than the background; a pixel
# saturates after this many net events of one sign.
_EVENT_BACKGROUND = 128
_EVENT_SATURATION = 3


@dataclass(frozen=True)
class Timeline:
    """Events per bin over a whole traverse.

    Attributes:
        start_us: start of the first bin (the recording's first message), µs since the epoch.
        end_us: the recording's last message, µs since the epoch.
        bin_us: width of each bin in µs.
        counts: events in each bin, ``ceil((end_us - start_us + 1) / bin_us)`` of them.

    """

    start_us: int
    end_us: int
    bin_us: int
    counts: tuple[int, ...]

    def rates_hz(self) -> list[float]:
        """Mean event rate of each bin, events per second."""
        return [c * 1e6 / self.bin_us for c in self.counts]


@dataclass(frozen=True)
class RenderedImage:
    """A PNG of one traverse at one time.

    Attributes:
        png: the encoded image.
        source: ``"frame"`` (an APS frame) or ``"events"`` (a polarity image).
        t_us: time the image shows: the frame's timestamp, or the centre of the event window.
        events: events in the window (0 for a frame).
        frame_index: index of the frame in the traverse's frame list (-1 for events).

    """

    png: bytes
    source: str
    t_us: int
    events: int = 0
    frame_index: int = -1


def _bin_width_us(span_us: int) -> int:
    raw = max(_MIN_BIN_US, -(-span_us // TIMELINE_BINS))
    # Round up to 1, 2 or 5 times a power of ten so the timeline's bins read well.
    scale = int(10 ** (len(str(raw)) - 1))
    for step in (1, 2, 5, 10):
        if raw <= step * scale:
            return step * scale
    return 10 * scale  # pragma: no cover - the loop always returns


def _n_bins(start_us: int, end_us: int) -> int:
    span = end_us - start_us + 1
    return -(-span // _bin_width_us(span))


def _to_uint8(frame: Frame) -> npt.NDArray[np.uint8]:
    """Turn a frame's image into 8-bit grey or BGR for display."""
    img = np.asarray(frame.image)
    enc = frame.encoding
    if enc.startswith("bayer_"):
        pattern = enc.removeprefix("bayer_")[:4]
        code = _BAYER_TO_BGR.get(pattern)
        if code is not None:
            img = cv2.cvtColor(np.ascontiguousarray(img), code)
    elif enc == "rgb8":
        img = img[..., ::-1]
    if img.dtype == np.uint16:
        # mono16 holds the 10-bit ADC value shifted to the top of 16 bits (libcaer).
        return (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        top = float(img.max()) if img.size else 0.0
        scale = 255.0 / top if top > 0 else 0.0
        return np.clip(img.astype(np.float64) * scale, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


frame_to_uint8 = _to_uint8


def stretch_contrast(img: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """Map the 1st..99th percentile of ``img`` onto 0..255 (dark APS frames at dusk)."""
    if img.size == 0:
        return img
    lo, hi = np.percentile(img, [1, 99])
    if hi <= lo:
        return img
    scaled = (img.astype(np.float32) - lo) * (255.0 / (hi - lo))
    out: npt.NDArray[np.uint8] = np.clip(scaled, 0, 255).astype(np.uint8)
    return out


def event_image(events: EventArray, sensor_size: SensorSize) -> npt.NDArray[np.uint8]:
    """Grey polarity image of ``events``: net ON events brighten a pixel, OFF darken it."""
    width, height = sensor_size
    if width <= 0 or height <= 0:
        raise AnnotationError(f"cannot draw events on a sensor of {width} x {height} pixels")
    flat = events["y"].astype(np.int64) * width + events["x"]
    sign = events["p"].astype(np.float64) * 2.0 - 1.0
    net = np.bincount(flat, weights=sign, minlength=width * height)[: width * height]
    level = _EVENT_BACKGROUND + net * (127.0 / _EVENT_SATURATION)
    out: npt.NDArray[np.uint8] = np.clip(level, 0, 255).astype(np.uint8)
    return out.reshape(height, width)


def encode_png(img: npt.NDArray[np.uint8]) -> bytes:
    """PNG-encode an 8-bit grey or BGR image."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV fails only on unsupported shapes
        raise AnnotationError(f"cannot PNG-encode an image of shape {img.shape}")
    return bytes(buf.tobytes())


def _checked_span(reader: RecordingReader, role: str, path: Path) -> tuple[int, int, int]:
    """Start, end and event count of a recording that has something to look at."""
    summary = reader.summary()
    if summary.start_us is None or summary.end_us is None or (
        summary.events == 0 and summary.frames == 0
    ):
        raise AnnotationError(
            f"the {role} recording {path} has no APS frames and no events, so "
            "there is nothing to look at; pass a recording of the traverse "
            "(`evpr-dataset info` shows what a file holds)"
        )
    return int(summary.start_us), int(summary.end_us), int(summary.events)


def check_recording(path: str | os.PathLike[str], role: str) -> None:
    """Raise the error :class:`Traverse` would for a recording it cannot show, quickly.

    Reads the recording's summary only, so a start that must index the recordings first
    can refuse a bad one before it starts serving.
    """
    try:
        with RecordingReader(Path(path)) as reader:
            _checked_span(reader, role, Path(path))
    except RecordingError as exc:
        raise AnnotationError(f"cannot open the {role} recording: {exc}") from exc


class Traverse:
    """A recording opened for annotation.

    Args:
        path: the recording (``.mcap``).
        role: ``"query"`` or ``"reference"`` (used in messages).
        window_us: span of events drawn around the current time when there are no frames.
        progress: progress while indexing (False: none; otherwise a bar on a terminal, a
            line now and then elsewhere: :mod:`evpr_dataset.progress`).
        use_index: load the index stored beside the recording (:mod:`.index`), building
            and storing it when there is none or the recording changed; False indexes the
            recording now and stores nothing.
        on_progress: told how far the indexing is now and then (the page shows it).

    Raises:
        AnnotationError: the recording cannot be read, or has neither frames nor events.

    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        role: str,
        window_us: int = DEFAULT_WINDOW_US,
        progress: bool | None = None,
        use_index: bool = True,
        on_progress: OnProgress | None = None,
    ) -> None:
        self.path = Path(path)
        self.role = role
        if window_us <= 0:
            raise AnnotationError(f"the event window must be positive, got {window_us} µs")
        self.window_us = int(window_us)
        try:
            self._reader = RecordingReader(self.path)
        except RecordingError as exc:
            raise AnnotationError(f"cannot open the {role} recording: {exc}") from exc
        self._lock = threading.Lock()
        self._cache: OrderedDict[tuple[Any, ...], RenderedImage] = OrderedDict()
        try:
            self.start_us, self.end_us, self.event_count = _checked_span(
                self._reader, role, self.path)
            self.sensor_size: SensorSize = self._reader.sensor_size
            self.index = self._load_index(progress, use_index, on_progress)
            self.frame_times = self.index.frame_times
            self.timeline = Timeline(self.start_us, self.end_us, self.index.bin_us,
                                     tuple(int(c) for c in self.index.counts))
            self.frame_shape = self.index.frame_shape
        except RecordingError as exc:
            self._reader.close()
            raise AnnotationError(f"cannot read the {role} recording: {exc}") from exc
        except BaseException:
            self._reader.close()
            raise

    # --- indexing -------------------------------------------------------------------

    def _load_index(self, progress: bool | None, use_index: bool,
                    on_progress: OnProgress | None = None) -> RecordingIndex:
        """Return the stored index if it matches the recording, else build (and store) one."""
        key = recording_key(self.path)
        if use_index:
            found = load_index(self.path, key)
            if found is not None and found.counts.size == _n_bins(self.start_us, self.end_us):
                return found
        span = self.end_us - self.start_us + 1
        idx, _meta = build_index(self._reader, self.path, role=self.role,
                                 bin_us=_bin_width_us(span), to_uint8=_to_uint8,
                                 progress=progress, on_progress=on_progress)
        if use_index:
            save_index(idx, key, self.path)
        return idx

    def thumbnails(self) -> dict[str, Any]:
        """JSON-ready times of the thumbnails (fetch each with :meth:`thumbnail_png`)."""
        return {"t_us": [int(t) for t in self.index.thumb_times]}

    def thumbnail_png(self, i: int) -> bytes:
        """Thumbnail ``i`` as a PNG."""
        return encode_png(self.index.thumbnail(i))

    def detected_stationary(self) -> tuple[tuple[StationaryPeriod, ...], str]:
        """Return the stops detected in the recording, and why none could be ('' if they could)."""
        return self.index.stationary, self.index.stationary_note

    def gps_fixes(self) -> npt.NDArray[np.float64]:
        """``(n, 3)`` GPS fixes of the recording: time (µs), latitude, longitude (degrees)."""
        return self.index.gps

    # --- queries --------------------------------------------------------------------

    @property
    def has_frames(self) -> bool:
        """Whether the recording has APS frames."""
        return bool(self.frame_times.size)

    @property
    def has_events(self) -> bool:
        """Whether the recording has events (and a sensor size to draw them)."""
        return self.event_count > 0 and self.sensor_size[0] > 0 and self.sensor_size[1] > 0

    def frame_index_at(self, t_us: int) -> int:
        """Index of the frame shown at ``t_us``: the last one at or before it (or the first)."""
        if not self.has_frames:
            raise AnnotationError(f"the {self.role} recording {self.path.name} has no frames")
        i = int(np.searchsorted(self.frame_times, t_us, side="right")) - 1
        return max(i, 0)

    def clamp(self, t_us: int) -> int:
        """``t_us`` limited to the recording's span."""
        return min(max(int(t_us), self.start_us), self.end_us)

    def describe(self) -> dict[str, Any]:
        """JSON-ready facts the page needs about this traverse."""
        width, height = self.sensor_size
        if self.frame_shape is not None:
            height, width = self.frame_shape
        return {
            "role": self.role,
            "name": self.path.name,
            "start_us": self.start_us,
            "end_us": self.end_us,
            "frames": int(self.frame_times.size),
            "events": self.event_count,
            "has_frames": self.has_frames,
            "has_events": self.has_events,
            "width": int(width),
            "height": int(height),
            "window_us": self.window_us,
        }

    # --- rendering ------------------------------------------------------------------

    def _read_frame(self, t_us: int) -> Frame | None:
        # Image and exposure records are both logged at the frame's timestamp.
        with self._lock:
            for frame in self._reader.iter_frames(start_us=t_us, end_us=t_us + 1):
                if frame.t_us == t_us:
                    return frame
        return None

    def frames_between(self, start_us: int, end_us: int) -> list[Frame]:
        """Return the APS frames from ``start_us`` to ``end_us`` (both included), in order."""
        with self._lock:
            return list(self._reader.iter_frames(start_us=start_us, end_us=end_us + 1))

    def render(self, t_us: int, *, source: str = "auto", stretch: bool = False) -> RenderedImage:
        """Render the traverse at ``t_us`` (clamped to the recording) as a PNG.

        Args:
            t_us: µs since the Unix epoch.
            source: ``"frame"``, ``"events"`` or ``"auto"`` (frames when the recording has
                them, else events).
            stretch: stretch the contrast of frames (1st..99th percentile to full range).

        Raises:
            AnnotationError: ``source`` is unknown or the recording lacks that kind of data.

        """
        if source not in ("auto", "frame", "events"):
            raise AnnotationError(f"unknown image source {source!r}; use frame, events or auto")
        if source == "auto":
            source = "frame" if self.has_frames else "events"
        t_us = self.clamp(t_us)
        if source == "frame":
            index = self.frame_index_at(t_us)
            key: tuple[Any, ...] = ("frame", index, stretch)
        else:
            if not self.has_events:
                raise AnnotationError(
                    f"the {self.role} recording {self.path.name} has no events to draw"
                )
            key = ("events", t_us)
        with self._lock:
            cached = self._cache.get(key)
            if cached is not None:
                self._cache.move_to_end(key)
                return cached
        if source == "frame":
            frame_t = int(self.frame_times[index])
            frame = self._read_frame(frame_t)
            if frame is None:  # pragma: no cover - the index came from this file
                raise AnnotationError(f"frame at {frame_t} µs vanished from {self.path.name}")
            img = _to_uint8(frame)
            if stretch:
                img = stretch_contrast(img)
            out = RenderedImage(encode_png(img), "frame", frame_t, 0, index)
        else:
            half = self.window_us // 2
            with self._lock:
                events = self._reader.events_between(t_us - half, t_us - half + self.window_us)
            img = event_image(events, self.sensor_size)
            out = RenderedImage(encode_png(img), "events", t_us, int(events.size), -1)
        with self._lock:
            self._cache[key] = out
            while len(self._cache) > _CACHE_IMAGES:
                self._cache.popitem(last=False)
        return out

    # --- lifetime -------------------------------------------------------------------

    def close(self) -> None:
        """Close the recording (idempotent)."""
        self._reader.close()

    def __enter__(self) -> Traverse:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
