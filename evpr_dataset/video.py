"""A recording as a video: events as frames of a window, beside the APS frames.

:func:`render` draws one picture per output frame, ``speed`` seconds of recording per
second of video at ``fps`` frames a second, so one frame steps ``step_us = speed / fps``
through the recording.  Frame ``k`` shows the instant ``t_k = start + (k + 1) * step_us``:

* on the left, the events of ``[t_k - window_us, t_k)`` (``window_us`` defaults to one
  step, so every event is drawn once), each pixel in the colour of its net polarity
  (:func:`evpr_dataset.pictures.net_polarity`: ON blue, OFF red, none dark grey);
* on the right, when the recording has APS frames, the latest one whose timestamp is at
  or before ``t_k`` (black before the first);
* below, a strip with the time since the recording's start, the event rate over the
  window and the speed.

Both panels are the sensor's size times ``scale`` (nearest neighbour, so each sensor
pixel is a ``scale × scale`` block).  The output's format follows its name or
``fmt``: ``.mp4`` (MPEG-4 Part 2, OpenCV's built-in writer), ``.avi`` (Motion JPEG),
``.gif`` (at most :data:`GIF_MAX_FRAMES` frames: a GIF is written whole at the end), or a
folder of PNG pictures ``000000.png``, ... (lossless: the pixels are exactly the drawn
ones).  A table of every frame's times (:data:`TABLE_COLUMNS`) goes beside a file
(``NAME.frames.csv``) or into the folder (``frames.csv``).

Memory stays bounded on hour-long recordings: events are streamed in time order with
the reader's windowed iteration (one step at a time, keeping at most one window), APS
frames one at a time.  The output appears only when complete (:mod:`evpr_dataset.atomic`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from evpr_dataset.atomic import atomic_write_text, staged_path
from evpr_dataset.errors import EvprError, OutputExistsError
from evpr_dataset.events import EventArray, concatenate, empty_events
from evpr_dataset.pictures import colour, net_polarity
from evpr_dataset.progress import Progress
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import Frame
from evpr_dataset.vpr.aps_frames import frame_to_rgb8

FORMATS = ("mp4", "avi", "gif", "png")
GIF_MAX_FRAMES = 1000
"""A GIF holds every frame until written; longer videos are refused (use mp4 or PNG)."""
TABLE_COLUMNS = ("index", "t_us", "window_start_us", "events", "aps_t_us")
"""The frame table: frame number, the instant shown (µs since the epoch), the window's
start, its events, the APS frame's timestamp (empty: none yet)."""
FRAME_LOOKBACK_US = 5_000_000
"""How far before ``from`` the APS frame shown first is looked for."""
_CODECS = {"mp4": "mp4v", "avi": "MJPG"}


class RenderError(EvprError):
    """A recording cannot be rendered with these options, or the output cannot be written."""


class RenderExistsError(OutputExistsError, RenderError):
    """The video (or its frame table) exists and replacing it was not asked for."""


@dataclass(frozen=True)
class RenderOptions:
    """How to render (see the module docstring)."""

    fps: float = 25.0
    speed: float = 1.0
    """Seconds of recording per second of video."""
    window_us: int | None = None
    """Span of events in one frame (None: one step, ``speed / fps``)."""
    from_s: float | None = None
    """Start, seconds after the recording's start (None: its start)."""
    to_s: float | None = None
    """End, seconds after the recording's start (None: its end)."""
    scale: int = 2
    frames: bool = True
    """Draw the APS frames beside the events (when the recording has any)."""
    fmt: str | None = None
    """One of :data:`FORMATS`; None: from the output's suffix (none: PNG folder)."""


@dataclass(frozen=True)
class RenderResult:
    """What :func:`render` wrote."""

    out: Path
    table: Path
    fmt: str
    frames: int
    width: int
    height: int
    start_us: int
    end_us: int
    step_us: int
    window_us: int


