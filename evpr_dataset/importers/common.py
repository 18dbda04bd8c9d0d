"""What every importer shares: the error, the report, time order, output.

* :class:`ImporterError` is the one exception of this area; every message names the bad
  value (with its unit) and how to fix it.
* :class:`EventOrderer` enforces the recording's promise that events are sorted by time:
  it either rejects a source whose timestamps go back (``"error"``), or reorders them
  within a bounded window (``"sort"``) and counts what it moved.  It never drops an event.
* :func:`staged_output` writes the output next to its final place and moves it there
  only when the import succeeded, so a failed import never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from evpr_dataset._version import __version__
from evpr_dataset.atomic import staged_path
from evpr_dataset.color_filter import ColorFilterError, parse_color_filter, set_color_filter
from evpr_dataset.errors import EvprError, OutputExistsError
from evpr_dataset.events import (
    EventArray,
    SensorSize,
    empty_events,
    first_step_back,
    join_events,
)
from evpr_dataset.progress import Progress

UnsortedPolicy = Literal["error", "sort"]
UNSORTED_POLICIES: tuple[str, ...] = ("error", "sort")
DEFAULT_SORT_WINDOW_US = 100_000
IMPORTER = f"evpr-dataset {__version__}"

UNIX_2000_US = 946_684_800_000_000
"""2000-01-01 UTC in µs: earlier "absolute" times are almost surely relative ones."""


class ImporterError(EvprError, ValueError):
    """A source file cannot be imported."""


class ImportOutputExistsError(OutputExistsError, ImporterError):
    """The recording to write exists; pass ``overwrite=True`` to replace it."""


@dataclass(frozen=True)
class ImportReport:
    """What an import read and wrote.

    ``reordered_events`` counts events that arrived after a later one and were moved
    into place (policy ``"sort"``); ``max_backstep_us`` is the largest such step back.
    ``skipped`` lists what the source holds but the recording does not take (topics,
    streams, groups), with message or row counts, so that nothing is left out silently.
    ``signal_samples`` counts vehicle-signal samples over all ``/vehicle/...`` channels,
    ``gps_fixes`` the fixes on ``/gps/fix`` and ``camera_info`` the calibrations on
    ``/dvs/camera_info``.  ``dropped`` counts what the import's quirk options removed
    (``events_before_min_time``, ``imu_before_min_time``, ``frames_early_stamp``,
    ``frames_other_shape``).
    """

    source: str
    output: str
    format: str
    sensor_size: SensorSize
    events: int = 0
    frames: int = 0
    imu_samples: int = 0
    special_events: int = 0
    signal_samples: int = 0
    gps_fixes: int = 0
    camera_info: int = 0
    start_us: int | None = None
    end_us: int | None = None
    reordered_events: int = 0
    max_backstep_us: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    dropped: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view (the ``import --json`` object)."""
        out = asdict(self)
        out["sensor_size"] = list(self.sensor_size)
        out["notes"] = list(self.notes)
        return out


def parse_sensor_size(text: str) -> SensorSize:
    """Parse ``"346x260"`` (or ``"346,260"``) into ``(width, height)``."""
    parts = text.lower().replace(",", "x").split("x")
    try:
        width, height = (int(p) for p in parts)
    except ValueError:
        raise ImporterError(
            f"sensor size {text!r} is not WIDTHxHEIGHT in pixels; write e.g. 346x260"
        ) from None
    if not (0 < width <= 0x7FFF and 0 < height <= 0x7FFF):
        raise ImporterError(
            f"sensor size {width}x{height} px is out of range; both must be 1..32767"
        )
    return width, height


def check_policy(unsorted: str) -> UnsortedPolicy:
    """Validate an ``unsorted`` policy name."""
    if unsorted == "error":
        return "error"
    if unsorted == "sort":
        return "sort"
    raise ImporterError(
        f"unsorted={unsorted!r} is unknown; use 'error' (reject) or 'sort' (reorder)"
    )


def check_color_filter(value: str | None) -> str | None:
    """Validate a user-given colour filter layout name (None: not given); return libcaer's."""
    if value is None:
        return None
    try:
        return parse_color_filter(value).name
    except ColorFilterError as exc:
        raise ImporterError(str(exc)) from None


def store_color_filter(writer: Any, name: str | None) -> None:
    """Store a checked layout name (:func:`check_color_filter`) in the recording; None: skip."""
    if name is not None:
        set_color_filter(writer, name)


