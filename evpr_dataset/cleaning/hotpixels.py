"""Hot pixels: pixels that fire far more often than the rest over a whole recording.

The rule (DESIGN §6, after ``dvs_hot_pixel_filter`` of Scheerlinck's dvs_tools):

1. count the events of every pixel over the **whole** recording, both polarities together;
2. take the mean and the population standard deviation (ddof 0, as OpenCV's
   ``cv::meanStdDev``) of the counts **over the pixels that fired at least once**;
3. a pixel is hot when its count is **strictly greater** than ``mean + k·std``
   (``k = 5`` by default).

Alternatively the ``top_n`` pixels with the highest counts are hot (ties go to the pixel
that comes first in row-major order, as dvs_tools' repeated arg-max does; only pixels
that fired can be hot).  With ``per_polarity`` the ON and OFF events are counted and
judged separately, each polarity against its own mean and deviation, and only the events
of the polarity that is hot are removed.

``hot_pixels.txt`` holds one ``x, y`` line per hot pixel, the format E2VID's
``--hot_pixels_file`` reads.  It has no polarity column, so a pixel hot in one polarity
only is listed too, and a list read back from a file removes both polarities.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from evpr_dataset.cleaning._common import (
    CleaningError,
    check_inside,
    check_number,
    check_sensor_size,
    compress,
    mean_std,
    plane_pixels,
    sum_squares,
)
from evpr_dataset.events import EventArray, SensorSize, validate_events
from evpr_dataset.recording.messages import pixel_maxima

DEFAULT_HOT_K = 5.0
"""Standard deviations above the mean (DESIGN §6, dvs_tools' ``--n_std`` default)."""

BOTH = -1
"""Polarity value of a hot pixel judged on both polarities together."""


@dataclass(frozen=True)
class PlaneStats:
    """The statistics one hot-pixel decision was made on.

    ``polarity`` is 0 or 1 for a per-polarity decision, :data:`BOTH` otherwise.
    ``threshold`` is ``mean + k·std`` in events (None for top-N or a file list).
    """

    polarity: int
    fired: int
    mean: float
    std: float
    threshold: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view."""
        return {"polarity": self.polarity, "fired_pixels": self.fired, "mean": self.mean,
                "std": self.std, "threshold": self.threshold}


def _int_array(values: Any = ()) -> npt.NDArray[np.int64]:
    return np.asarray(values, dtype=np.int64).reshape(-1)


@dataclass(frozen=True, eq=False)
class HotPixels:
    """A list of hot pixels, hottest first, and how it was found.

    Attributes:
        x, y: pixel column and row of each entry.
        polarity: :data:`BOTH` (-1) when both polarities of the pixel are removed, else
            the one polarity (0 = OFF, 1 = ON) that is.
        counts: the entry's events in the recording it was judged on (for a list read
            from a file: filled in by the cleaning pass, 0 until then).
        rule: ``"std"`` (mean + k·std), ``"top_n"``, ``"file"`` or ``"none"``.
        k, top_n: the rule's parameter.
        planes: the statistics of each judged plane (one, or one per polarity).

    """

    x: npt.NDArray[np.int64] = field(default_factory=_int_array)
    y: npt.NDArray[np.int64] = field(default_factory=_int_array)
    polarity: npt.NDArray[np.int64] = field(default_factory=_int_array)
    counts: npt.NDArray[np.int64] = field(default_factory=_int_array)
    rule: str = "none"
    k: float | None = None
    top_n: int | None = None
    planes: tuple[PlaneStats, ...] = ()

    def __len__(self) -> int:
        return int(self.x.size)

    def pixels(self) -> list[tuple[int, int]]:
        """Distinct ``(x, y)`` pixels in list order (a pixel hot in both polarities once)."""
        seen: dict[tuple[int, int], None] = {}
        for x, y in zip(self.x.tolist(), self.y.tolist(), strict=True):
            seen.setdefault((x, y), None)
        return list(seen)

    def mask(self, sensor_size: SensorSize) -> npt.NDArray[np.bool_]:
        """Return the ``(2, height, width)`` mask of removed (polarity, row, column) cells."""
        width, height = check_sensor_size(sensor_size)
        out = np.zeros((2, height, width), dtype=bool)
        if len(self):
            if int(self.x.max()) >= width or int(self.y.max()) >= height:
                raise CleaningError(
                    f"a hot pixel at x={int(self.x.max())} or y={int(self.y.max())} lies outside "
                    f"the {width}x{height} sensor; the list belongs to another sensor"
                )
            both = self.polarity == BOTH
            out[0, self.y[both], self.x[both]] = True
            out[1, self.y[both], self.x[both]] = True
            one = ~both
            out[self.polarity[one], self.y[one], self.x[one]] = True
        return out

    def with_counts(self, counts: npt.NDArray[np.int64]) -> HotPixels:
        """Return a copy whose ``counts`` are read from a ``(2, H, W)`` count image."""
        if counts.ndim != 3 or counts.shape[0] != 2:
            raise CleaningError(f"counts must be a (2, height, width) image, got {counts.shape}")
        both = counts.sum(axis=0)
        c = np.where(
            self.polarity == BOTH, both[self.y, self.x],
            counts[np.clip(self.polarity, 0, 1), self.y, self.x],
        ).astype(np.int64)
        return replace(self, counts=c)

    def to_list(self) -> list[dict[str, int]]:
        """JSON-ready entries ``{"x", "y", "polarity", "count"}``."""
        return [
            {"x": x, "y": y, "polarity": p, "count": c}
            for x, y, p, c in zip(self.x.tolist(), self.y.tolist(), self.polarity.tolist(),
                                  self.counts.tolist(), strict=True)
        ]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view: the rule, its statistics and the entries."""
        return {"rule": self.rule, "k": self.k, "top_n": self.top_n,
                "planes": [p.to_dict() for p in self.planes], "count": len(self),
                "pixels": self.to_list()}


