from __future__ import annotations

import errno

import pytest
import usb.backend.libusb1
import usb.core

from evpr_dataset.davis import transport
from evpr_dataset.davis.errors import (
    CameraError,
    DeviceBusyError,
    DeviceDisconnectedError,
    DeviceIOError,
    DeviceNotFoundError,
    DevicePermissionError,
    DeviceStallError,
    DeviceTimeoutError,
    LibusbMissingError,
)
from evpr_dataset.davis.transport import UsbTransport, list_cameras, usb_error
from evpr_dataset.mock import Faults
from tests.davis.mockutil import backend, camera


def test_list_cameras_reads_identity_and_bus() -> None:
    cams = list_cameras(backend(camera(serial="00000391"),
                                camera(serial="00000448", address=9, superspeed=False)))
    assert [c.serial for c in cams] == ["00000391", "00000448"]
    a, b = cams
    assert a.url == "usb://00000391" and a.accessible and a.firmware_version == 6
    assert a.speed.startswith("super") and b.speed.startswith("high") and b.address == 9
    assert a.model.startswith("DAVIS FX3")
    d = a.to_dict()
    assert d["vendor_id"] == "0x152A" and d["product_id"] == "0x841A" and d["accessible"]


def test_permission_problem_carries_the_udev_fix() -> None:
    (cam,) = list_cameras(backend(camera(faults=Faults(access_denied=True))))
    assert cam.serial is None and not cam.accessible
    assert "setup-udev" in (cam.problem or "")
    with pytest.raises(DevicePermissionError, match="udev") as err:
        UsbTransport.open(backend=backend(camera(faults=Faults(access_denied=True))))
    assert err.value.errno == errno.EACCES


def test_open_by_serial_and_not_found() -> None:
    be = backend(camera(serial="00000391"), camera(serial="00000448"))
    with UsbTransport.open("00000448", backend=be) as t:
        assert t.info.serial == "00000448"
    with UsbTransport.open("448", backend=be) as t:  # leading zeros are optional
        assert t.info.serial == "00000448"
    with pytest.raises(DeviceNotFoundError, match="serials found: 00000391, 00000448"):
        UsbTransport.open("12345678", backend=be)
    with pytest.raises(DeviceNotFoundError, match="no DAVIS camera found"):
        UsbTransport.open(backend=backend())


def test_a_serial_on_an_unreadable_camera_gets_the_permission_fix() -> None:
    be = backend(camera(serial="00000391", faults=Faults(access_denied=True)),
                 camera(serial="00000448"))
    with pytest.raises(DevicePermissionError) as err:
        UsbTransport.open("00000391", backend=be)
    assert str(err.value).startswith(
        "serial '00000391' may be on a camera that could not be read (serials read: "
        "00000448): no permission")
    assert "setup-udev" in str(err.value) and err.value.errno == errno.EACCES


def test_busy_camera() -> None:
    with pytest.raises(DeviceBusyError, match="in use by another program") as err:
        UsbTransport.open(backend=backend(camera(faults=Faults(busy=True))))
    assert err.value.errno == errno.EBUSY


def test_registers_and_closing() -> None:
    cam = camera()
    t = UsbTransport.open(backend=backend(cam))
    assert cam.configuration == 1 and cam.claimed
    assert t.read_register(6, 0) == 18
    t.write_register(5, 10, 0x427F)
    t.write_registers([(5, a, 0x1F) for a in range(8, 28)] * 40)  # 800 entries: two requests
    assert t.read_register(5, 27) == 0x1F
    multi = [r for r in cam.control_log if r.request == 0xC2]
    assert [r.value for r in multi] == [682, 118]
    assert t.read_debug(10) is not None
    t.close()
    t.close()
    assert not cam.claimed and not cam.opened
    with pytest.raises(DeviceIOError, match="closed"):
        t.read_register(6, 0)


def test_data_reads_map_timeouts_and_disconnects() -> None:
    cam = camera(faults=Faults(disconnect_after_reads=1))
    t = UsbTransport.open(backend=backend(cam))
    assert t.read_data(8192, 10) == b""  # nothing streams: a timeout is an empty read
    with pytest.raises(DeviceDisconnectedError, match="disconnected") as err:
        t.read_data(8192, 10)
    assert err.value.errno == errno.ENODEV
    with pytest.raises(DeviceDisconnectedError):
        t.read_register(6, 0)
    t.close()


@pytest.mark.parametrize(("code", "cls", "standard"), [
    (errno.EACCES, DevicePermissionError, PermissionError),
    (errno.ENODEV, DeviceDisconnectedError, ConnectionError),
    (errno.EBUSY, DeviceBusyError, OSError), (errno.EPIPE, DeviceStallError, OSError),
    (errno.ETIMEDOUT, DeviceTimeoutError, TimeoutError), (errno.EIO, DeviceIOError, OSError),
])
def test_every_usb_error_maps_to_its_class(code: int, cls: type[Exception],
                                           standard: type[OSError]) -> None:
    err = usb_error(usb.core.USBError("libusb text", -1, code), "doing something")
    assert isinstance(err, cls) and isinstance(err, OSError)
    # Where Python has a standard error for the problem, the camera's error is one too.
    assert isinstance(err, standard) and isinstance(err, CameraError)
    assert err.errno == code
    assert "doing something" in str(err) and "libusb text" in str(err)


def test_standard_errors_catch_the_cameras() -> None:
    with pytest.raises(PermissionError, match="udev"):
        UsbTransport.open(backend=backend(camera(faults=Faults(access_denied=True))))
    with pytest.raises(ConnectionError, match="disconnected"):
        raise usb_error(usb.core.USBError("gone", -4, errno.ENODEV), "reading")


def test_missing_libusb_says_how_to_get_it(monkeypatch: pytest.MonkeyPatch) -> None:
    import libusb_package

    monkeypatch.setattr(usb.backend.libusb1, "get_backend", lambda *a, **k: None)
    monkeypatch.setattr(libusb_package, "get_libusb1_backend", lambda *a, **k: None)
    with pytest.raises(LibusbMissingError, match="pip install libusb-package"):
        transport.default_backend()


def test_each_call_searches_the_backend_it_is_given() -> None:
    # No process-wide default backend: two buses in one process never see each other.
    a, b = backend(camera(serial="00000007")), backend(camera(serial="00000008"))
    assert [c.serial for c in list_cameras(a)] == ["00000007"]
    with UsbTransport.open(backend=b) as t:
        assert t.info.serial == "00000008"
    assert [c.serial for c in list_cameras(a)] == ["00000007"]
    assert not hasattr(transport, "set_default_backend")
