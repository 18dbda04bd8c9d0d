"""Cleaning without hot-pixel detection and bursts takes one pass, with two passes' result.

Each run here cleans the same input twice: in one pass (what ``clean_recording`` does
when no stage needs statistics over the whole recording) and with pass 1 forced, and
the outputs must be the same bytes, the accounts and reports the same content.
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cleaning import (
    METADATA_NAME,
    CleaningError,
    CleanOptions,
    CleanResult,
    clean_recording,
    pipeline,
    statistics,
    write_hot_pixels,
)
from evpr_dataset.cleaning.hotpixels import HotPixels
from evpr_dataset.cli import cli
from evpr_dataset.events import EVENT_DTYPE, EventArray
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.recording import writer as writer_module
from evpr_dataset.recording.messages import libcaer_data
from evpr_dataset.samples import IMU_DTYPE, Frame
from tests.cleaning.planted import SENSOR, planted
from tests.conftest import T0_US

CREATED = dt.datetime(2026, 1, 2, 3, 4, 5, 678_901, tzinfo=dt.UTC)


@pytest.fixture(autouse=True)
def _fixed_creation_time(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every output carries the same creation time, so whole files can be compared."""
    monkeypatch.setattr(writer_module, "_created", lambda _when: CREATED)


def random_events(n: int, seed: int, sensor: tuple[int, int] = SENSOR) -> EventArray:
    """Events on random pixels at random times (with a few gaps), in time order."""
    rng = np.random.default_rng(seed)
    ev = np.zeros(n, dtype=EVENT_DTYPE)
    steps = rng.exponential(8.0, n)
    steps[rng.integers(0, n, 5)] += 200_000  # gaps of 0.2 s: empty stretches of timeline
    ev["t"] = T0_US + np.cumsum(steps).astype(np.int64)
    ev["x"] = rng.integers(0, sensor[0], n)
    ev["y"] = rng.integers(0, sensor[1], n)
    ev["p"] = rng.integers(0, 2, n)
    return ev


def write_input(path: Path, events: EventArray) -> Path:
    """A recording of ``events`` in many small chunks, with frames and IMU samples."""
    with RecordingWriter(path, sensor_size=SENSOR, chunk_bytes=1 << 16) as rec:
        rec.set_metadata("device", {"serial": "00000391"})
        for part in np.array_split(events, 23):
            rec.write_events(part)
        t0, t1 = int(events["t"][0]), int(events["t"][-1])
        for t in np.linspace(t0, t1, 7).astype(np.int64).tolist():
            rec.write_frame(Frame(t, np.full((SENSOR[1], SENSOR[0]), 7, np.uint16), t, t + 100))
        imu = np.zeros(9, dtype=IMU_DTYPE)
        imu["t"] = np.linspace(t0, t1, 9).astype(np.int64)
        imu["az"] = 9.81
        rec.write_imu(imu)
    return path


def _force_two_passes(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pipeline, "needs_pass_one", lambda _options: True)


def _summary(result: CleanResult) -> dict[str, Any]:
    summary: dict[str, Any] = json.loads(json.dumps(result.summary()))
    return summary


def _assert_same_account(one: CleanResult, two: CleanResult) -> None:
    assert _summary(one) == _summary(two)
    np.testing.assert_array_equal(one.counts_before, two.counts_before)
    np.testing.assert_array_equal(one.counts_after, two.counts_after)
    assert one.timeline_bin_us == two.timeline_bin_us
    np.testing.assert_array_equal(one.timeline_in, two.timeline_in)
    np.testing.assert_array_equal(one.timeline_out, two.timeline_out)
    assert one.timeline_removed.keys() == two.timeline_removed.keys()
    for stage, removed in one.timeline_removed.items():
        np.testing.assert_array_equal(removed, two.timeline_removed[stage])
    np.testing.assert_array_equal(one.hot_pixels.counts, two.hot_pixels.counts)