class PixelCounter:
    """Accumulate per-pixel, per-polarity event counts batch by batch (pass 1).

    ``counts`` is the ``(2, height, width)`` int64 image (index 0 = OFF, 1 = ON); memory
    is that image whatever the recording's length.
    """

    def __init__(self, sensor_size: SensorSize) -> None:
        self.sensor_size = check_sensor_size(sensor_size)
        width, height = self.sensor_size
        self._flat = np.zeros(2 * width * height, dtype=np.int64)

    def add(self, events: EventArray) -> None:
        """Count one batch (events must lie inside the sensor)."""
        if events.size == 0:
            return
        check_inside(events, self.sensor_size, "counting pixels")
        self._flat += np.bincount(plane_pixels(events, self.sensor_size),
                                  minlength=self._flat.size)

    def add_counts(self, flat_counts: npt.NDArray[np.int64]) -> None:
        """Add counts already made, as from :func:`plane_counts_of_words` (flat planes)."""
        self._flat += flat_counts

    @property
    def counts(self) -> npt.NDArray[np.int64]:
        """Counts so far, ``(2, height, width)``."""
        width, height = self.sensor_size
        return self._flat.reshape(2, height, width).copy()


def check_words_inside(data: npt.NDArray[np.uint32], sensor_size: SensorSize) -> None:
    """Raise :class:`CleaningError` when a ``libcaer`` data word's pixel is off the sensor."""
    if data.size:
        check_pixels(*pixel_maxima(data), sensor_size)


def check_pixels(x_max: int, y_max: int, sensor_size: SensorSize) -> None:
    """Raise :class:`CleaningError` unless the largest x and y lie inside the sensor."""
    width, height = sensor_size
    if x_max >= width or y_max >= height:
        raise CleaningError(
            f"an event at x={x_max} or y={y_max} lies outside the {width}x{height} "
            "sensor; pass the recording's sensor size (width, height)"
        )


def plane_index_of_words(
    data: npt.NDArray[np.uint32], sensor_size: SensorSize, *, polarity: bool = True
) -> npt.NDArray[np.uint32]:
    """Index of each ``libcaer`` data word's cell in a flat ``(2, H, W)`` image.

    ``p·H·W + y·W + x``, or ``y·W + x`` when ``polarity`` is false; computed in uint32
    (half the memory traffic of int64).  Raises :class:`CleaningError` for a pixel
    outside the sensor, whose index would fall on another pixel.
    """
    width, height = sensor_size
    x = data >> 17
    index = cast("npt.NDArray[np.uint32]", data >> 2)  # uint32 (NEP 50); stubs say int
    index &= 0x7FFF
    if data.size:
        check_pixels(int(x.max()), int(index.max()), sensor_size)
    index *= width
    index += x
    if polarity:
        p = data >> 1
        p &= 1
        p *= width * height
        index += p
    return index


