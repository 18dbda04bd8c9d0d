"""The mocked DAVIS346, shipped with the package (DESIGN §5).

:class:`MockUsbBackend` is a real ``usb.backend.IBackend``: the driver finds, opens and
streams from a :class:`MockCamera` through pyusb exactly as from hardware.  The camera
encodes a :class:`~evpr_dataset.samples.Scene` with the driver's own protocol encoder, so
the real decoder runs; faults (access denied, busy, disconnects, stalls, short and odd
reads, garbage words, wrap and reset storms, version mismatches) are injected on request.

Open one by URL once this package is imported::

    import evpr_dataset.mock  # registers mock://
    from evpr_dataset.davis import open_device

    cam = open_device("mock://?scene=bars&seed=1&rate=2e6&speed=0")

or from a scene object::

    from evpr_dataset.mock import MockCamera, open_mock
    cam = open_mock(MockCamera(my_scene, speed=0))

Plug in new scenes with :func:`register_scene` (see :mod:`evpr_dataset.mock.registry`).
"""

from __future__ import annotations

from evpr_dataset.mock.backend import MockUsbBackend
from evpr_dataset.mock.camera import ControlRecord, MockCamera
from evpr_dataset.mock.clock import ManualClock, MockClock, WallClock
from evpr_dataset.mock.faults import Faults
from evpr_dataset.mock.process import ProcessCamera, process_mode_available
from evpr_dataset.mock.registers import MockIdentity
from evpr_dataset.mock.registry import (
    MockError,
    SceneFactory,
    SceneOptions,
    available_scenes,
    make_scene,
    register_scene,
)
from evpr_dataset.mock.scenes import (
    ReplayScene,
    SyntheticConfig,
    SyntheticScene,
    register_builtin_scenes,
)
from evpr_dataset.mock.url import (
    mock_camera_from_url,
    mock_device_from_url,
    open_mock,
    register_mock_scheme,
)

register_builtin_scenes()
register_mock_scheme()

__all__ = [
    "ControlRecord", "Faults", "ManualClock", "MockCamera", "MockClock", "MockError",
    "MockIdentity", "MockUsbBackend", "ProcessCamera", "ReplayScene", "SceneFactory",
    "SceneOptions",
    "SyntheticConfig", "SyntheticScene", "WallClock", "available_scenes", "make_scene",
    "mock_camera_from_url", "mock_device_from_url", "open_mock", "process_mode_available",
    "register_scene",
]
