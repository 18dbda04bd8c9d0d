"""The mocked camera's chip in a child process, its producer thread, and rendered loops."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import usb.core

from evpr_dataset.davis import DeviceConfig, capture, open_device
from evpr_dataset.davis import constants as k
from evpr_dataset.davis.decoder import Decoder
from evpr_dataset.davis.errors import CameraError
from evpr_dataset.davis.words import RESET_WORD
from evpr_dataset.mock import (
    Faults,
    MockCamera,
    MockError,
    ProcessCamera,
    SyntheticConfig,
    SyntheticScene,
    open_mock,
    process_mode_available,
)
from evpr_dataset.mock.stream_loop import LOOP_STEP_US, loop_length_us, render_loop
from evpr_dataset.recording import RecordingReader, RecordingWriter

from .test_camera import _start, opened, write_reg

M = k.Module
WRAP = k.TIMESTAMP_WRAP_US
needs_fork = pytest.mark.skipif(not process_mode_available(), reason="needs fork()")


def scene(rate: float = 3e5, **kw: object) -> SyntheticScene:
    return SyntheticScene(SyntheticConfig(edge_rate_hz=rate, noise_rate_hz=1e4, **kw),  # type: ignore[arg-type]
                          seed=3)


def record(cam: object, path: Path, seconds: float) -> tuple[object, np.ndarray]:
    with open_mock(cam) as dev:  # type: ignore[arg-type]
        dev.configure(DeviceConfig())
        with RecordingWriter(path, overwrite=True) as rec:
            dev.start()
            result = capture(dev, rec, duration_s=seconds)
    with RecordingReader(path) as r:
        return result, r.read_events()


# -- the child process ---------------------------------------------------------------------


@needs_fork
def test_a_real_time_mock_url_runs_its_chip_in_a_child_process(tmp_path: Path) -> None:
    with open_device("mock://?scene=bars&seed=1&rate=2e5") as cam:
        children = [c for c in cam.transport._dev._ctx.backend.cameras]
        assert isinstance(children[0], ProcessCamera)
        proc = children[0]._process
        assert proc.is_alive()
        cam.configure(DeviceConfig())
        with RecordingWriter(tmp_path / "p.mcap") as rec:
            cam.start()
            result = capture(cam, rec, duration_s=0.5)
    assert not proc.is_alive()  # closing the camera ends its process
    assert result.stop_reason == "duration" and result.events > 50_000
    assert result.dropped_events == 0 and result.device_dropped_events == 0
    assert result.decoder.garbled_words == 0 and result.frames >= 10


@needs_fork
def test_virtual_time_and_injected_clocks_stay_in_process() -> None:
    with open_device("mock://?scene=bars&speed=0") as cam:
        assert isinstance(cam.transport._dev._ctx.backend.cameras[0], MockCamera)
    with pytest.raises(MockError, match="process=1 needs a real-time mock"):
        open_device("mock://?scene=bars&speed=0&process=1")
    with pytest.raises(MockError, match="must run in real time"):
        ProcessCamera(MockCamera(scene(), speed=0.0))


@needs_fork
def test_errors_in_the_child_reach_the_driver_as_usb_errors() -> None:
    with pytest.raises(CameraError, match="setup-udev"):
        open_device("mock://?scene=bars&access_denied=1")
    pc = ProcessCamera(MockCamera(scene(), speed=1.0))
    try:
        with pytest.raises(usb.core.USBError) as err:
            pc.bulk_read(1024, 10)  # not opened
        assert err.value.errno == 5
        pc.open()
        pc.set_configuration(1)
        pc.claim(0)
        with pytest.raises(usb.core.USBTimeoutError):
            pc.bulk_read(1024, 10)  # nothing streams yet
        assert pc.register(M.SYSINFO, 0) == 18 and pc.connected
    finally:
        pc.shutdown()
    assert not pc.connected
    with pytest.raises(usb.core.USBError, match="process has ended") as gone:
        pc.register(M.SYSINFO, 0)
    assert gone.value.errno == 19


@needs_fork
def test_a_disconnect_in_the_child_finishes_the_recording(tmp_path: Path) -> None:
    result, events = record(ProcessCamera(MockCamera(scene(), speed=1.0, faults=_faults(15))),
                            tmp_path / "pulled.mcap", 5.0)
    assert result.stop_reason == "disconnected"  # type: ignore[attr-defined]
    assert events.size > 0 and np.all(np.diff(events["t"].astype(np.int64)) >= 0)


def _faults(reads: int) -> Faults:
    return Faults(disconnect_after_reads=reads)


@needs_fork
def test_ctrl_c_is_the_recorders_not_the_cameras() -> None:
    pc = ProcessCamera(MockCamera(scene(), speed=1.0))
    try:
        assert pc.pid is not None
        os.kill(pc.pid, signal.SIGINT)
        time.sleep(0.2)
        assert pc.connected and pc.register(M.SYSINFO, 0) == 18
    finally:
        pc.shutdown()


# -- the producer thread (in this process) -------------------------------------------------


def test_the_producer_thread_streams_on_the_clock(tmp_path: Path) -> None:
    cam = MockCamera(scene(), speed=1.0)
    cam.start_pump()
    assert cam.pumped
    t0 = time.monotonic()
    result, events = record(cam, tmp_path / "pump.mcap", 0.6)
    assert time.monotonic() - t0 >= 0.55  # real time
    assert result.device_dropped_events == 0  # type: ignore[attr-defined]
    assert 0.6 * 2.5e5 < events.size < 0.6 * 4.5e5
    cam.stop_pump()
    assert not cam.pumped
    with pytest.raises(MockError, match="real-time camera"):
        MockCamera(scene(), speed=0.0).start_pump()


def test_the_producer_thread_drops_dvs_events_the_host_leaves_too_long() -> None:
    cam = MockCamera(scene(rate=4e6), speed=1.0)
    cam.start_pump()
    try:
        dev = opened(cam)
        write_reg(dev, M.MUX, 5, 1)  # DROP_DVS_ON_TRANSFER_STALL
        _start(dev, (M.DVS, 3))
        dec = Decoder()
        dec.decode(bytes(dev.read(0x82, 1 << 16, 200)))
        time.sleep(0.5)  # the host stops reading
        assert cam.dvs_dropped > 0
        for _ in range(20):
            dec.decode(bytes(dev.read(0x82, 1 << 20, 200)))
        assert dec.stats.garbled_words == 0 and dec.stats.non_monotonic_timestamps == 0
    finally:
        cam.stop_pump()


# -- rendered loops ------------------------------------------------------------------------


def test_loop_lengths_are_whole_wraps() -> None:
    assert loop_length_us(1.0) == 31 * WRAP  # 1.015808 s
    assert loop_length_us(1e-6) == WRAP
    with pytest.raises(MockError, match="must be > 0"):
        loop_length_us(0)
    with pytest.raises(MockError, match="whole number of timestamp wraps"):
        MockCamera(scene(), loop_us=10_000)
    with pytest.raises(MockError, match="without an end"):
        MockCamera(scene(duration_us=500_000), loop_us=WRAP)
    assert MockCamera(scene(), loop_us=WRAP).step_us == LOOP_STEP_US


def _configured(**kw: object) -> MockCamera:
    cam = MockCamera(scene(rate=1e6), **kw)  # type: ignore[arg-type]
    dev = opened(cam)
    _start(dev, (M.DVS, k.Dvs.RUN), (M.APS, k.Aps.RUN), (M.IMU, k.Imu.RUN_ACCELEROMETER),
           (M.IMU, k.Imu.RUN_GYROSCOPE))
    return cam


def test_a_rendered_loop_decodes_as_a_continuing_stream() -> None:
    loop = render_loop(_configured(), 8 * WRAP)
    assert loop.steps == 32 and loop.events > 200_000
    dec = Decoder()
    dec.decode(np.array([RESET_WORD], dtype=np.uint16).tobytes())  # a timestamp reset
    passes = [dec.decode(loop.words) for _ in range(3)]
    s = dec.stats
    assert s.garbled_words == 0 and s.non_monotonic_timestamps == 0
    assert s.incomplete_frames == 0 and s.aps_anomalies == 0 and s.imu_anomalies == 0
    a, b, c = (p.events for p in passes)
    assert a.size == b.size == c.size == loop.events
    for later, n in ((b, 1), (c, 2)):
        assert np.array_equal(later["t"], a["t"] + n * loop.length_us)
        assert np.array_equal(later[["x", "y", "p"]], a[["x", "y", "p"]])
    assert len(passes[0].frames) == len(passes[2].frames) > 3
    assert passes[1].imu.size == passes[0].imu.size > 200


def test_a_loop_step_without_dvs_leaves_out_exactly_its_events() -> None:
    loop = render_loop(_configured(), 2 * WRAP)
    dec_full, dec_free = Decoder(), Decoder()
    for d in (dec_full, dec_free):
        d.decode(np.array([RESET_WORD], dtype=np.uint16).tobytes())
    dropped = 0
    for i in range(loop.steps):
        full, n = loop.step(i, drop_dvs=False)
        free, m = loop.step(i, drop_dvs=True)
        assert (n == m and len(free) < len(full)) or n == 0
        dropped += m
        got_full = dec_full.decode(full)
        got_free = dec_free.decode(free)
        assert got_full.events.size == n and got_free.events.size == 0
        assert got_free.imu.size == got_full.imu.size
    assert dropped == loop.events and dec_free.stats.garbled_words == 0


def test_a_looping_camera_repeats_its_stream_exactly(tmp_path: Path) -> None:
    cam = MockCamera(scene(rate=5e5), speed=0.0, loop_us=4 * WRAP)
    result, events = record(cam, tmp_path / "loop.mcap", 0.9)
    assert result.decoder.non_monotonic_timestamps == 0  # type: ignore[attr-defined]
    assert result.decoder.incomplete_frames == 0  # type: ignore[attr-defined]
    t = events["t"].astype(np.int64)
    length = 4 * WRAP
    # Passes start on a wrap of device time; find the first pass from the first event.
    first = t[0] - (t[0] - t[0] % WRAP) % WRAP
    one = events[(t >= first) & (t < first + length)]
    two = events[(t >= first + length) & (t < first + 2 * length)]
    assert one.size > 50_000 and one.size == two.size
    assert np.array_equal(two["t"].astype(np.int64), one["t"].astype(np.int64) + length)
    assert np.array_equal(two[["x", "y", "p"]], one[["x", "y", "p"]])


def test_a_configuration_change_renders_the_loop_again() -> None:
    cam = _configured(speed=0.0, loop_us=2 * WRAP)
    dev = opened(cam)
    dec = Decoder()
    while cam.device_time_us() < 200_000:
        dec.decode(bytes(dev.read(0x82, 1 << 18, 100)))
    first = cam._loop
    assert first is not None
    write_reg(dev, M.APS, k.Aps.EXPOSURE, 9000)
    while cam.device_time_us() < 400_000:
        dec.decode(bytes(dev.read(0x82, 1 << 18, 100)))
    assert cam._loop is not None and cam._loop is not first
    write_reg(dev, M.DVS, k.Dvs.RUN, 0)  # DVS off: the new loop has no events
    got = 0
    while cam.device_time_us() < 600_000:
        got = dec.decode(bytes(dev.read(0x82, 1 << 18, 100))).events.size
    assert got == 0 and cam._loop is not None and cam._loop.events == 0
    assert dec.stats.non_monotonic_timestamps == 0 and dec.stats.garbled_words == 0


@needs_fork
def test_a_looping_url_keeps_up_in_real_time(tmp_path: Path) -> None:
    with open_device("mock://?scene=bars&seed=1&rate=1e6&loop_s=0.2") as cam:
        cam.configure(DeviceConfig())
        with RecordingWriter(tmp_path / "l.mcap") as rec:
            cam.start()
            result = capture(cam, rec, duration_s=1.5)
    assert result.device_dropped_events == 0 and result.dropped_events == 0
    assert result.events > 0.5e6 and result.decoder.non_monotonic_timestamps == 0
