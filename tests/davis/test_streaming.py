"""While a camera streams, its reader thread gets the interpreter back quickly."""

from __future__ import annotations

import gc
import sys

from evpr_dataset.davis import DeviceConfig
from evpr_dataset.davis.streaming import SWITCH_INTERVAL_S, streaming_cameras
from tests.davis.mockutil import camera, device


def test_streaming_cuts_the_switch_interval_and_freezes_the_collector() -> None:
    before = sys.getswitchinterval()
    frozen_before = gc.get_freeze_count()
    with device() as cam:
        cam.configure(DeviceConfig(aps=False, imu=False))
        cam.start()
        try:
            assert sys.getswitchinterval() <= SWITCH_INTERVAL_S < before
            assert gc.get_freeze_count() > frozen_before
        finally:
            cam.stop()
        assert sys.getswitchinterval() == before
        assert gc.get_freeze_count() == frozen_before
        # Stopping twice, or closing a stopped camera, changes nothing more.
        cam.stop()
    assert sys.getswitchinterval() == before and streaming_cameras() == 0


def test_two_cameras_share_the_settings_until_the_last_stops() -> None:
    before = sys.getswitchinterval()
    with device(camera(serial="00000001")) as a, device(camera(serial="00000002")) as b:
        for cam in (a, b):
            cam.configure(DeviceConfig(aps=False, imu=False))
            cam.start()
        a.stop()
        assert sys.getswitchinterval() <= SWITCH_INTERVAL_S  # b still streams
        b.stop()
    assert sys.getswitchinterval() == before and streaming_cameras() == 0


def test_a_camera_closed_while_streaming_restores_them() -> None:
    before = sys.getswitchinterval()
    with device() as cam:
        cam.configure(DeviceConfig(aps=False, imu=False))
        cam.start()
    assert sys.getswitchinterval() == before and streaming_cameras() == 0