def output_format(out: Path, fmt: str | None) -> str:
    """Return the format of ``out``: ``fmt``, else its suffix, else ``png`` (a folder)."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise RenderError(f"unknown format {fmt!r}; use one of {', '.join(FORMATS)}")
        return fmt
    suffix = out.suffix.lower().lstrip(".")
    if suffix in FORMATS:
        return suffix
    if suffix == "":
        return "png"
    raise RenderError(f"{out}: cannot tell the format from {out.suffix!r}; name it .mp4, "
                      ".avi, .gif or a folder (PNG pictures), or pass --format")


def table_path(out: Path, fmt: str) -> Path:
    """Return where the frame table of ``out`` goes."""
    return out / "frames.csv" if fmt == "png" else out.with_name(f"{out.stem}.frames.csv")


@dataclass(frozen=True)
class _Plan:
    start_us: int
    end_us: int
    step_us: int
    window_us: int
    n: int
    origin_us: int


def _plan(reader: RecordingReader, opts: RenderOptions) -> _Plan:
    summary = reader.summary()
    name = reader.path.name
    if summary.start_us is None or summary.end_us is None:
        raise RenderError(f"{name} holds nothing to render")
    if not (opts.fps > 0 and math.isfinite(opts.fps)):
        raise RenderError(f"fps {opts.fps} must be a positive number")
    if not (opts.speed > 0 and math.isfinite(opts.speed)):
        raise RenderError(f"speed {opts.speed} must be positive (2: twice as fast)")
    if opts.scale < 1:
        raise RenderError(f"scale {opts.scale} must be a whole number from 1")
    step = round(opts.speed * 1e6 / opts.fps)
    if step < 1:
        raise RenderError(f"speed / fps = {opts.speed}/{opts.fps} s is under 1 µs a frame")
    window = step if opts.window_us is None else opts.window_us
    if window < 1:
        raise RenderError(f"the event window ({window} µs) must be at least 1 µs")
    origin, last = summary.start_us, summary.end_us + 1
    start = origin + (0 if opts.from_s is None else round(opts.from_s * 1e6))
    end = last if opts.to_s is None else min(last, origin + round(opts.to_s * 1e6))
    length = (last - origin) / 1e6
    if opts.from_s is not None and not 0 <= opts.from_s < length:
        raise RenderError(f"--from {opts.from_s} s is outside {name} (0 to {length:.3f} s)")
    if end <= start:
        raise RenderError(f"--to must be after --from (and after 0), got "
                          f"{opts.from_s or 0} to {opts.to_s} s")
    return _Plan(start, end, step, window, math.ceil((end - start) / step), origin)


class _EventWindows:
    """The events of each frame's window, streamed from the reader in time order."""

    def __init__(self, reader: RecordingReader, plan: _Plan) -> None:
        first = plan.start_us + plan.step_us - plan.window_us  # the first window's start
        self._batches = reader.iter_events(start_us=min(first, plan.start_us),
                                           end_us=plan.end_us, batch_us=plan.step_us)
        self._buf = empty_events()
        self._done = False

    def take(self, lo_us: int, hi_us: int) -> EventArray:
        """Return the events of ``[lo_us, hi_us)``; forget those before ``lo_us``."""
        while not self._done and (self._buf.size == 0 or int(self._buf["t"][-1]) < hi_us):
            batch = next(self._batches, None)
            if batch is None:
                self._done = True
            else:
                self._buf = concatenate([self._buf, batch], check_order=False)
        t = self._buf["t"]
        a, b = np.searchsorted(t, [lo_us, hi_us], side="left")
        out = self._buf[a:b]
        self._buf = self._buf[a:]  # windows only move forward
        return out


class _LatestFrame:
    """The latest APS frame at or before a time, read one frame at a time."""

    def __init__(self, reader: RecordingReader, plan: _Plan) -> None:
        self._frames: Iterator[Frame] = reader.iter_frames(
            start_us=plan.start_us - FRAME_LOOKBACK_US, end_us=plan.end_us)
        self._next: Frame | None = next(self._frames, None)
        self.current: Frame | None = None

    def at(self, t_us: int) -> Frame | None:
        while self._next is not None and self._next.t_us <= t_us:
            self.current, self._next = self._next, next(self._frames, None)
        return self.current


