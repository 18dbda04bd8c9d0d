from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.events import EVENT_DTYPE, join_events, validate_events
from evpr_dataset.mock import (
    MockError,
    ReplayScene,
    SceneOptions,
    SyntheticConfig,
    SyntheticScene,
    available_scenes,
    make_scene,
    register_scene,
)
from evpr_dataset.samples import Frame, Scene, SensorChunk


def _chunks(scene: Scene, edges: list[int]) -> list[SensorChunk]:
    return [scene.chunk(a, b) for a, b in itertools.pairwise(edges)]


def test_synthetic_scene_is_deterministic_whatever_the_chunking() -> None:
    cfg = SyntheticConfig(edge_rate_hz=3e5, noise_rate_hz=2e4, hot_pixels=3,
                          burst_interval_us=50_000, burst_events=2000)
    a = SyntheticScene(cfg, seed=7)
    b = SyntheticScene(cfg, seed=7)
    coarse = _chunks(a, [0, 100_000, 200_000])
    fine = _chunks(b, [0, 1, 333, 10_000, 55_555, 123_456, 199_999, 200_000])
    ev_a = join_events([c.events for c in coarse])
    ev_b = join_events([c.events for c in fine])
    assert ev_a.size > 50_000
    assert np.array_equal(ev_a, ev_b)
    assert [f.t_us for c in coarse for f in c.frames] == [f.t_us for c in fine for f in c.frames]
    imu_a = np.concatenate([c.imu for c in coarse])
    imu_b = np.concatenate([c.imu for c in fine])
    assert imu_a.tobytes() == imu_b.tobytes()
    other = join_events([c.events for c in _chunks(SyntheticScene(cfg, seed=8), [0, 200_000])])
    assert not np.array_equal(other[:1000], ev_a[:1000])


def test_synthetic_scene_content() -> None:
    cfg = SyntheticConfig(edge_rate_hz=1e6, noise_rate_hz=1e5, hot_pixels=2, hot_rate_hz=5000,
                          burst_interval_us=100_000, burst_duration_us=500,
                          burst_events=30_000)
    scene = SyntheticScene(cfg, seed=1)
    c = scene.chunk(0, 1_000_000)
    validate_events(c.events, scene.sensor_size)
    assert c.events.size == pytest.approx(1.1e6 + 2 * 5000 + 10 * 30_000, rel=0.05)
    # hot pixels fire at their rate
    for x, y in scene._hot.tolist():
        n = np.count_nonzero((c.events["x"] == x) & (c.events["y"] == y))
        assert n >= 4000
    # bursts: the first 500 µs of every 100 ms hold their events
    t = c.events["t"]
    in_burst = np.count_nonzero((t % 100_000) < 500)
    assert in_burst > 0.9 * 10 * 30_000
    # events of the moving edges cluster at the bars' edges
    sel = c.events[(t > 1000) & (t < 90_000)][:2000]
    pos = scene.bar_positions(sel["t"])
    edges = np.concatenate([pos, pos + scene._bar_w], axis=1) % 346
    dist = np.min(np.abs(sel["x"][:, None] - edges), axis=1)
    assert np.median(dist) <= 2
    # frames every 40 ms with the default exposure, 10-bit values in the top bits
    assert [f.t_us for f in c.frames] == list(range(0, 1_000_000, 40_000))
    f = c.frames[1]
    assert f.image.shape == (260, 346) and f.image.dtype == np.uint16
    assert np.all(f.image % 64 == 0) and f.exposure_us == 4000
    # IMU: 1 kHz, gravity on +y, the pan's rotation on y
    assert c.imu.size == 1000
    assert np.mean(c.imu["ay"]) == pytest.approx(9.80665, abs=0.01)
    assert np.mean(c.imu["gy"]) == pytest.approx(120 / 320, abs=0.02)


def test_aps_timing_hook_changes_frames() -> None:
    scene = SyntheticScene(seed=1)
    scene.set_aps_timing(1000, 20_000)
    frames = scene.chunk(0, 100_000).frames
    assert [f.t_us for f in frames] == [0, 20_000, 40_000, 60_000, 80_000]
    assert frames[0].exposure_us == 1000


