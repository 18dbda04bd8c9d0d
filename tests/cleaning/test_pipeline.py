from __future__ import annotations

from pathlib import Path
from typing import Any

import mcap.reader
import mcap.writer
import numpy as np
import pytest

from evpr_dataset.cleaning import (
    METADATA_NAME,
    CleaningError,
    CleanOptions,
    clean_events,
    clean_recording,
    write_hot_pixels,
)
from evpr_dataset.cleaning.hotpixels import HotPixels
from evpr_dataset.cleaning.pipeline import Cleaner
from evpr_dataset.cleaning.statistics import scan
from evpr_dataset.events import EventArray
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording.messages import libcaer_data, libcaer_events
from evpr_dataset.samples import IMU_DTYPE, SPECIAL_DTYPE, Frame, RecordingStats
from tests.cleaning.planted import BIN_US, SENSOR, background, planted
from tests.conftest import T0_US
from tests.recording.helpers import (
    assert_in_log_time_order,
    messages_by_topic,
    write_every_channel,
)


def test_planted_hot_pixels_and_bursts_are_removed_exactly() -> None:
    data = planted()
    out, result = clean_events(data.events, SENSOR)
    np.testing.assert_array_equal(out, data.events[data.expected_keep])
    assert set(result.hot_pixels.pixels()) == data.hot
    assert [(b.start_us - T0_US) // BIN_US for b in result.bursts] == [1000, 2500]
    assert result.removed == {
        "hot_pixels": int(data.at_hot.sum()),
        "bursts": int((data.in_burst & ~data.at_hot).sum()),
        "first_seconds": 0, "refractory": 0, "background_activity": 0, "fast_decay": 0,
        "knoise": 0,
    }
    assert result.events_in == data.events.size and result.events_out == out.size
    np.testing.assert_array_equal(result.counts_after.sum(axis=0)[data.events["y"][0]],
                                  np.bincount(out["x"][out["y"] == data.events["y"][0]],
                                              minlength=SENSOR[0]))
    assert result.timeline_in.sum() == data.events.size
    assert result.timeline_out.sum() == out.size
    assert result.timeline_in.size <= 4001


@pytest.mark.parametrize("labelled", [False, True])
def test_the_output_timeline_counts_the_output_events(tmp_path: Path, labelled: bool) -> None:
    """Every stage at once, cleaned from a recording: the output's timeline is its events'.

    (The timeline is the input's minus what each stage removed; this counts the events
    written instead.)  With labels the filters take the scored path.
    """
    data = planted(n_background=60_000)
    src = tmp_path / "in.mcap"
    with RecordingWriter(src, sensor_size=SENSOR, chunk_bytes=1 << 16) as rec:
        rec.write_events(data.events)
    labels = None
    if labelled:
        labels = tmp_path / "in.labels.npy"
        np.save(labels, np.zeros(data.events.size, dtype=np.uint8))
    opts = CleanOptions(refractory_us=300, ba_duration_us=20_000, fast_decay_us=100_000,
                        knoise_us=50_000, drop_first_us=100_000)
    result = clean_recording(src, tmp_path / "out.mcap", opts, labels=labels)
    with RecordingReader(tmp_path / "out.mcap") as rec:
        out = rec.read_events()
    assert all(n > 0 for n in result.removed.values())
    expected = np.bincount((out["t"] - result.first_event_us) // result.timeline_bin_us,
                           minlength=result.timeline_in.size)
    np.testing.assert_array_equal(result.timeline_out, expected)


def test_clean_sensor_loses_nothing() -> None:
    events = background(300_000, seed=8, span_us=3_000_000)
    out, result = clean_events(events, SENSOR)
    np.testing.assert_array_equal(out, events)
    assert len(result.hot_pixels) == 0 and result.bursts == ()
    assert result.events_removed == 0 and set(result.removed.values()) == {0}


def test_stages_in_order_and_counted_once() -> None:
    data = planted()
    opts = CleanOptions(drop_first_us=300_000, refractory_us=2000, ba_duration_us=1000)
    out, result = clean_events(data.events, SENSOR, opts)
    early = data.events["t"] < T0_US + 300_000
    assert result.removed["first_seconds"] == int((early & data.expected_keep).sum())
    assert sum(result.removed.values()) == result.events_removed == data.events.size - out.size
    assert result.removed["refractory"] > 0 and result.removed["background_activity"] > 0
    assert int(out["t"].min()) >= T0_US + 300_000


def test_switching_rules_off() -> None:
    data = planted()
    out, result = clean_events(data.events, SENSOR, CleanOptions(hot_pixels=False, bursts=False))
    np.testing.assert_array_equal(out, data.events)
    assert result.burst_stats is None and len(result.hot_pixels) == 0
    out, _ = clean_events(data.events, SENSOR, CleanOptions(bursts=False))
    np.testing.assert_array_equal(out, data.events[~data.at_hot])


def test_hot_pixel_file_replaces_detection(tmp_path: Path) -> None:
    data = planted(burst_bins=())
    listed = HotPixels(x=np.array([1, 2]), y=np.array([1, 2]), polarity=np.array([-1, -1]),
                       counts=np.zeros(2, dtype=np.int64), rule="file")
    path = write_hot_pixels(tmp_path / "hot_pixels.txt", listed)
    out, result = clean_events(data.events, SENSOR, CleanOptions(hot_pixels_file=str(path)))
    at = ((data.events["x"] == 1) & (data.events["y"] == 1)) | (
        (data.events["x"] == 2) & (data.events["y"] == 2))
    np.testing.assert_array_equal(out, data.events[~at])
    assert result.hot_pixels.rule == "file"
    assert result.hot_pixels.counts.sum() == at.sum()


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"hot_k": -1}, "hot_k=-1 is out of range"),
    ({"hot_top_n": 0}, "hot_top_n=0 is out of range"),
    ({"hot_pixels_file": "x.txt", "hot_top_n": 3}, "cannot be combined"),
    ({"burst_bin_us": 0}, "burst bin_us=0 is out of range"),
    ({"burst_k": None}, "needs k"),
    ({"burst_active_fraction": 2.0}, "active_fraction=2.0 is out of range"),
    ({"drop_first_us": -1}, "drop_first_us=-1 is out of range"),
    ({"refractory_us": 0}, "refractory_us=0 is out of range"),
    ({"refractory_refresh": "never"}, "refractory_refresh='never' is unknown"),
    ({"ba_duration_us": 1.5}, "ba_duration_us=1.5 is out of range"),
])
def test_options_out_of_range(kwargs: dict[str, Any], needle: str) -> None:
    with pytest.raises(CleaningError, match=needle):
        CleanOptions(**kwargs)


