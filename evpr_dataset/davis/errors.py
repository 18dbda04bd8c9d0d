"""Errors of the DAVIS346 driver: one class per thing that can go wrong.

Camera errors are ``OSError`` subclasses (through :class:`~evpr_dataset.errors.DriverError`)
and keep the ``errno`` of the USB error that caused them, but print only their message,
which names the problem and the fix.  Where Python has a standard ``OSError`` for the
problem they are that too, so ``except PermissionError`` / ``TimeoutError`` /
``ConnectionError`` catch them.  Bad arguments and settings are not camera errors: their
classes are ``ValueError`` (and :class:`~evpr_dataset.errors.EvprError`) subclasses.
"""

from __future__ import annotations

from evpr_dataset.errors import DriverError, EvprError

UDEV_FIX = (
    "install the udev rule with `sudo evpr-dataset setup-udev` (or copy "
    "drivers/udev/65-evpr-davis346.rules to /etc/udev/rules.d/, run `sudo udevadm control "
    "--reload-rules && sudo udevadm trigger`), add yourself to the plugdev group and "
    "replug the camera"
)
"""The fix printed with every permission problem."""


class CameraError(DriverError):
    """A DAVIS346 problem; ``errno`` is the USB errno when a USB call failed."""

    def __init__(self, message: str, *, errno: int | None = None) -> None:
        super().__init__(message)
        self.errno = errno
        self.message = message

    def __str__(self) -> str:
        return self.message


class LibusbMissingError(CameraError):
    """Neither the system nor the ``libusb-package`` wheel provides libusb-1.0."""


class DeviceNotFoundError(CameraError):
    """No camera matches the request (none plugged in, or none with that serial)."""


class DevicePermissionError(CameraError, PermissionError):
    """The operating system refuses access to the camera (missing udev rule)."""


class DeviceBusyError(CameraError):
    """Another program has claimed the camera's interface."""


class DeviceDisconnectedError(CameraError, ConnectionError):
    """The camera went away (cable pulled, power lost) while it was open."""


class DeviceTimeoutError(CameraError, TimeoutError):
    """A control request was not answered in time."""


class DeviceStallError(CameraError):
    """The camera stalled an endpoint (it refused a request or a transfer)."""


class DeviceIOError(CameraError):
    """Any other USB failure; the message carries libusb's text."""


class FirmwareVersionError(CameraError):
    """The camera's firmware or FPGA logic is not the version this driver speaks."""


class UnsupportedDeviceError(CameraError):
    """The camera is not a DAVIS346 (or reports a layout this driver cannot decode)."""


class DeviceStateError(CameraError):
    """A call came in the wrong state (reading before start, configuring while closed)."""


class BiasError(EvprError, ValueError):
    """A bias name, value or preset is invalid; the message lists the valid ones."""


class DeviceConfigError(EvprError, ValueError):
    """A device or capture setting (exposure, IMU range, read size, duration) is out of range."""


class DeviceUrlError(EvprError, ValueError):
    """A device URL cannot be understood; the message shows the accepted forms."""


class ProtocolError(EvprError, ValueError):
    """Data the camera's wire formats cannot carry.

    The encoder's input is unsorted, earlier than what was already encoded, outside the
    sensor or of a kind the camera never sends, or a 0xC2 payload is not whole entries.
    """
