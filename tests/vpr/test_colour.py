"""Colour mode: the sub-grid split and merge, colour FireNet/E2VID, colour downstream."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evpr_dataset.color_filter import ColorFilter, set_color_filter
from evpr_dataset.errors import EvalError
from evpr_dataset.events import EVENT_DTYPE, EventArray
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.vpr.colour import (
    CHANNELS,
    merge_channels,
    split_events,
    subgrid_voxels,
    upsampled_channels,
)
from evpr_dataset.vpr.descriptors import make_descriptor, to_grey
from evpr_dataset.vpr.firenet import (
    Padding,
    finisher,
    save_firenet_npz,
    voxel_grid,
)
from evpr_dataset.vpr.pipeline import describe_source, describe_traverse
from evpr_dataset.vpr.reconstruction import make_reconstruction, reconstruct_windows
from evpr_dataset.vpr.windows import ArraySource, WindowSpec, build_window_table, iter_windows
from tests.conftest import T0_US, random_events
from tests.vpr.test_firenet import random_weights

SENSOR = (40, 30)


def _events(xy: list[tuple[int, int]], t0: int = T0_US) -> EventArray:
    out = np.zeros(len(xy), dtype=EVENT_DTYPE)
    out["t"] = t0 + np.arange(len(xy)) * 10
    out["x"] = [x for x, _ in xy]
    out["y"] = [y for _, y in xy]
    out["p"] = np.arange(len(xy)) % 2
    return out


@pytest.mark.parametrize("name", ["RGBG", "GBGR", "WBGR"])
def test_each_event_lands_in_its_sub_grid_with_halved_coordinates(name: str) -> None:
    layout = ColorFilter(name)
    rng = np.random.default_rng(1)
    ev = _events([(int(x), int(y)) for x, y in zip(rng.integers(0, 40, 200),
                                                   rng.integers(0, 30, 200), strict=True)])
    parts = split_events(ev, layout)
    assert sum(p.size for p in parts.values()) == ev.size
    off = layout.offsets()
    for role, part in parts.items():
        dy, dx = off[role]
        mine = ev[(ev["x"] % 2 == dx) & (ev["y"] % 2 == dy)]
        np.testing.assert_array_equal(part["x"], mine["x"] // 2)
        np.testing.assert_array_equal(part["y"], mine["y"] // 2)
        np.testing.assert_array_equal(part["t"], mine["t"])  # order and times kept
        np.testing.assert_array_equal(part["p"], mine["p"])
    # the DAVIS346 colour: red at even rows and columns, blue at odd ones
    rgbg: Any = split_events(_events([(4, 6), (5, 6), (4, 7), (5, 7)]), ColorFilter("RGBG"))
    assert [(int(rgbg[c]["x"][0]), int(rgbg[c]["y"][0])) for c in "RGWB"] == [(2, 3)] * 4
    assert [int(rgbg[c]["t"][0] - T0_US) for c in "RGWB"] == [0, 10, 20, 30]


def test_the_sub_grid_voxels_are_the_voxel_grid_of_the_split_events() -> None:
    layout = ColorFilter("RGBG")
    rng = np.random.default_rng(2)
    n = 400
    ev = np.zeros(n, dtype=EVENT_DTYPE)
    ev["t"] = T0_US + np.sort(rng.integers(0, 50_000, n))
    ev["x"], ev["y"] = rng.integers(0, 40, n), rng.integers(0, 30, n)
    ev["p"] = rng.integers(0, 2, n)
    # every sub-grid holds the window's first and last time: the same span when alone
    for i, (dy, dx) in enumerate(layout.offsets().values()):
        ev["x"][i], ev["y"][i], ev["t"][i] = dx, dy, ev["t"][0]
        ev["x"][-1 - i], ev["y"][-1 - i], ev["t"][-1 - i] = dx, dy, ev["t"][-1]
    full = voxel_grid(ev, SENSOR)
    sub = subgrid_voxels(full, layout)
    assert sub.shape == (4, 5, 15, 20)
    parts = split_events(ev, layout)
    for k, c in enumerate(CHANNELS):
        np.testing.assert_allclose(sub[k], voxel_grid(parts[c], (20, 15)), atol=1e-6)


def test_upsampling_shifts_each_channel_by_its_tile_position() -> None:
    layout = ColorFilter("RGBG")
    flat = {c: np.full((15, 20), 0.6, dtype=np.float32) for c in CHANNELS}
    up = upsampled_channels(flat, layout)
    v = int(0.6 * 255)
    assert all(u.shape == (30, 40) for u in up.values())
    assert (up["R"] == v).all()
    assert (up["G"][:, 0] == 0).all() and (up["G"][:, 1:] == v).all()  # dx = 1
    assert (up["W"][0] == 0).all() and (up["W"][1:] == v).all()  # dy = 1
    assert (up["B"][0] == 0).all() and (up["B"][:, 0] == 0).all() and (up["B"][1:, 1:] == v).all()
    # a single bright sub-pixel (i, j) ends up centred on its own full-resolution pixels
    for c in CHANNELS:
        one = {d: np.zeros((15, 20), dtype=np.float32) for d in CHANNELS}
        one[c][5, 7] = 1.0
        img = upsampled_channels(one, layout)[c].astype(float)
        dy, dx = layout.offsets()[c]
        rows, cols = np.nonzero(img == img.max())
        assert set(rows) == {10 + dy, 11 + dy} and set(cols) == {14 + dx, 15 + dx}


def test_merging_constant_channels_gives_their_colour() -> None:
    import cv2

    layout = ColorFilter("RGBG")
    r, g, b = 0.8, 0.4, 0.2
    chans = {"R": r, "G": g, "W": g, "B": b}
    flat: dict[Any, Any] = {c: np.full((15, 20), v, dtype=np.float32) for c, v in chans.items()}
    bgr = np.array([[[int(b * 255), int(g * 255), int(r * 255)]]], dtype=np.uint8)
    light = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB)[0, 0, 0]
    grey = np.full((30, 40), (light + 0.5) / 255, dtype=np.float32)  # floor gives `light`
    out = merge_channels(grey, flat, layout)
    assert out.shape == (30, 40, 3) and out.dtype == np.float32
    want = np.array([int(r * 255), int(g * 255), int(b * 255)])
    assert np.abs(out[1:, 1:] * 255 - want).max() <= 2  # the shifted-in edge aside
    # the grey image sets the lightness: darker grey, darker colour, same hue order
    dark = merge_channels(grey * 0.5, flat, layout)[5, 5]
    assert dark.sum() < out[5, 5].sum() and dark[0] > dark[1] > dark[2]


# --- colour FireNet ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> str:
    path = tmp_path_factory.mktemp("w") / "firenet.npz"
    save_firenet_npz(random_weights(4), path)
    return str(path)


def _stream() -> EventArray:
    return random_events(3_000, seed=7, span_us=200_000, sensor_size=SENSOR)


@pytest.mark.parametrize("engine", ["numpy", "torch"])
def test_colour_firenet_equals_stepping_each_sub_grid_alone(weights: str, engine: str) -> None:
    if engine == "torch":
        pytest.importorskip("torch")
    layout = ColorFilter("GRGB")
    m: Any = make_reconstruction("firenet", {"weights": weights, "engine": engine, "color": True,
                                        "color_filter": "GRGB", "auto_hdr": True},
                            sensor_size=SENSOR)
    grey_m: Any = make_reconstruction("firenet", {"weights": weights, "engine": engine},
                                 sensor_size=SENSOR)
    assert m.channels == 3 and grey_m.channels == 1
    src = ArraySource(_stream(), SENSOR)
    table = build_window_table(src, WindowSpec("count", 0.5))
    windows = [ev for _w, ev in iter_windows(src, table, 0, 4)]
    sub_pad = Padding.for_size(20, 15)
    done = finisher(sub_pad, 0.3, 1.0)
    hidden: dict[str, Any] = dict.fromkeys(CHANNELS)
    state, grey_state = m.initial_state(), grey_m.initial_state()
    for ev in windows:
        grey, channels, state = m.colour.step_channels(ev, state)
        alone: dict[str, np.ndarray] = {}
        sub = subgrid_voxels(m.voxels(ev), layout)
        for k, c in enumerate(CHANNELS):
            raw, hidden[c] = m.engine.forward(sub_pad.pad(sub[k]), hidden[c])
            alone[c] = done(raw)
            assert alone[c].shape == (15, 20)
            np.testing.assert_allclose(channels[c], alone[c], atol=1e-5)
        grey_image, grey_state = grey_m.step(ev, grey_state)  # auto-HDR off in colour mode
        np.testing.assert_allclose(grey, grey_image, atol=1e-6)
    # the merged image of the last window, through the registry's driver and batched
    image = dict(reconstruct_windows(m, src, table, [4]))[4]
    assert image.shape == (30, 40, 3) and image.dtype == np.float32
    np.testing.assert_array_equal(image, merge_channels(grey, channels, layout))


def test_colour_warm_ups_batched_equal_one_by_one(weights: str) -> None:
    src = ArraySource(_stream(), SENSOR)
    table = build_window_table(src, WindowSpec("count", 0.25))
    wanted = [4, 6, 8, 9]
    got = {}
    for batch in (1, 3):
        m = make_reconstruction("firenet", {"weights": weights, "color": True,
                                            "warmup_windows": 2, "batch_places": batch},
                                sensor_size=SENSOR)
        got[batch] = dict(reconstruct_windows(m, src, table, wanted))
    for w in wanted:  # the same to the float32 rounding of batched products (< 1 grey level)
        assert np.abs(got[1][w] - got[3][w]).max() <= 1 / 255 + 1e-6


def test_colour_options_are_checked_and_the_grey_cache_key_is_unchanged(weights: str) -> None:
    grey = make_reconstruction("firenet", {"weights": weights}, sensor_size=SENSOR)
    assert "color" not in grey.cache_key()["config"]
    colour = make_reconstruction("firenet", {"weights": weights, "color": True},
                                 sensor_size=SENSOR)
    assert colour.cache_key()["config"]["color"] is True
    assert colour.config_hash() != grey.config_hash()
    with pytest.raises(EvalError, match="RGBG"):
        make_reconstruction("firenet", {"weights": weights, "color": True,
                                        "color_filter": "RGGB"}, sensor_size=SENSOR)
    with pytest.raises(EvalError, match="mono"):
        make_reconstruction("firenet", {"weights": weights, "color": True,
                                        "color_filter": "mono"}, sensor_size=SENSOR)
    with pytest.raises(EvalError, match="even"):
        make_reconstruction("firenet", {"weights": weights, "color": True},
                            sensor_size=(41, 30))


def test_colour_e2vid_steps_five_passes(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from evpr_dataset.vpr.e2vid import E2VidArchitecture
    from tests.vpr.test_e2vid import checkpoint

    path = checkpoint(tmp_path / "e.pth.tar", E2VidArchitecture(
        num_encoders=2, base_num_channels=4, num_residual_blocks=1))
    m: Any = make_reconstruction("e2vid", {"weights": str(path), "color": True,
                                           "warmup_windows": 2}, sensor_size=SENSOR)
    src = ArraySource(_stream(), SENSOR)
    table = build_window_table(src, WindowSpec("count", 0.5))
    image = dict(reconstruct_windows(m, src, table, [4]))[4]
    assert image.shape == (30, 40, 3) and image.min() >= 0 and image.max() <= 1
    state = m.initial_state()
    for _w, ev in iter_windows(src, table, 2, 4):
        last, state = m.step(ev, state)
    np.testing.assert_array_equal(last, image)
    assert len(state.sub) == 4  # one state per sub-grid, stepped one after the other


# --- downstream ---------------------------------------------------------------------------


def _rgb(n: int = 3, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 30, 40, 3), dtype=np.uint8)


@pytest.mark.parametrize("name", ["sad", "pixels", "hog"])
def test_classical_descriptors_describe_colour_as_its_opencv_grey(name: str) -> None:
    import cv2

    rgb = _rgb()
    grey = to_grey(rgb)
    assert grey.shape == (3, 30, 40)
    np.testing.assert_array_equal(grey[1], cv2.cvtColor(rgb[1], cv2.COLOR_RGB2GRAY))
    d = make_descriptor(name, None, image_size=(40, 30))
    np.testing.assert_array_equal(d.describe(rgb), d.describe(grey))


def test_netvlad_takes_the_rgb_channels(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from tests.vpr.test_descriptors import nanne_state, vlad_params
    from tests.vpr.test_descriptors import vgg as vgg_fixture

    vgg = vgg_fixture.__wrapped__()  # type: ignore[attr-defined]
    torch.save({"state_dict": nanne_state(vgg, vlad_params(), wpca=False)}, tmp_path / "n.pth")
    d = make_descriptor("netvlad", {"weights": str(tmp_path / "n.pth")}, image_size=(48, 40))
    rgb = np.random.default_rng(3).integers(0, 256, (2, 40, 48, 3), dtype=np.uint8)
    grey = to_grey(rgb)
    same = np.repeat(grey[..., None], 3, axis=3)
    np.testing.assert_allclose(d.describe(same), d.describe(grey), atol=1e-6)
    assert np.abs(d.describe(rgb) - d.describe(grey)).max() > 1e-3
    feats = d.features(rgb.transpose(0, 3, 1, 2).astype(np.float64))  # type: ignore[attr-defined]
    assert feats.shape[:2] == (2, 512)


def test_the_pipeline_stores_colour_images_and_takes_the_recordings_layout(
    tmp_path: Path, weights: str
) -> None:
    events = _stream()
    cfg = {"weights": weights, "color": True, "warmup_windows": 1}
    places = np.array([T0_US + 80_000, T0_US + 150_000])
    spec = [WindowSpec("count", 0.5)]
    src = ArraySource(events, SENSOR)
    rows = describe_source(src, places, windows=spec, reconstruction="firenet",
                           reconstruction_config=cfg, descriptor="pixels", progress=False,
                           cache_path=tmp_path / "c.h5", fingerprint={"x": 1})
    assert rows["N0.5"].shape[0] == 2
    import h5py

    with h5py.File(tmp_path / "c.h5") as f:
        shapes: list[tuple[int, ...]] = []
        f.visititems(lambda n, o: shapes.append(o.shape) if n.endswith("/images") else None)
    assert shapes == [(2, 30, 40, 3)]
    # a recording that names its layout: GRGB is used (the images differ from RGBG's)
    rec = tmp_path / "g.mcap"
    with RecordingWriter(rec, sensor_size=SENSOR) as w:
        set_color_filter(w, "GRGB")
        w.write_events(events)
    grgb = describe_traverse(rec, places, windows=spec, reconstruction="firenet",
                             reconstruction_config=cfg, descriptor="pixels", progress=False)
    explicit = describe_source(src, places, windows=spec, reconstruction="firenet",
                               reconstruction_config={**cfg, "color_filter": "GRGB"},
                               descriptor="pixels", progress=False)
    np.testing.assert_array_equal(grgb["N0.5"], explicit["N0.5"])
    assert np.abs(grgb["N0.5"] - rows["N0.5"]).max() > 0
    mono = tmp_path / "m.mcap"
    with RecordingWriter(mono, sensor_size=SENSOR) as w:
        set_color_filter(w, "mono")
        w.write_events(events)
    with pytest.raises(EvalError, match="mono camera"):
        describe_traverse(mono, places, windows=spec, reconstruction="firenet",
                          reconstruction_config=cfg, descriptor="pixels", progress=False)