def test_no_events_in_memory() -> None:
    with pytest.raises(CleaningError, match="holds no events"):
        clean_events(background(0), SENSOR)


# --- recordings --------------------------------------------------------------------------


def _write_recording(path: Path, events: EventArray, *, extras: bool = True,
                     meta: dict[str, dict[str, Any]] | None = None) -> None:
    with RecordingWriter(path, sensor_size=SENSOR) as rec:
        for name, record in (meta or {"device": {"serial": "00000391"}}).items():
            rec.set_metadata(name, record)
        for part in np.array_split(events, 17):
            rec.write_events(part)
        if extras:
            for i in range(3):
                img = np.full((SENSOR[1], SENSOR[0]), 1000 * i, dtype=np.uint16)
                rec.write_frame(Frame(T0_US + i * 40_000, img, T0_US + i * 40_000,
                                      T0_US + i * 40_000 + 5000))
            imu = np.zeros(5, dtype=IMU_DTYPE)
            imu["t"] = T0_US + np.arange(5) * 1000
            imu["az"] = 9.81
            imu["temperature_c"] = 30.0
            rec.write_imu(imu)
            special = np.zeros(2, dtype=SPECIAL_DTYPE)
            special["t"] = [T0_US + 10, T0_US + 20]
            special["kind"] = [2, 3]
            rec.write_special(special)
            rec.write_stats(RecordingStats(T0_US, T0_US + 1_000_000, events=123))


