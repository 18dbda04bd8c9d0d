"""The simulated DAVIS346 on a traverse: the Scene protocol, events, frames, conditions."""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import replace

import numpy as np
import pytest

from evpr_dataset.events import DAVIS346_SENSOR_SIZE, count_image, time_slice, validate_events
from evpr_dataset.samples import Scene, SensorChunk
from evpr_dataset.sim import (
    ApsConfig,
    DrivingStyle,
    DvsConfig,
    Route,
    SensorConfig,
    SimError,
    Traverse,
    TraverseScene,
    get_condition,
    make_route,
    route_scene,
)
from tests.sim.conftest import Simulated

STILL = (500_000, 2_800_000)  # the car stands still until 3 s
MOVING = (4_500_000, 6_000_000)


def _rate(events: np.ndarray, window: tuple[int, int]) -> float:
    return time_slice(events, *window).size / ((window[1] - window[0]) * 1e-6)


def test_it_is_a_scene(day_sim: Simulated) -> None:
    scene: Scene = day_sim.scene
    assert scene.sensor_size == DAVIS346_SENSOR_SIZE
    assert scene.duration_us == day_sim.scene.traverse.duration_us
    c = day_sim.chunk
    assert isinstance(c, SensorChunk) and (c.start_us, c.end_us) == (0, 6_000_000)
    validate_events(c.events, DAVIS346_SENSOR_SIZE)
    assert c.events["t"].min() >= 0 and c.events["t"].max() < 6_000_000
    assert c.special.size == 0


def test_same_seeds_same_data_for_any_chunking(day: Traverse, day_sim: Simulated) -> None:
    scene = TraverseScene(day)
    edges = [0, 1, 777, 40_000, 333_333, 1_000_000, 1_000_001, 1_600_000]
    parts = [scene.chunk(a, b) for a, b in itertools.pairwise(edges)]
    events = np.concatenate([p.events for p in parts])
    assert np.array_equal(events, time_slice(day_sim.chunk.events, 0, 1_600_000))
    frames = [f for p in parts for f in p.frames]
    ref = [f for f in day_sim.chunk.frames if f.exposure_end_us < 1_600_000]
    assert len(frames) == len(ref) > 30
    assert all(np.array_equal(a.image, b.image) and a.t_us == b.t_us
               for a, b in zip(frames, ref, strict=True))
    assert np.array_equal(np.concatenate([p.imu for p in parts]),
                          day_sim.chunk.imu[day_sim.chunk.imu["t"] < 1_600_000])
    # Asking for an earlier interval replays; skipping ahead gives what a full run gives.
    again = scene.chunk(200_000, 300_000)
    assert np.array_equal(again.events, time_slice(day_sim.chunk.events, 200_000, 300_000))
    ahead = scene.chunk(5_000_000, 5_100_000)
    assert np.array_equal(ahead.events, time_slice(day_sim.chunk.events, 5_000_000, 5_100_000))


def test_another_drive_gives_other_data(route: Route, day_sim: Simulated) -> None:
    other = TraverseScene(Traverse(route, "day", seed=2)).chunk(0, 300_000)
    assert not np.array_equal(other.events, time_slice(day_sim.chunk.events, 0, 300_000))


def test_standing_still_gives_only_noise(day_sim: Simulated) -> None:
    scene = day_sim.scene
    events = day_sim.chunk.events
    still = time_slice(events, *STILL)
    span_s = (STILL[1] - STILL[0]) * 1e-6
    n_pix = DAVIS346_SENSOR_SIZE[0] * DAVIS346_SENSOR_SIZE[1]
    cfg = scene.config.dvs
    in_window = (scene.burst_us >= STILL[0]) & (scene.burst_us < STILL[1] - cfg.burst_us)
    expected = (scene.traverse.condition.ba_rate_hz * cfg.ba_scale * n_pix
                + scene.flaws.hot_rate_hz.sum()) * span_s \
        + int(in_window.sum()) * int(cfg.burst_fraction * n_pix)
    assert abs(still.size - expected) < 6 * np.sqrt(expected) + 0.02 * expected
    # Away from the hot pixels, no pixel fires more than a few times: no edges move.
    counts = count_image(still, DAVIS346_SENSOR_SIZE).ravel()
    counts[scene.flaws.hot_pixels] = 0
    assert counts.max() <= 6 + int(in_window.sum())
    assert _rate(events, MOVING) > 20 * still.size / span_s


