"""The one event representation and the helpers every other part needs.

Events are a numpy structured array of :data:`EVENT_DTYPE`, sorted by ``t``:

* ``t`` int64, microseconds since the Unix epoch (UTC);
* ``x``, ``y`` uint16, pixel column and row, (0, 0) the top-left pixel;
* ``p`` uint8, polarity, 1 = ON (brighter), 0 = OFF.

The sensor size is always passed explicitly as ``(width, height)``.  Converters to and
from the layouts of tonic, dv-processing and the E2VID text format live here so that no
other module needs to know them.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EventError

EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
"""Structured dtype of one event (13 bytes, packed)."""

SensorSize = tuple[int, int]
"""``(width, height)`` in pixels."""

DAVIS346_SENSOR_SIZE: SensorSize = (346, 260)
"""Width and height of the DAVIS346 pixel array."""

TONIC_DTYPE = np.dtype([("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "?")])
"""tonic's ``events_struct`` layout (t in µs, p as bool)."""

DV_DTYPE = np.dtype([("timestamp", "<i8"), ("x", "<i2"), ("y", "<i2"), ("polarity", "i1")])
"""dv-processing's ``EventStore.numpy()`` layout (µs since the Unix epoch)."""

EventArray = npt.NDArray[np.void]
"""A 1-D structured array of :data:`EVENT_DTYPE` (the dtype is checked at run time)."""


def empty_events(n: int = 0) -> EventArray:
    """Return a zero-filled event array of length ``n``."""
    return np.zeros(n, dtype=EVENT_DTYPE)


def make_events(
    t: npt.ArrayLike, x: npt.ArrayLike, y: npt.ArrayLike, p: npt.ArrayLike
) -> EventArray:
    """Build an event array from four equally long columns (cast to the event dtype).

    Raises :class:`EventError` when the columns differ in length or a value does not fit
    its field (negative coordinates, polarity other than 0/1).
    """
    cols = [np.asarray(c) for c in (t, x, y, p)]
    lengths = {c.shape for c in cols}
    if len(lengths) != 1 or cols[0].ndim != 1:
        raise EventError(
            f"event columns must be 1-D and equally long, got shapes "
            f"{[c.shape for c in cols]}; pass one value per event in each of t, x, y, p"
        )
    for name, col, hi in (("x", cols[1], 0xFFFF), ("y", cols[2], 0xFFFF), ("p", cols[3], 1)):
        if col.size and (col.min() < 0 or col.max() > hi):
            raise EventError(
                f"event field {name!r} holds values in [{col.min()}, {col.max()}], "
                f"outside [0, {hi}]; check the source's layout (polarity must be 0/1)"
            )
    out = np.empty(cols[0].shape[0], dtype=EVENT_DTYPE)
    out["t"] = cols[0]
    out["x"] = cols[1]
    out["y"] = cols[2]
    out["p"] = cols[3]
    return out


def validate_events(
    events: Any,
    sensor_size: SensorSize | None = None,
    *,
    require_sorted: bool = True,
    times: npt.NDArray[np.int64] | None = None,
) -> EventArray:
    """Check that ``events`` is a valid event array and return it unchanged.

    Checks, each with an :class:`EventError` naming the first offending index: the dtype
    is :data:`EVENT_DTYPE`, the array is 1-D, timestamps do not decrease (unless
    ``require_sorted`` is false), polarities are 0/1, and when ``sensor_size`` is given,
    every ``x < width`` and ``y < height``.  ``times`` may pass a contiguous copy of
    ``events["t"]`` the caller already holds, saving this check from making one.
    """
    if not isinstance(events, np.ndarray) or events.dtype != EVENT_DTYPE:
        got = events.dtype if isinstance(events, np.ndarray) else type(events).__name__
        raise EventError(
            f"expected a numpy array of EVENT_DTYPE {EVENT_DTYPE.descr}, got {got}; "
            "convert with evpr_dataset.events.make_events or a from_* converter"
        )
    if events.ndim != 1:
        raise EventError(f"event arrays must be 1-D, got shape {events.shape}")
    if events.size == 0:
        return events
    if require_sorted:
        # On a contiguous copy: comparing the strided field directly is several times slower.
        t = np.ascontiguousarray(events["t"]) if times is None else times
        i = first_step_back(t)
        if i is not None:
            raise EventError(
                f"events are not sorted by time: event {i} has t={int(events['t'][i])} µs "
                f"before its predecessor's t={int(events['t'][i - 1])} µs; sort with "
                "np.sort(events, order='t', kind='stable') or check the source"
            )
    # A maximum first: one pass with no temporary array; the index only when one is bad.
    if int(events["p"].max()) > 1:
        i = int(np.flatnonzero(events["p"] > 1)[0])
        raise EventError(f"event {i} has polarity {int(events['p'][i])}; polarity must be 0 or 1")
    if sensor_size is not None:
        width, height = sensor_size
        if int(events["x"].max()) >= width or int(events["y"].max()) >= height:
            outside = np.flatnonzero((events["x"] >= width) | (events["y"] >= height))
            i = int(outside[0])
            raise EventError(
                f"{outside.size} event(s) lie outside the {width}x{height} sensor, first at "
                f"index {i}: x={int(events['x'][i])}, y={int(events['y'][i])}; pass the "
                "right sensor_size=(width, height) or drop those events"
            )
    return events


def first_step_back(t: npt.NDArray[np.int64]) -> int | None:
    """Return the index of the first time earlier than the one before it (None: sorted)."""
    back = np.flatnonzero(t[1:] < t[:-1])
    return int(back[0]) + 1 if back.size else None


