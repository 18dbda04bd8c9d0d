"""Progress: a bar on a terminal, a line per interval elsewhere, nothing when quiet.

Every test runs on an injected clock (seconds that the test advances), never real time.
"""

from __future__ import annotations

import io
import itertools
from collections.abc import Iterator

import pytest

from evpr_dataset import progress as pg
from evpr_dataset.progress import Progress, track


class Clock:
    """A clock that moves only when told."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


class Tty(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def log(clock: Clock, monkeypatch: pytest.MonkeyPatch) -> Iterator[io.StringIO]:
    """Lines mode into a string, 10 s interval, the command named ``eval``."""
    monkeypatch.delenv("CI", raising=False)
    stream = io.StringIO()
    with pg.settings(stream=stream, clock=clock, interval_s=10.0, label="eval"):
        yield stream


def lines(stream: io.StringIO) -> list[str]:
    return stream.getvalue().splitlines()


def test_a_line_per_interval_and_a_done_line(log: io.StringIO, clock: Clock) -> None:
    with Progress("describing sunset1", total=284, unit="places") as task:
        assert task.mode == "lines"  # a StringIO is no terminal
        for _ in range(284):
            clock.advance(0.25)  # 71 s in all, 284 updates
            task.update()
    out = lines(log)
    assert out[0] == "eval: describing sunset1 14 % (40/284 places, 10 s)"
    assert out[1] == "eval: describing sunset1 28 % (80/284 places, 20 s)"
    assert len(out) == 8  # at 10, 20, ... 70 s, then the end
    assert out[-1] == "eval: describing sunset1 done (284 places, 71 s)"


def test_never_more_often_than_the_interval(log: io.StringIO, clock: Clock) -> None:
    written_at: list[float] = []
    with Progress("indexing windows", unit="ev", unit_scale=True) as task:
        for _ in range(102_400):
            clock.advance(1 / 1024)  # 100 s, an update every millisecond or so
            before = log.tell()
            task.update(1200)
            if log.tell() != before:
                written_at.append(clock.now)
    assert len(written_at) == 10
    assert all(b - a >= 10.0 - 1e-9 for a, b in itertools.pairwise(written_at))
    assert lines(log)[0] == "eval: indexing windows (12.3M ev, 10 s)"  # unknown total


def test_short_work_prints_nothing(log: io.StringIO, clock: Clock) -> None:
    for _ in range(3):  # three quick tasks, with pauses longer than the interval
        with Progress("sad N0.1", total=10, unit="img") as task:
            for _ in range(10):
                clock.advance(0.5)
                task.update()
        clock.advance(30.0)
    assert log.getvalue() == ""


def test_the_interval_spans_consecutive_tasks(log: io.StringIO, clock: Clock) -> None:
    # Nine steps of 4 s each, back to back: one line every 10 s of the whole, not none.
    for k in range(9):
        with Progress(f"highpass set {k}", total=4, unit="win") as task:
            for _ in range(4):
                clock.advance(1.0)
                task.update()
    # (a step caught by a line ends without a line of its own: it took less than 10 s)
    assert lines(log) == ["eval: highpass set 2 50 % (2/4 win, 2 s)",
                          "eval: highpass set 4 100 % (4/4 win, 4 s)",
                          "eval: highpass set 7 50 % (2/4 win, 2 s)"]


def test_nested_tasks_share_one_line_and_stages_announce(log: io.StringIO,
                                                         clock: Clock) -> None:
    with Progress("describing day.mcap: 9 window sets at 284 places", announce=True):
        assert lines(log) == ["eval: describing day.mcap: 9 window sets at 284 places"]
        clock.advance(3.0)
        with Progress("highpass (all window sets)", total=2556, unit="img") as inner:
            for _ in range(2556):
                clock.advance(1 / 128)  # 20 s in all
                inner.update()
    out = lines(log)
    assert out[1] == ("eval: describing day.mcap: 9 window sets at 284 places (10 s) > "
                      "highpass (all window sets) 35 % (896/2556 img, 7 s)")
    assert out[2] == ("eval: describing day.mcap: 9 window sets at 284 places (20 s) > "
                      "highpass (all window sets) 85 % (2176/2556 img, 17 s)")
    # the inner task's end is no line of its own; the stage's is
    assert out[3:] == ["eval: describing day.mcap: 9 window sets at 284 places done (23 s)"]


def test_a_failed_task_has_no_done_line(log: io.StringIO, clock: Clock) -> None:
    with pytest.raises(RuntimeError), Progress("pass 2/2", total=10, unit="ev") as task:
        clock.advance(11.0)
        task.update()
        raise RuntimeError("disk full")
    assert lines(log) == ["eval: pass 2/2 10 % (1/10 ev, 11 s)"]


def test_track_counts_items_or_their_size(log: io.StringIO, clock: Clock) -> None:
    def slow(items: list[int]) -> Iterator[int]:
        for x in items:
            clock.advance(6.0)
            yield x

    assert list(track(slow([5, 7, 9]), "pass 1/2", total=21, unit="ev",
                      size=lambda x: x)) == [5, 7, 9]
    assert lines(log) == ["eval: pass 1/2 57 % (12/21 ev, 12 s)",
                          "eval: pass 1/2 done (21 ev, 18 s)"]
    log.seek(0)
    log.truncate()
    clock.advance(60.0)
    pairs = ["a", "b"]
    for _ in track(pairs, "scoring", unit="pairs", announce=True):
        clock.advance(1.0)
    assert lines(log) == ["eval: scoring (2 pairs)", "eval: scoring done (2 pairs, 2 s)"]


def test_update_to_sets_the_count(log: io.StringIO, clock: Clock) -> None:
    with Progress("recording day", total=30.0, unit="s") as task:
        for t in (4.2, 8.4, 12.6):
            clock.advance(4.2)
            task.update_to(t)
        assert task.n == pytest.approx(12.6)
    assert lines(log)[0] == "eval: recording day 42 % (12.6/30 s, 13 s)"


def test_a_terminal_gets_a_tqdm_bar(clock: Clock, monkeypatch: pytest.MonkeyPatch) -> None:
    from tqdm import tqdm

    monkeypatch.delenv("CI", raising=False)
    tty = Tty()
    with pg.settings(stream=tty, clock=clock, interval_s=10.0):
        with Progress("sha256 day.mcap", total=1000, unit="B") as task:
            assert task.mode == "bar" and isinstance(task._bar, tqdm)
            clock.advance(30.0)
            task.update(500)
        with Progress("describing day.mcap", announce=True) as stage:
            assert stage._bar.bar_format == "{desc}"  # a heading over its steps' bars
    assert "sha256 day.mcap" in tty.getvalue() and "describing day.mcap" in tty.getvalue()
    assert "%" not in tty.getvalue().split("describing")[1]
    assert "\n" not in tty.getvalue().strip("\n")  # bars redraw in place; no lines


@pytest.mark.parametrize(("ci", "mode"), [("true", "lines"), ("1", "lines"), ("", "bar"),
                                          ("false", "bar"), ("0", "bar")])
def test_ci_means_lines_even_on_a_terminal(ci: str, mode: str,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CI", ci)
    with pg.settings(stream=Tty()):
        assert pg.choose_mode() == mode
        assert Progress("x").mode == mode


def test_quiet_and_disabled_tasks_show_nothing(log: io.StringIO, clock: Clock) -> None:
    with Progress("off", total=5, enabled=False, announce=True) as task:
        clock.advance(60.0)
        task.update(5)
    assert task.mode == "off"
    with pg.settings(enabled=False):  # --quiet
        with Progress("quiet", total=5, announce=True) as task:
            clock.advance(60.0)
            task.update(5)
        assert task.mode == "off"
    assert log.getvalue() == ""
    with pg.settings(mode="off"):
        assert Progress("x", enabled=True).mode == "off"


def test_settings_are_restored_after_the_block(clock: Clock) -> None:
    before = pg.current()
    with pg.settings(label="info", clock=clock):
        pg.configure(enabled=False)
        assert pg.current().label == "info" and not pg.current().enabled
    assert pg.current() == before


def test_a_broken_stream_does_not_stop_the_work(clock: Clock) -> None:
    stream = io.StringIO()
    stream.close()
    with (pg.settings(stream=stream, clock=clock, interval_s=1.0, mode="lines"),
          Progress("x", total=3, announce=True) as task):
        clock.advance(5.0)
        task.update(3)
    assert task.n == 3
