"""Helpers shared by the cleaning modules: the error class, pixel indexing, exact statistics."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvprError, OutputExistsError
from evpr_dataset.events import EVENT_DTYPE, EventArray, SensorSize

NEVER_US = np.iinfo(np.int64).min // 4
"""Timestamp state of a pixel that has not fired: ``t - NEVER_US`` exceeds any window."""


class CleaningError(EvprError, ValueError):
    """Cleaning cannot run: an option is out of range, or the input holds nothing to clean."""


class CleaningOutputExistsError(OutputExistsError, CleaningError):
    """The cleaned recording to write exists; pass ``overwrite=True`` to replace it."""


def check_sensor_size(sensor_size: Any) -> SensorSize:
    """Return ``(width, height)`` as ints, or raise :class:`CleaningError`."""
    try:
        width, height = (int(v) for v in sensor_size)
    except (TypeError, ValueError) as exc:
        raise CleaningError(
            f"sensor_size must be (width, height) in pixels, got {sensor_size!r}"
        ) from exc
    if width <= 0 or height <= 0:
        raise CleaningError(
            f"sensor_size {sensor_size!r} must be positive (width, height) in pixels, "
            "e.g. (346, 260) for the DAVIS346"
        )
    return width, height


def check_inside(events: EventArray, sensor_size: SensorSize, what: str) -> None:
    """Raise :class:`CleaningError` when an event lies outside the sensor (cheap check)."""
    if events.size == 0:
        return
    width, height = sensor_size
    x_max, y_max = int(events["x"].max()), int(events["y"].max())
    if x_max >= width or y_max >= height:
        raise CleaningError(
            f"{what}: an event at x={x_max} or y={y_max} lies outside the {width}x{height} "
            "sensor; pass the recording's sensor size (width, height)"
        )


def flat_pixels(events: EventArray, width: int) -> npt.NDArray[np.int64]:
    """Return each event's pixel index ``y * width + x`` (row-major, as an image)."""
    flat = events["y"].astype(np.int64)
    flat *= width
    flat += events["x"]
    return flat


def plane_pixels(events: EventArray, sensor_size: SensorSize) -> npt.NDArray[np.int64]:
    """Return ``p * width * height + y * width + x``: the index into a ``(2, H, W)`` image."""
    width, height = sensor_size
    flat = flat_pixels(events, width)
    flat += events["p"].astype(np.int64) * (width * height)
    return flat


def compress(events: EventArray, keep: npt.NDArray[np.bool_]) -> EventArray:
    """Return ``events[keep]``.

    Boolean indexing copies a packed structured array field by field; viewing the
    13-byte records as opaque ``V13`` items copies them whole, about seven times faster.
    """
    if events.size == 0:
        return events
    raw = np.ascontiguousarray(events).view(f"V{EVENT_DTYPE.itemsize}")
    out: EventArray = raw[keep].view(EVENT_DTYPE)
    return out


def sum_squares(values: npt.NDArray[np.int64]) -> int:
    """Return the exact sum of squares of non-negative integers (no int64 overflow)."""
    if values.size == 0:
        return 0
    top = int(values.max())
    if top * top * values.size < 2**62:
        return int(np.dot(values, values))
    return sum(v * v for v in values.tolist())


def mean_std(total: int, total_sq: int, n: int) -> tuple[float, float]:
    """Return the population mean and standard deviation (ddof 0) from exact integer sums.

    ddof 0 as OpenCV's ``cv::meanStdDev``, which dvs_tools' hot-pixel filter uses.
    """
    if n <= 0:
        return 0.0, 0.0
    mean = total / n
    spread = n * total_sq - total * total  # n² · variance, exact
    return mean, math.sqrt(max(spread, 0)) / n


def check_number(name: str, value: Any, *, unit: str, minimum: float, strict: bool,
                 maximum: float | None = None, integer: bool = False) -> None:
    """Raise :class:`CleaningError` unless ``value`` is a finite number in range."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if ok and integer:
        ok = float(value).is_integer()
    if ok:
        v = float(value)
        ok = math.isfinite(v) and (v > minimum if strict else v >= minimum)
        if ok and maximum is not None:
            ok = v <= maximum
    if not ok:
        bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
        if maximum is not None:
            bound += f" and <= {maximum:g}"
        kind = "an integer" if integer else "a number"
        raise CleaningError(f"{name}={value!r} is out of range: it must be {kind} {bound} {unit}")
