from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evpr_dataset.exporters import export_e2vid, export_ros2
from evpr_dataset.importers import (
    ImporterError,
    import_bag,
    import_ddd17,
    import_text,
)
from evpr_dataset.importers.ddd17_signals import pair_gps, signal_channel_name
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import SpecialKind
from tests.importers.helpers import (
    assert_same_recording,
    frame_packet,
    imu_packet,
    polarity_packet,
    special_packet,
    write_ddd17,
)
from tests.recording.helpers import assert_in_log_time_order

HOST0 = 1_487_000_000_000_000  # host Unix µs of the first packet (a 2017 drive)


class Drive:
    """A small DDD-17 drive: device-time packets, and the Unix times they should get."""

    def __init__(self, *, overflow_start: bool = False, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        base = (1 << 31) - 3000 if overflow_start else 1000  # optionally cross a 2^31 wrap
        self.rows: list[tuple[int, tuple[bytes, bytes]]] = []
        self.events: list[np.ndarray[Any, Any]] = []
        t = base
        # The first packet anchors device time to the host clock: its last event arrived
        # at the host time of its row.
        self.offset: int | None = None
        for k in range(4):
            n = 500
            dev = t + np.sort(rng.integers(0, 2000, n))
            dev = np.maximum.accumulate(dev)
            x = rng.integers(0, 346, n)
            y = rng.integers(0, 260, n)
            p = rng.integers(0, 2, n)
            valid = np.ones(n, bool)
            valid[::50] = False  # the camera marked these invalid
            # a packet never crosses an overflow boundary
            for part in (dev < (1 << 31), dev >= (1 << 31)):
                if not part.any():
                    continue
                host = HOST0 + int(dev[part][-1]) - base + 7
                if self.offset is None:
                    self.offset = host - int(dev[part][-1])
                self.rows.append((host, polarity_packet(dev[part], x[part], y[part], p[part],
                                                        valid[part])))
                keep = part & valid
                ev = np.zeros(int(keep.sum()), dtype=[("t", "<i8"), ("x", "<u2"),
                                                       ("y", "<u2"), ("p", "u1")])
                ev["t"] = dev[keep] + self.offset
                ev["x"], ev["y"], ev["p"] = x[keep], y[keep], p[keep]
                self.events.append(ev)
            if k == 1:
                img = (rng.integers(0, 1024, (260, 346)) << 6).astype(np.uint16)
                self.frame = (int(dev[-1]) + 10, int(dev[-1]) + 4010, img)
                self.rows.append((HOST0 + 10, frame_packet(*self.frame)))
            if k == 2:
                self.imu_dev = dev[-1] + np.arange(5) * 1000
                self.imu_values = rng.normal(size=(5, 7)).astype(np.float32)
                self.rows.append((HOST0 + 20, imu_packet(self.imu_dev, self.imu_values)))
            t = int(dev[-1]) + 1
        self.signals = {
            "vehicle_speed": np.array([[HOST0 + 100, 42.5], [HOST0 + 200_000, 43.0]]),
            "brake_pedal_status": np.array([[HOST0 + 120, 0.0], [HOST0 + 180_000, 1.0]]),
            "latitude": np.array([[HOST0 + 150, 47.3769]]),
            "longitude": np.array([[HOST0 + 160, 8.5417]]),
        }

    @property
    def all_events(self) -> np.ndarray[Any, Any]:
        return np.concatenate(self.events)


def test_import_decodes_events_frames_imu_and_anchors_time(tmp_path: Path) -> None:
    drive = Drive()
    src = tmp_path / "rec1487000000.hdf5"
    write_ddd17(src, drive.rows, signals=drive.signals)
    out = tmp_path / "drive.mcap"
    report = import_ddd17(src, out)
    want = drive.all_events
    assert report.events == want.size == 4 * 490
    assert report.frames == 1 and report.imu_samples == 5
    assert report.start_us == int(want["t"][0]) and report.sensor_size == (346, 260)
    assert any("marked invalid" in n for n in report.notes)
    assert drive.offset is not None
    with RecordingReader(out) as rec:
        assert rec.read_events().tobytes() == want.tobytes()
        (frame,) = list(rec.iter_frames())
        start, end, img = drive.frame
        assert frame.encoding == "mono16" and np.array_equal(frame.image, img)
        assert (frame.t_us, frame.exposure_start_us, frame.exposure_end_us) == (
            start + drive.offset, start + drive.offset, end + drive.offset)
        imu = rec.read_imu()
        assert np.array_equal(imu["t"], drive.imu_dev + drive.offset)
        v = drive.imu_values.astype(np.float64)
        assert np.array_equal(imu["ax"], v[:, 0] * 9.80665)
        assert np.array_equal(imu["gz"], np.deg2rad(v[:, 5]))
        assert np.array_equal(imu["temperature_c"], v[:, 6])
        meta = rec.metadata
    assert meta["source"]["format"] == "ddd17-hdf5"
    assert meta["source"]["signals"] == {"brake_pedal_status": 2, "latitude": 1,
                                         "longitude": 1, "vehicle_speed": 2}
    assert meta["import"]["anchors"][0]["offset_us"] == drive.offset
    assert meta["import"]["invalid_events"] == 40 and meta["import"]["empty_rows"] == 5
    assert meta["vehicle_signals"]["signals"]["vehicle_speed"]["unit"] == "km/h"


def test_vehicle_signals_get_a_channel_each_and_gps_becomes_fixes(tmp_path: Path) -> None:
    drive = Drive()
    signals = {
        **drive.signals,
        # a state the recorder had no code for was stored as NaN
        "ignition_status": np.array([[HOST0 + 50, 2.0], [HOST0 + 90, np.nan]]),
        "Wiper-Speed": np.array([[HOST0 + 70, 3.0]]),
    }
    src = tmp_path / "d.hdf5"
    write_ddd17(src, drive.rows, signals=signals)
    out = tmp_path / "drive.mcap"
    report = import_ddd17(src, out)
    assert report.signal_samples == 2 + 2 + 1 + 1 + 2 + 1 and report.gps_fixes == 1
    assert report.skipped == {}
    assert any("ignition_status: 1 values are NaN" in n for n in report.notes)
    assert not (tmp_path / "drive.vehicle.csv").exists()  # the CSV is opt-in now
    with RecordingReader(out) as rec:
        assert rec.signal_names() == ["brake_pedal_status", "ignition_status", "latitude",
                                      "longitude", "vehicle_speed", "wiper_speed"]
        speed = rec.read_signal("vehicle_speed")
        assert speed.unit == "km/h"
        assert speed.t_us.tolist() == [HOST0 + 100, HOST0 + 200_000]
        assert speed.values.tolist() == [42.5, 43.0]
        brake = rec.read_signal("brake_pedal_status")
        assert brake.unit == "bool" and brake.values.tolist() == [0.0, 1.0]
        ignition = rec.read_signal("ignition_status")
        assert ignition.unit == "state code" and ignition.values[0] == 2.0
        assert math.isnan(ignition.values[1])
        assert rec.read_signal("latitude").unit == "deg"
        assert rec.read_signal("wiper_speed").unit == "unknown"
        (fix,) = rec.read_gps()
        meta = rec.metadata
    # Latitude at +150 µs and longitude at +160 µs: one fix, stamped when complete.
    assert int(fix["t"]) == HOST0 + 160
    assert (fix["latitude_deg"], fix["longitude_deg"]) == (47.3769, 8.5417)
    assert math.isnan(fix["altitude_m"]) and (fix["status"], fix["service"]) == (0, 1)
    record = meta["vehicle_signals"]
    assert record["signals"]["Wiper-Speed"]["channel"] == "/vehicle/wiper_speed"
    assert record["signals"]["ignition_status"]["codes"]["run"] == 2
    assert record["gps"]["fixes"] == 1 and record["gps"]["max_gap_us"] == 250_000
    assert meta["import"]["gps_fixes"] == 1


def test_signals_and_fixes_are_merged_with_the_camera_data_by_time(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    rows: list[tuple[int, tuple[bytes, bytes]]] = []
    n_events = 0
    for k in range(200):  # 2 s: a polarity packet every 10 ms, IMU samples every 100 ms
        dev = 1000 + k * 10_000 + np.sort(rng.integers(0, 10_000, 50))
        xy = rng.integers(0, 260, (3, 50))
        rows.append((HOST0 + int(dev[-1]), polarity_packet(dev, xy[0], xy[1], xy[2] % 2)))
        n_events += 50
        if k % 10 == 5:
            imu_dev = dev[-1] + np.arange(5) * 1000
            rows.append((HOST0 + int(imu_dev[-1]), imu_packet(
                imu_dev, rng.normal(size=(5, 7)).astype(np.float32))))
    speed_t = HOST0 + np.arange(0, 2_000_000, 50_000)
    signals = {
        "vehicle_speed": np.column_stack([speed_t, np.arange(speed_t.size, dtype=float)]),
        "steering_wheel_angle": np.column_stack([speed_t + 7_000, -np.ones(speed_t.size)]),
        "latitude": np.array([[HOST0 + s * 1_000_000, 47.0 + s] for s in range(2)]),
        "longitude": np.array([[HOST0 + s * 1_000_000 + 3_000, 8.0 + s] for s in range(2)]),
    }
    src = tmp_path / "long.hdf5"
    write_ddd17(src, rows, signals=signals)
    out = tmp_path / "long.mcap"
    report = import_ddd17(src, out)
    assert report.events == n_events and report.imu_samples == 100
    assert report.signal_samples == 2 * 40 + 2 * 2 and report.gps_fixes == 2
    assert_in_log_time_order(out)
    with RecordingReader(out) as rec:
        assert rec.read_signal("vehicle_speed").t_us.tolist() == speed_t.tolist()
        assert rec.read_signal("steering_wheel_angle").values.tolist() == [-1.0] * 40
        assert rec.read_gps()["latitude_deg"].tolist() == [47.0, 48.0]
        assert rec.read_events().size == n_events
        meta = rec.metadata["vehicle_signals"]["signals"]["vehicle_speed"]
    assert (meta["rows"], meta["first_us"], meta["last_us"]) == (
        40, int(speed_t[0]), int(speed_t[-1]))


def test_signal_names_are_made_channel_names() -> None:
    assert signal_channel_name("vehicle_speed") == "vehicle_speed"
    assert signal_channel_name("Wiper-Speed") == "wiper_speed"
    assert signal_channel_name("2nd sensor") == "s_2nd_sensor"
    assert signal_channel_name("") is None


def test_latitude_and_longitude_pair_when_mutually_nearest_and_close() -> None:
    s = 1_000_000
    lat_t = np.array([0, s, 2 * s, 3 * s, 4 * s])
    lat = np.array([47.0, 47.1, 47.2, 47.3, np.nan])
    lon_t = np.array([5_000, s + 3_000, 3 * s + 400_000, 4 * s + 1_000])
    lon = np.array([8.0, 8.1, 8.3, 8.4])
    fixes, lone_lat, lone_lon = pair_gps(lat_t, lat, lon_t, lon, max_gap_us=250_000)
    # 2 s has no longitude of its own (the one at 1 s is nearer its own latitude), and
    # the longitude for 3 s comes 400 ms late: neither makes a fix.
    assert fixes["t"].tolist() == [5_000, s + 3_000, 4 * s + 1_000]
    assert fixes["latitude_deg"][:2].tolist() == [47.0, 47.1]
    assert fixes["longitude_deg"].tolist() == [8.0, 8.1, 8.4]
    assert fixes["status"].tolist() == [0, 0, -1]  # NaN latitude: no fix
    assert (lone_lat, lone_lon) == (2, 1)
    wide, _, _ = pair_gps(lat_t, lat, lon_t, lon, max_gap_us=500_000)
    assert wide.size == 4
    empty, a, b = pair_gps(lat_t, lat, [], [])
    assert empty.size == 0 and (a, b) == (5, 0)
    with pytest.raises(ImporterError, match="must not be negative"):
        pair_gps(lat_t, lat, lon_t, lon, max_gap_us=-1)


def test_csv_is_opt_in_and_signals_can_be_left_out(tmp_path: Path) -> None:
    drive = Drive()
    src = tmp_path / "d.hdf5"
    write_ddd17(src, drive.rows, signals=drive.signals)
    report = import_ddd17(src, tmp_path / "drive.mcap", signals_csv=True)
    csv_path = tmp_path / "drive.vehicle.csv"
    with open(csv_path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_us", "signal", "value"]
    by_signal: dict[str, list[tuple[int, float]]] = {}
    for t, name, value in rows[1:]:
        by_signal.setdefault(name, []).append((int(t), float(value)))
    assert by_signal["vehicle_speed"] == [(HOST0 + 100, 42.5), (HOST0 + 200_000, 43.0)]
    assert by_signal["latitude"] == [(HOST0 + 150, 47.3769)]
    assert any("vehicle.csv" in n for n in report.notes) and report.skipped == {}
    without = import_ddd17(src, tmp_path / "bare.mcap", signals=False, gps=False)
    assert without.skipped == {"signal brake_pedal_status": 2, "signal latitude": 1,
                               "signal longitude": 1, "signal vehicle_speed": 2}
    assert without.gps_fixes == 0 and without.signal_samples == 0
    with RecordingReader(tmp_path / "bare.mcap") as rec:
        assert rec.signal_names() == [] and rec.read_gps().size == 0
    gps_only = import_ddd17(src, tmp_path / "gps.mcap", signals=False)
    assert gps_only.gps_fixes == 1
    assert not (tmp_path / "bare.vehicle.csv").exists()
    with pytest.raises(ImporterError, match=r"vehicle.csv already exists"):
        import_ddd17(src, tmp_path / "drive.mcap", overwrite=False, signals_csv=csv_path)


def test_timestamp_wrap_and_reset_keep_a_continuous_unix_time(tmp_path: Path) -> None:
    drive = Drive(overflow_start=True)
    # A timestamp reset, then device time restarts near 0; the host clock re-anchors it.
    reset_host = HOST0 + 500_000
    assert drive.offset is not None
    last_device = int(drive.all_events["t"][-1]) - drive.offset
    drive.rows.append((reset_host, special_packet(last_device + 5, SpecialKind.TIMESTAMP_RESET)))
    after = np.arange(10, 110, 10)
    drive.rows.append((reset_host + 1000, polarity_packet(after, after % 346, after % 260,
                                                          after % 2)))
    src = tmp_path / "w.hdf5"
    write_ddd17(src, drive.rows)
    report = import_ddd17(src, tmp_path / "w.mcap")
    assert report.special_events == 1 and any("reset" in n for n in report.notes)
    with RecordingReader(tmp_path / "w.mcap") as rec:
        ev = rec.read_events()
        assert rec.read_special()["kind"].tolist() == [SpecialKind.TIMESTAMP_RESET]
        anchors = rec.metadata["import"]["anchors"]
    n_before = drive.all_events.size
    assert ev[:n_before].tobytes() == drive.all_events.tobytes()
    assert np.array_equal(ev["t"][n_before:], after - after[-1] + reset_host + 1000)
    assert len(anchors) == 2


def test_rotate180_turns_events_frames_and_imu(tmp_path: Path) -> None:
    drive = Drive()
    src = tmp_path / "r.hdf5"
    write_ddd17(src, drive.rows)
    import_ddd17(src, tmp_path / "plain.mcap")
    import_ddd17(src, tmp_path / "turned.mcap", rotate180=True)
    with RecordingReader(tmp_path / "plain.mcap") as a, RecordingReader(
            tmp_path / "turned.mcap") as b:
        ea, eb = a.read_events(), b.read_events()
        assert np.array_equal(eb["x"], 345 - ea["x"].astype(int))
        assert np.array_equal(eb["y"], 259 - ea["y"].astype(int))
        (fa,), (fb,) = list(a.iter_frames()), list(b.iter_frames())
        assert np.array_equal(fb.image, fa.image[::-1, ::-1])
        ia, ib = a.read_imu(), b.read_imu()
        assert np.array_equal(ib["ax"], -ia["ax"]) and np.array_equal(ib["az"], ia["az"])


def test_round_trip_through_ros2_and_e2vid_is_exact(tmp_path: Path) -> None:
    drive = Drive()
    src = tmp_path / "d.hdf5"
    write_ddd17(src, drive.rows, signals=drive.signals)
    first = tmp_path / "first.mcap"
    import_ddd17(src, first)
    export_ros2(first, tmp_path / "bag")
    report = import_bag(tmp_path / "bag", tmp_path / "second.mcap")
    assert report.signal_samples == 6 and report.gps_fixes == 1
    assert_same_recording(first, tmp_path / "second.mcap")  # signals and GPS included
    export_e2vid(first, tmp_path / "ev.txt")
    import_text(tmp_path / "ev.txt", tmp_path / "third.mcap")
    assert_same_recording(first, tmp_path / "third.mcap", frames=False, imu=False,
                          extras=False)


def test_unexpected_groups_and_layouts_are_named(tmp_path: Path) -> None:
    drive = Drive()
    odd = tmp_path / "odd.hdf5"
    write_ddd17(odd, drive.rows, extra={"calibration/matrix": np.eye(3)})
    with pytest.raises(ImporterError, match=r"unexpected 'calibration'.*--skip-group calibration"):
        import_ddd17(odd, tmp_path / "a.mcap")
    assert not (tmp_path / "a.mcap").exists()
    assert import_ddd17(odd, tmp_path / "b.mcap", skip_groups=("calibration",)).events > 0
    with pytest.raises(ImporterError, match=r"--skip-group calibrat: it has no top-level "
                       r"group 'calibrat'; its groups are \['calibration', 'dvs'\]"):
        import_ddd17(odd, tmp_path / "g.mcap", skip_groups=("calibrat",))
    with pytest.raises(ImporterError, match="'dvs' holds the camera's data"):
        import_ddd17(odd, tmp_path / "g.mcap", skip_groups=("dvs",))
    assert not (tmp_path / "g.mcap").exists()
    loose = tmp_path / "loose.hdf5"
    write_ddd17(loose, drive.rows, extra={"notes": np.arange(4)})
    with pytest.raises(ImporterError, match=r"unexpected 'notes' \(a dataset of shape \(4,\)\)"):
        import_ddd17(loose, tmp_path / "c.mcap")

    import h5py

    no_dvs = tmp_path / "no_dvs.hdf5"
    with h5py.File(no_dvs, "w") as f:
        f.create_dataset("steering_wheel_angle/data", data=np.zeros((2, 2)))
        f.create_dataset("steering_wheel_angle/timestamp", data=np.zeros(2, np.int64))
    with pytest.raises(ImporterError, match="no 'dvs' group"):
        import_ddd17(no_dvs, tmp_path / "d.mcap")
    flat = tmp_path / "flat.hdf5"
    with h5py.File(flat, "w") as f:
        f.create_dataset("dvs/data", data=np.zeros((3, 3)))
    with pytest.raises(ImporterError, match=r"dvs/data \(N, 3\) of variable-length bytes"):
        import_ddd17(flat, tmp_path / "e.mcap")
    text = tmp_path / "text.hdf5"
    text.write_text("not hdf5")
    with pytest.raises(ImporterError, match="not a readable HDF5 file"):
        import_ddd17(text, tmp_path / "f.mcap")


def test_corrupt_packets_and_a_wrong_sensor_size_are_refused(tmp_path: Path) -> None:
    drive = Drive()
    host, (head, payload) = drive.rows[0]
    cut = tmp_path / "cut.hdf5"
    write_ddd17(cut, [(host, (head, payload[:-8]))])
    with pytest.raises(ImporterError, match="row 0: the packet says it holds 500 events"):
        import_ddd17(cut, tmp_path / "a.mcap")
    bad_head = tmp_path / "head.hdf5"
    write_ddd17(bad_head, [(host, (head[:20], payload))])
    with pytest.raises(ImporterError, match="header has 20 bytes"):
        import_ddd17(bad_head, tmp_path / "b.mcap")
    src = tmp_path / "d.hdf5"
    write_ddd17(src, drive.rows, signals=drive.signals)
    with pytest.raises(ImporterError, match=r"outside the 240x180 sensor.*--sensor-size"):
        import_ddd17(src, tmp_path / "c.mcap", sensor_size=(240, 180))
    # Neither the recording nor the signals file is left behind.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.hdf5", "d.hdf5", "head.hdf5"]


def test_times_that_go_back_are_rejected_or_sorted(tmp_path: Path) -> None:
    drive = Drive()
    # The second and third polarity packets arrive swapped (rows 1 and 3; row 2 is a frame).
    rows = [drive.rows[0], drive.rows[3], drive.rows[2], drive.rows[1], *drive.rows[4:]]
    src = tmp_path / "swap.hdf5"
    write_ddd17(src, rows)
    with pytest.raises(ImporterError, match="go back in time"):
        import_ddd17(src, tmp_path / "a.mcap")
    report = import_ddd17(src, tmp_path / "b.mcap", unsorted="sort", sort_window_us=10_000)
    assert report.reordered_events > 0
    with RecordingReader(tmp_path / "b.mcap") as rec:
        assert rec.read_events().tobytes() == drive.all_events.tobytes()
