from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from benchmarks.synthetic_traverses import TraversePairFiles, write_traverse_pair
from evpr_dataset.cli.main import cli
from evpr_dataset.davis import DeviceConfig, capture, load_preset
from evpr_dataset.errors import EvalError
from evpr_dataset.localize.answers import Answer, AnswerBus, Tally
from evpr_dataset.localize.core import EventRing, LostEventsError, describe_places
from evpr_dataset.localize.live import LOCALIZATION_METADATA, LocalizeObserver, replay
from evpr_dataset.localize.session import plan
from evpr_dataset.mock import MockCamera, open_mock
from evpr_dataset.mock.scenes import ReplayScene
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import empty_imu
from evpr_dataset.vpr.config import load_config
from evpr_dataset.vpr.evaluate import evaluate
from evpr_dataset.vpr.windows import (
    ArraySource,
    WindowIndexer,
    build_window_tables,
    parse_windows,
)

WINDOWS = ("N0.1", "T44ms", "T88ms")
NO_IMU = empty_imu()


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> TraversePairFiles:
    return write_traverse_pair(tmp_path_factory.mktemp("traverses"), n_places=10)


@pytest.fixture(scope="module")
def config_file(pair: TraversePairFiles) -> Path:
    path = pair.reference.parent / "eval.yaml"
    path.write_text(f"windows: [{', '.join(WINDOWS)}]\nensembles: [mean, majority_vote]\n"
                    "tolerance_places: 1\napproximate: {query_window: T44ms}\n")
    return path


def _answers(bus: AnswerBus) -> list[Answer]:
    got: list[Answer] = []
    bus.subscribe(got.append)
    return got


def test_replay_at_full_speed_gives_the_matches_of_eval(
        pair: TraversePairFiles, config_file: Path, tmp_path: Path) -> None:
    cfg = load_config(config_file, extra_pairs=[(pair.reference, pair.query, pair.gt)])
    cfg = dataclasses.replace(cfg, cache_dir=tmp_path / "cache")
    result = evaluate(cfg, progress=False).pairs[0]
    p = plan(pair.reference, config_path=config_file, gt=pair.gt, query=pair.query,
             cache_dir=tmp_path / "cache", mode="both")
    with RecordingReader(pair.query) as r:
        sensor = r.sensor_size
    bus = AnswerBus()
    got = _answers(bus)
    tally = replay(p.localizer(sensor), pair.query, speed=0, bus=bus,
                   tally=Tally(tolerance=cfg.tolerance_places))
    assert [a.place for a in got] == list(range(result.n_places))  # every place, in order
    for name in ("ensemble_mean", "approximate_T44ms"):
        matches = [next(m for m in a.matches if m.method == name) for a in got]
        offline = result.method(name)
        assert [m.reference_place for m in matches] == offline.metrics.best_match.tolist()
        # the whole column, not only its minimum: same distances to every reference place
        np.testing.assert_allclose(np.stack([m.column for m in matches], axis=1),
                                   offline.distances, rtol=1e-6, atol=1e-7)
    for w in WINDOWS:
        assert [a.members[w] for a in got] == result.method(w).metrics.best_match.tolist()
    scores = tally.p100r()
    assert scores["ensemble_mean"] == pytest.approx(result.method("ensemble_mean").score)
    assert all(np.isnan(a.latency_ms) for a in got)  # no wall clock at full speed
    # The majority vote, too, answers as eval does (it works column by column).
    p_vote = dataclasses.replace(p, spec=dataclasses.replace(p.spec, rule="majority_vote",
                                                             mode="full"))
    bus2 = AnswerBus()
    votes = _answers(bus2)
    replay(p_vote.localizer(sensor), pair.query, speed=0, bus=bus2)
    assert [a.best.reference_place for a in votes] == \
        result.method("ensemble_majority_vote").metrics.best_match.tolist()


