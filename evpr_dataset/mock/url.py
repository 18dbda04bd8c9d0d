"""``mock://`` device URLs: a mocked DAVIS346 with a scene, faults and an identity.

``mock://[SERIAL]?scene=NAME&seed=N&speed=X&<device options>&<scene options>``

Device options (everything else goes to the scene):

* ``scene`` (default ``bars``), ``seed`` (0), ``speed`` (device seconds per wall second;
  0 = as fast as the host reads; default 1, or what ``realtime=`` asks for);
* ``process`` (1 = the camera's chip runs in a child process, as a real camera's runs
  outside the host; the default for a real-time camera on the wall clock where the
  platform can fork; 0 = in this process, which is what virtual time and injected clocks
  use);
* ``loop_s`` (seconds, 0 = off): render that much of the stream once (rounded up to whole
  timestamp wraps of 32.768 ms) and replay it, so that the mock itself costs the host
  almost nothing (throughput tests of the host side; the content repeats);
* identity: ``serial``, ``firmware``, ``logic``, ``patch``, ``chip``, ``imu_type``,
  ``color`` (colour filter), ``aps_orientation``, ``imu_orientation``, ``usb2`` (1 =
  high speed), ``fx2`` (1 = the FX2 product ID 0x841B), ``master``, ``ba_filter`` (1 =
  apply the background-activity and refractory filters the host configures; the pixel
  mask and ROI always apply);
* faults: ``access_denied``, ``busy``, ``disconnect_after`` (bulk reads), ``stall_every``,
  ``timeout_every``, ``short_reads``, ``odd_reads``, ``garbage`` (random words per
  second), ``wrap_storm`` (extra wrap words per second), ``reset_storm`` (device-side
  timestamp resets per second);
* ``transfers`` (1 to 64; default the driver's 8): bulk transfers the driver keeps in
  flight, as for ``usb://?transfers=N``;
* ``sync`` (a name): plug the camera into that sync cable; the first camera on it is the
  timestamp master, later ones its slaves (:mod:`evpr_dataset.mock.sync`).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.device import Davis346
from evpr_dataset.davis.transport import UsbTransport
from evpr_dataset.davis.urls import DeviceUrl, register_url_scheme, take_transfers
from evpr_dataset.mock.backend import MockUsbBackend
from evpr_dataset.mock.camera import MockCamera
from evpr_dataset.mock.clock import MockClock
from evpr_dataset.mock.faults import Faults
from evpr_dataset.mock.process import ProcessCamera, process_mode_available
from evpr_dataset.mock.registers import MockIdentity
from evpr_dataset.mock.registry import MockError, SceneOptions, make_scene
from evpr_dataset.mock.stream_loop import loop_length_us
from evpr_dataset.mock.sync import cable
from evpr_dataset.samples import Scene


def _no_sleep(seconds: float) -> None:
    """Skip the start sequence's waits: a simulated camera settles instantly."""


def mock_camera_from_url(url: DeviceUrl, *, realtime: bool | None = None,
                         clock: MockClock | None = None) -> MockCamera:
    """Build the :class:`MockCamera` a parsed ``mock://`` URL describes."""
    return _camera_and_mode(url, realtime=realtime, clock=clock)[0]


def mock_device_from_url(url: DeviceUrl, *, realtime: bool | None = None,
                         clock: MockClock | None = None) -> MockCamera | ProcessCamera:
    """Build the mocked camera a ``mock://`` URL describes (in a child process if asked)."""
    camera, in_process = _camera_and_mode(url, realtime=realtime, clock=clock)
    return camera if in_process else ProcessCamera(camera)


