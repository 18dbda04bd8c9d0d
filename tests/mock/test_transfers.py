"""Queued bulk transfers: the mocked host controller and the driver reading through it."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import usb.core

import evpr_dataset.mock  # noqa: F401 - registers mock://
from evpr_dataset.davis import CaptureResult, Davis346, DeviceConfig, capture, open_device
from evpr_dataset.davis import constants as k
from evpr_dataset.davis.errors import (
    DeviceConfigError,
    DeviceIOError,
    DeviceStallError,
    DeviceUrlError,
)
from evpr_dataset.davis.usb_stream import BackendStream, BulkStream, SyncStream
from evpr_dataset.mock import MockCamera, SyntheticConfig, SyntheticScene, open_mock
from evpr_dataset.mock.faults import usb_error
from evpr_dataset.mock.fifo import Fifo
from evpr_dataset.mock.process import ProcessStream
from evpr_dataset.mock.transfers import OnDemandStream, TransferQueue
from evpr_dataset.recording import RecordingReader, RecordingWriter

WAIT_S = 30.0
"""How long a test waits for something that must happen (only a hang takes this long)."""


class _Counter:
    """A camera whose bulk reads give consecutive bytes; faults on the reads named."""

    def __init__(self, size: int, faults: dict[int, str] | None = None) -> None:
        self.size = size
        self.faults = faults or {}
        self.reads = 0
        self.next = 0
        self.states: list[tuple[int, int]] = []
        self.lock = threading.Lock()

    def bulk_read_into(self, buffer: memoryview, timeout_ms: int) -> int:
        with self.lock:
            self.reads += 1
            fault = self.faults.get(self.reads)
            if fault is not None:
                raise usb_error(fault)  # type: ignore[arg-type]
            n = min(self.size, len(buffer))
            buffer[:n] = bytes((self.next + i) % 256 for i in range(n))
            self.next += n
            return n

    def queue_state(self, room: int, undelivered: int) -> None:
        with self.lock:
            self.states.append((room, undelivered))


def _wait(what: str, cond: object) -> None:
    deadline = time.monotonic() + WAIT_S
    while not cond():  # type: ignore[operator]
        if time.monotonic() > deadline:
            pytest.fail(f"waited {WAIT_S:.0f} s for {what}")
        time.sleep(0.002)


def _expected(start: int, n: int) -> bytes:
    return bytes((start + i) % 256 for i in range(n))


def test_transfers_complete_in_submission_order_and_fill_only_while_queued() -> None:
    cam = _Counter(100)
    q = TransferQueue(cam, 100, 4)
    try:
        # All four fill while the host takes none; then the camera is asked for nothing.
        _wait("four transfers to fill", lambda: cam.reads == 4)
        time.sleep(0.05)
        assert cam.reads == 4
        assert cam.states[-1] == (0, 4)  # no room left, four transfers hold data
        got = b"".join(q.read(1000) for _ in range(10))
        assert got == _expected(0, 1000)  # the stream, in order, nothing twice
    finally:
        q.close()
    assert cam.states[-1] == (0, 0)


def test_a_failed_transfer_halts_the_queue_until_resumed() -> None:
    cam = _Counter(10, faults={3: "pipe"})
    q = TransferQueue(cam, 10, 4)
    try:
        assert q.read(1000) == _expected(0, 10)
        assert q.read(1000) == _expected(10, 10)
        with pytest.raises(usb.core.USBError) as err:
            q.read(1000)
        assert err.value.errno == 32  # EPIPE: the driver clears the halt
        time.sleep(0.05)
        assert cam.reads == 3  # a halted endpoint completes nothing
        assert q.read(50) == b""  # and a read that finds nothing says so
        q.resume()
        assert q.read(1000) == _expected(20, 10)  # the stream goes on after the halt
    finally:
        q.close()


def test_timeouts_leave_a_transfer_queued() -> None:
    cam = _Counter(10, faults={1: "timeout", 2: "timeout"})
    q = TransferQueue(cam, 10, 2)
    try:
        assert q.read(5000) == _expected(0, 10)
        assert cam.reads >= 3
    finally:
        q.close()


def test_queued_room_is_not_the_fifos_to_fill() -> None:
    fifo = Fifo()
    fifo.append(bytes(100))
    assert fifo.held() == 100
    fifo.queued = 60
    assert fifo.held() == 40
    fifo.awaited = 80  # a synchronous read waiting for 80 bytes
    assert fifo.held() == 20


def test_a_virtual_time_camera_reads_when_reaped() -> None:
    cam = MockCamera(SyntheticScene(SyntheticConfig(edge_rate_hz=2e5), seed=3), speed=0.0)
    with open_mock(cam) as dev:
        stream = dev.transport.open_stream(8192, 8)
        assert isinstance(stream, BackendStream)
        assert isinstance(stream._model, OnDemandStream)
        stream.close()
        assert isinstance(dev.transport.open_stream(8192, 1), SyncStream)


def _record(url: str, path: Path, **options: object) -> tuple[CaptureResult, np.ndarray]:
    """Record a finite real-time scene to its end, the camera holding what the host is
    late for (MUX DROP_DVS_ON_TRANSFER_STALL off), so that what is recorded does not
    depend on how busy the machine is."""
    with open_device(url, **options) as dev:
        dev.configure(DeviceConfig())
        dev.transport.write_register(k.Module.MUX, k.Mux.DROP_DVS_ON_TRANSFER_STALL, 0)
        with RecordingWriter(path, overwrite=True) as rec:
            dev.start()
            result = capture(dev, rec, duration_s=30.0)
    assert result.stop_reason == "ended"  # the scene's end, not the time limit
    assert result.device_dropped_events == 0
    with RecordingReader(path) as r:
        return result, r.read_events()


def _same_tail(a: np.ndarray, b: np.ndarray) -> None:
    """Check two recordings of one scene from the later start on (where a real-time
    stream begins depends on when the host's start sequence ran; event times are the
    host's clock, so they are compared as intervals)."""
    n = min(a.size, b.size)
    assert n > 25_000
    a, b = a[-n:], b[-n:]
    for name in ("x", "y", "p"):
        assert np.array_equal(a[name], b[name]), name
    assert np.array_equal(np.diff(a["t"]), np.diff(b["t"]))


def test_a_real_time_recording_through_queued_transfers_is_the_scene(tmp_path: Path) -> None:
    # One finite scene in real time, its camera in a process of its own, read one
    # transfer at a time and through 8 queued transfers: the same events on the device's
    # clock, the last transfer included (a scene is not over while a transfer holds its
    # end).
    url = "mock://?scene=bars&seed=2&rate=1e5&duration_s=0.5&speed=1"
    _, one = _record(url, tmp_path / "one.mcap", transfers=1)
    _, queued = _record(url, tmp_path / "queued.mcap")
    _same_tail(one, queued)


def test_queued_transfers_cross_the_process_boundary() -> None:
    with open_device("mock://?scene=bars&rate=2e5&speed=1&process=1") as dev:
        dev.configure(DeviceConfig())
        stream = dev.transport.open_stream(16384, 4)
        assert isinstance(stream, BackendStream)
        assert isinstance(stream._model, ProcessStream)
        stream.close()
        stream.close()  # closing twice does nothing


def test_a_stream_left_open_does_not_stop_the_next_from_opening() -> None:
    # A host that drops a stream without closing it (a crashed reader) leaves completions
    # of its transfers on the pipe to the camera's process; the next stream still opens
    # and reads the camera's data.
    with open_device("mock://?scene=bars&rate=2e5&speed=1&process=1") as dev:
        camera = dev.transport._dev._ctx.backend.cameras[0]
        dev.configure(DeviceConfig())
        # The camera streams (libcaer's start order), with no reader of the driver's.
        for module, param in ((k.Module.MUX, k.Mux.RUN_CHIP), (k.Module.USB, k.UsbParam.RUN),
                              (k.Module.MUX, k.Mux.TIMESTAMP_RUN), (k.Module.MUX, k.Mux.RUN),
                              (k.Module.DVS, k.Dvs.RUN)):
            dev.transport.write_register(module, param, 1)
        left = camera.open_stream(16384, 4)
        _wait("a completed transfer on the pipe", lambda: left._conn.poll(0))
        stream = camera.open_stream(16384, 4)
        # More transfers than the dropped stream had: each is one of the new stream's.
        deadline = time.monotonic() + WAIT_S
        reads: list[bytes] = []
        while len(reads) < 8 and time.monotonic() < deadline:
            if data := stream.read(100):
                reads.append(data)
        stream.close()
    assert len(reads) == 8


def test_transfers_option_is_checked(tmp_path: Path) -> None:
    with pytest.raises(DeviceUrlError, match=r"transfers='0'.*1 to 64"):
        open_device("mock://?scene=bars&speed=0&transfers=0")
    with pytest.raises(DeviceUrlError, match="transfers='x'"):
        open_device("usb://?transfers=x")
    with pytest.raises(DeviceUrlError, match="take only transfers=N"):
        open_device("usb://?rate=1")
    with pytest.raises(DeviceConfigError, match="transfers = 65 must be 1 to 64"):
        open_device("mock://?scene=bars&speed=0", transfers=65)
    with open_device("mock://?scene=bars&speed=0&transfers=3") as dev:
        assert dev.transfers == 3
        assert dev.metadata()["transfers"] == 3


def test_a_scene_is_not_over_while_a_transfer_holds_its_end() -> None:
    with open_device("mock://?scene=bars&seed=2&rate=1e5&duration_s=0.05&speed=0") as dev:
        cam = dev.transport._dev._ctx.backend.cameras[0]
        dev.configure(DeviceConfig())
        dev.start()
        _wait("the scene's end", lambda: cam.scene_over)
        dev.stop()
        cam.queue_state(0, 1)  # a filled transfer the host has not taken
        assert not cam.scene_over
        cam.queue_state(0, 0)
        assert cam.scene_over


def test_stalls_of_queued_transfers_are_cleared_and_lose_nothing(tmp_path: Path) -> None:
    # Every 6th transfer the camera's process fills stalls; the driver clears the halt and
    # the queued transfers fill on, so the recording is the scene all the same.
    url = "mock://?scene=bars&seed=2&rate=1e5&duration_s=0.5&speed=1"
    _, clean = _record(url, tmp_path / "clean.mcap")
    result, stalled = _record(url + "&stall_every=6", tmp_path / "stalls.mcap")
    assert result.stalls >= 2
    _same_tail(clean, stalled)


def _wrap_reads(dev: Davis346, wrap: Callable[[Callable[[int], bytes]], Callable[[int], bytes]]
                ) -> None:
    """Make the driver's bulk stream read through ``wrap(read)`` (a host that misbehaves)."""
    opened = dev.transport.open_stream

    def wrapped(size: int, count: int) -> BulkStream:
        stream = opened(size, count)
        stream.read = wrap(stream.read)  # type: ignore[method-assign,assignment]
        return stream

    dev.transport.open_stream = wrapped  # type: ignore[method-assign,assignment]


def test_stopping_takes_what_the_queued_transfers_hold() -> None:
    # The host reaps nothing until it stops; the camera meanwhile fills every queued
    # transfer.  What they hold was sent before the stop, and the recording gets it.
    with open_device("mock://?scene=bars&rate=2e5&speed=1&process=1") as dev:
        cam = dev.transport._dev._ctx.backend.cameras[0]

        def after_stop(read: Callable[[int], bytes]) -> Callable[[int], bytes]:
            def read_after_stop(timeout_ms: int) -> bytes:
                dev._stop.wait()
                return read(timeout_ms)
            return read_after_stop

        _wrap_reads(dev, after_stop)
        dev.configure(DeviceConfig())
        dev.start()
        _wait("the camera to fill every transfer", lambda: cam.filled_transfers == 8)
        dev.stop()
        events = 0
        while (batch := dev.read(timeout_s=0)) is not None:
            events += batch.events.size
    assert events > 0


def test_a_transfer_failing_after_the_stop_is_not_an_error() -> None:
    # Draining after stop() meets a stall (or a pulled cable): the draining ends, and the
    # stop stays a clean stop with what came before it.
    with open_device("mock://?scene=bars&rate=2e5&speed=0") as dev:

        def stall_after_stop(read: Callable[[int], bytes]) -> Callable[[int], bytes]:
            def read_or_stall(timeout_ms: int) -> bytes:
                if dev._stop.is_set():
                    raise DeviceStallError("the camera refused a request (endpoint stall)")
                return read(timeout_ms)
            return read_or_stall

        _wrap_reads(dev, stall_after_stop)
        dev.configure(DeviceConfig())
        dev.start()
        assert dev.read(timeout_s=5.0) is not None
        dev.stop()
        while dev.read(timeout_s=0) is not None:
            pass  # no error is raised: the stop was asked for


def test_transfers_that_do_not_fit_the_mocks_memory_are_refused() -> None:
    with (open_device("mock://?scene=bars&rate=2e5&speed=1&process=1") as dev,
          pytest.raises(DeviceIOError, match="do not fit the mock's")):
        dev.transport.open_stream(2 * 1024 * 1024, 64)
