from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from evpr_dataset import __version__
from evpr_dataset.cli import cli
from tests.recording.helpers import write_sample


def test_version_and_help() -> None:
    runner = CliRunner()
    assert __version__ in runner.invoke(cli, ["--version"]).output
    result = runner.invoke(cli, ["--help"])
    assert result.exit_code == 0 and "info" in result.output and "recover" in result.output


def test_info_text_and_json(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    written = write_sample(path)
    runner = CliRunner()
    text = runner.invoke(cli, ["info", str(path)])
    assert text.exit_code == 0, text.output
    assert "20,000" in text.output and "/dvs/events" in text.output and "346 x 260" in text.output
    result = runner.invoke(cli, ["info", str(path), "--json"])
    assert result.exit_code == 0
    data = json.loads(result.output)
    assert data["events"] == written.events.size
    assert data["frames"] == 3 and data["imu_samples"] == 50
    assert data["sensor_size"] == [346, 260] and data["duration_s"] > 0
    assert data["channels"]["/dvs/imu"]["messages"] == 50
    assert data["metadata"]["device"]["serial"] == "00000391"


def test_info_on_bad_input_is_one_line_and_exit_1(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a recording")
    result = CliRunner().invoke(cli, ["info", str(bad)])
    assert result.exit_code == 1
    assert result.output.strip().count("\n") == 0 and "not an MCAP file" in result.output
    assert "Traceback" not in result.output
    missing = CliRunner().invoke(cli, ["info", str(tmp_path / "nope.mcap")])
    assert missing.exit_code == 2


def test_recover_command(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    write_sample(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])
    out = tmp_path / "fixed.mcap"
    result = CliRunner().invoke(cli, ["recover", str(cut), str(out)])
    assert result.exit_code == 0, result.output
    assert "was unfinished" in result.output and out.exists()
    again = CliRunner().invoke(cli, ["recover", str(cut), str(out)])
    assert again.exit_code == 1 and "already exists" in again.output


@pytest.mark.parametrize("size", [8, 1000, "first chunk"])
def test_every_command_calls_a_cut_recording_truncated(tmp_path: Path, size: object) -> None:
    """Commands share the reader: each says the file is truncated and what recover can do."""
    from evpr_dataset.recording.mcap_io import load_index

    full = tmp_path / "r.mcap"
    write_sample(full, chunk_bytes=64 * 1024)
    if size == "first chunk":  # cut inside it: the definitions are there, no message is
        with open(full, "rb") as fh:
            first = load_index(fh, str(full)).chunks[0]
        size = first.offset + first.length // 2
    assert isinstance(size, int)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:size])
    out = tmp_path / "out"
    src, dst = str(cut), str(out)
    for command in (["info", src], ["info", src, "--json"], ["recover", src, dst],
                    ["clean", src, dst], ["export", "e2vid", src, dst],
                    ["export", "h5", src, dst], ["export", "frames", src, dst],
                    ["export", "ros2", src, dst]):
        result = CliRunner().invoke(cli, command)
        assert result.exit_code == 1, (command, result.output)
        assert result.stdout == "", command
        assert result.stderr.count("\n") == 1, (command, result.stderr)
        assert result.stderr.startswith(
            f"error: {cut} is truncated: it ends after {size:,} bytes"), result.stderr
        assert "none of our channels" not in result.stderr
        assert "`evpr-dataset recover` keeps only complete chunks" in result.stderr
        assert not out.exists(), command
