"""The mocked camera's chip in a child process, its producer thread, and rendered loops."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
import usb.core

from evpr_dataset.davis import CaptureResult, DeviceConfig, capture, open_device
from evpr_dataset.davis import constants as k
from evpr_dataset.davis.capture import CAPTURE_METADATA, DEVICE_METADATA
from evpr_dataset.davis.decoder import Decoder
from evpr_dataset.davis.errors import CameraError
from evpr_dataset.davis.words import RESET_WORD
from evpr_dataset.events import EventArray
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
from evpr_dataset.mock.process import ProcessStream
from evpr_dataset.mock.stream_loop import LOOP_STEP_US, loop_length_us, render_loop
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import Frame, RecordingStats

from .test_camera import _start, opened, write_reg

M = k.Module
WRAP = k.TIMESTAMP_WRAP_US
needs_fork = pytest.mark.skipif(not process_mode_available(), reason="needs fork()")


def scene(rate: float = 3e5, **kw: object) -> SyntheticScene:
    return SyntheticScene(SyntheticConfig(edge_rate_hz=rate, noise_rate_hz=1e4, **kw),  # type: ignore[arg-type]
                          seed=3)


def record(cam: MockCamera | ProcessCamera, path: Path, seconds: float
           ) -> tuple[CaptureResult, EventArray]:
    with open_mock(cam) as dev:
        dev.configure(DeviceConfig())
        with RecordingWriter(path, overwrite=True) as rec:
            dev.start()
            result = capture(dev, rec, duration_s=seconds)
    with RecordingReader(path) as r:
        return result, r.read_events()


# -- real time without depending on the machine's speed -------------------------------------
#
# A real-time mock runs on the wall clock, so what a loaded host keeps up with varies; how
# fast the pipeline is, is benchmarks/record_mock.py's to measure.  These tests make the
# host fall behind on purpose, wait for the drop rather than for a time, and check that
# whatever is lost is counted, and reported the same in the result and the recording.

WAIT_S = 60.0
"""How long a test waits for something that must happen (only a hang takes this long)."""


def _wait_for(what: str, value: Callable[[], int]) -> int:
    """Poll ``value()`` until it is non-zero and return it; fail after :data:`WAIT_S`."""
    deadline = time.monotonic() + WAIT_S
    while not (got := value()):
        if time.monotonic() > deadline:
            pytest.fail(f"waited {WAIT_S:.0f} s for {what}")
        time.sleep(0.005)
    return got


class _Sink:
    """A RecordingWriter whose first write of events calls ``hold()`` first (a host that
    falls behind: the capture loop reads nothing meanwhile); notes its last event time."""

    def __init__(self, rec: RecordingWriter, hold: Callable[[], None] = lambda: None) -> None:
        self.rec = rec
        self.hold: Callable[[], None] | None = hold
        self.last_t = 0

    def write_events(self, events: EventArray) -> None:
        if self.hold is not None:
            hold, self.hold = self.hold, None
            hold()
        self.rec.write_events(events)
        self.last_t = int(events["t"][-1])

    def write_frame(self, image: Frame) -> None:
        self.rec.write_frame(image)

    def write_imu(self, samples: npt.NDArray[np.void]) -> None:
        self.rec.write_imu(samples)

    def write_special(self, specials: npt.NDArray[np.void]) -> None:
        self.rec.write_special(specials)

    def write_stats(self, stats: RecordingStats) -> None:
        self.rec.write_stats(stats)

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        self.rec.set_metadata(name, data)


def _reported(result: CaptureResult, path: Path) -> EventArray:
    """Check the recording reports what the capture did, drops included; return its events."""
    with RecordingReader(path) as r:
        s = r.summary()
        assert s.complete and s.events == result.events
        assert s.frames == result.frames and s.imu_samples == result.imu_samples
        capture_meta = r.metadata[CAPTURE_METADATA]
        for name in ("stop_reason", "events", "dropped_transfers", "dropped_bytes",
                     "dropped_events", "device_dropped_events"):
            assert capture_meta[name] == getattr(result, name), name
        device_meta = r.metadata[DEVICE_METADATA]
        assert device_meta["device_statistics"]["dvs_dropped"] == result.device_dropped_events
        # /evpr/stats: the words dropped on the host, second by second, add up to the total
        assert 2 * sum(st.dropped_words for st in r.iter_stats()) == result.dropped_bytes
        events = r.read_events()
    assert np.all(np.diff(events["t"].astype(np.int64)) >= 0)
    assert result.decoder.garbled_words == 0 and result.decoder.non_monotonic_timestamps == 0
    return events


# -- the child process ---------------------------------------------------------------------


@needs_fork
def test_a_real_time_mock_url_runs_its_chip_in_a_child_process(tmp_path: Path) -> None:
    # A two-transfer queue and a capture loop that stops reading until it overflows: the
    # transfers dropped on the host are counted, whatever else the machine is doing.
    with open_device("mock://?scene=bars&seed=1&rate=2e5", queue_transfers=2) as cam:
        children = [c for c in cam.transport._dev._ctx.backend.cameras]
        assert isinstance(children[0], ProcessCamera)
        proc = children[0]._process
        assert proc.is_alive()
        cam.configure(DeviceConfig())

        def fall_behind() -> None:
            _wait_for("the driver's queue to overflow", lambda: cam._queue.dropped_transfers)

        with RecordingWriter(tmp_path / "p.mcap") as rec:
            cam.start()
            result = capture(cam, _Sink(rec, fall_behind), duration_s=0.5)
    assert not proc.is_alive()  # closing the camera ends its process
    assert result.stop_reason == "duration" and result.duration_s == 0.5
    assert result.dropped_transfers > 0 and result.dropped_bytes > 0
    assert result.dropped_events > 0
    events = _reported(result, tmp_path / "p.mcap")
    assert events.size == result.events > 0 and result.frames > 0
    # Every event of the 0.5 s was either recorded or counted as lost (~100,000 in all).
    lost = result.dropped_events + result.device_dropped_events
    assert result.events + lost > 50_000


class _StallingCamera(ProcessCamera):
    """A camera in a child process whose bulk reads wait while ``reads`` is clear."""

    def __init__(self, camera: MockCamera) -> None:
        super().__init__(camera)
        self.reads = threading.Event()
        self.reads.set()

    def bulk_read_into(self, buffer: memoryview, timeout_ms: int) -> int:
        self.reads.wait()
        return super().bulk_read_into(buffer, timeout_ms)

    def open_stream(self, size: int, count: int) -> ProcessStream:
        # The driver's queued transfers: the host stops reaping them, so they fill and
        # the chip's FIFO fills after them.
        return _StallingStream(super().open_stream(size, count), self.reads)


class _StallingStream(ProcessStream):
    def __init__(self, stream: ProcessStream, reads: threading.Event) -> None:
        self.__dict__.update(stream.__dict__)
        self._reads = reads

    def read(self, timeout_ms: int) -> bytes:
        self._reads.wait()
        return super().read(timeout_ms)


@needs_fork
def test_events_the_childs_chip_drops_reach_the_recording(tmp_path: Path) -> None:
    # The host stops reading until the chip, running on in its process, has dropped DVS
    # events (its FIFO full); the driver reads the chip's count when it stops.
    pc = _StallingCamera(MockCamera(scene(rate=4e6), speed=1.0))
    seen = 0
    resumed_us = 0

    def stop_reading() -> None:
        nonlocal seen, resumed_us
        pc.reads.clear()
        try:
            seen = _wait_for("the camera to drop events", lambda: pc.dvs_dropped)
        finally:
            pc.reads.set()
            resumed_us = time.time_ns() // 1000

    out = tmp_path / "stalled.mcap"
    with open_mock(pc) as dev:
        dev.configure(DeviceConfig())
        with RecordingWriter(out) as rec:
            sink = _Sink(rec, stop_reading)
            dev.start()
            # Until events made after the host read again have come (event times are the
            # host's clock, and the chip never runs ahead of it).
            result = capture(dev, sink, duration_s=WAIT_S,
                             stop_requested=lambda: 0 < resumed_us + 50_000 < sink.last_t)
    assert result.stop_reason == "interrupted"  # not the time limit
    assert seen > 0 and result.device_dropped_events >= seen
    events = _reported(result, out)
    # what was dropped is missing: at 4 Mev/s, a gap of at least one 10 ms step
    assert int(np.diff(events["t"].astype(np.int64)).max()) >= 9_000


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


def test_failures_in_the_child_keep_their_kind_across_the_pipe() -> None:
    from evpr_dataset.mock.process import _describe, _rebuild

    setting = _rebuild(_describe(MockError("scene frame has shape (2, 2)")))
    assert isinstance(setting, MockError) and isinstance(setting, ValueError)
    broken = _rebuild(_describe(RuntimeError("boom")))
    assert isinstance(broken, CameraError) and not isinstance(broken, ValueError)
    assert "RuntimeError: boom" in str(broken)


@needs_fork
def test_a_disconnect_in_the_child_finishes_the_recording(tmp_path: Path) -> None:
    result, events = record(ProcessCamera(MockCamera(scene(), speed=1.0, faults=_faults(15))),
                            tmp_path / "pulled.mcap", 5.0)
    assert result.stop_reason == "disconnected"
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
    assert time.monotonic() - t0 >= 0.55  # real time: never ahead of the clock
    # A loaded host may fall behind; what it missed is counted, so the scene's ~3e5 ev/s
    # are all there, recorded or dropped.
    lost = result.dropped_events + result.device_dropped_events
    assert events.size < 0.6 * 4.5e5 and events.size + lost > 0.6 * 2.5e5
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
        # the host stops reading until the camera has dropped events (not for a set time:
        # on a loaded machine the producer thread may take longer to fill the FIFO)
        _wait_for("the camera to drop events", lambda: cam.dvs_dropped)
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
    loop = render_loop(_configured().source, 8 * WRAP)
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
    loop = render_loop(_configured().source, 2 * WRAP)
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
    assert result.decoder.non_monotonic_timestamps == 0
    assert result.decoder.incomplete_frames == 0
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
    first = cam.loop
    assert first is not None
    write_reg(dev, M.APS, k.Aps.EXPOSURE, 9000)
    while cam.device_time_us() < 400_000:
        dec.decode(bytes(dev.read(0x82, 1 << 18, 100)))
    assert cam.loop is not None and cam.loop is not first
    write_reg(dev, M.DVS, k.Dvs.RUN, 0)  # DVS off: the new loop has no events
    got = 0
    while cam.device_time_us() < 600_000:
        got = dec.decode(bytes(dev.read(0x82, 1 << 18, 100))).events.size
    assert got == 0 and cam.loop is not None and cam.loop.events == 0
    assert dec.stats.non_monotonic_timestamps == 0 and dec.stats.garbled_words == 0


def test_a_looping_url_repeats_its_loop_through_the_driver(tmp_path: Path) -> None:
    # On virtual time (speed=0) the camera is read as fast as the host goes and never
    # drops, so nothing here depends on the machine; whether a looping mock keeps up in
    # real time is benchmarks/record_mock.py's to measure.
    with open_device("mock://?scene=bars&seed=1&rate=3e5&loop_s=0.2&speed=0") as cam:
        mc = cam.transport._dev._ctx.backend.cameras[0]
        assert isinstance(mc, MockCamera) and mc.loop_us == loop_length_us(0.2) == 7 * WRAP
        cam.configure(DeviceConfig())
        with RecordingWriter(tmp_path / "l.mcap") as rec:
            cam.start()
            result = capture(cam, rec, duration_s=0.6)
    assert result.stop_reason == "duration"
    assert result.dropped_events == result.device_dropped_events == 0
    events = _reported(result, tmp_path / "l.mcap")
    t = events["t"].astype(np.int64)
    length = 7 * WRAP
    one = events[(t >= t[0]) & (t < t[0] + length)]
    two = events[(t >= t[0] + length) & (t < t[0] + 2 * length)]
    assert one.size > 50_000 and one.size == two.size
    assert np.array_equal(two["t"].astype(np.int64), one["t"].astype(np.int64) + length)
    assert np.array_equal(two[["x", "y", "p"]], one[["x", "y", "p"]])
