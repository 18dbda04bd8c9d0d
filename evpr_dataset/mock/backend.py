"""``MockUsbBackend``: a pyusb backend whose devices are :class:`MockCamera` objects.

Hand it to ``usb.core.find(backend=...)`` (the driver's transport takes a ``backend``
argument) and the real driver code runs unchanged: pyusb reads the descriptors below,
opens, claims, and sends its control and bulk transfers to the camera model, which
answers like the hardware, errors included (``usb.core.USBError`` with libusb's codes
and errno values).
"""

from __future__ import annotations

# ruff: noqa: N815 - the descriptor fields carry the USB names pyusb reads
import array
from dataclasses import dataclass

import usb.backend
import usb.core
import usb.util

from evpr_dataset.davis import constants as k
from evpr_dataset.mock.camera import MockCamera
from evpr_dataset.mock.process import ProcessCamera, ProcessStream
from evpr_dataset.mock.transfers import OnDemandStream, TransferQueue

AnyCamera = MockCamera | ProcessCamera
"""A camera model the backend serves: in this process, or in a child process."""

BulkStreamModel = TransferQueue | OnDemandStream | ProcessStream
"""The queued bulk transfers of :meth:`MockUsbBackend.open_bulk_stream`."""


@dataclass
class _DeviceDescriptor:
    bLength: int
    bDescriptorType: int
    bcdUSB: int
    bDeviceClass: int
    bDeviceSubClass: int
    bDeviceProtocol: int
    bMaxPacketSize0: int
    idVendor: int
    idProduct: int
    bcdDevice: int
    iManufacturer: int
    iProduct: int
    iSerialNumber: int
    bNumConfigurations: int
    address: int
    bus: int
    port_number: int
    port_numbers: tuple[int, ...]
    speed: int


@dataclass
class _ConfigDescriptor:
    bLength: int = 9
    bDescriptorType: int = usb.util.DESC_TYPE_CONFIG
    wTotalLength: int = 9 + 9 + 2 * 7
    bNumInterfaces: int = 1
    bConfigurationValue: int = k.CONFIGURATION
    iConfiguration: int = 0
    bmAttributes: int = 0x80  # bus powered
    bMaxPower: int = 112  # 896 mA in SuperSpeed units of 8 mA
    extra_descriptors: tuple[int, ...] = ()


@dataclass
class _InterfaceDescriptor:
    bLength: int = 9
    bDescriptorType: int = usb.util.DESC_TYPE_INTERFACE
    bInterfaceNumber: int = k.INTERFACE
    bAlternateSetting: int = 0
    bNumEndpoints: int = 2
    bInterfaceClass: int = 0xFF  # vendor specific
    bInterfaceSubClass: int = 0
    bInterfaceProtocol: int = 0
    iInterface: int = 0
    extra_descriptors: tuple[int, ...] = ()


@dataclass
class _EndpointDescriptor:
    bEndpointAddress: int
    bmAttributes: int
    wMaxPacketSize: int
    bInterval: int
    bLength: int = 7
    bDescriptorType: int = usb.util.DESC_TYPE_ENDPOINT
    bRefresh: int = 0
    bSynchAddress: int = 0
    extra_descriptors: tuple[int, ...] = ()


class _Handle:
    def __init__(self, camera: AnyCamera) -> None:
        self.camera = camera


