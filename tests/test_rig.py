"""Rig files: validation (every problem, one line each) and the options they set."""

from __future__ import annotations

import textwrap
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from evpr_dataset.cli.record_options import rig_option
from evpr_dataset.errors import RigError
from evpr_dataset.rig import RIG_METADATA, load_rig

FULL = """\
version: 1
name: roof
devices:
  - url: usb://00000391
    role: slave
  - url: usb://00000392
    role: master
biases: my-biases.yaml
frames: {enabled: true, exposure_us: 2000, interval_us: 50000}
imu: {enabled: false}
gps: {url: "serial:///dev/ttyUSB0?baud=4800"}
split: {size: 4GiB, duration: 600}
duration_s: 3600
"""


def _write(tmp_path: Path, text: str, name: str = "rig.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def test_a_full_rig_file_gives_records_options(tmp_path: Path) -> None:
    _write(tmp_path, "AdcRefHigh_volt: 25\n", "my-biases.yaml")
    rig = load_rig(_write(tmp_path, FULL))
    assert rig.options() == {
        "urls": ["usb://00000392", "usb://00000391"],  # the master first
        "biases": str((tmp_path / "my-biases.yaml").resolve()),
        "no_aps": False, "exposure_us": 2000, "frame_interval_us": 50000, "no_imu": True,
        "gps_url": "serial:///dev/ttyUSB0?baud=4800", "split_bytes": "4GiB",
        "split_us": "600s", "duration": 3600,
    }
    meta = rig.metadata()
    assert meta["text"] == FULL and len(meta["sha256"]) == 64
    assert meta["rig"]["devices"][0]["role"] == "slave"
    assert RIG_METADATA == "evpr.rig"


def test_every_problem_is_one_line_with_the_field_and_what_is_allowed(tmp_path: Path) -> None:
    path = _write(tmp_path, """\
        devices:
          - url: usb://1
            role: boss
          - url: usb://1
            role: slave
        frames: {exposure_us: 99999999, fps: 25}
        imu: {enabled: "yes"}
        gps: {url: "serial:///dev/ttyUSB0?baud=1"}
        split: {size: 4 gigs}
        biases: no_such_preset
        colour: true
        """)
    with pytest.raises(RigError) as info:
        load_rig(path)
    lines = str(info.value).splitlines()
    assert all(line.startswith(f"rig file {path}: ") for line in lines)
    text = "\n".join(line.removeprefix(f"rig file {path}: ") for line in lines)
    for expected in [
        "colour: unknown field; allowed here: biases, description, devices, duration_s,",
        "devices[0].role: 'boss' is not allowed; use one of: master, slave",
        "frames.fps: unknown field; allowed here: enabled, exposure_us, interval_us",
        "imu.enabled: 'yes' is not a boolean",
        "split.size: '4 gigs' is not allowed; use a size such as 4GiB",
        "devices: 0 cameras are master; exactly one must be the timestamp master",
        "devices[1].url: 'usb://1' is listed twice",
        "frames.exposure_us: 99999999 µs is outside the camera's range; use 1..4194303",
        "gps.url: GPS URL 'serial:///dev/ttyUSB0?baud=1': baud=1 is not a serial rate",
        "biases: unknown bias preset 'no_such_preset'",
    ]:
        assert expected in text, expected
    assert len(lines) == 10


@pytest.mark.parametrize(("text", "problem"), [
    ("devices: []\n", "devices: must list at least 1 item(s)"),
    ("name: x\n", "devices: is required but missing"),
    ("devices: [{url: usb://, role: slave}]\n", "a single camera is its own timestamp master"),
    ("devices: [{url: usb://}, {url: mock://}]\n", "devices[1].role: is required"),
    ("devices: [{url: /dev/usb}]\n", "devices[0].url: '/dev/usb' is not allowed; use a device"),
    ("version: 2\ndevices: [{url: usb://}]\n", "version: 2 is not allowed; the only value is 1"),
    ("- a list\n", "must be a YAML mapping"),
    ("devices: [\n", "is not valid YAML"),
])
def test_single_problems(tmp_path: Path, text: str, problem: str) -> None:
    with pytest.raises(RigError, match="rig file") as info:
        load_rig(_write(tmp_path, text))
    assert problem in str(info.value)


@click.command()
@click.option("--device", "urls", default="usb://")
@click.option("--duration", type=float, default=None)
@click.option("--rig", type=click.Path(path_type=Path), is_eager=True, callback=rig_option)
def _older_record(urls: str, duration: float | None, rig: object) -> None:
    click.echo(f"{urls} {duration}")


def test_settings_become_defaults_that_the_command_line_overrides(tmp_path: Path) -> None:
    path = _write(tmp_path, "devices: [{url: 'mock://?seed=3'}]\nduration_s: 2.5\n")
    result = CliRunner().invoke(_older_record, ["--rig", str(path)])
    assert result.exit_code == 0 and result.stdout == "mock://?seed=3 2.5\n"
    result = CliRunner().invoke(_older_record, ["--duration", "1", "--rig", str(path)])
    assert result.stdout == "mock://?seed=3 1.0\n"


def test_settings_a_record_has_no_option_for_are_refused_by_name(tmp_path: Path) -> None:
    path = _write(tmp_path, """\
        devices: [{url: usb://1, role: master}, {url: usb://2, role: slave}]
        split: {size: 1GiB, duration: 10m}
        """)
    result = CliRunner().invoke(_older_record, ["--rig", str(path)])
    assert result.exit_code == 1 and isinstance(result.exception, RigError)
    lines = str(result.exception).splitlines()
    assert lines == [
        f"rig file {path}: split.size: this record has no --split-size option; leave the "
        "field out",
        f"rig file {path}: split.duration: this record has no --split-duration option; leave "
        "the field out",
        f"rig file {path}: devices: 2 cameras, but this record takes one --device; list one "
        "camera",
    ]


@click.command()
@click.option("--device", "urls", multiple=True)
@click.option("--rig", type=click.Path(path_type=Path), is_eager=True, callback=rig_option)
def _two_camera_record(urls: tuple[str, ...], rig: object) -> None:
    click.echo(" ".join(urls))


def test_a_record_taking_several_devices_gets_them_master_first(tmp_path: Path) -> None:
    two = _write(tmp_path, "devices: [{url: usb://2, role: slave}, {url: usb://1, role: master}]\n")
    result = CliRunner().invoke(_two_camera_record, ["--rig", str(two)])
    assert result.exit_code == 0 and result.stdout == "usb://1 usb://2\n"
    one = _write(tmp_path, "devices: [{url: usb://7}]\n", "one.yaml")
    result = CliRunner().invoke(_two_camera_record, ["--rig", str(one)])
    assert result.exit_code == 0 and result.stdout == "usb://7\n"