def test_each_member_is_described_once_its_own_window_has_closed(
        pair: TraversePairFiles, config_file: Path, tmp_path: Path) -> None:
    """Pipelined, the members that close first are described before the last closes;
    the answers are those of describing all of them after the last window closed."""
    p = plan(pair.reference, config_path=config_file, gt=pair.gt, query=pair.query,
             cache_dir=tmp_path / "cache", mode="both")
    with RecordingReader(pair.query) as r:
        sensor = r.sensor_size
        batches = list(r.iter_events(batch_us=2_000))
    runs: dict[bool, tuple[list[Answer], list[int]]] = {}
    for pipeline in (False, True):
        loc = dataclasses.replace(p, pipeline=pipeline).localizer(sensor)
        calls: list[int] = []  # images described per call
        describe = loc.desc.describe

        def counted(images: np.ndarray, describe: Any = describe, calls: list[int] = calls
                    ) -> np.ndarray:
            calls.append(len(images))
            return describe(images)  # type: ignore[no-any-return]

        loc.desc.describe = counted  # type: ignore[method-assign]
        runs[pipeline] = (describe_places(loc, batches), calls)
    (whole, whole_calls), (piped, piped_calls) = runs[False], runs[True]
    n = len(WINDOWS)
    assert len(piped) == len(whole) == 10
    assert whole_calls == [n] * len(whole)  # all members together, after the last closed
    assert sum(piped_calls) == n * len(piped)  # each member once...
    assert len(piped_calls) > len(whole_calls)  # ...and not all at the same time
    for a, b in zip(piped, whole, strict=True):
        assert (a.place, a.windows, a.members) == (b.place, b.windows, b.members)
        for ma, mb in zip(a.matches, b.matches, strict=True):
            assert ma.method == mb.method and ma.reference_place == mb.reference_place
            assert np.array_equal(ma.column, mb.column)
        assert set(a.stages) == {"reconstruct", "describe", "match"}  # no wall clock


def test_open_windows_are_final_rows_of_the_whole_table() -> None:
    rng = np.random.default_rng(3)
    from evpr_dataset.events import make_events

    t = np.sort(rng.integers(0, 3_000_000, 40_000)).astype(np.int64)
    t[100:140] = t[100]  # a run of equal times
    ev = make_events(t, rng.integers(0, 32, t.size), rng.integers(0, 24, t.size),
                     rng.integers(0, 2, t.size))
    specs = parse_windows(["N0.3", "T44ms"])
    whole = build_window_tables(ArraySource(ev, (32, 24)), specs)
    ix = WindowIndexer(specs, (32, 24))
    for lo in range(0, t.size, 777):
        ix.feed(t[lo:lo + 777])
        for s in specs:
            part = ix.complete(s.name)
            n = len(part)
            for f in ("start", "stop", "t_first_us", "t_last_us", "lead"):
                assert np.array_equal(getattr(part, f), getattr(whole[s.name], f)[:n]), f
            if n:
                assert ix.last_closed_us(s.name) == int(part.t_last_us[-1])


def test_the_ring_refuses_events_it_let_go() -> None:
    from evpr_dataset.events import make_events

    ring = EventRing((8, 8))
    for k in range(3):
        t = np.arange(k * 10, k * 10 + 10, dtype=np.int64)
        ring.append(make_events(t, t % 8, t % 8, t % 2))
    ring.trim(15)  # the first batch ends at 9: gone
    assert ring.events == 20
    assert int(next(ring.iter_events(start_us=12))["t"][0]) == 12
    with pytest.raises(LostEventsError):
        list(ring.iter_events(start_us=5))


def test_a_stream_filter_cannot_answer_live(pair: TraversePairFiles, tmp_path: Path) -> None:
    cfg = tmp_path / "stream.yaml"
    cfg.write_text("windows: [T44ms]\nreconstruction: highpass_stream\n")
    p = plan(pair.reference, config_path=cfg, cache_dir=tmp_path / "cache")
    with pytest.raises(EvalError, match="whole stream"):
        p.localizer((64, 48))