def _text(img: npt.NDArray[np.uint8], y0: int, scale: int, text: str) -> None:
    cv2.putText(img, text, (4 * scale, y0 + 14 * scale), cv2.FONT_HERSHEY_SIMPLEX,
                0.45 * scale, (230, 230, 230), max(1, scale // 2), cv2.LINE_AA)


def _rate(hz: float) -> str:
    if hz >= 1e6:
        return f"{hz / 1e6:.2f} Mev/s"
    return f"{hz / 1e3:.1f} kev/s" if hz >= 1e3 else f"{hz:.0f} ev/s"


class _Writer:
    """The output being written: a video, a GIF or a folder of PNG pictures."""

    def __init__(self, path: Path, fmt: str, fps: float, size: tuple[int, int]) -> None:
        self.path, self.fmt, self.fps = path, fmt, fps
        self._video: cv2.VideoWriter | None = None
        self._gif: list[object] = []
        self._n = 0
        if fmt in _CODECS:
            self._video = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*_CODECS[fmt]),
                                          fps, size)
            if not self._video.isOpened():
                raise RenderError(f"OpenCV cannot write {fmt} video to {path} (its "
                                  f"{_CODECS[fmt]} writer is missing); try .avi or a folder")
        elif fmt == "png":
            path.mkdir()

    def add(self, rgb: npt.NDArray[np.uint8]) -> None:
        bgr = np.ascontiguousarray(rgb[..., ::-1])
        if self._video is not None:
            self._video.write(bgr)
        elif self.fmt == "png":
            if not cv2.imwrite(str(self.path / f"{self._n:06d}.png"), bgr):
                raise RenderError(f"cannot write {self.path / f'{self._n:06d}.png'}")
        else:
            from PIL import Image

            # Palette images: a quarter of the memory of RGB, and what a GIF stores.
            self._gif.append(Image.fromarray(rgb).convert("P", palette=Image.Palette.ADAPTIVE))
        self._n += 1

    def close(self) -> None:
        if self._video is not None:
            self._video.release()
        elif self._gif:
            first, *rest = self._gif
            first.save(self.path, save_all=True, append_images=rest,  # type: ignore[attr-defined]
                       duration=round(1000 / self.fps), loop=0)


def render(recording: str | os.PathLike[str], out: str | os.PathLike[str],
           options: RenderOptions | None = None, *, overwrite: bool = False) -> RenderResult:
    """Render ``recording`` into ``out`` (see the module docstring); return what was written.

    Raises:
        RenderError: bad options, a range outside the recording, a GIF too long, or an
            output that cannot be written.
        RenderExistsError: ``out`` or its frame table exists and ``overwrite`` is false.
        RecordingError: the recording cannot be read.

    """
    opts = options or RenderOptions()
    out = Path(out)
    fmt = output_format(out, opts.fmt)
    table = table_path(out, fmt)
    for path in (out, table):
        if path.exists() and not overwrite:
            raise RenderExistsError(path)
    with RecordingReader(recording) as reader, RecordingReader(recording) as frame_reader:
        plan = _plan(reader, opts)
        if fmt == "gif" and plan.n > GIF_MAX_FRAMES:
            raise RenderError(f"a GIF of {plan.n} frames is too long (at most "
                              f"{GIF_MAX_FRAMES}); shorten it with --from/--to, lower --fps, "
                              "or write .mp4 or a folder of PNG pictures")
        width, height = reader.sensor_size
        with_frames = opts.frames and frame_reader.summary().frames > 0
        s = opts.scale
        strip = 20 * s
        size = ((2 if with_frames else 1) * width * s, height * s + strip)
        windows = _EventWindows(reader, plan)
        latest = _LatestFrame(frame_reader, plan) if with_frames else None
        rows = [",".join(TABLE_COLUMNS)]
        canvas = np.zeros((size[1], size[0], 3), np.uint8)
        with staged_path(out, error=RenderError) as staged, \
                Progress(f"rendering {reader.path.name}", total=plan.n, unit="frame") as bar:
            writer = _Writer(staged, fmt, opts.fps, size)
            for k in range(plan.n):
                t = plan.start_us + (k + 1) * plan.step_us
                events = windows.take(t - plan.window_us, t)
                canvas[:] = 0
                panel = colour(net_polarity(events, (width, height)))
                canvas[: height * s, : width * s] = panel.repeat(s, axis=0).repeat(s, axis=1)
                frame = latest.at(t) if latest is not None else None
                if frame is not None:
                    rgb = cv2.resize(frame_to_rgb8(frame), (width * s, height * s),
                                     interpolation=cv2.INTER_NEAREST)
                    canvas[: height * s, width * s:] = rgb
                rate = events.size / (plan.window_us / 1e6)
                _text(canvas, height * s, s, f"t {(t - plan.origin_us) / 1e6:9.3f} s   "
                      f"{_rate(rate)}   {opts.speed:g}x")
                writer.add(canvas)
                rows.append(f"{k},{t},{t - plan.window_us},{events.size},"
                            f"{'' if frame is None else frame.t_us}")
                bar.update()
            writer.close()
            if fmt == "png":  # inside the folder, which appears with it
                (staged / table.name).write_text("\n".join(rows) + "\n", encoding="utf-8")
    if fmt != "png":
        atomic_write_text(table, "\n".join(rows) + "\n", error=RenderError)
    return RenderResult(out, table, fmt, plan.n, size[0], size[1], plan.start_us, plan.end_us,
                        plan.step_us, plan.window_us)
