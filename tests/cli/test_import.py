from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cli import cli
from evpr_dataset.exporters import format_event_lines
from evpr_dataset.recording import RecordingReader
from tests.conftest import random_events
from tests.importers.helpers import T0_US, write_aedat4, write_bag, write_ddd17
from tests.importers.test_ddd17 import Drive


def _one_error_line(result: object) -> str:
    out = result.output  # type: ignore[attr-defined]
    assert result.exit_code == 1, out  # type: ignore[attr-defined]
    assert "Traceback" not in out and out.strip().count("\n") == 0
    assert out.startswith("error: ")
    return str(out)


def test_import_bag_text_and_json(tmp_path: Path) -> None:
    bag = tmp_path / "in.bag"
    write_bag(bag, n_events=1200, n_gps=4, gps_topic="/fix")
    out = tmp_path / "o.mcap"
    result = CliRunner().invoke(cli, ["import", "bag", str(bag), str(out)])
    assert result.exit_code == 0, result.output
    assert "1,200 events" in result.output and "5 frames" in result.output
    assert "4 GPS fixes" in result.output and "2 calibrations" in result.output
    assert "not imported: /dvs/exposure (5)" in result.output
    again = CliRunner().invoke(cli, ["import", "bag", str(bag), str(out), "--json",
                                     "--overwrite", "--imu-axes", "rpg", "--no-images",
                                     "--no-gps"])
    assert again.exit_code == 0, again.output
    data = json.loads(again.output)
    assert data["events"] == 1200 and data["frames"] == 0 and data["imu_samples"] == 30
    assert data["sensor_size"] == [346, 260] and data["gps_fixes"] == 0
    assert data["skipped"]["/fix"] == 4
    with RecordingReader(out) as rec:
        assert rec.metadata["import"]["options"]["imu_axes"] == "rpg"


def test_import_bag_errors_are_one_line(tmp_path: Path) -> None:
    bag = tmp_path / "in.bag"
    write_bag(bag, n_events=600, frames=(), n_imu=0, camera_info=False)
    out = tmp_path / "o.mcap"
    line = _one_error_line(CliRunner().invoke(
        cli, ["import", "bag", str(bag), str(out), "--events-topic", "/nope"]))
    assert "no topic '/nope'" in line and "--events-topic" in line
    cut = tmp_path / "cut.bag"
    cut.write_bytes(bag.read_bytes()[:5000])
    assert "rosbag reindex" in _one_error_line(
        CliRunner().invoke(cli, ["import", "bag", str(cut), str(out)]))
    bad = CliRunner().invoke(cli, ["import", "bag", str(bag), str(out), "--sensor-size", "12"])
    assert bad.exit_code == 2 and "WIDTHxHEIGHT" in bad.output
    assert not out.exists()


def test_import_bag_sort_option(tmp_path: Path) -> None:
    from tests.importers.test_rosbag import _unsorted_bag

    bag = tmp_path / "u.bag"
    _unsorted_bag(bag)
    out = tmp_path / "o.mcap"
    assert "go back in time" in _one_error_line(
        CliRunner().invoke(cli, ["import", "bag", str(bag), str(out)]))
    result = CliRunner().invoke(cli, ["import", "bag", str(bag), str(out), "--unsorted", "sort",
                                      "--sort-window-ms", "5"])
    assert result.exit_code == 0, result.output
    assert "note: 1 events were out of time order (up to 2490 µs back)" in result.output


def test_import_ddd17(tmp_path: Path) -> None:
    drive = Drive()
    src = tmp_path / "d.hdf5"
    write_ddd17(src, drive.rows, signals=drive.signals)
    out = tmp_path / "d.mcap"
    result = CliRunner().invoke(cli, ["import", "ddd17", str(src), str(out), "--json",
                                      "--signals-csv", str(tmp_path / "sig.csv")])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["events"] == drive.all_events.size and data["frames"] == 1
    assert data["signal_samples"] == 6 and data["gps_fixes"] == 1
    assert (tmp_path / "sig.csv").read_text().startswith("t_us,signal,value")
    with RecordingReader(out) as rec:
        assert "vehicle_speed" in rec.signal_names()
    default = CliRunner().invoke(cli, ["import", "ddd17", str(src), str(tmp_path / "v.mcap")])
    assert default.exit_code == 0, default.output
    assert "1 GPS fixes, 6 vehicle-signal samples" in default.output
    assert not (tmp_path / "v.vehicle.csv").exists()
    # 10 µs between latitude and longitude: a 0.005 ms limit pairs nothing.
    tight = CliRunner().invoke(cli, ["import", "ddd17", str(src), str(tmp_path / "t.mcap"),
                                     "--gps-pair-ms", "0.005", "--json"])
    assert tight.exit_code == 0 and json.loads(tight.output)["gps_fixes"] == 0
    plain = CliRunner().invoke(cli, ["import", "ddd17", str(src), str(tmp_path / "e.mcap"),
                                     "--no-signals", "--no-gps", "--rotate-180"])
    assert plain.exit_code == 0 and "not imported: signal vehicle_speed (2)" in plain.output
    assert "GPS fixes" not in plain.output
    write_ddd17(src, drive.rows, extra={"junk/x": np.zeros(2)})
    assert "--skip-group junk" in _one_error_line(
        CliRunner().invoke(cli, ["import", "ddd17", str(src), str(tmp_path / "f.mcap")]))
    ok = CliRunner().invoke(cli, ["import", "ddd17", str(src), str(tmp_path / "f.mcap"),
                                  "--skip-group", "junk"])
    assert ok.exit_code == 0, ok.output
    unknown = _one_error_line(CliRunner().invoke(
        cli, ["import", "ddd17", str(src), str(tmp_path / "g.mcap"), "--skip-group", "junk",
              "--skip-group", "nope"]))
    assert "--skip-group nope: it has no top-level group 'nope'" in unknown
    assert "its groups are ['dvs', 'junk']" in unknown
    assert not (tmp_path / "g.mcap").exists()


