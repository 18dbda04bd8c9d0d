from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from evpr_dataset.davis import DeviceConfig, capture, load_preset
from evpr_dataset.davis.capture import (
    CAPTURE_METADATA,
    DEVICE_METADATA,
    CaptureStatus,
    RecordingSink,
)
from evpr_dataset.davis.device import Davis346
from evpr_dataset.davis.errors import DeviceConfigError, DeviceStateError
from evpr_dataset.errors import EvprError
from evpr_dataset.events import EventArray
from evpr_dataset.mock import Faults, MockCamera
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import Frame
from tests.davis.mockutil import camera, device, scene


def test_capture_writes_everything_the_camera_sends(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    statuses: list[CaptureStatus] = []
    ticks = iter(range(10**6))
    with device() as cam:
        cam.configure(DeviceConfig(biases=load_preset("ddd17")))
        with RecordingWriter(out) as rec:
            result = capture(cam, rec, duration_s=2.5, on_status=statuses.append,
                             status_interval_s=1.0, monotonic=lambda: float(next(ticks)))
        anchor = cam.anchor
    assert anchor is not None
    assert result.stop_reason == "duration" and result.duration_s == 2.5
    assert result.dropped_transfers == 0 and result.decoder.garbled_words == 0
    assert statuses and statuses[-1].events <= result.events
    with RecordingReader(out) as r:
        s = r.summary()
        assert s.complete
        assert s.events == result.events > 500_000
        assert s.frames == result.frames == 63  # frames start every 40 ms below 2.5 s
        assert s.imu_samples == result.imu_samples == 2500
        ev = r.read_events()
        assert int(ev["t"][0]) >= anchor.host_time_us
        assert int(ev["t"][-1]) < anchor.host_time_us + 2_500_000
        stats = list(r.iter_stats())
        assert [st.interval_start_us - anchor.host_time_us for st in stats] == [
            0, 1_000_000, 2_000_000]
        assert stats[-1].interval_end_us == anchor.host_time_us + 2_500_000
        assert sum(st.events for st in stats) == s.events
        assert sum(st.frames for st in stats) == s.frames
        assert sum(st.imu_samples for st in stats) == s.imu_samples
        counts = np.bincount((ev["t"] - anchor.host_time_us) // 1_000_000)
        assert [st.events for st in stats] == counts.tolist()
        assert all(st.usb_transfers > 0 and st.queue_capacity == 256 for st in stats)
        meta = r.metadata[DEVICE_METADATA]
        assert meta["device"]["serial"] == "00000001"
        assert meta["device"]["firmware_version"] == 6 and meta["device"]["chip_name"] == (
            "DAVIS346B")
        assert meta["config"]["bias_preset"] == "ddd17"
        assert meta["config"]["biases"]["AdcRefHigh_volt"] == 25
        assert meta["config"]["exposure_us"] == 4000
        assert meta["clock"]["device_zero_unix_us"] == anchor.host_time_us
        assert "drift_us" in meta["clock"]
        assert r.metadata[CAPTURE_METADATA]["stop_reason"] == "duration"


def test_unplug_finishes_the_file(tmp_path: Path) -> None:
    out = tmp_path / "pulled.mcap"
    with device(camera(faults=Faults(disconnect_after_reads=30))) as cam, \
            RecordingWriter(out) as rec:
        result = capture(cam, rec, duration_s=60)
    assert result.stop_reason == "disconnected" and result.error is not None
    assert "disconnected" in str(result.error)
    with RecordingReader(out) as r:
        assert r.summary().complete and r.summary().events == result.events > 0
        assert r.metadata[CAPTURE_METADATA]["stop_reason"] == "disconnected"
        assert "disconnected" in r.metadata[CAPTURE_METADATA]["error"]


def test_stop_request_finishes_with_what_arrived(tmp_path: Path) -> None:
    out = tmp_path / "stopped.mcap"
    calls = {"n": 0}

    def stop() -> bool:
        calls["n"] += 1
        return calls["n"] > 5

    with device() as cam, RecordingWriter(out) as rec:
        result = capture(cam, rec, stop_requested=stop)
    assert result.stop_reason == "interrupted" and result.events > 0
    with RecordingReader(out) as r:
        assert r.summary().events == result.events


@pytest.mark.parametrize("duration_s", [0, -1.0, math.nan, math.inf])
def test_duration_must_be_positive(tmp_path: Path, duration_s: float) -> None:
    with device() as cam, RecordingWriter(tmp_path / "x.mcap") as rec, \
            pytest.raises(DeviceConfigError, match="must be positive") as err:
        capture(cam, rec, duration_s=duration_s)
    # A bad argument: the project's error, and a ValueError, not a camera (OS) error.
    assert isinstance(err.value, EvprError) and isinstance(err.value, ValueError)
    assert not isinstance(err.value, OSError)


def test_a_camera_without_clock_anchor_is_refused(tmp_path: Path) -> None:
    with device() as cam, RecordingWriter(tmp_path / "x.mcap") as rec:
        cam.start()
        cam.anchor = None  # started, but with no anchor the times would be meaningless
        with pytest.raises(DeviceStateError, match="clock anchor"):
            capture(cam, rec, duration_s=1.0)


class _SlowHostClock:
    """A mock clock on which every look at the time costs the host 20 ms."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        self.t += 0.02
        return self.t

    def wait(self, cond: object, seconds: float) -> None:
        self.t += max(0.0, seconds)


def test_camera_side_drops_are_reported(tmp_path: Path) -> None:
    mc = MockCamera(scene(rate=3e6), speed=1.0, clock=_SlowHostClock())
    out = tmp_path / "late.mcap"
    with device(mc, sleep=lambda s: None) as cam, RecordingWriter(out) as rec:
        result = capture(cam, rec, duration_s=1.0)
    assert result.device_dropped_events > 100_000
    with RecordingReader(out) as r:
        meta = r.metadata[DEVICE_METADATA]
        assert meta["device_statistics"]["dvs_dropped"] == result.device_dropped_events
        assert r.metadata[CAPTURE_METADATA]["device_dropped_events"] > 0


class _Tally:
    """An observer that counts what it sees and writes one metadata record at the end."""

    def __init__(self) -> None:
        self.events = self.frames = self.imu = self.polls = 0
        self.last_t = -1
        self.finished = 0

    def on_batch(self, device: Davis346, events: EventArray, frames: tuple[Frame, ...],
                 imu: npt.NDArray[np.void]) -> None:
        if events.size:
            assert int(events["t"][0]) >= self.last_t  # batches arrive in time order
            self.last_t = int(events["t"][-1])
        self.events += int(events.size)
        self.frames += len(frames)
        self.imu += int(imu.size)

    def poll(self, sink: RecordingSink) -> None:
        self.polls += 1

    def finish(self, sink: RecordingSink) -> None:
        self.finished += 1
        sink.set_metadata("test.tally", {"events": self.events})


def test_observers_see_exactly_what_was_written(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    tally = _Tally()
    with device() as cam:
        cam.configure(DeviceConfig(biases=load_preset("ddd17")))
        with RecordingWriter(out) as rec:
            result = capture(cam, rec, duration_s=1.5, observers=[tally])
    assert tally.finished == 1 and tally.polls > 0
    assert (tally.events, tally.frames, tally.imu) == (
        result.events, result.frames, result.imu_samples)
    with RecordingReader(out) as r:
        assert r.metadata["test.tally"] == {"events": result.events}
