"""Every command that writes through a temporary fails the same way when it cannot write.

One line on stderr, ``error: cannot write OUT: why; fix``, exit code 1, never a traceback,
and nothing left behind: no temporary file or staging folder, no half output.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from evpr_dataset.cli import cli
from evpr_dataset.exporters import format_event_lines
from tests.conftest import random_events
from tests.exporters.test_exporters import _recording
from tests.folders import unwritable_folder
from tests.importers.helpers import T0_US, write_bag, write_ddd17
from tests.importers.test_ddd17 import Drive

# name -> (arguments given the inputs folder and the output folder, the output they write)
Command = Callable[[Path, Path], tuple[list[str], Path]]


def _clean(d: Path, out: Path) -> tuple[list[str], Path]:
    return ["clean", str(d / "rec.mcap"), str(out / "c.mcap")], out / "c.mcap"


def _import(kind: str, source: str) -> Command:
    def make(d: Path, out: Path) -> tuple[list[str], Path]:
        return ["import", kind, str(d / source), str(out / "i.mcap")], out / "i.mcap"
    return make


def _signals_csv(d: Path, out: Path) -> tuple[list[str], Path]:
    return (["import", "ddd17", str(d / "in.hdf5"), str(out / "i.mcap"),
             "--signals-csv", str(out / "signals.csv")], out / "signals.csv")


def _export(fmt: str, name: str) -> Command:
    def make(d: Path, out: Path) -> tuple[list[str], Path]:
        return ["export", fmt, str(d / "rec.mcap"), str(out / name)], out / name
    return make


def _gt_template(d: Path, out: Path) -> tuple[list[str], Path]:
    return ["gt", "template", str(d / "rec.mcap"), "-o", str(out / "t.csv")], out / "t.csv"


COMMANDS: dict[str, Command] = {
    "clean": _clean,
    "import text": _import("text", "in.txt"),
    "import bag": _import("bag", "in.bag"),
    "import ddd17": _import("ddd17", "in.hdf5"),
    "import ddd17 --signals-csv": _signals_csv,
    "export e2vid": _export("e2vid", "e.txt"),
    "export e2vid zip": _export("e2vid", "e.zip"),
    "export h5": _export("h5", "e.h5"),
    "export frames": _export("frames", "frames"),
    "export ros2": _export("ros2", "bag"),
    "gt template": _gt_template,
}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("inputs")
    _recording(d / "rec.mcap")
    write_bag(d / "in.bag", n_events=600, n_messages=2, frames=("mono8",), n_imu=4)
    drive = Drive()
    write_ddd17(d / "in.hdf5", drive.rows, signals=drive.signals)
    (d / "in.txt").write_bytes(b"346 260\n" + format_event_lines(
        random_events(200, seed=3, t0_us=T0_US)))
    return d


def _assert_one_line(result: Result, folder: Path, *needles: str) -> None:
    """One ``error: cannot write PATH: ...`` line, PATH an output in ``folder``."""
    assert result.exit_code == 1, result.output
    assert isinstance(result.exception, SystemExit), result.exception
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: cannot write {folder}/"), lines
    for needle in needles:
        assert needle in lines[0], lines[0]


def _hidden(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob(".*"))


@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_folder_that_cannot_be_written(name: str, inputs: Path, tmp_path: Path) -> None:
    with unwritable_folder(tmp_path) as locked:
        args, output = COMMANDS[name](inputs, locked)
        result = CliRunner().invoke(cli, args)
        _assert_one_line(result, locked, "Permission denied", "choose a folder you may write to")
        assert list(locked.iterdir()) == []
        assert not output.exists()


@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_failed_rename_leaves_no_temporary(name: str, inputs: Path, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "out"
    out.mkdir()
    args, _output = COMMANDS[name](inputs, out)

    def replace(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "replace", replace)
    result = CliRunner().invoke(cli, args)
    _assert_one_line(result, out, "Input/output error")
    assert _hidden(tmp_path) == []
    # No output, not even a half one (the ros2 export keeps the folder it made, empty).
    assert [p for p in out.rglob("*") if not p.is_dir()] == []


@pytest.mark.parametrize("name", ["clean", "gt template"])
def test_a_temporary_name_that_stays_taken(name: str, inputs: Path, tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    # A real refusal of the file system that root gets too: a folder at every name the
    # temporary can take.
    out = tmp_path / "out"
    out.mkdir()
    args, output = COMMANDS[name](inputs, out)
    monkeypatch.setattr("evpr_dataset.atomic._tag", lambda: "00000000")
    taken = out / f".{output.name}.00000000.tmp"
    taken.mkdir()
    result = CliRunner().invoke(cli, args)
    _assert_one_line(result, out, "no unused temporary name")
    assert list(out.iterdir()) == [taken] and list(taken.iterdir()) == []