def test_recording_to_recording_matches_the_in_memory_result(tmp_path: Path) -> None:
    data = planted()
    src, dst = tmp_path / "in.mcap", tmp_path / "out.mcap"
    _write_recording(src, data.events)
    opts = CleanOptions(refractory_us=500, refractory_refresh="kept", ba_duration_us=3000)
    # A batch length that is not a multiple of the bin exercises the held-back bins.
    result = clean_recording(src, dst, opts, batch_us=7_300)
    expected, mem = clean_events(data.events, SENSOR, opts)
    with RecordingReader(dst) as rec:
        np.testing.assert_array_equal(rec.read_events(), expected)
        assert rec.sensor_size == SENSOR
        frames = list(rec.iter_frames())
        assert [f.t_us for f in frames] == [T0_US, T0_US + 40_000, T0_US + 80_000]
        assert int(frames[2].image[0, 0]) == 2000 and frames[0].exposure_us == 5000
        imu = rec.read_imu()
        assert imu.size == 5 and float(imu["temperature_c"][0]) == 30.0
        assert rec.read_special()["kind"].tolist() == [2, 3]
        assert [s.events for s in rec.iter_stats()] == [123]
        meta = rec.metadata
    assert meta["device"] == {"serial": "00000391"}
    record = meta[METADATA_NAME]
    assert record["events_in"] == data.events.size and record["events_out"] == expected.size
    assert record["removed"] == mem.removed == result.removed
    assert {(p["x"], p["y"]) for p in record["hot_pixels"]["pixels"]} == data.hot
    assert [(b["start_us"], b["end_us"]) for b in record["bursts"]["list"]] == [
        (b.start_us, b.end_us) for b in mem.bursts]
    assert record["options"]["refractory_refresh"] == "kept"
    assert result.copied == {"frames": 3, "imu_samples": 5, "special_events": 2,
                             "stats_records": 1, "gps_fixes": 0, "camera_infos": 0,
                             "signal_samples": 0}
    np.testing.assert_array_equal(result.counts_after, mem.counts_after)
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # staging removed


def test_every_other_channel_is_copied_merged_by_time(tmp_path: Path) -> None:
    src, dst = tmp_path / "in.mcap", tmp_path / "out.mcap"
    events = write_every_channel(src)
    opts = CleanOptions(refractory_us=20_000)  # so that events are removed
    result = clean_recording(src, dst, opts)
    expected, _mem = clean_events(events, (346, 260), opts)
    assert 0 < expected.size < events.size
    assert_in_log_time_order(dst)
    before, after = messages_by_topic(src), messages_by_topic(dst)
    assert before.pop(ch.EVENTS.topic) and after.pop(ch.EVENTS.topic)
    assert after == before  # GNSS, calibration and vehicle signals too, byte for byte
    with RecordingReader(dst) as rec:
        np.testing.assert_array_equal(rec.read_events(), expected)
    assert result.copied == {"frames": 50, "imu_samples": 2000, "special_events": 40,
                             "stats_records": 1, "gps_fixes": 2, "camera_infos": 1,
                             "signal_samples": 60}


def test_cleaning_a_cleaned_recording_keeps_the_earlier_record(tmp_path: Path) -> None:
    data = planted()
    _write_recording(tmp_path / "a.mcap", data.events, extras=False)
    clean_recording(tmp_path / "a.mcap", tmp_path / "b.mcap")
    second = clean_recording(tmp_path / "b.mcap", tmp_path / "c.mcap")
    assert second.events_removed == 0  # nothing hot or bursty is left
    with RecordingReader(tmp_path / "c.mcap") as rec:
        record = rec.metadata[METADATA_NAME]
    assert record["previous"]["source"] == str(tmp_path / "a.mcap")
    assert record["source"] == str(tmp_path / "b.mcap")


