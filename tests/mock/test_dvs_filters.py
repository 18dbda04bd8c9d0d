"""The mocked camera's on-camera DVS filters remove what their registers say."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis import DeviceConfig, capture
from evpr_dataset.davis import constants as k
from evpr_dataset.events import EVENT_DTYPE, EventArray
from evpr_dataset.mock import MockCamera, MockIdentity, SyntheticConfig, SyntheticScene, open_mock
from evpr_dataset.mock.dvs_filters import DvsFilters
from evpr_dataset.mock.registers import RegisterFile
from evpr_dataset.samples import Frame, RecordingStats


class ListSink:
    """A recording sink that keeps what it is given (events, frames, metadata)."""

    def __init__(self) -> None:
        self.events: list[EventArray] = []
        self.frames: list[Frame] = []
        self.metadata: dict[str, Any] = {}

    def write_events(self, events: EventArray) -> None:
        self.events.append(events.copy())

    def write_frame(self, image: Frame) -> None:
        self.frames.append(image)

    def write_imu(self, samples: npt.NDArray[np.void]) -> None:
        pass

    def write_special(self, specials: npt.NDArray[np.void]) -> None:
        pass

    def write_stats(self, stats: RecordingStats) -> None:
        pass

    def set_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        self.metadata[name] = dict(data)

    def all_events(self) -> EventArray:
        return np.concatenate(self.events) if self.events else np.zeros(0, EVENT_DTYPE)

D = k.Module.DVS


def events(rows: list[tuple[int, int, int]]) -> EventArray:
    out = np.zeros(len(rows), dtype=EVENT_DTYPE)
    for i, (t, x, y) in enumerate(rows):
        out[i] = (t, x, y, 1)
    return out


def registers(**writes: int) -> RegisterFile:
    regs = RegisterFile(MockIdentity())
    for name, value in writes.items():
        regs.write(D, k.Dvs[name], value)
    return regs


def test_background_activity_drops_isolated_events_and_keeps_supported_ones() -> None:
    regs = registers(FILTER_BACKGROUND_ACTIVITY=1, FILTER_BACKGROUND_ACTIVITY_TIME=8)  # 2 ms
    f = DvsFilters((346, 260))
    # (101, 101): inside its 4x4 cell, alone -> dropped; (102, 102) 1 ms later in the same
    # cell -> supported by its own cell.  (7, 50) on its cell's high-x border, alone ->
    # dropped; (8, 50) on the low-x border of the next cell 1 ms later -> supported across
    # the border.  (203, 201) alone -> dropped; (205, 201) is inside its cell, so the
    # neighbour cell's event does not count.  (301, 30) alone -> dropped.
    ev = events([(0, 101, 101), (1000, 102, 102), (5000, 7, 50), (6000, 8, 50),
                 (20_000, 203, 201), (20_500, 205, 201), (40_000, 301, 30)])
    out = f.apply(ev, regs)
    assert [(int(e["x"]), int(e["y"])) for e in out] == [(102, 102), (8, 50)]
    assert f.filtered["background_activity"] == 5
    assert DvsFilters((346, 260)).apply(ev, registers()).size == ev.size  # off: all pass


def test_background_activity_keeps_the_state_across_steps_and_a_hot_pixel() -> None:
    regs = registers(FILTER_BACKGROUND_ACTIVITY=1, FILTER_BACKGROUND_ACTIVITY_TIME=8)
    f = DvsFilters((346, 260))
    hot = events([(t, 50, 60) for t in range(0, 100_000, 1000)])  # 1 kHz: its cell stays busy
    kept = sum(f.apply(hot[i: i + 10], regs).size for i in range(0, hot.size, 10))
    assert kept == hot.size - 1  # all but the first, across 10 separate steps
    noise = np.random.default_rng(0)
    n = 2000  # 2 kev/s of noise over the whole array for 1 s: almost never a neighbour
    rows = sorted(zip(np.sort(noise.integers(0, 1_000_000, n)).tolist(),
                      noise.integers(0, 346, n).tolist(), noise.integers(0, 260, n).tolist(),
                      strict=True))
    assert f.apply(events(rows), regs).size < 0.02 * n


def test_refractory_limits_a_pixels_event_rate() -> None:
    regs = registers(FILTER_REFRACTORY_PERIOD=1, FILTER_REFRACTORY_PERIOD_TIME=4)  # 1 ms
    f = DvsFilters((346, 260))
    # Bursts of 5 events 100 µs apart, every 10 ms: only each burst's first one passes.
    ev = events([(t0 + i * 100, 10, 10) for t0 in range(0, 100_000, 10_000) for i in range(5)])
    out = f.apply(ev, regs)
    assert out["t"].tolist() == list(range(0, 100_000, 10_000))
    assert f.filtered["refractory"] == 40
    slow = events([(t, 20, 20) for t in range(200_000, 300_000, 2000)])  # 500 Hz: all pass
    assert f.apply(slow, regs).size == slow.size


def test_roi_and_pixel_mask_through_the_driver() -> None:
    scene = SyntheticScene(SyntheticConfig(edge_rate_hz=1e5, noise_rate_hz=2e4, hot_pixels=4,
                                           hot_rate_hz=3000, frames=False), seed=2)
    hot = [tuple(p) for p in scene._hot.tolist()]
    cam = open_mock(MockCamera(scene, speed=0))
    with cam:
        cam.configure(DeviceConfig(pixel_mask=tuple(hot[:3]), background_activity_filter=False))
        sink = ListSink()
        capture(cam, sink, duration_s=0.5)
        ev = sink.all_events()
        at = {p: int(np.count_nonzero((ev["x"] == p[0]) & (ev["y"] == p[1]))) for p in hot}
        assert [at[p] for p in hot[:3]] == [0, 0, 0]  # masked: silent
        assert at[hot[3]] > 1000  # the fourth was not in the mask
        assert cam.transport.read_register(D, 88) >= 3 * 1000  # the FPGA counted them
        cam.configure(DeviceConfig(dvs_roi=(40, 30, 139, 99), background_activity_filter=False))
        sink = ListSink()
        capture(cam, sink, duration_s=0.5)
        ev = sink.all_events()
        # Background noise alone puts ~780 events in the ROI in 0.5 s (2e4 Hz over the
        # sensor, 7.8 % of it); how many edge events join them depends on where the
        # scene's bars are when the capture restarts.
        assert ev.size > 500
        assert ev["x"].min() >= 40 and ev["x"].max() <= 139
        assert ev["y"].min() >= 30 and ev["y"].max() <= 99


def test_ba_filter_url_option_applies_the_drivers_default_filter() -> None:
    from evpr_dataset.davis import open_device

    counts = []
    for flag in ("0", "1"):
        with open_device(f"mock://?scene=noise&seed=5&rate=2e4&frames=0&speed=0&process=0"
                         f"&ba_filter={flag}") as cam:
            cam.configure(DeviceConfig())  # background-activity filter on, 2 ms
            sink = ListSink()
            capture(cam, sink, duration_s=0.3)
            counts.append(sink.all_events().size)
    assert counts[0] > 5000 and counts[1] < 0.05 * counts[0]  # isolated noise is gone