def test_scene_duration_ends_the_data() -> None:
    scene = make_scene("bars", {"duration_s": "0.05", "rate": "1e5"}, seed=2)
    assert scene.duration_us == 50_000
    assert scene.chunk(0, 100_000).events["t"].max() < 50_000
    assert scene.chunk(60_000, 70_000).events.size == 0


def test_noise_and_blank_scenes() -> None:
    noise = make_scene("noise", {"rate": "2e5"}).chunk(0, 500_000)
    assert noise.events.size == pytest.approx(1e5, rel=0.05)
    assert np.ptp(noise.events["x"]) > 300
    blank = make_scene("blank").chunk(0, 500_000)
    assert blank.events.size == 0 and len(blank.frames) > 0 and blank.imu.size == 500


def test_registry_and_options() -> None:
    assert {"bars", "noise", "blank", "replay"} <= set(available_scenes())
    with pytest.raises(MockError, match="unknown mock scene 'no_such'; registered scenes are"):
        make_scene("no_such")
    with pytest.raises(MockError, match="has no option\\(s\\) colour; it accepts"):
        make_scene("bars", {"colour": "red"})
    with pytest.raises(MockError, match="option rate='fast' is not a number in events/s"):
        make_scene("bars", {"rate": "fast"})
    with pytest.raises(MockError, match="is not in"):
        make_scene("bars", {"rate": "-1"})
    with pytest.raises(MockError, match="one of bars, checker, gradient"):
        make_scene("bars", {"pattern": "stripes"})


def test_other_packages_can_register_scenes() -> None:
    made: list[SceneOptions] = []

    def factory(opts: SceneOptions) -> Scene:
        made.append(opts)
        opts.get_choice("condition", ["day", "sunset"], "day")
        return SyntheticScene(SyntheticConfig(edge_rate_hz=0, noise_rate_hz=10), seed=opts.seed)

    register_scene("test_route", factory, "test scene", replace=True)
    scene = make_scene("test_route", {"condition": "sunset"}, seed=3)
    assert isinstance(scene, SyntheticScene) and scene.seed == 3
    assert made[0].seed == 3
    with pytest.raises(MockError, match="already registered"):
        register_scene("test_route", factory)
    with pytest.raises(MockError, match="must be letters"):
        register_scene("a b", factory)


def _recorded(n: int = 1000) -> np.ndarray:
    ev = np.zeros(n, dtype=EVENT_DTYPE)
    ev["t"] = 1_700_000_000_000_000 + np.arange(n) * 10
    ev["x"] = np.arange(n) % 346
    ev["y"] = np.arange(n) % 260
    ev["p"] = np.arange(n) % 2
    return ev


def test_replay_scene_streams_the_array_from_zero() -> None:
    ev = _recorded()
    img = np.zeros((260, 346), dtype=np.uint16)
    frames = (Frame(ev["t"][10], img, int(ev["t"][10]), int(ev["t"][10]) + 5),)
    scene = ReplayScene(ev, frames=frames)
    assert scene.duration_us == 9991
    parts = _chunks(scene, [0, 17, 5000, 10_000])
    out = join_events([p.events for p in parts])
    assert np.array_equal(out["t"], ev["t"] - ev["t"][0])
    assert np.array_equal(out[["x", "y", "p"]], ev[["x", "y", "p"]])
    assert [f.t_us for p in parts for f in p.frames] == [100]
    looped = ReplayScene(ev, loop=True)
    assert looped.duration_us is None
    second = looped.chunk(9991, 9991 + 100)
    assert second.events["t"].tolist() == list(range(9991, 9991 + 100, 10))


def test_replay_scene_checks_its_input(tmp_path: Path) -> None:
    ev = _recorded()
    with pytest.raises(Exception, match="sorted"):
        ReplayScene(ev[::-1].copy())
    with pytest.raises(Exception, match="outside"):
        ReplayScene(ev, sensor_size=(10, 10))
    path = tmp_path / "ev.npy"
    np.save(path, ev)
    scene = make_scene("replay", {"path": str(path)})
    assert scene.chunk(0, 100).events.size == 10
    with pytest.raises(MockError, match="needs path="):
        make_scene("replay")
    np.save(tmp_path / "bad.npy", np.zeros(3))
    with pytest.raises(MockError, match="not EVENT_DTYPE"):
        make_scene("replay", {"path": str(tmp_path / "bad.npy")})
    with pytest.raises(MockError, match="cannot load"):
        make_scene("replay", {"path": str(tmp_path / "missing.npy")})