def test_import_aedat4(tmp_path: Path) -> None:
    pytest.importorskip("dv_processing")
    src = tmp_path / "a.aedat4"
    write_aedat4(src, random_events(300, seed=1, t0_us=T0_US))
    result = CliRunner().invoke(cli, ["import", "aedat4", str(src), str(tmp_path / "a.mcap")])
    assert result.exit_code == 0, result.output and "300 events" in result.output
    bad = tmp_path / "b.aedat4"
    bad.write_bytes(b"nope")
    assert "not a readable AEDAT 4.0 file" in _one_error_line(
        CliRunner().invoke(cli, ["import", "aedat4", str(bad), str(tmp_path / "b.mcap")]))


def test_import_text(tmp_path: Path) -> None:
    ev = random_events(500, seed=2, t0_us=0, sensor_size=(240, 180))
    src = tmp_path / "rel.txt"
    src.write_bytes(format_event_lines(ev))
    out = tmp_path / "t.mcap"
    line = _one_error_line(CliRunner().invoke(
        cli, ["import", "text", str(src), str(out), "--sensor-size", "240x180"]))
    assert "--t0-us" in line
    result = CliRunner().invoke(cli, ["import", "text", str(src), str(out), "--sensor-size",
                                      "240x180", "--t0-us", str(T0_US)])
    assert result.exit_code == 0, result.output
    with RecordingReader(out) as rec:
        assert np.array_equal(rec.read_events()["t"], ev["t"] + T0_US)
    bad = tmp_path / "bad.txt"
    bad.write_text("346 260\n1700000000.0 1 2 0 9\n")
    assert "fields" in _one_error_line(
        CliRunner().invoke(cli, ["import", "text", str(bad), str(tmp_path / "b.mcap")]))


def test_help_lists_the_import_commands() -> None:
    result = CliRunner().invoke(cli, ["import", "--help"])
    assert result.exit_code == 0
    for name in ("bag", "ddd17", "aedat4", "text"):
        assert name in result.output


RANDOM_BYTES = np.random.default_rng(7).bytes(4096)


@pytest.mark.parametrize(("kind", "name", "content", "needle"), [
    ("bag", "x.bag", RANDOM_BYTES, "x.bag is not a ROS 1 bag (no '#ROSBAG V2.0' header)"),
    ("bag", "x.bag", b"", "x.bag is not a ROS 1 bag (it is empty)"),
    ("ddd17", "x.hdf5", RANDOM_BYTES, "x.hdf5 is not a readable HDF5 file"),
    ("ddd17", "x.hdf5", b"", "x.hdf5 is not a readable HDF5 file"),
    ("aedat4", "x.aedat4", RANDOM_BYTES, "x.aedat4 is not a readable AEDAT 4.0 file"),
    ("aedat4", "x.aedat4", b"", "x.aedat4 is not a readable AEDAT 4.0 file (it is empty)"),
    ("text", "x.txt", RANDOM_BYTES, "x.txt is not a text file (it holds non-text bytes)"),
    ("text", "x.txt", b"", "x.txt holds no events"),
    ("text", "x.txt", b"346 260\n# nothing else\n", "x.txt holds no events"),
    ("text", "x.txt", b"word " * 100 + b"\n", "x.txt, line 1: 'word word"),
    ("text", "x.zip", RANDOM_BYTES, "x.zip is not a zip archive (no zip directory)"),
    ("text", "x.zip", b"", "x.zip is not a zip archive (it is empty)"),
])
def test_junk_inputs_get_one_short_line(tmp_path: Path, kind: str, name: str, content: bytes,
                                        needle: str) -> None:
    if kind == "aedat4":
        pytest.importorskip("dv_processing")
    src = tmp_path / name
    src.write_bytes(content)
    out = tmp_path / "o.mcap"
    result = CliRunner().invoke(cli, ["import", kind, str(src), str(out)])
    line = _one_error_line(result).strip()
    assert str(src) in line and needle in line, line
    # The file's bytes are never echoed: short, printable, no escapes.
    assert len(line) < 200 + len(str(src)) and line.isprintable() and "\\x" not in line, line
    assert not out.exists()


def test_a_t0_beyond_any_date_is_a_usage_error(tmp_path: Path) -> None:
    src = tmp_path / "rel.txt"
    src.write_text("346 260\n0.5 1 2 1\n")
    result = CliRunner().invoke(cli, ["import", "text", str(src), str(tmp_path / "o.mcap"),
                                      "--t0-us", "99999999999999999999"])
    assert result.exit_code == 2, result.output  # was an OverflowError traceback
    assert "Invalid value for '--t0-us'" in result.output and "beyond any date" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "o.mcap").exists()