def _clean_both(src: Path, tmp_path: Path, options: CleanOptions,
                monkeypatch: pytest.MonkeyPatch, *, with_report: bool = False, **kwargs: Any
                ) -> tuple[CleanResult, CleanResult, Path, Path]:
    """Clean ``src`` in one pass, then in two, into the same path (moved aside after)."""
    dst = tmp_path / "out.mcap"
    report = tmp_path / "report" if with_report else None
    calls: list[str] = []
    scan = statistics.scan_recording

    def counted_scan(*args: Any, **kw: Any) -> Any:
        calls.append("pass 1")
        return scan(*args, **kw)

    monkeypatch.setattr(pipeline, "scan_recording", counted_scan)
    one = clean_recording(src, dst, options, report_dir=report, **kwargs)
    assert calls == []  # no pass 1
    dst.rename(tmp_path / "one.mcap")
    if report is not None:
        report.rename(tmp_path / "one_report")
    with monkeypatch.context() as forced:
        _force_two_passes(forced)
        two = clean_recording(src, dst, options, report_dir=report, **kwargs)
    assert calls == ["pass 1"]
    return one, two, tmp_path / "one.mcap", dst


def _assert_same_reports(a: Path, b: Path) -> None:
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir()) and "summary.json" in names
    for name in names:
        if name.endswith(".png"):  # pictures of the same figures; sizes only
            assert (a / name).stat().st_size > 0 and (b / name).stat().st_size > 0
        else:
            assert (a / name).read_bytes() == (b / name).read_bytes(), name


OPTIONS = [
    CleanOptions(hot_pixels=False, bursts=False, ba_duration_us=2000),
    CleanOptions(hot_pixels=False, bursts=False, refractory_us=300, ba_duration_us=1500,
                 fast_decay_us=5000, knoise_us=2000, drop_first_us=150_000),
    CleanOptions(hot_pixels=False, bursts=False),
    # Background activity first: its kernel tallies the chunks past the first seconds.
    CleanOptions(hot_pixels=False, bursts=False, ba_duration_us=2000, knoise_us=1000,
                 drop_first_us=150_000),
]


@pytest.mark.parametrize("options", OPTIONS,
                         ids=["ba", "all_filters_first_s", "none", "ba_first_s"])