def test_plug_in_scene_modules_load_on_first_use(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib
    import importlib.util

    from evpr_dataset.mock import registry

    loaded: list[str] = []

    def fake_import(name: str) -> None:
        loaded.append(name)
        register_scene("plugged", lambda o: SyntheticScene(seed=o.seed), replace=True)

    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name: object() if name.endswith(".plugged_scene") else None)
    monkeypatch.setattr(importlib, "import_module", fake_import)
    monkeypatch.delitem(registry._SCENES, "plugged", raising=False)
    scene = make_scene("plugged", seed=5)
    assert loaded == ["evpr_dataset.mock.plugged_scene"]
    assert isinstance(scene, SyntheticScene) and scene.seed == 5
    with pytest.raises(MockError, match="unknown mock scene 'absent'"):
        make_scene("absent")


# -- what a mistyped URL gets ----------------------------------------------------------------


@pytest.fixture
def fresh_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    """The scene registry as a program sees it right after ``import evpr_dataset.mock``.

    Scenes other tests registered are gone, and no plug-in module is imported yet.
    """
    import sys

    from evpr_dataset.mock import registry
    from evpr_dataset.mock.scenes import register_builtin_scenes

    monkeypatch.setattr(registry, "_SCENES", {})
    for module in [m for m in sys.modules
                   if m.startswith("evpr_dataset.mock.") and m.endswith("_scene")]:
        monkeypatch.delitem(sys.modules, module)
    register_builtin_scenes()


def _listed_in_unknown_scene_error() -> list[str]:
    with pytest.raises(MockError, match="unknown mock scene 'bras'") as err:
        make_scene("bras")
    return str(err.value).partition("registered scenes are ")[2].split(", ")


@pytest.mark.parametrize("url", [
    "mock://?scene=bras", "mock://?scene=bars&rate=fast", "mock://?scene=bars&colour=red",
    "mock://?speed=-1", "mock://?loop_s=0.1&duration_s=2", "mock://?scene=route&condition=noon",
])
def test_a_mistyped_mock_url_is_a_value_error_not_an_os_error(url: str) -> None:
    from evpr_dataset.davis import open_device
    from evpr_dataset.errors import EvprError

    with pytest.raises(MockError) as err:
        open_device(url)
    assert isinstance(err.value, ValueError) and isinstance(err.value, EvprError)
    assert not isinstance(err.value, OSError)  # nothing a reconnect or a retry would fix


@pytest.mark.usefixtures("fresh_registry")
def test_an_unknown_scene_lists_every_registered_scene_plug_ins_included() -> None:
    listed = _listed_in_unknown_scene_error()
    assert "route" in listed  # a plug-in module nobody has imported yet
    assert listed == list(available_scenes())
    assert {"bars", "noise", "blank", "replay", "route"} <= set(listed)
    register_scene("just_added", lambda o: SyntheticScene(seed=o.seed), "a test scene")
    assert "just_added" in _listed_in_unknown_scene_error()


@pytest.mark.usefixtures("fresh_registry")
def test_every_scene_an_unknown_scene_lists_opens(tmp_path: Path) -> None:
    from evpr_dataset.davis import DeviceConfig, open_device

    np.save(tmp_path / "ev.npy", _recorded(20_000))
    # What a scene needs (replay: a file) or what keeps it quick (route: a short one).
    options = {"replay": f"&path={tmp_path / 'ev.npy'}", "route": "&route_m=120"}
    for name in _listed_in_unknown_scene_error():
        with open_device(f"mock://?scene={name}&seed=1&speed=0{options.get(name, '')}") as cam:
            cam.configure(DeviceConfig())
            cam.start()
            got = 0
            for _ in range(100):
                batch = cam.read(timeout_s=2.0)
                if batch is not None:
                    got += batch.events.size + len(batch.frames) + batch.imu.size
                if got:
                    break
            cam.stop()
        assert got > 0, f"scene {name!r} opened but streamed nothing"
