"""``record --gps`` and ``record --rig`` from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.gps import GPS_METADATA
from evpr_dataset.gps.fake import PtyReceiver, synthetic_epochs
from evpr_dataset.recording import RecordingReader
from evpr_dataset.rig import RIG_METADATA

pytest.importorskip("serial")


@pytest.mark.parametrize("split", [False, True], ids=["one-file", "split-set"])
def test_a_rig_file_records_a_camera_and_its_gps_receiver(tmp_path: Path, split: bool) -> None:
    rx = PtyReceiver(synthetic_epochs(hz=10), interval_s=0.1).start()
    try:
        rig = tmp_path / "rig.yaml"
        rig.write_text(
            "devices: [{url: 'mock://?scene=bars&seed=1&rate=2e4&process=0'}]\n"
            "biases: ddd17\nframes: {exposure_us: 2000, interval_us: 50000}\n"
            f"imu: {{enabled: false}}\ngps: {{url: 'serial://{rx.path}?baud=9600'}}\n"
            "duration_s: 1.0\n" + ("split: {duration: 0.4}\n" if split else ""),
            encoding="utf-8")
        out = tmp_path / ("drive" if split else "drive.mcap")
        # The command line wins over the rig file: 3000 µs exposure, not 2000.
        result = CliRunner().invoke(cli, ["record", str(out), "--rig", str(rig), "--progress",
                                          "--exposure-us", "3000"])
    finally:
        rx.close()
    assert result.exit_code == 0, result.output
    assert "(duration)" in result.stdout
    assert f"GPS serial://{rx.path}?baud=9600: " in result.stdout
    assert " GPS " in result.stderr  # the status line says how the receiver is
    with RecordingReader(out) as r:
        meta = r.metadata
        assert meta[RIG_METADATA]["text"] == rig.read_text(encoding="utf-8")
        device = json.dumps(meta["evpr.device"])
        assert '"exposure_us": 3000' in device and '"frame_interval_us": 50000' in device
        assert r.summary().channels.get("/dvs/imu") is None
        nmea = r.read_nmea()
        assert len(nmea) >= 2 and meta[GPS_METADATA]["sentences"] == len(nmea)
        assert meta[GPS_METADATA]["fixes"] == len(r.read_gps()) >= 1
        stats = list(r.iter_stats())
        assert sum(s.gps_sentences for s in stats) >= 1
    if split:  # the rig's split settings reach the recorder: a folder of parts
        assert len(list(out.glob("drive_*.mcap"))) >= 2 and (out / "metadata.yaml").is_file()


def test_a_bad_gps_url_is_a_usage_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["record", str(tmp_path / "x.mcap"), "--gps", "com3"])
    assert result.exit_code == 2 and "unknown scheme" in result.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_a_bad_rig_file_is_bad_input_with_one_line_per_problem(tmp_path: Path) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text("devices: [{url: usb://, role: slave}]\nimu: {on: true}\n", encoding="utf-8")
    result = CliRunner().invoke(cli, ["record", str(tmp_path / "x.mcap"), "--rig", str(rig)])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith(f"error: rig file {rig}: ")
    assert "Traceback" not in result.output


def test_two_cameras_record_the_rigs_one_gps_receiver(tmp_path: Path) -> None:
    rx = PtyReceiver(synthetic_epochs(hz=10), interval_s=0.1).start()
    out = tmp_path / "two.mcap"
    try:
        urls = [f"mock://?scene=bars&seed=5&rate=2e5&serial={s}&sync=gpsrig" for s in "AB"]
        result = CliRunner().invoke(cli, [
            "record", str(out), "--device", urls[0], "--device", urls[1],
            "--gps", f"serial://{rx.path}?baud=9600", "--duration", "1.0", "--min-free", "0",
            "--json"])
    finally:
        rx.close()
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["gps"]["url"] == f"serial://{rx.path}?baud=9600"
    assert "camera B is locked to master A (offset 0 µs)" in result.stderr
    with RecordingReader(out) as first, RecordingReader(out, camera="dvs1") as second:
        # Both cameras are there, even one that a loaded machine left without events.
        assert first.cameras == ["dvs0", "dvs1"] and first.camera == "dvs0"
        assert first.summary().frames > 0 and second.summary().frames > 0
        meta = first.metadata
        channels = first.summary().channels
        assert {"/dvs0/image_raw", "/dvs1/image_raw", "/gps/nmea", "/gps/fix"} <= set(channels)
        assert "/dvs0/gps/nmea" not in channels and "evpr.dvs0.gps" not in meta
        nmea = first.read_nmea()
        assert len(nmea) >= 2 and meta[GPS_METADATA]["sentences"] == len(nmea)
        assert meta[GPS_METADATA]["fixes"] == len(first.read_gps()) >= 1
        assert second.read_nmea() == nmea  # the rig's receiver, whichever camera is read
        assert channels["/gps/nmea"]["messages"] == len(nmea)
        # Its health rides in the master's stats.
        assert sum(s.gps_sentences for s in first.iter_stats()) >= 1
        assert sum(s.gps_sentences for s in second.iter_stats()) == 0
    with open(out, "rb") as f:  # the rosbag2 record counts the GPS topics too
        assert b"/gps/nmea" in f.read()
