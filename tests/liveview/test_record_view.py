"""``evpr-dataset record --view``: the page is served while recording, its URL printed."""

from __future__ import annotations

import re
from pathlib import Path

from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.recording import RecordingReader

MOCK = "mock://?scene=bars&seed=1&rate=3e5"


def test_record_with_the_view_prints_its_url_and_records_everything(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    result = CliRunner().invoke(cli, ["record", str(out), "--device", MOCK, "--duration",
                                      "0.3", "--no-realtime", "--view", "--json"])
    assert result.exit_code == 0, result.stderr
    assert re.search(r"^live view: http://127\.0\.0\.1:\d+/\?token=[\w-]{40,}$",
                     result.stderr, re.MULTILINE), result.stderr
    with RecordingReader(out) as r:
        assert r.summary().complete and r.summary().events > 0


def test_a_busy_view_port_is_one_line_exit_1(tmp_path: Path) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = CliRunner().invoke(cli, ["record", str(tmp_path / "run.mcap"), "--device",
                                          MOCK, "--duration", "0.3", "--no-realtime", "--view",
                                          "--view-port", str(port)])
    assert result.exit_code == 1
    assert result.stderr.count("\n") == 1 and f"cannot listen on 127.0.0.1:{port}" in (
        result.stderr) and "another --view-port" in result.stderr, result.stderr
    assert not (tmp_path / "run.mcap").exists()  # refused before anything was written
