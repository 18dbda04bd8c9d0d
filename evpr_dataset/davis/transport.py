"""USB transport to a DAVIS346; it and ``usb_stream`` are the modules that import pyusb.

It finds cameras (VID 0x152A, PID 0x841A FX3 / 0x841B FX2), opens one (configuration 1,
interface 0), reads and writes FPGA registers with the vendor requests 0xBF and 0xC2,
and reads the bulk word stream on endpoint 0x82 (reference §1, §2).  Every
``usb.core.USBError`` becomes a :class:`~evpr_dataset.davis.errors.CameraError`
subclass that keeps its errno and says what to do.

libusb comes from the system when it has one, else from the ``libusb-package`` wheel, so
``pip install`` is enough.  Pass ``backend=`` (e.g. a
:class:`evpr_dataset.mock.MockUsbBackend`) to talk to something else.
"""

from __future__ import annotations

import array
import contextlib
import errno as _errno
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any

import usb.backend.libusb1
import usb.core
import usb.util

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.errors import (
    UDEV_FIX,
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
from evpr_dataset.davis.words import encode_registers

if TYPE_CHECKING:
    from evpr_dataset.davis.usb_stream import BulkStream

CONTROL_TIMEOUT_MS = 1000
"""libcaer waits forever on control transfers; a pulled cable should not hang us."""

_SPEEDS = {usb.util.SPEED_LOW: "low (1.5 Mb/s)", usb.util.SPEED_FULL: "full (12 Mb/s)",
           usb.util.SPEED_HIGH: "high (480 Mb/s)", usb.util.SPEED_SUPER: "super (5 Gb/s)"}

def default_backend() -> Any:
    """Return the backend used when none is passed.

    That is the system's libusb-1.0, else the one bundled in the ``libusb-package`` wheel.
    """
    backend = usb.backend.libusb1.get_backend()
    if backend is not None:
        return backend
    try:
        import libusb_package
    except ImportError:
        pass
    else:
        backend = libusb_package.get_libusb1_backend()
        if backend is not None:
            return backend
    raise LibusbMissingError(
        "libusb-1.0 was not found on this system; install it (apt install libusb-1.0-0, "
        "brew install libusb) or `pip install libusb-package`, which bundles it"
    )


def usb_error(exc: BaseException, doing: str) -> CameraError:
    """Map a pyusb/libusb error to the matching :class:`CameraError` subclass."""
    if isinstance(exc, CameraError):
        return exc
    code = getattr(exc, "errno", None)
    text = getattr(exc, "strerror", None) or str(exc)
    if isinstance(exc, usb.core.USBTimeoutError) or code == _errno.ETIMEDOUT:
        return DeviceTimeoutError(f"the camera did not answer while {doing} ({text}); "
                                  "check the cable and replug the camera", errno=code)
    if code == _errno.EACCES or code == _errno.EPERM:
        return DevicePermissionError(f"permission denied while {doing}: {text}; {UDEV_FIX}",
                                     errno=code)
    if code == _errno.ENODEV:
        return DeviceDisconnectedError(
            f"the camera was disconnected while {doing} ({text}); check the cable and "
            "the USB port, then start again", errno=code)
    if code == _errno.EBUSY:
        return DeviceBusyError(
            f"the camera is in use by another program while {doing} ({text}); close DV, "
            "jAER or a ROS driver that holds it, then try again", errno=code)
    if code == _errno.EPIPE:
        return DeviceStallError(f"the camera refused a request while {doing} (endpoint "
                                f"stall: {text})", errno=code)
    return DeviceIOError(f"USB error while {doing}: {text}", errno=code)


@dataclass(frozen=True)
class CameraInfo:
    """A camera found on the bus (what ``evpr-dataset devices`` lists).

    ``serial`` is None when the camera could not be opened to read it; ``problem`` then
    says why (typically missing permissions, with the udev fix).
    """

    vendor_id: int
    product_id: int
    serial: str | None
    bus: int | None
    address: int | None
    port_numbers: tuple[int, ...]
    speed: str
    firmware_version: int
    manufacturer: str | None = None
    product: str | None = None
    problem: str | None = None

    @property
    def model(self) -> str:
        """Human name of the USB controller family."""
        if self.product_id == k.PRODUCT_ID_FX3:
            return "DAVIS FX3 (DAVIS346 RED, USB 3)"
        return "DAVIS FX2 (DAVIS346 BLUE, USB 2)"

    @property
    def url(self) -> str:
        """The ``usb://`` URL that opens this camera."""
        return f"usb://{self.serial}" if self.serial else "usb://"

    @property
    def accessible(self) -> bool:
        """Whether the camera could be opened."""
        return self.problem is None

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form (ids as hex strings)."""
        d = asdict(self)
        d["vendor_id"] = f"0x{self.vendor_id:04X}"
        d["product_id"] = f"0x{self.product_id:04X}"
        d["port_numbers"] = list(self.port_numbers)
        d.update(model=self.model, url=self.url, accessible=self.accessible)
        return d


def _is_davis(dev: Any) -> bool:
    return int(dev.idVendor) == k.VENDOR_ID and int(dev.idProduct) in k.PRODUCT_IDS


def _describe(dev: Any) -> CameraInfo:
    serial: str | None = None
    problem: str | None = None
    manufacturer = product = None
    try:
        serial = dev.serial_number
        manufacturer = dev.manufacturer
        product = dev.product
    except ValueError:
        # pyusb's answer when the string descriptors cannot be read: no permission.
        problem = f"no permission to open the camera; {UDEV_FIX}"
    except usb.core.USBError as exc:
        problem = str(usb_error(exc, "reading the serial number"))
    finally:
        with contextlib.suppress(usb.core.USBError):
            usb.util.dispose_resources(dev)
    ports = tuple(int(p) for p in (getattr(dev, "port_numbers", None) or ()))
    return CameraInfo(
        vendor_id=int(dev.idVendor), product_id=int(dev.idProduct), serial=serial,
        bus=dev.bus, address=dev.address, port_numbers=ports,
        speed=_SPEEDS.get(dev.speed, "unknown"), firmware_version=int(dev.bcdDevice) & 0xFF,
        manufacturer=manufacturer, product=product, problem=problem,
    )


def _find(backend: Any) -> list[Any]:
    try:
        return list(usb.core.find(find_all=True, backend=backend, custom_match=_is_davis))
    except usb.core.NoBackendError as exc:  # pragma: no cover - default_backend checks first
        raise LibusbMissingError(str(exc)) from exc
    except usb.core.USBError as exc:
        raise usb_error(exc, "listing USB devices") from exc


def list_cameras(backend: Any = None) -> list[CameraInfo]:
    """Every DAVIS camera on the bus, with serial numbers where they can be read.

    ``backend`` is the pyusb backend to search (None: :func:`default_backend`).
    """
    return [_describe(dev) for dev in _find(backend or default_backend())]


@dataclass(frozen=True)
class DebugMessage:
    """A text message from the FX3's debug endpoint 0x81 (reference §2.2)."""

    code: int
    fx3_time: int
    text: str


class UsbTransport:
    """An opened, claimed camera: register access and bulk reads.

    Use :meth:`open` to get one; close it (or use ``with``) to release the interface.
    """

    def __init__(self, device: Any, info: CameraInfo) -> None:
        self._dev = device
        self.info = info
        self._closed = False
        self._buf = array.array("B")

    @classmethod
    def open(cls, serial: str | None = None, *, backend: Any = None) -> UsbTransport:
        """Open the first camera, or the one whose serial number is ``serial``."""
        devices = _find(backend or default_backend())
        if not devices:
            raise DeviceNotFoundError(
                "no DAVIS camera found (USB ID 152a:841a or 152a:841b); plug it in, check "
                "`lsusb`, and run `evpr-dataset devices`")
        found = [(dev, _describe(dev)) for dev in devices]
        if serial is None:
            candidates = found
        else:
            candidates = [(d, i) for d, i in found if i.serial is not None and (
                i.serial == serial or i.serial.lstrip("0") == serial.lstrip("0"))]
            if not candidates:
                readable = ", ".join(i.serial for _, i in found if i.serial) or "none"
                unreadable = [i.problem for _, i in found if i.problem and not i.serial]
                if unreadable and "permission" in unreadable[0]:
                    # The camera asked for may well be the one that could not be read: say
                    # so and give the fix, rather than "not found".
                    raise DevicePermissionError(
                        f"serial {serial!r} may be on a camera that could not be read "
                        f"(serials read: {readable}): {unreadable[0]}", errno=_errno.EACCES)
                raise DeviceNotFoundError(
                    f"no DAVIS camera with serial {serial!r}; serials found: {readable}"
                    + (f"; {len(unreadable)} camera(s) could not be read: {unreadable[0]}"
                       if unreadable else ""))
        usable = [(d, i) for d, i in candidates if i.problem is None]
        if not usable:
            problem = candidates[0][1].problem or "the camera cannot be opened"
            if "permission" in problem:
                raise DevicePermissionError(problem, errno=_errno.EACCES)
            raise DeviceIOError(problem)
        chosen = usable[0]
        dev, info = chosen
        transport = cls(dev, info)
        try:
            transport._claim()
        except BaseException:
            transport.close()
            raise
        return transport

    def _claim(self) -> None:
        dev = self._dev
        try:
            try:
                active = dev.get_active_configuration().bConfigurationValue
            except usb.core.USBError as exc:
                if getattr(exc, "errno", None) is not None:
                    raise
                active = 0  # pyusb: "Configuration not set"
            if active != k.CONFIGURATION:
                dev.set_configuration(k.CONFIGURATION)
            usb.util.claim_interface(dev, k.INTERFACE)
        except usb.core.USBError as exc:
            raise usb_error(exc, "claiming the camera's interface") from exc

    # -- context manager -------------------------------------------------------------------

    def __enter__(self) -> UsbTransport:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Release the interface and close the handle; calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        # An unplugged camera cannot be released; closing still frees the handle.
        with contextlib.suppress(usb.core.USBError, ValueError):
            usb.util.release_interface(self._dev, k.INTERFACE)
        with contextlib.suppress(usb.core.USBError):
            usb.util.dispose_resources(self._dev)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def _check(self) -> None:
        if self._closed:
            raise DeviceIOError("the camera connection is closed; open the camera again")

    # -- registers -------------------------------------------------------------------------

    def read_register(self, module: int, param: int) -> int:
        """Read one 32-bit FPGA register (0xBF IN, big-endian)."""
        self._check()
        try:
            data = self._dev.ctrl_transfer(k.REQUEST_TYPE_VENDOR_IN, k.VR_FPGA_CONFIG, module,
                                           param, 4, CONTROL_TIMEOUT_MS)
        except usb.core.USBError as exc:
            raise usb_error(exc, f"reading register {module}:{param}") from exc
        if len(data) != 4:
            raise DeviceIOError(f"register {module}:{param} read returned {len(data)} bytes, "
                                "expected 4; replug the camera")
        return int.from_bytes(bytes(data), "big")

    def write_register(self, module: int, param: int, value: int) -> None:
        """Write one 32-bit FPGA register (0xBF OUT, big-endian)."""
        self._check()
        try:
            n = self._dev.ctrl_transfer(k.REQUEST_TYPE_VENDOR_OUT, k.VR_FPGA_CONFIG, module,
                                        param, (value & 0xFFFFFFFF).to_bytes(4, "big"),
                                        CONTROL_TIMEOUT_MS)
        except usb.core.USBError as exc:
            raise usb_error(exc, f"writing register {module}:{param}") from exc
        if n != 4:
            raise DeviceIOError(f"register {module}:{param} write sent {n} of 4 bytes")

    def write_registers(self, entries: Sequence[tuple[int, int, int]]) -> None:
        """Write many registers with 0xC2 requests (at most 682 entries each), in order."""
        self._check()
        for lo in range(0, len(entries), k.MAX_MULTIPLE_ENTRIES):
            part = list(entries[lo: lo + k.MAX_MULTIPLE_ENTRIES])
            payload = encode_registers(part)
            try:
                n = self._dev.ctrl_transfer(k.REQUEST_TYPE_VENDOR_OUT,
                                            k.VR_FPGA_CONFIG_MULTIPLE, len(part), 0, payload,
                                            CONTROL_TIMEOUT_MS)
            except usb.core.USBError as exc:
                raise usb_error(exc, f"writing {len(part)} registers") from exc
            if n != len(payload):
                raise DeviceIOError(f"a 0xC2 request sent {n} of {len(payload)} bytes")

    # -- data ------------------------------------------------------------------------------

    def clear_halt(self) -> None:
        """Clear a halt on the data endpoint (done before every start)."""
        self._check()
        try:
            self._dev.clear_halt(k.EP_DATA_IN)
        except usb.core.USBError as exc:
            raise usb_error(exc, "clearing the data endpoint") from exc

    def read_data(self, size: int, timeout_ms: int) -> bytes:
        """One bulk read on 0x82: up to ``size`` bytes; ``b""`` when nothing came in time."""
        self._check()
        if len(self._buf) != size:
            self._buf = array.array("B", bytes(size))
        try:
            n = self._dev.read(k.EP_DATA_IN, self._buf, timeout_ms)
        except usb.core.USBTimeoutError:
            return b""
        except usb.core.USBError as exc:
            if getattr(exc, "errno", None) == _errno.ETIMEDOUT:
                return b""
            raise usb_error(exc, "reading event data") from exc
        return memoryview(self._buf)[:n].tobytes()

    def open_stream(self, size: int, transfers: int) -> BulkStream:
        """Keep ``transfers`` bulk reads of ``size`` bytes in flight on 0x82 (libcaer's way).

        See :mod:`evpr_dataset.davis.usb_stream`; ``transfers=1`` reads one at a time.
        """
        # Imported here: usb_stream builds on this module's error mapping.
        from evpr_dataset.davis.usb_stream import open_stream

        self._check()
        return open_stream(self._dev, self, size, transfers)

    def read_debug(self, timeout_ms: int = 100) -> DebugMessage | None:
        """One FX3 debug message from 0x81, or None when none came in time."""
        self._check()
        try:
            data = bytes(self._dev.read(k.EP_DEBUG_IN, 64, timeout_ms))
        except usb.core.USBTimeoutError:
            return None
        except usb.core.USBError as exc:
            raise usb_error(exc, "reading the debug endpoint") from exc
        if len(data) < 7 or data[0] != 0:
            return DebugMessage(-1, 0, data.hex())
        return DebugMessage(data[1], int.from_bytes(data[2:6], "little"),
                            data[6:].decode("ascii", "replace"))