def plane_counts_of_words(
    data: npt.NDArray[np.uint32], sensor_size: SensorSize
) -> npt.NDArray[np.int64]:
    """Count ``libcaer`` data words per (polarity, row, column): a flat ``2·H·W`` array.

    The same counts as :class:`PixelCounter` gives for the decoded events, computed from
    the words a recording stores (see ``RecordingReader.map_event_chunks``) without
    building an event array.
    """
    width, height = sensor_size
    return np.bincount(plane_index_of_words(data, sensor_size), minlength=2 * width * height)


def pixel_counts(
    events: EventArray, sensor_size: SensorSize, *, per_polarity: bool = False
) -> npt.NDArray[np.int64]:
    """Return the event count of every pixel: ``(H, W)``, or ``(2, H, W)`` per polarity."""
    validate_events(events, check_sensor_size(sensor_size), require_sorted=False)
    counter = PixelCounter(sensor_size)
    counter.add(events)
    counts = counter.counts
    return counts if per_polarity else counts.sum(axis=0)


def _check_rule(k: float, top_n: int | None) -> None:
    check_number("hot-pixel k", k, unit="standard deviations", minimum=0.0, strict=False)
    if top_n is not None:
        check_number("hot-pixel top_n", top_n, unit="pixels", minimum=1, strict=False,
                     integer=True)


