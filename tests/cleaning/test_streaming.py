"""Cleaning on a thread ahead of the writer, and the noise filters' one-pass accounting."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.cleaning import (
    BackgroundActivityFilter,
    CleanOptions,
    FastDecayFilter,
    KNoiseFilter,
    RefractoryFilter,
    clean_events,
    clean_recording,
)
from evpr_dataset.cleaning.bursts import bin_counts
from evpr_dataset.cleaning.chain import NoiseFilter
from evpr_dataset.cleaning.streaming import run_ahead
from evpr_dataset.events import EventArray
from evpr_dataset.recording import RecordingReader, RecordingWriter
from tests.cleaning.planted import SENSOR, planted

CHAIN = CleanOptions(refractory_us=800, refractory_refresh="kept", ba_duration_us=2500,
                     fast_decay_us=10_000, knoise_us=1500)
STAGES = ("refractory", "background_activity", "fast_decay", "knoise")


def _cleaning_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "evpr-clean"]


def test_run_ahead_gives_every_result_in_order_from_one_stateful_thread() -> None:
    seen: list[str] = []

    def work(i: int) -> int:
        seen.append(threading.current_thread().name)
        return i * i

    assert list(run_ahead(range(50), work, depth=3)) == [i * i for i in range(50)]
    assert set(seen) == {"evpr-clean"}
    assert not _cleaning_threads()


def test_run_ahead_raises_a_failure_at_its_place_and_stops() -> None:
    def work(i: int) -> int:
        if i == 5:
            raise ValueError("item 5 is bad")
        return i

    got: list[int] = []
    with pytest.raises(ValueError, match="item 5 is bad"):
        for value in run_ahead(range(100), work):
            got.append(value)
    assert got == [0, 1, 2, 3, 4]
    assert not _cleaning_threads()


def test_run_ahead_closes_its_items_when_the_caller_stops_early() -> None:
    closed = threading.Event()
    produced: list[int] = []

    def items() -> Iterator[int]:
        try:
            for i in range(10_000):
                produced.append(i)
                yield i
        finally:
            closed.set()

    results = run_ahead(items(), lambda i: i, depth=2)
    assert [next(results) for _ in range(3)] == [0, 1, 2]
    results.close()  # as a failing writer does, leaving the loop
    assert closed.wait(60)
    assert not _cleaning_threads()
    assert len(produced) < 10  # it stayed a few items ahead, no more


def _reference_chain(events: EventArray) -> tuple[EventArray, dict[str, EventArray]]:
    """The default rules, then each filter with its reference engine where it has one."""
    kept, _result = clean_events(events, SENSOR, CleanOptions())
    filters: list[NoiseFilter] = [
        RefractoryFilter(SENSOR, 800, refresh="kept", engine="numpy"),
        BackgroundActivityFilter(SENSOR, 2500, engine="numpy"),
        FastDecayFilter(SENSOR, 10_000),
        KNoiseFilter(SENSOR, 1500),
    ]
    removed = {}
    for stage, filt in zip(STAGES, filters, strict=True):
        keep = filt.keep_mask(kept)
        removed[stage] = kept[~keep]
        kept = kept[keep]
    return kept, removed


def _counts(events: EventArray) -> np.ndarray:
    out = np.zeros((2, SENSOR[1], SENSOR[0]), dtype=np.int64)
    np.add.at(out, (events["p"].astype(np.int64), events["y"].astype(np.int64),
                    events["x"].astype(np.int64)), 1)
    return out


def test_a_recording_cleaned_with_every_filter_equals_the_reference_chain(
        tmp_path: Path) -> None:
    data = planted(n_background=60_000)
    src, dst = tmp_path / "in.mcap", tmp_path / "out.mcap"
    with RecordingWriter(src, sensor_size=SENSOR) as rec:
        for part in np.array_split(data.events, 13):
            rec.write_events(part)
    result = clean_recording(src, dst, CHAIN, progress=False)
    expected, removed = _reference_chain(data.events)
    with RecordingReader(dst) as rec:
        np.testing.assert_array_equal(rec.read_events(), expected)
    assert result.events_out == expected.size
    origin, bin_us = result.first_event_us, result.timeline_bin_us
    for stage in STAGES:
        gone = removed[stage]
        assert result.removed[stage] == gone.size > 0
        timeline = np.zeros_like(result.timeline_removed[stage])
        b0, n = bin_counts(np.ascontiguousarray(gone["t"]), origin, bin_us)
        timeline[b0 : b0 + n.size] = n
        np.testing.assert_array_equal(result.timeline_removed[stage], timeline)
    np.testing.assert_array_equal(result.counts_after, _counts(expected))


def test_scored_and_unscored_cleaning_account_alike() -> None:
    # Scoring takes the per-event path through the filters; without labels the rejects
    # are dropped and counted in one pass.  Both must give the same account.
    data = planted(n_background=60_000, seed=1)
    labels = np.zeros(data.events.size, dtype=np.uint8)
    kept, plain = clean_events(data.events, SENSOR, CHAIN)
    kept_scored, scored = clean_events(data.events, SENSOR, CHAIN, labels=labels)
    np.testing.assert_array_equal(kept, kept_scored)
    assert plain.removed == scored.removed
    np.testing.assert_array_equal(plain.counts_after, scored.counts_after)
    np.testing.assert_array_equal(plain.timeline_out, scored.timeline_out)
    for stage, timeline in plain.timeline_removed.items():
        np.testing.assert_array_equal(timeline, scored.timeline_removed[stage])
