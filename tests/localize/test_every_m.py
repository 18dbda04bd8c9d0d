"""Places every N metres from GNSS fixes (``localize --every-m``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from benchmarks.synthetic_traverses import TraversePairFiles, write_traverse_pair
from evpr_dataset.cli.main import cli
from evpr_dataset.groundtruth.geo import EARTH_RADIUS_M
from evpr_dataset.localize.answers import Answer, AnswerBus
from evpr_dataset.localize.distance import DistanceClock, distance_place_times
from evpr_dataset.localize.live import replay
from evpr_dataset.localize.session import plan
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import GPS_DTYPE


def _track(t0_us: int, seconds: float, speed_mps: float, hz: float = 10.0) -> np.ndarray:
    """Fixes driving north at ``speed_mps`` from (48°N, 11°E), ``hz`` a second."""
    t = t0_us + np.arange(int(seconds * hz) + 1, dtype=np.int64) * round(1e6 / hz)
    fixes = np.zeros(t.size, dtype=GPS_DTYPE)
    fixes["t"] = t
    fixes["latitude_deg"] = 48.0 + np.degrees((t - t0_us) * 1e-6 * speed_mps / EARTH_RADIUS_M)
    fixes["longitude_deg"] = 11.0
    fixes["altitude_m"] = np.nan
    return fixes


def test_places_where_the_track_passes_each_multiple() -> None:
    fixes = _track(1_000_000, 10.5, speed_mps=5.0)
    fixes["status"][3] = -1  # a fix without a position is skipped
    times = distance_place_times(fixes, 10.0)
    # 5 m/s: 10 m every 2 s; the track ends at 52.5 m
    np.testing.assert_allclose(times, 1_000_000 + 2_000_000 * np.arange(1, 6), atol=20)
    clock = DistanceClock(10.0)
    assert clock.peek() is None and clock.horizon_us() is None
    live = []
    for f in fixes:
        clock.add_fix(int(f["t"]), float(f["latitude_deg"]), float(f["longitude_deg"]),
                      int(f["status"]))
        while (nxt := clock.peek()) is not None:
            live.append(nxt)
            clock.pop()
    assert [i for i, _t in live] == list(range(times.size))
    np.testing.assert_allclose([t for _i, t in live], times, atol=1)
    assert clock.horizon_us() == int(fixes["t"][-1])


def _with_gps(src: Path, out: Path, speed_mps: float) -> np.ndarray:
    """Copy recording ``src`` to ``out`` with a GNSS track over its whole length."""
    with RecordingReader(src) as r:
        sensor = r.sensor_size
        batches = list(r.iter_events(batch_us=100_000))
    t0, t1 = int(batches[0]["t"][0]), int(batches[-1]["t"][-1])
    fixes = _track(t0, (t1 - t0) / 1e6, speed_mps)
    with RecordingWriter(out, sensor_size=sensor) as w:
        for b in batches:
            w.write_events(b)
        w.write_gps(fixes)
    return fixes


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> TraversePairFiles:
    return write_traverse_pair(tmp_path_factory.mktemp("traverses"), n_places=6)


def test_replay_answers_every_n_metres_of_the_query_track(pair: TraversePairFiles,
                                                          tmp_path: Path) -> None:
    query = tmp_path / "query_gps.mcap"
    fixes = _with_gps(pair.query, query, speed_mps=4.0)
    p = plan(pair.reference, cache_dir=tmp_path / "cache", every_m=6.0,
             query=query, overrides={"windows": ("N0.1", "T44ms")})
    expected = distance_place_times(fixes, 6.0)
    assert p.query_times_us is not None
    np.testing.assert_array_equal(p.query_times_us, expected)
    bus = AnswerBus()
    got: list[Answer] = []
    bus.subscribe(got.append)
    with RecordingReader(query) as r:
        sensor = r.sensor_size
    replay(p.localizer(sensor), query, speed=0, bus=bus)
    assert [a.t_us for a in got] == expected.tolist()


def test_every_m_without_gps_in_the_query_is_one_clear_error(pair: TraversePairFiles,
                                                             tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["localize", "--reference", str(pair.reference),
                                   "--replay", str(pair.query), "--speed", "0",
                                   "--every-m", "5", "--quiet",
                                   "--cache-dir", str(tmp_path / "cache")])
    assert res.exit_code == 1, res.output
    assert f"query {pair.query} holds no GPS fixes" in res.output
    assert "Traceback" not in res.output
    res = CliRunner().invoke(cli, ["localize", "--reference", str(pair.reference),
                                   "--device", "mock://", "--every-m", "5"])
    assert res.exit_code == 2 and "--gps" in res.output