def detect_hot_pixels(
    counts: npt.NDArray[np.integer[Any]], *, k: float = DEFAULT_HOT_K, top_n: int | None = None
) -> HotPixels:
    """Apply the hot-pixel rule to a count image.

    Args:
        counts: ``(H, W)`` counts of both polarities together, or ``(2, H, W)`` counts per
            polarity (OFF, ON), which judges each polarity on its own.
        k: a pixel is hot when its count is strictly greater than mean + k·std of the
            pixels that fired at least once.
        top_n: instead of the k rule, the ``top_n`` highest-count pixels (per polarity
            with a per-polarity image) are hot.

    """
    _check_rule(k, top_n)
    c = np.asarray(counts)
    if c.ndim == 2:
        planes = [(BOTH, c)]
    elif c.ndim == 3 and c.shape[0] == 2:
        planes = [(0, c[0]), (1, c[1])]
    else:
        raise CleaningError(
            f"counts must be an (H, W) or (2, H, W) count image, got shape {c.shape}"
        )
    if c.size and int(c.min()) < 0:
        raise CleaningError("counts must not be negative (they are events per pixel)")
    xs, ys, ps, cs, stats = [], [], [], [], []
    for polarity, plane in planes:
        flat = plane.astype(np.int64).ravel()
        fired_idx = np.flatnonzero(flat > 0)
        fired = flat[fired_idx]
        mean, std = mean_std(int(fired.sum()), sum_squares(fired), int(fired.size))
        if top_n is not None:
            # Highest count first; among equal counts the lower row-major index first.
            order = np.lexsort((fired_idx, -fired))[: int(top_n)]
            hot_idx = fired_idx[order]
            threshold = None
        else:
            threshold = mean + float(k) * std
            hot_idx = fired_idx[fired.astype(np.float64) > threshold]
        stats.append(PlaneStats(polarity, int(fired.size), mean, std, threshold))
        width = plane.shape[1]
        xs.append(hot_idx % width)
        ys.append(hot_idx // width)
        ps.append(np.full(hot_idx.size, polarity, dtype=np.int64))
        cs.append(flat[hot_idx])
    x, y, p, cnt = (np.concatenate(a).astype(np.int64) for a in (xs, ys, ps, cs))
    order = np.lexsort((x, y, p, -cnt))  # hottest first, then by polarity, row, column
    return HotPixels(
        x=x[order], y=y[order], polarity=p[order], counts=cnt[order],
        rule="top_n" if top_n is not None else "std", k=None if top_n is not None else float(k),
        top_n=None if top_n is None else int(top_n), planes=tuple(stats),
    )


def find_hot_pixels(
    events: EventArray, sensor_size: SensorSize, *, k: float = DEFAULT_HOT_K,
    top_n: int | None = None, per_polarity: bool = False,
) -> HotPixels:
    """Count ``events`` per pixel and apply the hot-pixel rule (see the module docstring)."""
    _check_rule(k, top_n)
    return detect_hot_pixels(pixel_counts(events, sensor_size, per_polarity=per_polarity),
                             k=k, top_n=top_n)


def hot_pixel_mask(
    events: EventArray, hot: HotPixels, sensor_size: SensorSize
) -> npt.NDArray[np.bool_]:
    """Return, per event, whether it lies on a hot pixel (in a hot polarity)."""
    size = check_sensor_size(sensor_size)
    if events.size == 0 or len(hot) == 0:
        return np.zeros(events.size, dtype=bool)
    check_inside(events, size, "hot-pixel removal")
    flat_mask: npt.NDArray[np.bool_] = hot.mask(size).ravel()[plane_pixels(events, size)]
    return flat_mask


def remove_hot_pixels(events: EventArray, hot: HotPixels, sensor_size: SensorSize) -> EventArray:
    """Return ``events`` without those on hot pixels (order kept)."""
    validate_events(events, check_sensor_size(sensor_size), require_sorted=False)
    return compress(events, ~hot_pixel_mask(events, hot, sensor_size))


def write_hot_pixels(path: str | os.PathLike[str], hot: HotPixels) -> Path:
    """Write ``hot_pixels.txt``: one ``x, y`` line per distinct hot pixel, hottest first."""
    out = Path(path)
    text = "".join(f"{x}, {y}\n" for x, y in hot.pixels())
    try:
        out.write_text(text, encoding="ascii")
    except OSError as exc:
        raise CleaningError(f"cannot write {out}: {exc.strerror}") from exc
    return out


_SPLIT = re.compile(r"[,\s]+")


def read_hot_pixels(
    path: str | os.PathLike[str], sensor_size: SensorSize | None = None
) -> HotPixels:
    """Read a ``hot_pixels.txt`` (``x, y`` per line; blank lines and ``#`` comments skipped).

    Commas, spaces or both separate the two numbers.  With ``sensor_size`` every pixel
    must lie inside it.  A pixel listed twice is kept once.  Each pixel's both polarities
    are removed; ``counts`` are 0 until a cleaning pass fills them in.
    """
    src = Path(path)
    try:
        lines = src.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise CleaningError(f"cannot read hot-pixel list {src}: {exc.strerror}") from exc
    size = None if sensor_size is None else check_sensor_size(sensor_size)
    seen: dict[tuple[int, int], None] = {}
    for lineno, raw in enumerate(lines, start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [s for s in _SPLIT.split(line) if s]
        try:
            values = [float(s) for s in parts]
        except ValueError:
            values = []
        if len(values) != 2 or not all(v.is_integer() and v >= 0 for v in values):
            got = raw.strip()
            if "\ufffd" in got or not got.isprintable():  # never echo binary data
                raise CleaningError(f"{src} is not a text file (line {lineno} holds non-text "
                                    "bytes); a hot-pixel list holds 'x, y' per line")
            raise CleaningError(
                f"{src}:{lineno}: expected 'x, y' (two non-negative whole pixel numbers), "
                f"got {got if len(got) <= 40 else got[:37] + '...'!r}"
            )
        x, y = int(values[0]), int(values[1])
        if size is not None and (x >= size[0] or y >= size[1]):
            raise CleaningError(
                f"{src}:{lineno}: pixel ({x}, {y}) lies outside the {size[0]}x{size[1]} sensor; "
                "the list belongs to another camera"
            )
        seen.setdefault((x, y), None)
    xy = np.array(list(seen), dtype=np.int64).reshape(-1, 2)
    n = xy.shape[0]
    return HotPixels(x=xy[:, 0].copy(), y=xy[:, 1].copy(), polarity=np.full(n, BOTH, np.int64),
                     counts=np.zeros(n, dtype=np.int64), rule="file")