def test_empty_recording_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "empty.mcap"
    with RecordingWriter(src, sensor_size=SENSOR):
        pass
    with pytest.raises(CleaningError, match="holds no events"):
        clean_recording(src, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_recording_with_frames_but_no_events_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "frames.mcap"
    _write_recording(src, background(0))
    with pytest.raises(CleaningError, match="holds no events"):
        clean_recording(src, tmp_path / "out.mcap")


def test_recording_without_an_event_channel_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "imu_only.mcap"
    with open(src, "wb") as stream:
        writer = mcap.writer.Writer(stream)
        writer.start(profile="ros2")
        schema = writer.register_schema(ch.IMU.msgtype, ch.SCHEMA_ENCODING,
                                        ch.schema_text(ch.IMU.msgtype).encode())
        writer.register_channel(ch.IMU.topic, ch.MESSAGE_ENCODING, schema)
        writer.finish()
    with pytest.raises(CleaningError, match="has no event channel"):
        clean_recording(src, tmp_path / "out.mcap")


def test_output_paths_are_checked_before_any_work(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    _write_recording(src, background(1000), extras=False)
    with pytest.raises(CleaningError, match="is the input"):
        clean_recording(src, src, overwrite=True)
    (tmp_path / "taken.mcap").write_bytes(b"keep me")
    with pytest.raises(CleaningError, match="already exists"):
        clean_recording(src, tmp_path / "taken.mcap")
    assert (tmp_path / "taken.mcap").read_bytes() == b"keep me"
    with pytest.raises(CleaningError, match="does not exist"):
        clean_recording(src, tmp_path / "no" / "out.mcap")
    with pytest.raises(CleaningError, match="batch_us=0 is out of range"):
        clean_recording(src, tmp_path / "out.mcap", batch_us=0)
    result = clean_recording(src, tmp_path / "taken.mcap", overwrite=True)
    with RecordingReader(tmp_path / "taken.mcap") as rec:
        assert rec.count_events() == result.events_out > 0


def test_a_cleaned_recording_never_replaces_a_folder(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    _write_recording(src, background(1000), extras=False)
    folder = tmp_path / "out.mcap"
    folder.mkdir()
    (folder / "kept.txt").write_text("keep me")
    with pytest.raises(CleaningError, match=r"out\.mcap is a folder; remove it or choose "):
        clean_recording(src, folder, overwrite=True)
    assert (folder / "kept.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap", "out.mcap"]


def test_a_failure_mid_way_leaves_no_output(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    src = tmp_path / "in.mcap"
    _write_recording(src, planted().events, extras=False)
    calls = {"n": 0}
    original = RecordingWriter.write_event_words

    def failing(self: RecordingWriter, t: Any, data: Any, **kwargs: Any) -> None:
        calls["n"] += 1
        if calls["n"] == 3:
            raise CleaningError("disk full (simulated)")
        original(self, t, data, **kwargs)

    monkeypatch.setattr(RecordingWriter, "write_event_words", failing)
    with pytest.raises(CleaningError, match="simulated"):
        clean_recording(src, tmp_path / "out.mcap")
    assert calls["n"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]


@pytest.mark.parametrize("seed", [0, 1])
def test_batches_cut_anywhere_give_the_in_memory_result(seed: int) -> None:
    data = planted(seed=seed)
    opts = CleanOptions(burst_active_fraction=0.4, drop_first_us=123_457, refractory_us=700,
                        refractory_refresh="kept", ba_duration_us=2500)
    expected, whole = clean_events(data.events, SENSOR, opts)
    rng = np.random.default_rng(seed)
    parts = np.split(data.events, np.sort(rng.integers(0, data.events.size, 60)))
    det = scan(parts, SENSOR, opts)
    cleaner = Cleaner(det, opts)
    pieces = [p for part in parts for p in cleaner.push(part)] + cleaner.finish()
    np.testing.assert_array_equal(np.concatenate(pieces), expected)
    result = cleaner.result()
    assert result.removed == whole.removed
    np.testing.assert_array_equal(result.counts_after, whole.counts_after)
    np.testing.assert_array_equal(result.timeline_out, whole.timeline_out)
    assert result.bursts == whole.bursts


def test_pass_two_refuses_events_pass_one_did_not_see() -> None:
    data = planted()
    cleaner = Cleaner(scan([data.events[:1000]], SENSOR), CleanOptions())
    with pytest.raises(CleaningError, match="the input changed between the passes"):
        cleaner.push(data.events)


@pytest.mark.parametrize("per_polarity", [False, True])
def test_pass_one_over_stored_words_equals_the_scan_of_decoded_events(
    tmp_path: Path, per_polarity: bool
) -> None:
    # Small chunks: many chunk boundaries, most of them inside a burst-detection bin.
    from evpr_dataset.cleaning.statistics import scan_recording as _scan_recording

    data = planted()
    path = tmp_path / "in.mcap"
    with RecordingWriter(path, sensor_size=SENSOR, chunk_bytes=4096) as rec:
        for part in np.array_split(data.events, 23):
            rec.write_events(part)
    opts = CleanOptions(hot_per_polarity=per_polarity)
    with RecordingReader(path) as reader:
        assert len(reader._index.chunks) > 20
        fast = _scan_recording(reader, opts, None, data.events.size, progress=False)
    slow = scan(np.array_split(data.events, 7), SENSOR, opts)
    np.testing.assert_array_equal(fast.counts, slow.counts)
    assert (fast.events, fast.first_event_us, fast.last_event_us) == (
        slow.events, slow.first_event_us, slow.last_event_us)
    assert fast.hot_pixels.to_dict() == slow.hot_pixels.to_dict()
    assert fast.burst_stats is not None and slow.burst_stats is not None
    assert fast.burst_stats.to_dict() == slow.burst_stats.to_dict()
    assert fast.burst_stats.n_bins == slow.burst_stats.n_bins


def test_word_counts_equal_event_counts_and_reject_events_outside_the_sensor() -> None:
    from evpr_dataset.cleaning.hotpixels import PixelCounter, plane_counts_of_words
    from evpr_dataset.recording.messages import encode_libcaer

    events = planted().events
    data = np.ascontiguousarray(encode_libcaer(events)["data"])
    counter = PixelCounter(SENSOR)
    counter.add(events)
    np.testing.assert_array_equal(plane_counts_of_words(data, SENSOR),
                                  counter.counts.ravel())
    with pytest.raises(CleaningError, match="outside the 32x48 sensor"):
        plane_counts_of_words(data, (32, SENSOR[1]))


@pytest.mark.parametrize("options", [
    CleanOptions(),
    CleanOptions(refractory_us=700, ba_duration_us=2500),
    CleanOptions(hot_per_polarity=True, drop_first_us=50_000),
], ids=["default", "filters", "per-polarity-drop-first"])
def test_batches_cleaned_whole_and_bin_by_bin_give_the_in_memory_result(
    options: CleanOptions,
) -> None:
    # Most batches hold no burst and are cleaned whole by prepare(); those near a burst
    # go bin by bin.  Mixed in any order, the output is that of one in-memory call.
    data = planted(seed=3)
    expected, whole = clean_events(data.events, SENSOR, options)
    rng = np.random.default_rng(3)
    parts = np.split(data.events, np.sort(rng.integers(0, data.events.size, 80)))
    cleaner = Cleaner(scan(parts, SENSOR, options), options)
    prepared = [cleaner.prepare(np.ascontiguousarray(p["t"]), libcaer_data(p)) for p in parts]
    whole_batches = sum(p.kept is not None for p in prepared)
    assert 0 < whole_batches < len(parts) - 3
    pieces = [w for p in prepared for w in cleaner.push_prepared(p)] + cleaner.finish_words()
    np.testing.assert_array_equal(
        libcaer_events(np.concatenate([w[0] for w in pieces]),
                       np.concatenate([w[1] for w in pieces])), expected)
    result = cleaner.result()
    assert result.removed == whole.removed
    assert result.events_out == whole.events_out == expected.size
    np.testing.assert_array_equal(result.counts_after, whole.counts_after)
    np.testing.assert_array_equal(result.timeline_in, whole.timeline_in)
    np.testing.assert_array_equal(result.timeline_out, whole.timeline_out)
    assert result.bursts == whole.bursts


def test_counts_after_equal_the_count_of_the_output() -> None:
    from evpr_dataset.cleaning.hotpixels import pixel_counts

    data = planted(seed=4)
    options = CleanOptions(hot_per_polarity=True, refractory_us=500, drop_first_us=10_000)
    out, result = clean_events(data.events, SENSOR, options)
    np.testing.assert_array_equal(result.counts_after,
                                  pixel_counts(out, SENSOR, per_polarity=True))


def test_pass_two_checks_pixels_without_hot_pixels_too() -> None:
    data = planted(hot=(), seed=5)
    options = CleanOptions(hot_pixels=False)
    cleaner = Cleaner(scan([data.events], SENSOR, options), options)
    t = np.ascontiguousarray(data.events["t"][:5000])
    words = libcaer_data(data.events[:5000])
    words[100] = (np.uint32(SENSOR[0]) << 17) | (words[100] & np.uint32(0x1FFFF))  # x = width
    with pytest.raises(CleaningError, match="outside the 64x48"):
        cleaner.prepare(t, words)


@pytest.mark.parametrize("per_polarity", [False, True])
def test_background_activity_with_and_without_scoring_keeps_the_same_events(
        per_polarity: bool) -> None:
    """Unscored, hot pixels are dropped and the filter decides and drops in compiled
    passes; the scored path uses masks.  Both remove the same events."""
    data = planted()
    opts = CleanOptions(ba_duration_us=3000, hot_per_polarity=per_polarity)
    plain, plain_result = clean_events(data.events, SENSOR, opts)
    scored, scored_result = clean_events(data.events, SENSOR, opts,
                                         labels=np.zeros(data.events.size, dtype=np.uint8))
    np.testing.assert_array_equal(plain, scored)
    assert plain_result.removed == scored_result.removed
    assert plain_result.removed["background_activity"] > 0
    assert plain_result.removed["hot_pixels"] > 0
    np.testing.assert_array_equal(plain_result.counts_after, scored_result.counts_after)
    for stage, timeline in plain_result.timeline_removed.items():
        np.testing.assert_array_equal(timeline, scored_result.timeline_removed[stage])


@pytest.mark.parametrize("compression", ["zstd:1", "zstd:-3", "lz4", "none"])
def test_output_compression_changes_the_file_not_the_events(tmp_path: Path,
                                                             compression: str) -> None:
    data = planted()
    src = tmp_path / "in.mcap"
    _write_recording(src, data.events, extras=False)
    opts = CleanOptions(ba_duration_us=3000)
    clean_recording(src, tmp_path / "zstd.mcap", opts)
    result = clean_recording(src, tmp_path / "out.mcap", opts, compression=compression)
    with RecordingReader(tmp_path / "zstd.mcap") as a, RecordingReader(tmp_path / "out.mcap") as b:
        np.testing.assert_array_equal(a.read_events(), b.read_events())
    codec = {"lz4": "lz4", "none": ""}.get(compression, "zstd")
    with open(tmp_path / "out.mcap", "rb") as f:  # any MCAP reader reads it
        chunks = list(mcap.reader.make_reader(f).iter_messages())
    assert chunks and result.events_out > 0
    with open(tmp_path / "out.mcap", "rb") as f:
        summary = mcap.reader.make_reader(f).get_summary()
    assert summary is not None
    assert {c.compression for c in summary.chunk_indexes} == {codec}


@pytest.mark.parametrize("compression", ["zstd:99", "zstd:x", "gzip", "lz4:1", ""])
def test_unknown_output_compression_is_refused_before_any_work(tmp_path: Path,
                                                               compression: str) -> None:
    src = tmp_path / "in.mcap"
    _write_recording(src, planted().events[:2000], extras=False)
    with pytest.raises(CleaningError, match="zstd:LEVEL"):
        clean_recording(src, tmp_path / "out.mcap", compression=compression)
    assert not (tmp_path / "out.mcap").exists()


def test_compiled_hot_pixel_pass_refuses_words_outside_the_sensor() -> None:
    data = planted()
    opts = CleanOptions(ba_duration_us=3000)
    det = scan([data.events], SENSOR, opts)
    cleaner = Cleaner(det, opts)
    assert cleaner._compiled_hot  # the compiled pass, not the mask
    t = np.ascontiguousarray(data.events["t"][:10])
    words = libcaer_data(data.events[:10]).copy()
    words[3] = (np.uint32(SENSOR[0]) << 17) | (words[3] & np.uint32(0x1FFFF))
    with pytest.raises(CleaningError, match="outside"):
        cleaner.prepare(t, words)