def test_events_come_from_edges_and_texture(day_sim: Simulated) -> None:
    scene = day_sim.scene
    window = (5_330_000, 5_370_000)
    events = time_slice(day_sim.chunk.events, *window)
    t = events["t"][:, None]
    in_burst = (t >= scene.burst_us) & (t < scene.burst_us + scene.config.dvs.burst_us)
    counts = count_image(events[~in_burst.any(axis=1)], DAVIS346_SENSOR_SIZE)
    lg = np.log(scene._radiance(5_350_000) + scene.config.dvs.dark_radiance)
    grad = np.zeros_like(lg)
    grad[:, 1:] = np.abs(np.diff(lg, axis=1))
    grad[1:, :] = np.maximum(grad[1:, :], np.abs(np.diff(lg, axis=0)))
    # Flat: no edge within 4 px (edges move a few pixels in 20 ms).
    near = grad.copy()
    for dy in range(-4, 5):
        for dx in range(-4, 5):
            near = np.maximum(near, np.roll(np.roll(grad, dy, 0), dx, 1))
    flat = counts[near < 0.01].mean()
    edges = counts[grad > 0.3].mean()
    assert (near < 0.01).sum() > 5000 and (grad > 0.3).sum() > 500
    assert edges > 10 * flat


def test_lower_contrast_gives_fewer_events(route: Route) -> None:
    style = DrivingStyle(start_still_s=0.2)
    low = replace(get_condition("day"), name="flat", contrast=0.5)
    counts = []
    for cond in ("day", low):
        scene = TraverseScene(Traverse(route, cond, seed=7, style=style),
                              SensorConfig(dvs=DvsConfig(burst_rate_hz=0.0)))
        chunk = scene.chunk(0, 2_000_000)
        counts.append(time_slice(chunk.events, 1_000_000, 2_000_000).size)
    assert counts[1] < 0.7 * counts[0]


def test_frames_have_the_requested_exposure(day: Traverse, day_sim: Simulated) -> None:
    frames = day_sim.chunk.frames
    assert len(frames) == 150  # every frame whose exposure ends before 6 s
    assert all(f.exposure_us == get_condition("day").exposure_us for f in frames)
    assert all(f.t_us == f.exposure_start_us == 40_000 * f.index for f in frames)
    assert [f.index for f in frames] == list(range(len(frames)))
    img = frames[0].image
    assert img.dtype == np.uint16 and img.shape == (260, 346)
    assert np.all(img % 64 == 0) and img.max() > 0
    means = []
    for exposure in (500, 1000):
        cfg = SensorConfig(aps=ApsConfig(exposure_us=exposure, frame_interval_us=30_000))
        chunk = TraverseScene(day, cfg).chunk(0, 400_000)
        assert all(f.exposure_us == exposure for f in chunk.frames)
        assert np.all(np.diff([f.t_us for f in chunk.frames]) == 30_000)
        stack = np.stack([np.asarray(f.image, np.uint16) >> 6 for f in chunk.frames])
        stack = stack.astype(np.float64)
        means.append(stack)
    short, long_ = (np.mean(m, axis=0) for m in means)
    ok = long_ < 900  # not saturated
    black = ApsConfig().black_level
    ratio = (long_[ok].mean() - black) / (short[ok].mean() - black)
    assert ratio == pytest.approx(2.0, rel=0.05)


def test_aps_timing_follows_the_camera(day: Traverse) -> None:
    scene = TraverseScene(day)
    scene.set_aps_timing(3000, 50_000)
    first = scene.chunk(0, 300_000).frames
    assert all(f.exposure_us == 3000 for f in first)
    assert np.all(np.diff([f.t_us for f in first]) == 50_000)
    scene.set_aps_timing(6000, 5000)  # the interval cannot be shorter than the exposure
    later = scene.chunk(300_000, 600_000).frames
    assert all(f.exposure_us == 6000 for f in later)
    assert np.all(np.diff([f.t_us for f in later]) == 7000)
    assert later[0].index == first[-1].index + 1


