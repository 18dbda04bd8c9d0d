"""Progress of long work: a bar on a terminal, a plain line now and then in a log.

Every long loop of the package reports through :class:`Progress` (or :func:`track`, its
iterator form), which shows one of three things, decided when the task starts:

* **a bar** (tqdm) when stderr is a terminal;
* **lines** when stderr is not a terminal (a pipe, a file, a service's log) or the ``CI``
  environment variable is set: one plain line at most every :data:`DEFAULT_INTERVAL_S`
  seconds of wall time for the whole process, however many tasks run, e.g.
  ``eval: describing day.mcap (3 s) > sad N0.1 42 % (120/284 img, 35 s)`` (the tasks
  running, outermost first, each with its own elapsed time).  A task that ran for an
  interval and printed has a ``... done`` line when it ends; a stage (``announce``) has a
  start line and a done line.
  Work shorter than the interval prints nothing, so quick commands and their tests stay
  quiet, and a log gets a few lines a minute however long the work;
* **nothing** when the task is created with ``enabled=False`` or the process's settings
  say so (the ``--quiet`` options).

The command-line program sets the process's settings (:func:`settings`): the line prefix
(the command's name) and ``--quiet``.  Tests inject a clock and an interval the same way,
so no test waits for real time.

Lines are written at the first update after each interval (no thread ticks), so a loop
whose single steps take longer than the interval reports once per step.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Literal, TextIO, TypeVar

T = TypeVar("T")

DEFAULT_INTERVAL_S = 15.0
"""Seconds of wall time between two progress lines, when stderr is not a terminal."""

Mode = Literal["bar", "lines", "off"]


@dataclass(frozen=True)
class Settings:
    """How progress shows in this process (see the module docstring)."""

    enabled: bool = True
    """False: no bars and no lines at all (``--quiet``)."""
    label: str = ""
    """Put before each line, with a colon: the command's name."""
    interval_s: float = DEFAULT_INTERVAL_S
    """At least this many seconds between two lines."""
    mode: Mode | None = None
    """Force ``bar``, ``lines`` or ``off``; None: a bar on a terminal, lines elsewhere."""
    clock: Callable[[], float] = time.monotonic
    """Seconds, for intervals and elapsed times."""
    stream: TextIO | None = None
    """Where bars and lines go; None: ``sys.stderr`` as it is at the time."""


_settings = Settings()


def current() -> Settings:
    """Return the process's progress settings."""
    return _settings


def configure(**changes: Any) -> None:
    """Change the process's progress settings (fields of :class:`Settings`).

    The line schedule starts afresh.  :func:`settings` changes them for a block only.
    """
    global _settings
    _settings = dataclasses.replace(_settings, **changes)
    _schedule.reset()


@contextlib.contextmanager
def settings(**changes: Any) -> Iterator[Settings]:
    """Change the progress settings for the ``with`` block, and restore them after it.

    Whatever else changes them inside the block (:func:`configure`) is undone too.
    """
    global _settings
    before = _settings
    configure(**changes)
    try:
        yield _settings
    finally:
        _settings = before
        _schedule.reset()


def _ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no", "off")


def _stream(s: Settings) -> TextIO | None:
    return s.stream if s.stream is not None else sys.stderr


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # no isatty, or closed
        return False


def choose_mode(enabled: bool | None = None) -> Mode:
    """Return how a task started now would show (``enabled=False``: ``off``)."""
    s = _settings
    if enabled is False or not s.enabled:
        return "off"
    if s.mode is not None:
        return s.mode
    stream = _stream(s)
    if stream is None:  # no stderr at all (pythonw)
        return "off"
    return "lines" if _ci() or not _isatty(stream) else "bar"


