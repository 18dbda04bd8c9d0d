"""Every command that writes an output refuses to replace one the same way.

One line on stderr, ``error: PATH already exists; choose another name or pass
--overwrite`` (the command line's option, never the library's ``overwrite=True``), exit
code 1 like any other bad input, and the existing output untouched.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from click.testing import CliRunner

from evpr_dataset.cli import cli
from evpr_dataset.exporters import format_event_lines
from tests.conftest import random_events
from tests.exporters.test_exporters import _recording
from tests.importers.helpers import T0_US, write_aedat4, write_bag, write_ddd17
from tests.importers.test_ddd17 import Drive

MOCK = "mock://?scene=bars&seed=1&rate=3e5"


@dataclass(frozen=True)
class Case:
    """A command line whose output ``existing`` is in the way."""

    args: list[str]
    existing: Path
    fix: str = "choose another name"
    state: str = "already exists"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("inputs")
    _recording(d / "rec.mcap", n=400)
    write_bag(d / "in.bag", n_events=600, n_messages=2, frames=("mono8",), n_imu=4)
    drive = Drive()
    write_ddd17(d / "in.hdf5", drive.rows, signals=drive.signals)
    (d / "in.txt").write_bytes(b"346 260\n" + format_event_lines(
        random_events(200, seed=3, t0_us=T0_US)))
    (d / "q.landmarks.csv").write_text("not read: the output is checked first\n")
    (d / "q.nmea").write_text("not read: the output is checked first\n")
    return d


def _file(tmp: Path) -> Path:
    path = tmp / "out.mcap"
    path.write_bytes(b"keep me")
    return path


def _folder(tmp: Path, name: str = "out") -> Path:
    path = tmp / name
    path.mkdir()
    (path / "kept.txt").write_bytes(b"keep me")
    return path


def _record(d: Path, tmp: Path) -> Case:
    out = _file(tmp)
    return Case(["record", str(out), "--device", MOCK, "--duration", "0.1", "--no-realtime"],
                out)


def _recover(d: Path, tmp: Path) -> Case:
    out = _file(tmp)
    return Case(["recover", str(d / "rec.mcap"), str(out)], out)


def _clean(d: Path, tmp: Path) -> Case:
    out = _file(tmp)
    return Case(["clean", str(d / "rec.mcap"), str(out)], out)


def _export_file(fmt: str) -> Callable[[Path, Path], Case]:
    def make(d: Path, tmp: Path) -> Case:
        out = _file(tmp)
        return Case(["export", fmt, str(d / "rec.mcap"), str(out)], out)
    return make


def _export_frames(d: Path, tmp: Path) -> Case:
    out = _folder(tmp)
    return Case(["export", "frames", str(d / "rec.mcap"), str(out)], out)


def _export_ros2(d: Path, tmp: Path) -> Case:
    out = _folder(tmp)
    return Case(["export", "ros2", str(d / "rec.mcap"), str(out)], out,
                fix="choose another folder", state="exists and is not empty")


def _export_aedat4(d: Path, tmp: Path) -> Case:
    pytest.importorskip("dv_processing")
    return _export_file("aedat4")(d, tmp)


def _import(kind: str, source: str) -> Callable[[Path, Path], Case]:
    def make(d: Path, tmp: Path) -> Case:
        if kind == "aedat4":
            pytest.importorskip("dv_processing")
            write_aedat4(tmp / source, random_events(100, seed=1, t0_us=T0_US))
            src = tmp / source
        else:
            src = d / source
        out = _file(tmp)
        return Case(["import", kind, str(src), str(out)], out)
    return make


def _import_signals_csv(d: Path, tmp: Path) -> Case:
    csv = tmp / "signals.csv"
    csv.write_bytes(b"keep me")
    return Case(["import", "ddd17", str(d / "in.hdf5"), str(tmp / "new.mcap"),
                 "--signals-csv", str(csv)], csv, fix="choose another --signals-csv")


def _gt_template(d: Path, tmp: Path) -> Case:
    out = tmp / "t.landmarks.csv"
    out.write_bytes(b"keep me")
    return Case(["gt", "template", str(d / "rec.mcap"), "-o", str(out)], out)


def _gt_interpolate(d: Path, tmp: Path) -> Case:
    out = tmp / "gt.csv"
    out.write_bytes(b"keep me")
    lm = str(d / "q.landmarks.csv")
    return Case(["gt", "interpolate", "--query", lm, "--reference", lm, "-o", str(out)], out)


def _gt_from_gps(d: Path, tmp: Path) -> Case:
    out = tmp / "gt.csv"
    out.write_bytes(b"keep me")
    log = str(d / "q.nmea")
    return Case(["gt", "from-gps", "--query", log, "--reference", log, "-o", str(out)], out)


def _demo(d: Path, tmp: Path) -> Case:
    out = tmp / "demo"
    out.mkdir()
    (out / "gt.csv").write_bytes(b"keep me")
    return Case(["demo", "--quick", "--out", str(out), "--quiet"], out,
                fix="choose another --out", state="already holds demo output (gt.csv)")


CASES = {
    "record": _record,
    "recover": _recover,
    "clean": _clean,
    "export e2vid": _export_file("e2vid"),
    "export h5": _export_file("h5"),
    "export frames": _export_frames,
    "export ros2": _export_ros2,
    "export aedat4": _export_aedat4,
    "import bag": _import("bag", "in.bag"),
    "import ddd17": _import("ddd17", "in.hdf5"),
    "import aedat4": _import("aedat4", "in.aedat4"),
    "import text": _import("text", "in.txt"),
    "import ddd17 --signals-csv": _import_signals_csv,
    "gt template": _gt_template,
    "gt interpolate": _gt_interpolate,
    "gt from-gps": _gt_from_gps,
    "demo": _demo,
}


def _snapshot(path: Path) -> dict[str, bytes]:
    if path.is_file():
        return {"": path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file()}


@pytest.mark.parametrize("name", list(CASES))
def test_an_existing_output_is_refused_the_same_way(name: str, inputs: Path,
                                                    tmp_path: Path) -> None:
    case = CASES[name](inputs, tmp_path)
    before = _snapshot(case.existing)
    result = CliRunner().invoke(cli, case.args)
    assert result.exit_code == 1, result.output
    assert result.stdout == ""
    assert result.stderr.splitlines() == [
        f"error: {case.existing} {case.state}; {case.fix} or pass --overwrite"]
    assert _snapshot(case.existing) == before


def test_library_callers_are_told_the_keyword(tmp_path: Path) -> None:
    import pickle

    from evpr_dataset.errors import OutputExistsError, RecordingError
    from evpr_dataset.exporters import ExporterError, export_e2vid
    from evpr_dataset.recording import RecordingWriter

    out = _file(tmp_path)
    with pytest.raises(RecordingError) as err:
        RecordingWriter(out)
    assert isinstance(err.value, OutputExistsError)
    assert str(err.value) == f"{out} already exists; choose another name or pass overwrite=True"
    assert err.value.cli_message.endswith("choose another name or pass --overwrite")
    again = pickle.loads(pickle.dumps(err.value))
    assert type(again) is type(err.value) and again.cli_message == err.value.cli_message
    _recording(tmp_path / "rec.mcap", n=50, frames=False)
    with pytest.raises(ExporterError, match=r"pass overwrite=True$"):
        export_e2vid(tmp_path / "rec.mcap", out)
    assert out.read_bytes() == b"keep me"