def test_conditions_change_brightness_contrast_and_noise(route: Route) -> None:
    pose_t = 5_000_000
    stats = {}
    no_bursts = SensorConfig(dvs=DvsConfig(burst_rate_hz=0.0))
    for name in ("day", "morning", "sunset", "night"):
        tr = Traverse(route, name, seed=1)
        scene = TraverseScene(tr, no_bursts)
        img = scene._radiance(pose_t)
        lg = np.log(img + scene.config.dvs.dark_radiance)
        ground = lg[200:, :]
        noise = time_slice(scene.chunk(0, 1_500_000).events, 200_000, 1_500_000).size
        stats[name] = (float(img.mean()), float(np.std(np.diff(ground, axis=1))), noise)
    assert stats["day"][0] > stats["morning"][0] > stats["sunset"][0] > stats["night"][0]
    assert stats["day"][1] > stats["sunset"][1]
    assert stats["night"][2] > 3 * stats["day"][2]


def test_aps_read_noise_follows_the_condition(day: Traverse) -> None:
    from evpr_dataset.sim.aps import ApsModel
    dark = np.zeros((40, 50), np.float32)
    spread = []
    for noise in (1.5, 7.0):
        model = ApsModel(ApsConfig(black_level=100.0, column_fpn=0.0), dark.shape, 0, noise)
        frame = model.expose(dark, 1000, np.random.default_rng(0)) >> 6
        spread.append(float(np.std(frame.astype(np.float64))))
    assert spread[0] == pytest.approx(1.5, rel=0.15)
    assert spread[1] == pytest.approx(7.0, rel=0.1)


def test_bursts_and_hot_pixels_are_there(day_sim: Simulated) -> None:
    scene = day_sim.scene
    events = day_sim.chunk.events
    hot = scene.hot_pixels
    assert hot.shape == (scene.config.dvs.hot_pixels, 2)
    counts = count_image(time_slice(events, *STILL), DAVIS346_SENSOR_SIZE)
    assert np.all(counts[hot[:, 1], hot[:, 0]] > 50)
    bursts = scene.burst_us[scene.burst_us < 5_900_000]
    if bursts.size:
        bins = np.bincount(events["t"] // 500, minlength=12_000)
        assert np.all(bins[bursts // 500] + bins[bursts // 500 + 1] > 10 * np.median(bins))


def test_route_scene_from_url_values() -> None:
    scene = route_scene(condition="night", seed=4, route_m=150.0, route_seed=2,
                        exposure_us=20_000, frame_interval_us=50_000)
    assert scene.traverse.condition.name == "night" and scene.traverse.seed == 4
    assert scene.traverse.route.length_m == pytest.approx(150.0)
    assert (scene.exposure_us, scene.frame_interval_us) == (20_000, 50_000)
    with pytest.raises(SimError, match="unknown condition"):
        route_scene(condition="noon")


def test_bad_scene_requests(day: Traverse) -> None:
    scene = TraverseScene(day)
    with pytest.raises(SimError, match="invalid"):
        scene.chunk(-5, 10)
    with pytest.raises(SimError, match="invalid"):
        scene.chunk(10, 5)
    with pytest.raises(SimError, match="step_m"):
        SensorConfig(step_m=0.0)
    with pytest.raises(SimError, match="min_step_us"):
        SensorConfig(min_step_us=500)
    with pytest.raises(SimError, match="longer than the frame interval"):
        TraverseScene(day, SensorConfig(aps=ApsConfig(exposure_us=50_000)))
    with pytest.raises(SimError, match="chunk_us"):
        next(scene.iter_chunks(0))
    # Past the end there is nothing.  Reaching the end simulates the whole traverse, so
    # this is asked of a short, quick drive rendered coarsely, walked a piece at a time
    # (one chunk from 0 to the end of the 57 s day traverse took 1.4 GB and most of a
    # minute).
    short = Traverse(make_route(100.0, 0), "day", seed=1, style=DrivingStyle(
        cruise_mps=(15.0, 15.0), accel_mps2=(3.0, 3.0), start_still_s=0.0, end_still_s=0.0,
        stop_at_lights=0.0))
    coarse = TraverseScene(short, SensorConfig(step_m=1.0, step_px=20.0, min_step_us=20_000))
    (last,) = deque(coarse.iter_chunks(500_000), maxlen=1)
    assert last.end_us == short.duration_us
    assert last.events.size > 0 and last.frames and last.imu.size > 0
    tail = coarse.chunk(short.duration_us, short.duration_us + 100_000)
    assert tail.events.size == 0 and tail.frames == () and tail.imu.size == 0
