from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from evpr_dataset import __version__
from evpr_dataset.cli import cli
from evpr_dataset.progress import current as progress_settings
from evpr_dataset.progress import settings as progress_for
from evpr_dataset.recording import RecordingReader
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


def _mcap_end_us(path: Path) -> int:
    """The last message's log time as the mcap package reports it (Statistics), µs."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    return int(summary.statistics.message_end_time // 1000)


def test_end_us_is_the_last_event_not_the_last_packets_log_time(tmp_path: Path) -> None:
    from evpr_dataset.recording import RecordingWriter
    from tests.conftest import T0_US, random_events

    events = random_events(5000, span_us=100_000)
    # The last 1 ms packet holds two events; it is logged at its first.
    events["t"][-2:] = [T0_US + 100_100, T0_US + 100_900]
    path = tmp_path / "e.mcap"
    with RecordingWriter(path) as rec:
        rec.write_events(events)
    result = CliRunner().invoke(cli, ["info", str(path), "--json"])
    data = json.loads(result.output)
    assert data["last_event_us"] == data["end_us"] == T0_US + 100_900
    assert data["last_message_us"] == _mcap_end_us(path) == T0_US + 100_100
    assert data["duration_s"] == (data["end_us"] - data["start_us"]) / 1e6
    text = CliRunner().invoke(cli, ["info", str(path)]).output
    assert f"last event  {T0_US + 100_900} µs" in text
    # A file without a summary (its writer killed) reports the same, found by a scan.
    cut = tmp_path / "cut.mcap"
    with RecordingReader(path) as reader:
        cut.write_bytes(path.read_bytes()[: reader._index.metadata_indexes[-1].offset])
    scanned = json.loads(CliRunner().invoke(cli, ["info", str(cut), "--json"]).output)
    assert not scanned["complete"] and scanned["end_us"] == T0_US + 100_900


def test_end_us_of_the_shared_real_bag_is_its_last_event(shared_dir: Path,
                                                         tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    from evpr_dataset.importers import import_bag

    bag = shared_dir / "event_data/derived/davis346_emlb_demo-01_first200ms_dvs_msgs.bag"
    last_event = 0
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            if conn.topic == "/dvs/events":
                msg: Any = reader.deserialize(raw, conn.msgtype)
                last_event = max([last_event] + [e.ts.sec * 1_000_000 + e.ts.nanosec // 1000
                                                 for e in msg.events])
    out = tmp_path / "real.mcap"
    import_bag(bag, out)
    data = json.loads(CliRunner().invoke(cli, ["info", str(out), "--json"]).output)
    assert data["end_us"] == data["last_event_us"] == last_event
    assert data["last_message_us"] == _mcap_end_us(out) < last_event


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


def test_info_on_an_unfinished_file_reports_progress_lines(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    write_sample(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])  # no summary: info reads every chunk
    ticks = itertools.count(0.0, 1.0)  # a clock that moves 1 s each time it is read
    before = progress_settings()
    with progress_for(clock=lambda: next(ticks), interval_s=2.5):
        result = CliRunner().invoke(cli, ["info", str(cut)])
        quiet = CliRunner().invoke(cli, ["--quiet", "info", str(cut)])
    assert progress_settings() == before
    assert result.exit_code == 0, result.output
    assert "UNFINISHED" in result.stdout and "20,000" in result.stdout
    lines = result.stderr.splitlines()
    scanning = [x for x in lines if x.startswith("info: scanning cut.mcap ")]
    assert len(scanning) >= 3 and " % (" in scanning[0] and " B, " in scanning[0]
    assert scanning[-1].startswith("info: scanning cut.mcap (no summary: every chunk is "
                                   "read) done (")
    assert any(x.startswith("info: counting events in cut.mcap ") for x in lines)
    assert all(x.startswith("info: ") for x in lines)  # nothing else on stderr
    assert quiet.exit_code == 0 and quiet.stdout == result.stdout and quiet.stderr == ""
