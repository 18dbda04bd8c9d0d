"""APS auto-exposure: after a step in brightness the exposure settles, without oscillating."""

from __future__ import annotations

import numpy as np
import pytest

from evpr_dataset.davis import DeviceConfig, DeviceConfigError, capture
from evpr_dataset.davis.autoexposure import (
    AUTOEXPOSURE_METADATA,
    AutoExposure,
    AutoExposureSettings,
    frame_mean,
)
from evpr_dataset.mock import MockCamera, SyntheticConfig, SyntheticScene, open_mock

from ..mock.test_dvs_filters import ListSink

SETTLE_FRAMES = 6
"""Frames, counted from the first one exposed in the new light, within which a 4x step in
brightness settles (when each frame reaches the host before the next one starts)."""


def closed_loop(brightness: list[float], start_us: int) -> list[int]:
    """Exposure of each frame when the controller sees every frame before the next."""
    scene = SyntheticScene(SyntheticConfig(pattern="checker", frames=True,
                                           brightness_changes=tuple(
                                               (i * 40_000, b) for i, b in enumerate(brightness))))
    control = AutoExposure(_FakeDevice(start_us))  # type: ignore[arg-type]
    exposures = []
    exposure = start_us
    for i in range(len(brightness)):
        scene.set_aps_timing(exposure, 40_000)
        mean = frame_mean(scene.render(i * 40_000), 4)
        exposures.append(exposure)
        exposure = control.next_exposure(exposure, mean)
    return exposures


class _FakeDevice:
    def __init__(self, exposure_us: int) -> None:
        self.config = DeviceConfig(exposure_us=exposure_us)


def settled_after(exposures: list[int], step: int) -> int:
    """Frames after ``step`` until the exposure stops changing for good."""
    last_change = max((i for i in range(step, len(exposures) - 1)
                       if exposures[i + 1] != exposures[i]), default=step - 1)
    return last_change + 1 - step


@pytest.mark.parametrize("factor", [0.25, 4.0])
def test_a_step_in_brightness_settles_without_oscillating(factor: float) -> None:
    light = [1.0] * 10 + [factor] * 30
    exposures = closed_loop(light, 4000)
    assert exposures[:11] == [4000] * 11  # the checkerboard at 4 ms is on target already
    after = exposures[10:]
    assert settled_after(exposures, 10) <= SETTLE_FRAMES
    steps = np.sign(np.diff(after))
    assert set(steps.tolist()) <= {0, 1 if factor < 1 else -1}  # one direction: no overshoot
    assert after[-1] == pytest.approx(4000 / factor, rel=0.1)


def test_saturated_and_black_frames_are_bounded_steps() -> None:
    control = AutoExposure(_FakeDevice(4000))  # type: ignore[arg-type]
    assert control.next_exposure(4000, 1.0) == 2000  # at most max_step (2x) a frame
    assert control.next_exposure(4000, 0.0) == 8000
    assert control.next_exposure(30_000, 0.0) == 40_000  # never beyond the frame interval
    assert control.next_exposure(4000, 0.52) == 4000  # within the tolerance: no change


def test_auto_exposure_during_a_capture_records_its_changes() -> None:
    # The scene darkens 4x at 0.4 s.  The camera streams as fast as the host reads, so how
    # many frames it has already taken with an old exposure when a new one is set depends
    # on the machine: those frames are skipped, not acted on.  What does not depend on it
    # is the controller's own steps, so the capture runs until it has settled (three frames
    # taken at its last value with no change) and the test counts steps, not frames.
    scene = SyntheticScene(SyntheticConfig(edge_rate_hz=2e4, noise_rate_hz=0, pattern="checker",
                                           brightness_changes=((400_000, 0.25),)), seed=1)
    cam = open_mock(MockCamera(scene, speed=0))
    with cam:
        cam.configure(DeviceConfig(exposure_us=4000))
        sink = ListSink()
        ae = AutoExposure(cam)
        last = {"changes": -1, "used": 0}

        def settled() -> bool:
            if ae.changes_total != last["changes"]:
                last["changes"], last["used"] = ae.changes_total, ae.frames_used
            return ae.changes_total > 0 and ae.frames_used - last["used"] >= 3

        capture(cam, sink, duration_s=60.0, observers=[ae], stop_requested=settled)
    assert settled()
    exposures = [f.exposure_us for f in sink.frames]
    assert exposures[:10] == [4000] * 10
    dark_t = sink.frames[10].t_us  # the frame starting at 400 ms
    meta = sink.metadata[AUTOEXPOSURE_METADATA]
    steps = [c for c in meta["changes"] if c["frame_t_us"] >= dark_t]
    assert 1 <= len(steps) <= 6 and len(steps) == len(meta["changes"])
    assert set(np.sign(np.diff(exposures)).tolist()) <= {0, 1}  # never back: no oscillation
    assert meta["final_exposure_us"] == pytest.approx(16_000, rel=0.1)
    assert exposures[-1] == pytest.approx(meta["final_exposure_us"], abs=2)
    assert frame_mean(sink.frames[-1].image) == pytest.approx(0.5, abs=0.06)
    assert meta["initial_exposure_us"] == 4000
    assert meta["changes_total"] == len(meta["changes"]) >= 2 and meta["errors"] == 0
    assert [c["from_us"] for c in meta["changes"][1:]] == [c["to_us"] for c in
                                                          meta["changes"][:-1]]


def test_settings_are_checked() -> None:
    with pytest.raises(DeviceConfigError, match=r"auto-exposure target = 2 is out of range"):
        AutoExposureSettings(target=2)
    with pytest.raises(DeviceConfigError, match=r"max_step"):
        AutoExposureSettings(max_step=1.0)
