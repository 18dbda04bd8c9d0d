from __future__ import annotations

import json
from pathlib import Path

import h5py
from click.testing import CliRunner

from evpr_dataset.cli import cli
from evpr_dataset.recording import RecordingReader
from tests.exporters.test_exporters import _recording


def test_export_commands_write_each_format(tmp_path: Path) -> None:
    src = tmp_path / "r.mcap"
    _recording(src, n=800)
    runner = CliRunner()
    e2vid = runner.invoke(cli, ["export", "e2vid", str(src), str(tmp_path / "ev.zip")])
    assert e2vid.exit_code == 0, e2vid.output
    assert "800 events" in e2vid.output and "time unit: s" in e2vid.output
    assert "note: not in this format (export ros2 keeps them): " in e2vid.output
    assert "/dvs/image_raw (4)" in e2vid.output
    h5 = runner.invoke(cli, ["export", "h5", str(src), str(tmp_path / "r.h5"), "--json",
                             "--image-depth", "native"])
    assert h5.exit_code == 0, h5.output
    data = json.loads(h5.output)
    assert data["events"] == 800 and data["frames"] == 4 and data["time_unit"] == "s"
    with h5py.File(tmp_path / "r.h5") as f:
        assert f["images/image000000000"].dtype.itemsize == 2
    frames = runner.invoke(cli, ["export", "frames", str(src), str(tmp_path / "fr"),
                                 "--eight-bit", "--time-origin", "first"])
    assert frames.exit_code == 0, frames.output and "4 frames" in frames.output
    assert len(list((tmp_path / "fr").glob("frame_*.png"))) == 4
    ros2 = runner.invoke(cli, ["export", "ros2", str(src), str(tmp_path / "bag")])
    assert ros2.exit_code == 0, ros2.output and "time unit: ns" in ros2.output
    with RecordingReader(tmp_path / "bag" / "bag_0.mcap") as rec:
        assert rec.count_events() == 800


def test_export_errors_are_one_line(tmp_path: Path) -> None:
    src = tmp_path / "r.mcap"
    _recording(src, n=100, frames=False)
    runner = CliRunner()
    result = runner.invoke(cli, ["export", "frames", str(src), str(tmp_path / "fr")])
    assert result.exit_code == 1 and result.output.strip().count("\n") == 0
    assert "holds no APS frames" in result.output and "Traceback" not in result.output
    (tmp_path / "x.txt").write_text("keep")
    again = runner.invoke(cli, ["export", "e2vid", str(src), str(tmp_path / "x.txt")])
    assert again.exit_code == 1 and "already exists" in again.output
    assert (tmp_path / "x.txt").read_text() == "keep"
    missing = runner.invoke(cli, ["export", "h5", str(tmp_path / "none.mcap"), "o.h5"])
    assert missing.exit_code == 2


def test_an_unfinished_input_is_exported_with_a_warning(tmp_path: Path) -> None:
    src = tmp_path / "r.mcap"
    _recording(src, n=800)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:-100])  # the summary is cut off, every chunk is there
    warning = (f"warning: {cut} is unfinished (no summary: its writer did not finish), so it "
               f"was read up to its last complete chunk; `evpr-dataset recover {cut} "
               f"{tmp_path / 'cut.recovered.mcap'}` finishes it")
    runner = CliRunner()
    # (ros2 refuses an unfinished input: it copies the file into the bag unchanged.)
    for fmt, target in (("frames", "fr"), ("e2vid", "ev.txt"), ("h5", "r.h5")):
        result = runner.invoke(cli, ["export", fmt, str(cut), str(tmp_path / target)])
        assert result.exit_code == 0, result.output
        assert result.stderr.splitlines() == [warning], fmt
        finished = runner.invoke(cli, ["export", fmt, str(src), str(tmp_path / f"ok-{target}")])
        assert finished.exit_code == 0 and finished.stderr == "", finished.output
    assert len(list((tmp_path / "fr").glob("frame_*.png"))) == 4