def test_one_pass_equals_two_on_random_events(tmp_path: Path, options: CleanOptions,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    src = write_input(tmp_path / "in.mcap", random_events(50_000, seed=3))
    report = options == OPTIONS[0]  # the pictures take the longest: one case
    one, two, a, b = _clean_both(src, tmp_path, options, monkeypatch, with_report=report)
    assert a.read_bytes() == b.read_bytes()
    _assert_same_account(one, two)
    if report:
        _assert_same_reports(tmp_path / "one_report", tmp_path / "report")
    assert one.counts_before.sum() == one.events_in == 50_000
    assert one.counts_after.sum() == one.events_out
    with RecordingReader(a) as rec:
        assert rec.metadata[METADATA_NAME] == json.loads(json.dumps(one.summary()))


def test_one_pass_with_hot_pixels_from_a_file(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    data = planted(n_background=40_000)
    src = write_input(tmp_path / "in.mcap", data.events)
    hot_file = tmp_path / "hot_pixels.txt"
    write_hot_pixels(hot_file, HotPixels(x=np.array([5, 40, 1]), y=np.array([7, 30, 1]),
                                         polarity=np.array([-1, -1, -1]), rule="file"))
    opts = CleanOptions(hot_pixels_file=str(hot_file), bursts=False, ba_duration_us=2500)
    one, two, a, b = _clean_both(src, tmp_path, opts, monkeypatch, compression="lz4")
    assert a.read_bytes() == b.read_bytes()
    _assert_same_account(one, two)
    assert one.removed["hot_pixels"] > 0 and one.hot_pixels.counts.sum() > 0
    assert (one.counts_after[:, [7, 30, 1], [5, 40, 1]] == 0).all()


def test_one_pass_equals_two_on_a_simulated_drive(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from evpr_dataset.demo.labelled import write_labelled_recording
    from evpr_dataset.labels import labels_path
    from evpr_dataset.sim import (
        DrivingStyle,
        DvsConfig,
        SensorConfig,
        Traverse,
        TraverseScene,
        make_route,
    )

    route = make_route(300.0, 0)
    scene = TraverseScene(Traverse(route, "day", seed=1, style=DrivingStyle(start_still_s=0.5)),
                          SensorConfig(dvs=DvsConfig(burst_rate_hz=4.0)))
    src = tmp_path / "drive.mcap"
    write_labelled_recording(scene, src, seconds=1.0)
    opts = CleanOptions(hot_pixels=False, bursts=False, ba_duration_us=2000, knoise_us=1000)
    one, two, a, b = _clean_both(src, tmp_path, opts, monkeypatch, labels=labels_path(src))
    assert a.read_bytes() == b.read_bytes()
    _assert_same_account(one, two)
    assert one.scores is not None and one.scores == two.scores
    assert one.removed["background_activity"] > 0


def _cli(*args: str | Path) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def test_the_command_prints_the_same_json(tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    src = write_input(tmp_path / "in.mcap", random_events(40_000, seed=5))
    args = ("clean", src, tmp_path / "out.mcap", "--no-hot-pixels", "--no-bursts",
            "--ba-us", "2000", "--json", "--overwrite")
    code, one, err = _cli(*args)
    assert code == 0, err
    with monkeypatch.context() as forced:
        _force_two_passes(forced)
        code, two, err = _cli(*args)
    assert code == 0, err
    assert json.loads(one) == json.loads(two)
    assert json.loads(one)["events_in"] == 40_000


def _write_words(path: Path, t: np.ndarray, data: np.ndarray) -> Path:
    """Write words as they are (unchecked): what a foreign or damaged file may hold."""
    with RecordingWriter(path, sensor_size=SENSOR, chunk_bytes=1 << 14) as rec:
        for part_t, part_d in zip(np.array_split(t, 5), np.array_split(data, 5), strict=True):
            rec.write_event_words(part_t, part_d, words_checked=True)
    return path


OFF = ["--no-hot-pixels"]


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, list[str], str]]:
    events = random_events(20_000, seed=7)
    src = write_input(tmp_path / "in.mcap", events)
    span_s = (int(events["t"][-1]) - int(events["t"][0])) / 1e6
    every = tmp_path / "every_pixel.txt"
    xs, ys = np.meshgrid(np.arange(SENSOR[0]), np.arange(SENSOR[1]))
    write_hot_pixels(every, HotPixels(x=xs.ravel(), y=ys.ravel(),
                                      polarity=np.full(xs.size, -1), rule="file"))
    t = events["t"].astype(np.int64)
    data = libcaer_data(events).copy()
    outside = data.copy()
    outside[15_000] = (np.uint32(SENSOR[0] + 3) << 17) | (outside[15_000] & 0x1FFFF)
    disorder = t.copy()
    disorder[15_000] = disorder[14_000]  # earlier than the event before it
    return {
        "drop_first": (src, [*OFF, "--drop-first-s", f"{span_s + 1:.3f}"],
                       "would remove every event"),
        "everything_hot": (src, ["--hot-pixels-file", str(every)], "remove every one"),
        "outside_the_sensor": (_write_words(tmp_path / "outside.mcap", t, outside), OFF,
                               "lies outside the 64x48 sensor"),
        "out_of_order": (_write_words(tmp_path / "disorder.mcap", disorder, data), OFF,
                         "out of time order"),
    }


@pytest.mark.parametrize("case", ["drop_first", "everything_hot", "outside_the_sensor",
                                  "out_of_order"])
def test_each_error_gives_one_line_and_writes_nothing(tmp_path: Path, case: str) -> None:
    work = tmp_path / "work"
    work.mkdir()
    src, extra, needle = _bad_inputs(tmp_path)[case]
    code, out, err = _cli("clean", src, work / "out.mcap", "--no-bursts", "--ba-us", "2000",
                          *extra)
    assert code == 1 and out == ""
    assert len(err.strip().splitlines()) == 1 and needle in err and "Traceback" not in err
    assert list(work.iterdir()) == []  # nor a hidden staging folder


def test_drop_first_is_refused_before_the_cleaning_pass(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    events = random_events(20_000, seed=8)
    src = write_input(tmp_path / "in.mcap", events)
    span_us = int(events["t"][-1]) - int(events["t"][0])
    monkeypatch.setattr(RecordingWriter, "__init__", _never)
    with pytest.raises(CleaningError, match=r"would remove every event.*nothing was written"):
        clean_recording(src, tmp_path / "out.mcap",
                        CleanOptions(hot_pixels=False, bursts=False, drop_first_us=span_us + 1))
    # Exactly the span is allowed: the last event stays.
    monkeypatch.undo()
    result = clean_recording(src, tmp_path / "out.mcap",
                             CleanOptions(hot_pixels=False, bursts=False, drop_first_us=span_us))
    assert result.events_out >= 1


def _never(*_args: Any, **_kwargs: Any) -> None:
    raise AssertionError("nothing may be written")


def test_extent_is_read_from_the_two_ends(tmp_path: Path) -> None:
    events = random_events(50_000, seed=9)
    src = write_input(tmp_path / "in.mcap", events)
    with RecordingReader(src) as rec:
        assert rec.event_time_range() == (int(events["t"][0]), int(events["t"][-1]))
    empty = tmp_path / "empty.mcap"
    with RecordingWriter(empty, sensor_size=SENSOR):
        pass
    with RecordingReader(empty) as rec:
        assert rec.event_time_range() is None


def test_the_tally_counts_as_pass_one_does_from_several_threads() -> None:
    from concurrent.futures import ThreadPoolExecutor

    from evpr_dataset.cleaning.hotpixels import plane_counts_of_words

    events = random_events(30_000, seed=11)
    data = libcaer_data(events)
    tally = statistics.CellTally(SENSOR)
    parts = np.array_split(data, 13)
    with ThreadPoolExecutor(max_workers=3) as pool:
        list(pool.map(tally.add, parts))
    expected = sum(plane_counts_of_words(p, SENSOR) for p in parts)
    np.testing.assert_array_equal(tally.total().ravel(), expected)
    bad = data[:10].copy()
    bad[4] = (np.uint32(3) << 17) | (np.uint32(SENSOR[1]) << 2) | np.uint32(1)
    with pytest.raises(CleaningError, match="lies outside the 64x48 sensor"):
        tally.add(bad)


def test_one_pass_over_an_unchunked_file(tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Another writer's file without chunks: the extent comes from its loose messages."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    events = random_events(20_000, seed=13)
    chunked = write_input(tmp_path / "chunked.mcap", events)
    src = tmp_path / "loose.mcap"
    with open(chunked, "rb") as fh, open(src, "wb") as out_fh:
        reader = make_reader(fh)
        writer = Writer(out_fh, use_chunking=False)
        writer.start(profile="ros2", library="test")
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id not in channels:
                assert schema is not None
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding,
                    writer.register_schema(schema.name, schema.encoding, schema.data),
                    channel.metadata)
            writer.add_message(channels[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)
        writer.finish()
    with RecordingReader(src) as rec:
        assert rec.event_time_range() == (int(events["t"][0]), int(events["t"][-1]))
    one, two, a, b = _clean_both(src, tmp_path, OPTIONS[0], monkeypatch)
    assert a.read_bytes() == b.read_bytes()
    _assert_same_account(one, two)


def test_one_pass_ba_equals_the_numpy_reference(tmp_path: Path) -> None:
    """The one pass with the compiled filter: the reference's events, counts and timeline.

    Identity with numpy's engine run on all the events at once, so a faster kernel or a
    different overlap of the threads cannot change what is kept or how it is accounted.
    """
    from evpr_dataset.cleaning import BackgroundActivityFilter
    from evpr_dataset.cleaning.hotpixels import plane_index_of_words

    events = random_events(60_000, seed=11)
    src = write_input(tmp_path / "in.mcap", events)
    opts = CleanOptions(hot_pixels=False, bursts=False, ba_duration_us=2000)
    result = clean_recording(src, tmp_path / "out.mcap", opts)
    keep = BackgroundActivityFilter(SENSOR, 2000, engine="numpy").keep_mask(events)
    with RecordingReader(tmp_path / "out.mcap") as rec:
        out = rec.read_events()
    np.testing.assert_array_equal(out, events[keep])
    width, height = SENSOR
    cells = 2 * width * height
    data = libcaer_data(events)
    np.testing.assert_array_equal(
        result.counts_after.ravel(),
        np.bincount(plane_index_of_words(data[keep], SENSOR), minlength=cells))
    np.testing.assert_array_equal(
        result.counts_before.ravel(), np.bincount(plane_index_of_words(data, SENSOR),
                                                  minlength=cells))
    rejected = (events["t"][~keep] - result.first_event_us) // result.timeline_bin_us
    timeline = result.timeline_removed["background_activity"]
    np.testing.assert_array_equal(timeline, np.bincount(rejected, minlength=timeline.size))
    np.testing.assert_array_equal(result.timeline_out,
                                  result.timeline_in - timeline)
    # Counted from the output's events themselves, not from what was removed.
    np.testing.assert_array_equal(result.timeline_out, np.bincount(
        (out["t"] - result.first_event_us) // result.timeline_bin_us,
        minlength=timeline.size))
    assert result.removed["background_activity"] == int((~keep).sum()) > 0