def _amount(n: float, scale: bool) -> str:
    """Format a count: SI prefixes with ``scale`` (1.2M); else whole, or 3 digits (12.6)."""
    if scale:
        for factor, prefix in ((1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k")):
            if abs(n) >= factor:
                return f"{n / factor:.3g}{prefix}"
        return f"{n:.3g}"
    if float(n).is_integer() or abs(n) >= 100:
        return f"{n:.0f}"
    return f"{n:.3g}"  # 12.6 s, 0.0098 s


class Progress:
    """One task's progress: a context manager with ``update(n)`` (see the module docstring).

    Args:
        desc: what is being done, e.g. ``"describing day.mcap"``.
        total: how much there is to do (None: unknown; lines then show the count).
        unit: what is counted (``"ev"``, ``"B"``, ``"place"``).
        unit_scale: show counts with SI prefixes (1.2M ev).
        enabled: False shows nothing; True or None show a bar or lines as the process's
            settings and stderr decide.
        announce: a stage: in lines mode, also print a start line; on a terminal, without
            a total, a heading over the bars of its steps.  For a few coarse stages.

    """

    def __init__(self, desc: str, *, total: float | None = None, unit: str = "it",
                 unit_scale: bool = False, enabled: bool | None = None,
                 announce: bool = False) -> None:
        self.desc = desc
        self.total = total
        self.unit = unit
        self.unit_scale = unit_scale
        self.announce = announce
        self.n: float = 0
        self.mode: Mode = choose_mode(enabled)
        self.printed = False  # a line has mentioned this task (lines mode)
        self._bar: Any = None
        self._closed = False
        self._clock = _settings.clock
        self.started = self._clock()
        if self.mode == "bar":
            from tqdm import tqdm

            # A stage without a count is a heading over the bars of its steps.
            heading = "{desc}" if announce and total is None else None
            self._bar = tqdm(total=total, desc=desc, unit=unit, unit_scale=unit_scale,
                             leave=False, dynamic_ncols=True, file=_stream(_settings),
                             bar_format=heading)
        elif self.mode == "lines":
            _schedule.open(self)

    def update(self, n: float = 1) -> None:
        """Count ``n`` more units done."""
        self.n += n
        if self._bar is not None:
            self._bar.update(n)
        elif self.mode == "lines":
            _schedule.tick()

    def update_to(self, n: float) -> None:
        """Set the count of units done to ``n`` (for work that reports where it is)."""
        self.update(n - self.n)  # tqdm redraws at most every 0.1 s either way

    def close(self, *, finished: bool = True) -> None:
        """End the task (again: nothing); ``finished=False`` after a failure: no done line."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.mode == "lines":
            _schedule.close(self, finished=finished)

    def elapsed_s(self) -> float:
        """Seconds since the task started."""
        return self._clock() - self.started

    def describe(self) -> str:
        """Describe the task as a line shows it: ``desc 42 % (120/284 unit, 35 s)``."""
        el = f"{self.elapsed_s():.0f} s"
        n = _amount(self.n, self.unit_scale)
        if self.total:
            pct = min(100, int(100 * self.n / self.total))
            return f"{self.desc} {pct} % ({n}/{_amount(self.total, self.unit_scale)} " \
                   f"{self.unit}, {el})"
        if self.n:
            return f"{self.desc} ({n} {self.unit}, {el})"
        return f"{self.desc} ({el})"

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close(finished=exc_type is None)


def track(items: Iterable[T], desc: str, *, total: float | None = None, unit: str = "it",
          unit_scale: bool = False, enabled: bool | None = None, announce: bool = False,
          size: Callable[[T], float] | None = None) -> Iterator[T]:
    """Yield ``items``, counting each as one unit (or ``size(item)`` units) of a task."""
    if total is None and size is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    task = Progress(desc, total=total, unit=unit, unit_scale=unit_scale, enabled=enabled,
                    announce=announce)
    finished = False
    try:
        for item in items:
            yield item
            task.update(1 if size is None else size(item))
        finished = True
    finally:
        task.close(finished=finished)


class _Schedule:
    """When lines are written: at most one per interval for all tasks of the process.

    The interval counts from the last line, or from the start of the current spell of
    work: a spell begins when a task starts after none has run for an interval, so short
    pauses between tasks (one stage ending, the next starting) do not reset the count.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        with self._lock:
            self.active: list[Progress] = []
            self.last_line: float | None = None
            self.idle_since: float | None = None

    def open(self, task: Progress) -> None:
        s = _settings
        with self._lock:
            now = task.started
            if not self.active and (self.idle_since is None or self.last_line is None
                                    or now - self.idle_since >= s.interval_s):
                self.last_line = now  # a new spell of work
            self.active.append(task)
            if task.announce and self.active[0] is task:
                task.printed = True
                start = f" ({_amount(task.total, task.unit_scale)} {task.unit})" \
                    if task.total else ""
                self._write(s, f"{task.desc}{start}", now)

    def tick(self) -> None:
        s = _settings
        now = s.clock()
        last = self.last_line
        if last is not None and now - last < s.interval_s:
            return  # the common case, without the lock
        with self._lock:
            if not self.active or (self.last_line is not None
                                   and now - self.last_line < s.interval_s):
                return
            for task in self.active:
                task.printed = True
            self._write(s, " > ".join(t.describe() for t in self.active), now)

    def close(self, task: Progress, *, finished: bool) -> None:
        s = _settings
        with self._lock:
            now = s.clock()
            outermost = bool(self.active) and self.active[0] is task
            with contextlib.suppress(ValueError):  # not there after a reset
                self.active.remove(task)
            # The end of a stage, or of a task that ran for an interval and was reported;
            # short steps caught by a line end silently (the next line shows the next).
            if finished and outermost and task.printed and (
                    task.announce or now - task.started >= s.interval_s):
                n = _amount(task.n, task.unit_scale)
                what = f"{n} {task.unit}, " if task.n else ""
                self._write(s, f"{task.desc} done ({what}{now - task.started:.0f} s)", now)
            if not self.active:
                self.idle_since = now

    def _write(self, s: Settings, text: str, now: float) -> None:
        self.last_line = now
        stream = _stream(s)
        if stream is None:
            return
        prefix = f"{s.label}: " if s.label else ""
        try:
            stream.write(prefix + text + "\n")
            stream.flush()
        except (OSError, ValueError):  # a closed or broken stderr must not stop the work
            pass


_schedule = _Schedule()