def time_slice(events: EventArray, start_us: int | None, end_us: int | None) -> EventArray:
    """Return the events with ``start_us <= t < end_us`` (a view; ``None`` = unbounded).

    Uses binary search, so ``events`` must be sorted by ``t``.
    """
    t = events["t"]
    lo = 0 if start_us is None else int(np.searchsorted(t, start_us, side="left"))
    hi = t.size if end_us is None else int(np.searchsorted(t, end_us, side="left"))
    return events[lo : max(lo, hi)]


def concatenate(batches: Iterable[EventArray], *, check_order: bool = True) -> EventArray:
    """Join event batches into one array.

    With ``check_order`` the result must still be sorted by time; a batch that starts
    before the previous one ended raises :class:`EventError` naming the batch.
    """
    parts = [validate_events(b, require_sorted=False) for b in batches]
    if not parts:
        return empty_events()
    if check_order:
        last: int | None = None
        for i, b in enumerate(parts):
            if b.size == 0:
                continue
            if last is not None and int(b["t"][0]) < last:
                raise EventError(
                    f"batch {i} starts at t={int(b['t'][0])} µs, before the previous batch "
                    f"ended at t={last} µs; batches must be passed in time order"
                )
            last = int(b["t"][-1])
    return join_events(parts)


def join_events(parts: Sequence[EventArray]) -> EventArray:
    """Concatenate event arrays without any checks, as fast as a memory copy.

    numpy copies packed structured arrays field by field (about 12 ns per event here);
    joining their bytes instead is some 30 times faster.
    """
    if len(parts) == 1:
        return parts[0]
    if not parts:
        return empty_events()
    raw = np.concatenate([np.ascontiguousarray(p).view(np.uint8) for p in parts])
    return raw.view(EVENT_DTYPE)


def count_image(events: EventArray, sensor_size: SensorSize) -> npt.NDArray[np.int64]:
    """Return the ``(height, width)`` image of event counts per pixel."""
    width, height = sensor_size
    flat = events["y"].astype(np.int64) * width + events["x"]
    return np.bincount(flat, minlength=width * height)[: width * height].reshape(height, width)


# --- converters -------------------------------------------------------------------------


def to_tonic(events: EventArray) -> npt.NDArray[np.void]:
    """Convert to tonic's ``events_struct`` (``x, y`` int16, ``t`` int64 µs, ``p`` bool)."""
    out = np.empty(events.size, dtype=TONIC_DTYPE)
    out["x"] = events["x"]
    out["y"] = events["y"]
    out["t"] = events["t"]
    out["p"] = events["p"].astype(bool)
    return out


def from_tonic(arr: npt.NDArray[np.void], *, time_offset_us: int = 0) -> EventArray:
    """Convert a tonic-style structured array (fields ``t, x, y, p``; t in µs).

    tonic datasets often count time from the recording start; ``time_offset_us`` adds the
    absolute start (µs since the Unix epoch) so the result follows :data:`EVENT_DTYPE`.
    """
    names = arr.dtype.names or ()
    missing = {"t", "x", "y", "p"} - set(names)
    if missing:
        raise EventError(f"tonic array lacks field(s) {sorted(missing)}; it has {list(names)}")
    return make_events(
        arr["t"].astype(np.int64) + time_offset_us, arr["x"], arr["y"], arr["p"].astype(np.uint8)
    )


def to_dv(events: EventArray) -> npt.NDArray[np.void]:
    """Convert to dv-processing's layout (``timestamp`` µs, ``x``/``y`` int16, ``polarity``)."""
    out = np.empty(events.size, dtype=DV_DTYPE)
    out["timestamp"] = events["t"]
    out["x"] = events["x"]
    out["y"] = events["y"]
    out["polarity"] = events["p"]
    return out


def from_dv(arr: npt.NDArray[np.void]) -> EventArray:
    """Convert dv-processing's ``EventStore.numpy()`` array (µs since the Unix epoch)."""
    names = arr.dtype.names or ()
    missing = {"timestamp", "x", "y", "polarity"} - set(names)
    if missing:
        raise EventError(f"dv array lacks field(s) {sorted(missing)}; it has {list(names)}")
    return make_events(arr["timestamp"], arr["x"], arr["y"], arr["polarity"].astype(np.uint8))


def to_e2vid(events: EventArray, *, time_origin_us: int = 0) -> npt.NDArray[np.float64]:
    """Return the E2VID text layout: an ``(N, 4)`` float64 array of ``t x y p``, t in seconds.

    ``t`` is ``(t_us - time_origin_us) / 1e6``; with the default origin it is Unix seconds
    (ROS time), which float64 still holds to better than 0.5 µs, so the round trip through
    :func:`from_e2vid` is exact.
    """
    out = np.empty((events.size, 4), dtype=np.float64)
    out[:, 0] = (events["t"] - time_origin_us) / 1e6
    out[:, 1] = events["x"]
    out[:, 2] = events["y"]
    out[:, 3] = events["p"]
    return out


def from_e2vid(
    arr: npt.ArrayLike | Sequence[Sequence[float]], *, time_origin_us: int = 0
) -> EventArray:
    """Convert an ``(N, 4)`` array of ``t x y p`` (t in seconds) back to events.

    Seconds are rounded to the nearest microsecond; polarities given as -1/+1 are mapped
    to 0/1.
    """
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 4:
        raise EventError(f"E2VID events must be an (N, 4) array of t x y p, got shape {a.shape}")
    p = a[:, 3]
    p = np.where(p < 0, 0, p)
    t = np.rint(a[:, 0] * 1e6).astype(np.int64) + time_origin_us
    return make_events(t, a[:, 1].astype(np.int64), a[:, 2].astype(np.int64), p.astype(np.int64))