class EventOrderer:
    """Turn a stream of event batches into one sorted stream, or reject it.

    With ``policy="error"`` a timestamp that goes back raises at once, naming where.
    With ``policy="sort"`` batches are held for ``window_us`` of event time and sorted
    (stably) before they are released, so events that arrive up to ``window_us`` late
    are put in place; an event later than that cannot be placed any more and raises,
    telling the size of the window it would have needed.  Memory holds one window.

    Args:
        policy: ``"error"`` or ``"sort"``.
        window_us: how late an event may arrive and still be placed (``"sort"``), µs.
        source: names the input in error messages.
        hint: the option that changes the policy, quoted in error messages.

    """

    def __init__(
        self, policy: UnsortedPolicy, *, window_us: int = DEFAULT_SORT_WINDOW_US,
        source: str = "the source", hint: str = "--unsorted sort",
    ) -> None:
        if window_us <= 0:
            raise ImporterError(f"sort window {window_us} µs must be positive")
        self.policy = policy
        self.window_us = int(window_us)
        self.source = source
        self.hint = hint
        self.reordered = 0
        self.max_backstep_us = 0
        self.count = 0
        self._last_out: int | None = None  # time of the last event released
        self._max_in: int | None = None  # latest time seen so far
        self._pending = empty_events()

    def check(self, t: np.ndarray[Any, Any], where: str = "") -> None:
        """Take a batch's sorted times as written (policy ``"error"`` only); raise if not.

        For a caller that writes the batch itself, in another form than an event array.
        """
        if self.policy != "error":
            raise ImporterError("EventOrderer.check is for the 'error' policy; use push")
        if t.size:
            self._check_sorted(t, where)
            self._last_out = int(t[-1])
            self.count += int(t.size)

    def push(self, events: EventArray, where: str = "") -> EventArray:
        """Add a batch; return the events that can be written now (maybe none)."""
        if events.size == 0:
            return events
        t = events["t"]
        if self.policy == "error":
            self._check_sorted(t, where)
            self._last_out = int(t[-1])
            self.count += events.size
            return events
        return self._push_sorting(events, t, where)

    def _check_sorted(self, t: np.ndarray[Any, Any], where: str) -> None:
        at = f" ({where})" if where else ""
        if self._last_out is not None and int(t[0]) < self._last_out:
            raise ImporterError(
                f"{self.source}: timestamps go back in time{at}: an event at t={int(t[0])} µs "
                f"follows one at t={self._last_out} µs ({self._last_out - int(t[0])} µs "
                f"earlier); pass {self.hint} to reorder them"
            )
        i = first_step_back(t)
        if i is not None:
            raise ImporterError(
                f"{self.source}: timestamps go back in time{at}: event {self.count + i} at "
                f"t={int(t[i])} µs follows one at t={int(t[i - 1])} µs "
                f"({int(t[i - 1]) - int(t[i])} µs earlier); pass {self.hint} to reorder them"
            )

    def _push_sorting(
        self, events: EventArray, t: np.ndarray[Any, Any], where: str
    ) -> EventArray:
        if self._last_out is not None and int(t.min()) < self._last_out:
            late = self._last_out - int(t.min())
            at = f" ({where})" if where else ""
            raise ImporterError(
                f"{self.source}: an event at t={int(t.min())} µs{at} arrives after events up "
                f"to t={self._last_out} µs were written; it is {late} µs late, more than the "
                f"sort window of {self.window_us} µs; raise the window above {late} µs"
            )
        # Events behind the running maximum are the ones the sort has to move.
        prev_max = self._max_in if self._max_in is not None else int(t[0])
        running = np.maximum.accumulate(t)
        behind = np.maximum(np.concatenate(([prev_max], running[:-1])), prev_max) - t
        moved = behind > 0
        if moved.any():
            self.reordered += int(np.count_nonzero(moved))
            self.max_backstep_us = max(self.max_backstep_us, int(behind.max()))
        self._max_in = max(prev_max, int(running[-1]))
        buf = join_events((self._pending, events)) if self._pending.size else events
        if moved.any() or (self._pending.size and int(t[0]) < int(self._pending["t"][-1])):
            buf = buf[np.argsort(buf["t"], kind="stable")]
        cut = int(np.searchsorted(buf["t"], self._max_in - self.window_us, side="left"))
        out, rest = buf[:cut], buf[cut:]
        self._pending = rest.copy()  # never keep a view of the caller's (large) batch
        if out.size:
            self._last_out = int(out["t"][-1])
            self.count += out.size
        return out

    def flush(self) -> EventArray:
        """Release everything still held (call once, at the end of the source)."""
        out, self._pending = self._pending, empty_events()
        if out.size:
            self._last_out = int(out["t"][-1])
            self.count += out.size
        return out


def staged_output(target: Path, *, overwrite: bool) -> contextlib.AbstractContextManager[Path]:
    """Refuse an existing ``target`` unless ``overwrite``; else yield a path to write it at.

    See :func:`evpr_dataset.atomic.staged_path`: the path lies in a hidden folder beside
    ``target`` (same file system, same file name), and ``target`` appears (or is
    replaced) only when the block succeeds, so a failed or interrupted import leaves it
    untouched and no temporary behind.
    """
    target = Path(target)
    if target.exists() and not overwrite:
        raise ImportOutputExistsError(target)
    return staged_path(target, error=ImporterError)


def progress(total: int | None, desc: str, unit: str, *, enabled: bool) -> Progress:
    """Return the progress of an import; shown only when ``enabled``.

    Shown: a bar on a terminal, a line now and then elsewhere (:mod:`evpr_dataset.progress`).
    """
    return Progress(desc, total=total, unit=unit, unit_scale=True, enabled=enabled)


def time_range(first: int | None, last: int | None, t: np.ndarray[Any, Any]) -> tuple[int, int]:
    """Update a ``(first, last)`` µs range with the times ``t`` (non-empty)."""
    lo, hi = int(t.min()), int(t.max())
    return (lo if first is None else min(first, lo)), (hi if last is None else max(last, hi))
