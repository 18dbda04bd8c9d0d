from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from evpr_dataset.cli.devices import USB_BACKEND
from evpr_dataset.cli.main import cli
from evpr_dataset.davis.udev import RULE_NAME
from evpr_dataset.mock import Faults, MockCamera, MockIdentity, MockUsbBackend, make_scene


def _cam(serial: str, **faults: bool) -> MockCamera:
    return MockCamera(make_scene("blank"), identity=MockIdentity(serial=serial),
                      faults=Faults(**faults))


@pytest.fixture
def usb_bus() -> MockUsbBackend:
    return MockUsbBackend()


def devices(bus: MockUsbBackend, *args: str) -> Result:
    """Run `evpr-dataset devices` against a mocked USB bus."""
    return CliRunner().invoke(cli, ["devices", *args], obj={USB_BACKEND: bus})


def test_devices_lists_cameras(usb_bus: MockUsbBackend) -> None:
    usb_bus.add(_cam("00000391"))
    usb_bus.add(_cam("00000448"))
    result = devices(usb_bus)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].startswith("usb://00000391") and "firmware 6" in lines[0]
    assert "bus 001 address 007" in lines[0] and "super" in lines[0]
    assert lines[1].startswith("usb://00000448")
    data = json.loads(devices(usb_bus, "--json").output)
    assert [d["serial"] for d in data] == ["00000391", "00000448"]
    assert data[0]["url"] == "usb://00000391" and data[0]["accessible"] is True


def test_devices_answers_permission_problems_with_the_udev_fix(usb_bus: MockUsbBackend) -> None:
    usb_bus.add(_cam("00000391", access_denied=True))
    result = devices(usb_bus)
    assert result.exit_code == 0
    assert "cannot open: no permission" in result.output
    assert "sudo evpr-dataset setup-udev" in result.output
    data = json.loads(devices(usb_bus, "--json").output)
    assert data[0]["accessible"] is False and "udev" in data[0]["problem"]


def test_devices_with_no_camera(usb_bus: MockUsbBackend) -> None:
    result = devices(usb_bus)
    assert result.exit_code == 0 and "no DAVIS camera found" in result.output
    assert json.loads(devices(usb_bus, "--json").output) == []


def test_setup_udev_prints_the_commands_without_root(monkeypatch: pytest.MonkeyPatch,
                                                     tmp_path: Path) -> None:
    monkeypatch.setattr("os.geteuid", lambda: 1000)
    result = CliRunner().invoke(cli, ["setup-udev", "--rules-dir", str(tmp_path)])
    assert result.exit_code == 0
    assert "not root" in result.output
    assert "sudo cp " in result.output and str(tmp_path / RULE_NAME) in result.output
    assert "udevadm control --reload-rules" in result.output
    assert not (tmp_path / RULE_NAME).exists()


def test_setup_udev_installs_the_rule_as_root(monkeypatch: pytest.MonkeyPatch,
                                              tmp_path: Path) -> None:
    monkeypatch.setattr("os.geteuid", lambda: 0)
    monkeypatch.setattr("shutil.which", lambda name: None)  # no udevadm here
    result = CliRunner().invoke(cli, ["setup-udev", "--rules-dir", str(tmp_path / "rules.d")])
    assert result.exit_code == 0, result.output
    rule = (tmp_path / "rules.d" / RULE_NAME).read_text()
    assert 'MODE="0660"' in rule and 'GROUP="plugdev"' in rule and 'TAG+="uaccess"' in rule
    assert "0666" not in rule.split("#")[-1]
    assert 'ATTR{idVendor}=="152a"' in rule
    assert "replug" in result.output


def test_setup_udev_reloads_udev(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from evpr_dataset.davis import udev

    calls: list[list[str]] = []
    monkeypatch.setattr("shutil.which", lambda name: "/sbin/udevadm")
    done = udev.install_rule(tmp_path, run=calls.append)
    assert done.reloaded and calls == [["/sbin/udevadm", "control", "--reload-rules"],
                                       ["/sbin/udevadm", "trigger"]]
    with pytest.raises(Exception, match="cannot write"):
        udev.install_rule(Path("/proc/no-such-dir"))
