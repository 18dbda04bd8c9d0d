from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evpr_dataset.exporters import export_e2vid, export_ros2
from evpr_dataset.importers import (
    ImporterError,
    import_aedat4,
    import_bag,
    import_text,
)
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import SpecialKind
from tests.conftest import random_events
from tests.importers.helpers import T0_US, assert_same_recording, write_aedat4

pytest.importorskip("dv_processing")


def _inputs() -> tuple[np.ndarray[Any, Any], list[tuple[int, int, Any]], np.ndarray[Any, Any]]:
    events = random_events(3000, seed=2, t0_us=T0_US, span_us=50_000)
    rng = np.random.default_rng(3)
    frames = [(T0_US + 1000 + 20_000 * k, 4000 + k, rng.integers(0, 256, (260, 346),
                                                                  dtype=np.uint8))
              for k in range(2)]
    imu = np.zeros((4, 8))
    imu[:, 0] = T0_US + 500 + np.arange(4) * 1000
    imu[:, 1:7] = rng.normal(size=(4, 6))
    imu[:, 7] = 31.5
    return events, frames, imu


def test_import_takes_events_frames_imu_and_triggers(tmp_path: Path) -> None:
    events, frames, imu = _inputs()
    src = tmp_path / "dv.aedat4"
    write_aedat4(src, events, frames=frames, imu=imu,
                 triggers=[(T0_US + 700, 1), (T0_US + 800, 0)])
    out = tmp_path / "dv.mcap"
    report = import_aedat4(src, out)
    assert (report.events, report.frames, report.imu_samples, report.special_events) == (
        3000, 2, 4, 2)
    assert report.sensor_size == (346, 260)
    with RecordingReader(out) as rec:
        assert rec.read_events().tobytes() == events.tobytes()
        got = list(rec.iter_frames())
        for frame, (t, exposure, img) in zip(got, frames, strict=True):
            assert (frame.t_us, frame.exposure_start_us, frame.exposure_end_us) == (
                t, t, t + exposure)
            assert frame.encoding == "mono8" and np.array_equal(frame.image, img)
        samples = rec.read_imu()
        f32 = imu.astype(np.float32).astype(np.float64)  # AEDAT4 stores float32
        assert np.array_equal(samples["t"], imu[:, 0].astype(np.int64))
        assert np.array_equal(samples["ay"], f32[:, 2] * 9.80665)
        assert np.array_equal(samples["gx"], np.deg2rad(f32[:, 4]))
        assert np.array_equal(samples["temperature_c"], f32[:, 7])
        special = rec.read_special()
        assert special["kind"].tolist() == [SpecialKind.EXTERNAL_INPUT_RISING_EDGE,
                                            SpecialKind.TIMESTAMP_RESET]
        meta = rec.metadata
    assert meta["source"]["camera"] == "DAVIS346_00000499"
    assert meta["source"]["streams"]["events"]["type"] == "events"
    assert meta["import"]["decoder"].startswith("dv-processing")


def test_round_trip_through_ros2_and_e2vid_is_exact(tmp_path: Path) -> None:
    events, frames, imu = _inputs()
    src = tmp_path / "dv.aedat4"
    write_aedat4(src, events, frames=frames, imu=imu, triggers=[(T0_US + 700, 2)])
    first = tmp_path / "first.mcap"
    import_aedat4(src, first)
    export_ros2(first, tmp_path / "bag")
    import_bag(tmp_path / "bag", tmp_path / "second.mcap")
    assert_same_recording(first, tmp_path / "second.mcap")
    export_e2vid(first, tmp_path / "ev.zip")
    import_text(tmp_path / "ev.zip", tmp_path / "third.mcap")
    assert_same_recording(first, tmp_path / "third.mcap", frames=False, imu=False,
                          extras=False)


def test_sensor_size_and_streams_can_be_chosen(tmp_path: Path) -> None:
    events = random_events(500, seed=4, t0_us=T0_US, sensor_size=(240, 180))
    src = tmp_path / "small.aedat4"
    write_aedat4(src, events, size=(240, 180))
    report = import_aedat4(src, tmp_path / "a.mcap")
    assert report.sensor_size == (240, 180) and report.frames == 0
    big = import_aedat4(src, tmp_path / "b.mcap", sensor_size=(346, 260))
    assert big.sensor_size == (346, 260) and big.events == 500
    with pytest.raises(ImporterError, match=r"no events stream 'dvs'.*events"):
        import_aedat4(src, tmp_path / "c.mcap", events_stream="dvs")


