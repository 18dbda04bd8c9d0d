"""While a camera streams, nothing keeps its reader thread from the interpreter for long."""

from __future__ import annotations

import gc
import sys

import numpy as np
import pytest

from evpr_dataset.davis import DeviceConfig, DeviceDisconnectedError
from evpr_dataset.davis import device as device_module
from evpr_dataset.davis.decoder import Decoder
from evpr_dataset.davis.device import _Queue
from evpr_dataset.davis.encoder import Encoder, FrameToEncode
from evpr_dataset.davis.streaming import SWITCH_INTERVAL_S, streaming_cameras
from evpr_dataset.davis.words import StreamLayout
from evpr_dataset.events import EVENT_DTYPE, join_events
from evpr_dataset.mock import Faults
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


def _stream(layout: StreamLayout) -> bytes:
    """A word stream of events and one frame, as the camera would send it."""
    rng = np.random.default_rng(7)
    ev = np.zeros(60_000, dtype=EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(0, 400_000, ev.size))
    ev["x"] = rng.integers(0, 346, ev.size)
    ev["y"] = rng.integers(0, 260, ev.size)
    ev["p"] = rng.integers(0, 2, ev.size)
    img = (rng.integers(0, 1024, (260, 346)) << 6).astype(np.uint16)
    frame = FrameToEncode(img, 100_000, 101_000, 105_000, 106_000, exposure_cycles=400)
    enc = Encoder(layout)
    words = np.concatenate([enc.reset(), enc.encode(ev, frames=[frame], until_us=500_000)])
    return words.astype("<u2").tobytes()


def test_a_decoder_behind_catches_up_in_bounded_batches_with_the_same_output(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(device_module, "DECODE_BATCH_BYTES", 96 * 1024)
    monkeypatch.setattr(device_module, "DECODE_PIECE_BYTES", 16 * 1024)
    with device() as cam:
        layout = cam.info.layout
        raw = _stream(layout)
        # Transfers as a camera cuts them: short and odd ones, full ones, one very long.
        sizes = [1, 513, 4096, 7, 131072, 2048, 300_000, 999, 65536]
        pending, lo, i = [], 0, 0
        while lo < len(raw):
            n = sizes[i % len(sizes)]
            pending.append((float(i), i, raw[lo: lo + n]))
            lo, i = lo + n, i + 1
        cam._decoder = Decoder(layout, wait_for_reset=True)
        cam._queue = _Queue(10_000)
        cam._enqueue(pending, len(raw))  # all of it at once: the decoder was behind
        items = list(cam._queue.items)
    assert sum(it.transfers for it in items) == len(pending)
    assert sum(it.bytes for it in items) == len(raw)
    # Every batch is bounded (a single longer transfer is a batch of its own).
    assert len(items) > 1
    assert all(it.bytes <= 96 * 1024 or it.transfers == 1 for it in items)
    whole = Decoder(layout, wait_for_reset=True).decode(raw)
    events = join_events([it.decoded.events for it in items if it.decoded.events.size])
    assert np.array_equal(events, whole.events) and events.size == 60_000
    frames = [f for it in items for f in it.decoded.frames]
    assert len(frames) == len(whole.frames) == 1
    assert np.array_equal(frames[0].image, whole.frames[0].image)
    assert items[-1].decoded.end_time_us == whole.end_time_us


def test_an_unplugged_camera_restores_them_when_stopped() -> None:
    before = sys.getswitchinterval()
    mc = camera(faults=Faults(disconnect_after_reads=5))
    with device(mc) as cam:
        cam.configure(DeviceConfig(aps=False, imu=False))
        cam.start()
        with pytest.raises(DeviceDisconnectedError):
            while True:
                cam.read(timeout_s=2.0)
        assert not cam.running
        cam.stop()
        assert sys.getswitchinterval() == before and streaming_cameras() == 0