def _camera_and_mode(url: DeviceUrl, *, realtime: bool | None,
                     clock: MockClock | None) -> tuple[MockCamera, bool]:
    opts = SceneOptions("mock://", url.options)
    scene_name = opts.get_str("scene", "bars")
    seed = opts.get_int("seed", 0, minimum=0)
    default_speed = 1.0 if realtime in (None, True) else 0.0
    speed = opts.get_float("speed", default_speed, unit="x real time", minimum=0, maximum=1e6)
    loop_s = opts.get_float("loop_s", 0.0, unit="s", minimum=0, maximum=600)
    can_fork = speed > 0 and clock is None and process_mode_available()
    sync = opts.get_str("sync", "")
    # Cameras on one sync cable share a clock, which only cameras in one process can.
    in_child = opts.get_bool("process", can_fork and not sync)
    if in_child and sync:
        raise MockError("sync= connects cameras in this process; leave process out or set "
                        "process=0")
    if in_child and not can_fork:
        raise MockError("process=1 needs a real-time mock (speed > 0) on the wall clock, on "
                        "a platform that can fork; leave process out or set process=0")
    serial = url.target or opts.get_str("serial", "00000001")
    if len(serial) > k.SERIAL_MAX_CHARS or not serial.isascii():
        raise MockError(f"mock serial {serial!r} must be at most {k.SERIAL_MAX_CHARS} ASCII "
                        "characters")
    identity = MockIdentity(
        serial=serial,
        product_id=k.PRODUCT_ID_FX2 if opts.get_bool("fx2", False) else k.PRODUCT_ID_FX3,
        firmware=opts.get_int("firmware", -1, minimum=-1, maximum=255),
        logic_version=opts.get_int("logic", 18, minimum=0, maximum=31),
        logic_patch=opts.get_int("patch", 1, minimum=0, maximum=7),
        chip_id=opts.get_int("chip", 5, minimum=0, maximum=15),
        imu_type=opts.get_int("imu_type", 1, minimum=0, maximum=2),
        color_filter=opts.get_int("color", 0, minimum=0, maximum=8),
        aps_orientation=opts.get_int("aps_orientation", 4, minimum=0, maximum=7),
        imu_orientation=opts.get_int("imu_orientation", 0, minimum=0, maximum=7),
        superspeed=not opts.get_bool("usb2", False),
        is_master=opts.get_bool("master", True),
        activity_filter=opts.get_bool("ba_filter", False),
    )
    if identity.firmware < 0:
        identity = dataclasses.replace(identity,
                                       firmware=k.REQUIRED_FIRMWARE[identity.product_id])
    faults = Faults(
        access_denied=opts.get_bool("access_denied", False),
        busy=opts.get_bool("busy", False),
        disconnect_after_reads=opts.get_int("disconnect_after", -1, minimum=-1),
        stall_every=opts.get_int("stall_every", 0, minimum=0),
        timeout_every=opts.get_int("timeout_every", 0, minimum=0),
        short_reads=opts.get_bool("short_reads", False),
        odd_reads=opts.get_bool("odd_reads", False),
        garbage_per_s=opts.get_float("garbage", 0.0, unit="words/s", minimum=0),
        wrap_storm_per_s=opts.get_float("wrap_storm", 0.0, unit="words/s", minimum=0),
        reset_storm_per_s=opts.get_float("reset_storm", 0.0, unit="resets/s", minimum=0),
    )
    if faults.disconnect_after_reads is not None and faults.disconnect_after_reads < 0:
        faults = dataclasses.replace(faults, disconnect_after_reads=None)
    scene_options = {key: url.options[key] for key in url.options
                     if key not in set(opts._known)}
    scene: Scene = make_scene(scene_name, scene_options, seed=seed)
    camera = MockCamera(scene, identity=identity, faults=faults, seed=seed, speed=speed,
                        clock=clock, loop_us=loop_length_us(loop_s) if loop_s else None)
    if sync:
        camera.cable = cable(sync)
        camera.cable.connect(camera)
    return camera, not in_child


def open_mock(camera: MockCamera | ProcessCamera, *, url: str = "mock://",
              serial: str | None = None, **options: Any) -> Davis346:
    """Open a :class:`Davis346` on ``camera`` through :class:`MockUsbBackend`.

    A camera with ``speed = 0`` runs as fast as it is read: the start sequence's waits are
    skipped and a full queue makes the reader wait instead of dropping data.  A finite
    scene ends the stream when it is over (:attr:`Davis346.stream_ended`).  A
    :class:`ProcessCamera`'s child process ends when the camera is closed.  ``serial``
    opens the camera the way ``usb://SERIAL`` does (by its serial number); by default it
    is opened as the first camera, as ``usb://`` does, so errors speak of no serial the
    caller never gave.
    """
    backend = MockUsbBackend(camera)
    on_close = camera.shutdown if isinstance(camera, ProcessCamera) else None
    try:
        transport = UsbTransport.open(serial, backend=backend)
    except BaseException:
        if on_close is not None:
            on_close()
        raise
    free_running = camera.speed == 0
    options.setdefault("sleep", _no_sleep if free_running else time.sleep)
    options.setdefault("block_when_full", free_running)
    options.setdefault("end_of_stream", lambda: camera.scene_over)
    options.setdefault("on_close", on_close)
    return Davis346(transport, url=url, **options)


def _open(url: DeviceUrl, options: dict[str, Any]) -> Davis346:
    url = take_transfers(url, options)
    realtime = options.pop("realtime", None)
    clock = options.pop("clock", None)
    options.pop("backend", None)
    camera = mock_device_from_url(url, realtime=realtime, clock=clock)
    asked = url.target or url.options.get("serial")  # only a serial the URL names
    return open_mock(camera, url=url.text, serial=asked or None, **options)


def register_mock_scheme() -> None:
    """Make :func:`evpr_dataset.davis.open_device` open ``mock://`` URLs."""
    register_url_scheme("mock", _open)