def test_bad_files_get_one_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.aedat4"
    bad.write_bytes(b"not an aedat file" * 10)
    with pytest.raises(ImporterError, match=r"not a readable AEDAT 4.0 file \(dv-processing"):
        import_aedat4(bad, tmp_path / "a.mcap")
    assert not (tmp_path / "a.mcap").exists()
    with pytest.raises(ImporterError, match="does not exist"):
        import_aedat4(tmp_path / "none.aedat4", tmp_path / "b.mcap")


def test_times_that_go_back_are_rejected_or_sorted(tmp_path: Path) -> None:
    events = random_events(400, seed=6, t0_us=T0_US, span_us=40_000)
    # Two packets whose times overlap: the second starts 5 ms before the first ends.
    first, second = events[events["t"] < T0_US + 25_000], events[events["t"] >= T0_US + 20_000]
    src = tmp_path / "u.aedat4"
    write_aedat4(src, [first, second])
    with pytest.raises(ImporterError, match="go back in time"):
        import_aedat4(src, tmp_path / "a.mcap")
    report = import_aedat4(src, tmp_path / "b.mcap", unsorted="sort")
    overlap = int(np.count_nonzero(second["t"] < first["t"][-1]))
    assert overlap > 0 and report.reordered_events == overlap
    assert report.events == first.size + second.size
    with RecordingReader(tmp_path / "b.mcap") as rec:
        got = rec.read_events()
    assert np.all(np.diff(got["t"]) >= 0)
    assert np.array_equal(got["t"], np.sort(np.concatenate((first["t"], second["t"]))))


def test_camera_frames_of_undefined_source_are_imported_without_a_note(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A genuine DAVIS346 recording made with DV marks its own APS frames UNDEFINED.
    events, frames, imu = _inputs()
    src = tmp_path / "davis.aedat4"
    write_aedat4(src, events, frames=frames, imu=imu, frame_sources=["UNDEFINED", "SENSOR"])
    report = import_aedat4(src, tmp_path / "davis.mcap")
    assert report.frames == 2
    assert not [n for n in report.notes if "frame" in n]
    assert capsys.readouterr().err == ""
    with RecordingReader(tmp_path / "davis.mcap") as rec:
        assert len(list(rec.iter_frames())) == 2
        assert rec.metadata["import"]["frame_sources"] == {"UNDEFINED": 1, "SENSOR": 1}


def test_frames_that_dv_made_are_skipped_and_named(tmp_path: Path) -> None:
    events, frames, _ = _inputs()
    more = [*frames, (frames[1][0] + 20_000, 3000, frames[0][2]),
            (frames[1][0] + 40_000, 3000, frames[1][2])]
    src = tmp_path / "mixed.aedat4"
    write_aedat4(src, events, frames=more,
                 frame_sources=["SENSOR", "ACCUMULATION", "SENSOR", "ACCUMULATION"])
    report = import_aedat4(src, tmp_path / "mixed.mcap")
    assert report.frames == 2
    (note,) = [n for n in report.notes if "frame" in n]
    assert note.startswith("2 frames not imported") and "2 ACCUMULATION" in note
    with RecordingReader(tmp_path / "mixed.mcap") as rec:
        got = list(rec.iter_frames())
        assert [f.t_us for f in got] == [more[0][0], more[2][0]]
        assert rec.metadata["import"]["skipped_frames"] == {"ACCUMULATION": 2}


def test_an_all_zero_accelerometer_is_imported_with_a_warning(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    events, _, imu = _inputs()
    imu[:, 1:4] = 0.0  # as in real files recorded with the IMU off: gyro and temperature only
    src = tmp_path / "imu_off.aedat4"
    write_aedat4(src, events, imu=imu)
    report = import_aedat4(src, tmp_path / "imu_off.mcap")
    assert report.imu_samples == 4
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("warning: ")
    assert str(src) in err and "accelerometer" in err
    with RecordingReader(tmp_path / "imu_off.mcap") as rec:
        assert rec.read_imu().size == 4
        assert len(rec.metadata["import"]["warnings"]) == 1
    # One axis that moves is enough: no warning.
    imu[0, 3] = 1.0
    write_aedat4(tmp_path / "imu_on.aedat4", events, imu=imu)
    import_aedat4(tmp_path / "imu_on.aedat4", tmp_path / "imu_on.mcap")
    assert capsys.readouterr().err == ""
