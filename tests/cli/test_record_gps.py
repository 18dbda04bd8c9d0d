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