class MockUsbBackend(usb.backend.IBackend):  # type: ignore[misc]
    """A pyusb backend that enumerates the given mocked cameras (unplugged ones vanish)."""

    def __init__(self, *cameras: AnyCamera) -> None:
        super().__init__()
        self.cameras = list(cameras)

    def add(self, camera: AnyCamera) -> None:
        """Plug in another camera."""
        self.cameras.append(camera)

    # -- enumeration and descriptors -------------------------------------------------------

    def enumerate_devices(self) -> list[AnyCamera]:
        """List the cameras still connected."""
        return [c for c in self.cameras if c.connected]

    def get_parent(self, dev: AnyCamera) -> None:
        """Cameras hang off a root hub that is not modelled."""
        return None

    def get_device_descriptor(self, dev: AnyCamera) -> _DeviceDescriptor:
        """Device descriptor: 152A:841A, bcdDevice = firmware version (reference §8.1)."""
        ident = dev.identity
        superspeed = ident.superspeed
        return _DeviceDescriptor(
            bLength=18, bDescriptorType=usb.util.DESC_TYPE_DEVICE,
            bcdUSB=0x0300 if superspeed else 0x0210, bDeviceClass=0, bDeviceSubClass=0,
            bDeviceProtocol=0, bMaxPacketSize0=9 if superspeed else 64,
            idVendor=k.VENDOR_ID, idProduct=ident.product_id, bcdDevice=ident.firmware & 0xFF,
            iManufacturer=1, iProduct=2, iSerialNumber=3, bNumConfigurations=1,
            address=ident.address, bus=ident.bus, port_number=ident.port,
            port_numbers=(ident.port,),
            speed=usb.util.SPEED_SUPER if superspeed else usb.util.SPEED_HIGH,
        )

    def get_configuration_descriptor(self, dev: AnyCamera, config: int) -> _ConfigDescriptor:
        """Return the single configuration."""
        if config != 0:
            raise IndexError("configuration index out of range")
        return _ConfigDescriptor()

    def get_interface_descriptor(self, dev: AnyCamera, intf: int, alt: int, config: int
                                 ) -> _InterfaceDescriptor:
        """Interface 0, vendor class, two endpoints."""
        if intf != 0 or alt != 0 or config != 0:
            raise IndexError("interface index out of range")
        return _InterfaceDescriptor()

    def get_endpoint_descriptor(self, dev: AnyCamera, ep: int, intf: int, alt: int,
                                config: int) -> _EndpointDescriptor:
        """EP 0x81 interrupt IN (64 bytes) and EP 0x82 bulk IN (1024/512 bytes)."""
        if intf != 0 or alt != 0 or config != 0 or ep not in (0, 1):
            raise IndexError("endpoint index out of range")
        if ep == 0:
            return _EndpointDescriptor(k.EP_DEBUG_IN, usb.util.ENDPOINT_TYPE_INTR, 64, 1)
        size = 1024 if dev.identity.superspeed else 512
        return _EndpointDescriptor(k.EP_DATA_IN, usb.util.ENDPOINT_TYPE_BULK, size, 0)

    # -- handles ---------------------------------------------------------------------------

    def open_device(self, dev: AnyCamera) -> _Handle:
        """Open (fails with EACCES under the access-denied fault)."""
        dev.open()
        return _Handle(dev)

    def close_device(self, dev_handle: _Handle) -> None:
        """Close."""
        dev_handle.camera.close()

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        """SET_CONFIGURATION."""
        dev_handle.camera.set_configuration(config_value)

    def get_configuration(self, dev_handle: _Handle) -> int:
        """Return the active configuration (0 until set, as after power-on)."""
        return dev_handle.camera.active_configuration()

    def set_interface_altsetting(self, dev_handle: _Handle, intf: int, altsetting: int) -> None:
        """Only alternate setting 0 exists."""
        if altsetting != 0:
            raise usb.core.USBError("Entity not found", -5, 2)

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        """Claim (fails with EBUSY under the busy fault)."""
        dev_handle.camera.claim(intf)

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        """Release."""
        dev_handle.camera.release(intf)

    # -- transfers -------------------------------------------------------------------------

    def bulk_read(self, dev_handle: _Handle, ep: int, intf: int, buff: array.array[int],
                  timeout: int) -> int:
        """Bulk IN on 0x82 into ``buff``; returns the byte count."""
        if ep != k.EP_DATA_IN:
            raise usb.core.USBError("Invalid parameter", -2, 22)
        with memoryview(buff) as view, view.cast("B") as raw:
            return dev_handle.camera.bulk_read_into(raw, timeout)

    def open_bulk_stream(self, dev_handle: _Handle, ep: int, size: int,
                         count: int) -> BulkStreamModel:
        """Queue ``count`` bulk IN transfers of ``size`` bytes on 0x82 (libusb's async API).

        pyusb has no such call; the driver asks a backend for it by name.

        The result reads the completed transfers in order (``read(timeout_ms)``),
        resumes after a stall (``resume()``) and cancels them (``close()``); failures are
        ``usb.core.USBError`` with libusb's codes, as for every other call.
        """
        if ep != k.EP_DATA_IN:
            raise usb.core.USBError("Invalid parameter", -2, 22)
        return dev_handle.camera.open_stream(size, count)

    def intr_read(self, dev_handle: _Handle, ep: int, intf: int, buff: array.array[int],
                  timeout: int) -> int:
        """Interrupt IN on 0x81 (the FX3 debug messages)."""
        if ep != k.EP_DEBUG_IN:
            raise usb.core.USBError("Invalid parameter", -2, 22)
        data = dev_handle.camera.debug_read(len(buff) * buff.itemsize, timeout)
        memoryview(buff).cast("B")[: len(data)] = data
        return len(data)

    def ctrl_transfer(self, dev_handle: _Handle, bmRequestType: int, bRequest: int,  # noqa: N803
                      wValue: int, wIndex: int, data: array.array[int], timeout: int) -> int:  # noqa: N803
        """Control transfer on EP0 (vendor requests 0xBF/0xC2, string descriptors)."""
        cam = dev_handle.camera
        if bmRequestType & 0x80:
            length = len(data) * data.itemsize
            reply = cam.control(bmRequestType, bRequest, wValue, wIndex, length)
            assert isinstance(reply, bytes)
            memoryview(data).cast("B")[: len(reply)] = reply
            return len(reply)
        written = cam.control(bmRequestType, bRequest, wValue, wIndex, data.tobytes())
        assert isinstance(written, int)
        return written

    def clear_halt(self, dev_handle: _Handle, ep: int) -> None:
        """Clear a stalled endpoint."""
        dev_handle.camera.clear_halt(ep)

    def reset_device(self, dev_handle: _Handle) -> None:
        """Port reset: registers keep their values (libcaer never resets the FX3)."""
        dev_handle.camera.clear_halt(k.EP_DATA_IN)

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        """No kernel driver binds a vendor-class interface."""
        return False

    def detach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        """Nothing to detach."""

    def attach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        """Nothing to attach."""

    def __repr__(self) -> str:
        return f"MockUsbBackend({len(self.cameras)} camera(s))"