@pytest.mark.parametrize("process", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_live_beside_a_mock_capture(pair: TraversePairFiles, tmp_path: Path, process: bool
                                    ) -> None:
    """A mocked camera replays the reference; every place comes back as itself, recorded."""
    cfg = tmp_path / "live.yaml"
    cfg.write_text("windows: [T44ms, T88ms]\n")
    p = plan(pair.reference, config_path=cfg, cache_dir=tmp_path / "cache")
    with RecordingReader(pair.reference) as r:
        events = r.read_events()
        sensor = r.sensor_size
        start_us = r.summary().start_us
    assert start_us == int(events["t"][0])  # places k s after the first event on both sides
    cam = MockCamera(ReplayScene(events, sensor_size=sensor), speed=0.0)
    # A free-running mock runs ahead of the wall clock: no latency to measure.
    observer = LocalizeObserver(p, sensor, record=True, unix_clock=False, process=process)
    got = _answers(observer.bus)
    out = tmp_path / "query.mcap"
    with open_mock(cam) as dev:
        dev.configure(DeviceConfig(biases=load_preset("libcaer"), aps=False, imu=False))
        with RecordingWriter(out, sensor_size=sensor) as rec:
            result = capture(dev, rec, observers=[observer])
    assert result.events == events.size and observer.skipped_events == 0
    n_ref = p.reference.place_times_us.size
    assert len(got) >= n_ref - 1
    hits = sum(a.best.reference_place == a.place for a in got)
    assert hits >= 0.9 * len(got)
    with RecordingReader(out) as r:
        recorded = r.read_localization()
        summary = r.metadata[LOCALIZATION_METADATA]
    assert [rec["reference_place"] for rec in recorded] == [a.best.reference_place
                                                          for a in got]
    assert summary["answered"] == len(got) and summary["dropped"] == 0


@pytest.mark.slow
def test_a_lagging_worker_drops_answers_never_events(pair: TraversePairFiles,
                                                      tmp_path: Path) -> None:
    cfg = tmp_path / "lag.yaml"
    cfg.write_text("windows: [T44ms]\n")
    p = plan(pair.reference, config_path=cfg, cache_dir=tmp_path / "cache")
    with RecordingReader(pair.reference) as r:
        batches = list(r.iter_events(batch_us=50_000))
        sensor = r.sensor_size
    # The child process is still starting while the batches come: all but the first wait
    # beyond the backlog allowed, and are not handed over.
    observer = LocalizeObserver(p, sensor, max_backlog_events=1, unix_clock=False)
    got = _answers(observer.bus)
    for b in batches[:-1]:
        observer.on_batch(None, b, (), NO_IMU)
    assert observer.skipped_events > 0
    deadline = time.monotonic() + 60
    while observer._consumed.value < observer._sent and time.monotonic() < deadline:
        time.sleep(0.05)
    observer.on_batch(None, batches[-1], (), NO_IMU)  # after the gap: afresh
    observer.close(timeout_s=60)
    s = observer.summary()
    assert s["restarts"] == 1 and s["errors"] == 0
    assert s["dropped"] > 0 and s["answered"] == len(got)
    assert s["skipped_events"] == sum(b.size for b in batches[1:-1])


def test_a_worker_that_cannot_start_leaves_the_capture_alone(pair: TraversePairFiles,
                                                              tmp_path: Path) -> None:
    cfg = tmp_path / "stream.yaml"
    cfg.write_text("windows: [T44ms]\nreconstruction: highpass_stream\n")
    p = plan(pair.reference, config_path=cfg, cache_dir=tmp_path / "cache")
    observer = LocalizeObserver(p, (64, 48), process=False)
    with RecordingReader(pair.reference) as r:
        batch = next(r.iter_events())
    observer.on_batch(None, batch, (), NO_IMU)  # ignored, without raising
    observer.close(timeout_s=60)
    s = observer.summary()
    assert s["errors"] == 1 and "whole stream" in s["error"] and s["answered"] == 0


def test_cli_replay_prints_answers_and_summary(pair: TraversePairFiles, config_file: Path,
                                               tmp_path: Path) -> None:
    out = tmp_path / "answers.jsonl"
    res = CliRunner().invoke(cli, [
        "localize", "--reference", str(pair.reference), "--replay", str(pair.query),
        "--gt", str(pair.gt), "--config", str(config_file), "--speed", "0",
        "--cache-dir", str(tmp_path / "cache"), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["place"] for x in lines] == list(range(10))
    assert {"reference_place", "distance", "margin", "latency_ms"} <= set(lines[0])
    summary = json.loads(res.stderr.split("summary: ", 1)[1])
    assert summary["answered"] == 10 and summary["dropped"] == 0
    assert 0 <= summary["p100r"]["ensemble_mean"] <= 1


def test_cli_replay_in_real_time_measures_latency(pair: TraversePairFiles, tmp_path: Path
                                                  ) -> None:
    cfg = tmp_path / "rt.yaml"
    cfg.write_text("windows: [T44ms]\n")
    p = plan(pair.reference, config_path=cfg, cache_dir=tmp_path / "cache")
    with RecordingReader(pair.query) as r:
        sensor = r.sensor_size
        t0 = r.summary().start_us
    bus = AnswerBus()
    got = _answers(bus)
    # At 4x, stopped at the first answer (or after a minute of wall time, however loaded
    # the machine is): the wall clock decides nothing else.
    give_up = time.monotonic() + 60.0
    replay(p.localizer(sensor), pair.query, speed=4.0, bus=bus,
           stop=lambda: bool(got) or time.monotonic() > give_up, start_us=t0)
    assert got and all(np.isfinite(a.latency_ms) and a.latency_ms >= 0 for a in got)
    # Where the latency went: stages one after the other, within the latency.
    tally = Tally()
    for a in got:
        assert set(a.stages) == {"wait_windows", "handover", "index", "reconstruct",
                                 "describe", "match"}
        assert all(v >= -1e-3 for v in a.stages.values())
        # The waits are read on the wall clock, the compute on perf_counter: allow for the
        # two clocks' rates differing (a slewed wall clock), far below any double count.
        assert sum(a.stages.values()) <= a.latency_ms + 1.0
        tally.add(a)
    stages = tally.summary(dropped=0)["stages_ms"]
    assert list(stages) == ["wait_windows", "handover", "index", "reconstruct", "describe",
                            "match"]


@pytest.mark.parametrize("args, code, text", [
    (["--device", "mock://", "--replay", "{q}"], 2, "one of --device"),
    ([], 2, "one of --device"),
    (["--replay", "{q}", "--record", "x.mcap"], 2, "--record and --duration go with"),
    (["--device", "mock://", "--gt", "{gt}"], 2, "--gt goes with --replay"),
])
def test_cli_usage_errors(pair: TraversePairFiles, args: list[str], code: int, text: str
                          ) -> None:
    filled = [a.format(q=pair.query, gt=pair.gt) for a in args]
    res = CliRunner().invoke(cli, ["localize", "--reference", str(pair.reference), *filled])
    assert res.exit_code == code and text in res.output


def test_cli_bad_mode_without_approximate_window(pair: TraversePairFiles, tmp_path: Path
                                                 ) -> None:
    res = CliRunner().invoke(cli, ["localize", "--reference", str(pair.reference),
                                   "--replay", str(pair.query), "--mode", "approximate",
                                   "--quiet", "--cache-dir", str(tmp_path / "c")])
    assert res.exit_code == 1
    assert "approximate" in res.stderr and "Traceback" not in res.output
    assert len(res.stderr.strip().splitlines()) == 1
