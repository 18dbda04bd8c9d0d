from __future__ import annotations

import math
import pickle
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evpr_dataset.errors import EvalError
from evpr_dataset.events import EVENT_DTYPE, EventArray, from_e2vid
from evpr_dataset.vpr.firenet import (
    FIRENET_SHAPES,
    FireNetReconstruction,
    NumpyFireNet,
    Padding,
    TorchFireNet,
    gaussian_kernel,
    load_firenet_weights,
    normalise_voxels,
    save_firenet_npz,
    voxel_grid,
)
from evpr_dataset.vpr.reconstruction import make_reconstruction, reconstruct_windows
from evpr_dataset.vpr.torchfile import LEGACY_MAGIC, WeightsError, load_tensors
from evpr_dataset.vpr.windows import (
    ArraySource,
    WindowSpec,
    align_places,
    build_window_table,
    iter_windows,
)
from tests.conftest import T0_US, random_events

HAS_TORCH = True
try:
    import torch
except ImportError:  # the learned extra is optional
    HAS_TORCH = False

needs_torch = pytest.mark.skipif(not HAS_TORCH, reason="torch is not installed")


def random_weights(seed: int = 0, scale: float = 0.2) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {k: (rng.standard_normal(s) * scale).astype(np.float32)
            for k, s in FIRENET_SHAPES.items()}


def weights_dir(shared_dir: Path) -> Path:
    d = shared_dir / "weights" / "firenet"
    if not (d / "firenet_1000_state_dict.npz").is_file():
        pytest.skip("FireNet weights are not in ../shared/weights/firenet")
    return d


def ecd_events(shared_dir: Path) -> EventArray:
    path = shared_dir / "event_data" / "ecd_slider_depth_chunk" / "events_chunk.txt"
    return from_e2vid(np.loadtxt(path))


# --- weights -------------------------------------------------------------------------------


def test_the_checkpoint_loads_the_same_through_every_reader(
    shared_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    d = weights_dir(shared_dir)
    npz = load_firenet_weights(d / "firenet_1000_state_dict.npz")
    assert sum(v.size for v in npz.values()) == 37_777
    legacy = load_tensors(d / "firenet_1000_legacy_evreal.pth")  # the tensors-only reader
    assert legacy["epoch"] == 1000 and legacy["arch"] == "FireNet"
    for k, v in npz.items():
        np.testing.assert_array_equal(legacy["state_dict"][k], v)
    if HAS_TORCH:
        via_torch = load_firenet_weights(d / "firenet_1000_legacy_evreal.pth")
        assert all(np.array_equal(via_torch[k], v) for k, v in npz.items())
    monkeypatch.setitem(sys.modules, "torch", None)  # as without the learned extra
    without = load_firenet_weights(d / "firenet_1000_legacy_evreal.pth")
    assert all(np.array_equal(without[k], v) for k, v in npz.items())


def test_wrong_shapes_and_architectures_name_the_tensor(tmp_path: Path) -> None:
    w = random_weights()
    w["net.resblocks.0.conv.conv2.weight"] = np.zeros((16, 8, 3, 3), np.float32)
    save_firenet_npz(w, tmp_path / "bad.npz")
    with pytest.raises(WeightsError, match=r"tensor 'net.resblocks.0.conv.conv2.weight' has "
                                           r"shape \(16, 8, 3, 3\), FireNet \(firenet_1000\) "
                                           r"expects \(16, 16, 3, 3\)"):
        load_firenet_weights(tmp_path / "bad.npz")
    e2vid_like = {"unetrecurrent.head.conv2d.weight": np.zeros((32, 5, 5, 5), np.float32)}
    np.savez(tmp_path / "e2vid.npz", **e2vid_like)  # type: ignore[arg-type]
    with pytest.raises(WeightsError, match=r"not a firenet_1000 FireNet state dict: it missing "
                                           r"24 tensor\(s\), first 'net.head.conv.conv2d.weight'"
                                           r" and has 1 unexpected tensor"):
        load_firenet_weights(tmp_path / "e2vid.npz")
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match=r"junk\.pth"):
        load_firenet_weights(tmp_path / "junk.pth")


def test_event_cnn_minimal_names_map_onto_the_legacy_ones(tmp_path: Path) -> None:
    w = random_weights(1)
    renames = {"net.head.conv.conv2d.": "head.conv2d.", "net.head.recurrent_block.": "G1.",
               "net.resblocks.0.conv.": "R1.", "net.resblocks.0.recurrent_block.": "G2.",
               "net.resblocks.1.": "R2.", "net.pred.conv2d.": "pred.conv2d."}
    minimal = {}
    for k, v in w.items():
        for old, new in renames.items():
            if k.startswith(old):
                minimal["module." + new + k[len(old):]] = v
    np.savez(tmp_path / "minimal.npz", **minimal)  # type: ignore[arg-type]
    loaded = load_firenet_weights(tmp_path / "minimal.npz")
    assert all(np.array_equal(loaded[k], v) for k, v in w.items())


class _Evil:
    def __reduce__(self) -> tuple[Any, ...]:
        return (print, ("this must never run",))


def test_a_pickle_that_runs_code_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                            ) -> None:
    legacy = tmp_path / "evil.pth"
    with open(legacy, "wb") as f:
        for obj in (LEGACY_MAGIC, 1001, {"little_endian": True}, {"state_dict": _Evil()}):
            pickle.dump(obj, f, protocol=2)
    with pytest.raises(WeightsError, match=r"refers to (__builtin__|builtins).print.*refused"):
        load_tensors(legacy)
    zipped = tmp_path / "evil_zip.pth"
    with zipfile.ZipFile(zipped, "w") as zf:
        zf.writestr("archive/data.pkl", pickle.dumps({"x": _Evil()}, protocol=2))
    with pytest.raises(WeightsError, match="refused"):
        load_tensors(zipped)
    assert "never run" not in capsys.readouterr().out


@needs_torch
def test_the_tensor_reader_matches_torch_on_zip_checkpoints(tmp_path: Path) -> None:
    t = torch.arange(24, dtype=torch.float32).reshape(2, 3, 4)
    obj = {"state_dict": {"a": t, "b": t.transpose(0, 2), "c": t[1], "i": torch.tensor([7, 8])},
           "epoch": 3}
    torch.save(obj, tmp_path / "ck.pth")
    got = load_tensors(tmp_path / "ck.pth")
    assert got["epoch"] == 3
    for k, v in obj["state_dict"].items():  # type: ignore[attr-defined]
        np.testing.assert_array_equal(got["state_dict"][k], v.numpy())


# --- pre- and post-processing --------------------------------------------------------------


def test_voxel_grid_matches_the_per_event_definition() -> None:
    events = random_events(400, seed=3, span_us=10_000, sensor_size=(7, 5))
    grid = voxel_grid(events, (7, 5))
    ref = np.zeros((5, 5, 7))
    t0, t1 = int(events["t"][0]), int(events["t"][-1])
    for t, x, y, p in events.tolist():
        ts = 4 * (t - t0) / (t1 - t0)
        b = int(ts)
        pol = 1 if p else -1
        ref[b, y, x] += pol * (1 - (ts - b))
        if b + 1 < 5:
            ref[b + 1, y, x] += pol * (ts - b)
    np.testing.assert_allclose(grid, ref, atol=1e-5)
    assert grid.dtype == np.float32


def test_legacy_normalisation_keeps_zeros_and_standardises_the_rest() -> None:
    rng = np.random.default_rng(0)
    g = np.where(rng.random((5, 9, 11)) < 0.3, rng.standard_normal((5, 9, 11)) + 2, 0)
    n = normalise_voxels(g.astype(np.float32))
    nz = g != 0
    assert np.all(n[~nz] == 0)
    assert abs(float(n[nz].mean())) < 1e-5 and abs(float(n[nz].std()) - 1) < 1e-4
    assert not normalise_voxels(np.ones((2, 2, 2), np.float32)).any()  # std 0


def test_padding_and_crop_follow_crop_parameters() -> None:
    assert Padding.for_size(346, 260) == Padding(6, 6, 3, 3)  # 352×272
    assert Padding.for_size(240, 180) == Padding(6, 6, 0, 0)
    p = Padding.for_size(345, 259)
    assert (p.left, p.right, p.top, p.bottom) == (4, 3, 7, 6)
    x = np.random.default_rng(1).random((5, 259, 345)).astype(np.float32)
    padded = p.pad(x)
    assert padded.shape == (5, 272, 352)
    assert padded[0, 6, 4] == padded[0, 8, 4]  # reflection about the first real row (7)
    np.testing.assert_array_equal(p.crop(padded), x)


def test_gaussian_kernel_is_rpg_e2vids_gkern() -> None:
    from scipy import stats

    k = gaussian_kernel(5, 1.0)
    interval = 3.0 / 5
    edges = np.linspace(-1 - interval / 2, 1 + interval / 2, 6)
    k1 = np.diff(stats.norm.cdf(edges))
    ref = np.sqrt(np.outer(k1, k1))
    np.testing.assert_allclose(k, ref / ref.sum(), rtol=1e-12)


# --- engines -------------------------------------------------------------------------------


def _conv(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> Any:
    k = w.shape[-1]
    p = k // 2
    xp = np.pad(x.astype(np.float64), ((0, 0), (p, p), (p, p)))
    h, wd = x.shape[1:]
    out = np.zeros((w.shape[0], h, wd)) + b[:, None, None]
    for dy in range(k):
        for dx in range(k):
            out += np.einsum("oc,chw->ohw", w[:, :, dy, dx], xp[:, dy:dy + h, dx:dx + wd])
    return out


def naive_forward(w: dict[str, np.ndarray], x: np.ndarray,
                  states: list[np.ndarray] | None) -> tuple[np.ndarray, list[np.ndarray]]:
    """FireNet written out literally, float64, with the original concatenating ConvGRU."""
    def sig(v: np.ndarray) -> Any:
        return 1 / (1 + np.exp(-v))

    def gru(pre: str, inp: np.ndarray, h: np.ndarray | None) -> Any:
        h = np.zeros_like(inp) if h is None else h
        s = np.concatenate([inp, h])
        u = sig(_conv(s, w[pre + "update_gate.weight"], w[pre + "update_gate.bias"]))
        r = sig(_conv(s, w[pre + "reset_gate.weight"], w[pre + "reset_gate.bias"]))
        o = np.tanh(_conv(np.concatenate([inp, h * r]), w[pre + "out_gate.weight"],
                          w[pre + "out_gate.bias"]))
        return h * (1 - u) + o * u

    def conv(name: str, inp: np.ndarray) -> Any:
        return _conv(inp, w[name + ".weight"], w[name + ".bias"])

    h0, h1 = (None, None) if states is None else states
    a = np.maximum(conv("net.head.conv.conv2d", x), 0)
    s0 = gru("net.head.recurrent_block.", a, h0)
    b = np.maximum(conv("net.resblocks.0.conv.conv1", s0), 0)
    b = np.maximum(conv("net.resblocks.0.conv.conv2", b) + s0, 0)
    s1 = gru("net.resblocks.0.recurrent_block.", b, h1)
    c = np.maximum(conv("net.resblocks.1.conv1", s1), 0)
    c = np.maximum(conv("net.resblocks.1.conv2", c) + s1, 0)
    return conv("net.pred.conv2d", c)[0], [s0, s1]


def test_numpy_engine_matches_the_literal_network() -> None:
    w = random_weights(2)
    engine = NumpyFireNet(w)
    rng = np.random.default_rng(5)
    s_np: list[Any] | None = None
    s_ref: list[np.ndarray] | None = None
    for _ in range(3):
        x = rng.standard_normal((5, 16, 24)).astype(np.float32)
        out, s_np = engine.forward(x, s_np)
        ref, s_ref = naive_forward(w, x, s_ref)
        np.testing.assert_allclose(out, ref, atol=2e-5)
        for a, b in zip(s_np, s_ref, strict=True):
            np.testing.assert_allclose(a, b, atol=2e-5)


@needs_torch
def test_numpy_and_torch_engines_agree_on_real_weights_and_events(shared_dir: Path) -> None:
    d = weights_dir(shared_dir)
    events = ecd_events(shared_dir)
    common = {"weights": str(d / "firenet_1000_state_dict.npz"), "warmup_windows": None}
    fn_np = make_reconstruction("firenet", common | {"engine": "numpy"}, sensor_size=(240, 180))
    fn_t = make_reconstruction("firenet", common | {"engine": "torch"}, sensor_size=(240, 180))
    assert isinstance(fn_np, FireNetReconstruction) and isinstance(fn_t, FireNetReconstruction)
    assert isinstance(fn_np.engine, NumpyFireNet) and isinstance(fn_t.engine, TorchFireNet)
    s_np, s_t = fn_np.initial_state(), fn_t.initial_state()
    worst_raw = worst_img = 0.0
    for i in range(0, 3 * 4320, 4320):
        window = events[i:i + 4320]
        raw_np, s_np = fn_np.raw_step(window, s_np)
        raw_t, s_t = fn_t.raw_step(window, s_t)
        worst_raw = max(worst_raw, float(np.abs(raw_np - raw_t).max()))
        img_np, s_np = fn_np.finish(raw_np, s_np)
        img_t, s_t = fn_t.finish(raw_t, s_t)
        worst_img = max(worst_img, float(np.abs(img_np - img_t).max()))
        assert img_np.shape == (180, 240)
    assert worst_raw < 1e-4 and worst_img < 1e-4
    assert fn_np.config_hash() == fn_t.config_hash()  # a cache from one serves the other


def test_firenet_beats_the_event_count_image_against_the_aps_frames(shared_dir: Path) -> None:
    import cv2

    d = weights_dir(shared_dir)
    root = shared_dir / "event_data" / "ecd_slider_depth_chunk"
    src = ArraySource(ecd_events(shared_dir), (240, 180))
    frames = [(round(float(a) * 1e6), cv2.imread(str(root / b), cv2.IMREAD_GRAYSCALE))
              for a, b in (line.split() for line in (root / "images.txt").read_text().splitlines())]
    frames = frames[1:5]  # the frames inside the event chunk
    table = build_window_table(src, WindowSpec("count", 0.1))
    windows = align_places(table, np.array([t for t, _ in frames]))

    def mean_corr(name: str, cfg: dict[str, Any]) -> float:
        method = make_reconstruction(name, cfg, sensor_size=(240, 180))
        images = dict(reconstruct_windows(method, src, table, windows.tolist()))
        return float(np.mean([np.corrcoef(images[w].ravel(), np.asarray(f).ravel())[0, 1]
                              for w, (_, f) in zip(windows, frames, strict=True)]))

    firenet = mean_corr("firenet", {"weights": str(d / "firenet_1000_state_dict.npz"),
                                    "warmup_windows": None, "engine": "numpy"})
    count = mean_corr("event_count", {})
    assert firenet > 0.45 and firenet > count + 0.3


def test_firenet_says_what_it_needs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(EvalError, match="needs user-supplied weights: pass the 'weights' option"):
        make_reconstruction("firenet", sensor_size=(32, 32))
    with pytest.raises(EvalError, match="does not exist"):
        make_reconstruction("firenet", {"weights": str(tmp_path / "none.pth")},
                            sensor_size=(32, 32))
    save_firenet_npz(random_weights(), tmp_path / "w.npz")
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(EvalError, match=r"needs PyTorch.*evpr-dataset\[learned\]"):
        make_reconstruction("firenet", {"weights": str(tmp_path / "w.npz"), "engine": "torch"},
                            sensor_size=(32, 32))
    auto = make_reconstruction("firenet", {"weights": str(tmp_path / "w.npz")},
                               sensor_size=(32, 32))
    assert isinstance(auto, FireNetReconstruction) and isinstance(auto.engine, NumpyFireNet)
    image, _state = auto.step(random_events(300, sensor_size=(32, 32)), auto.initial_state())
    assert image.shape == (32, 32) and image.min() >= 0 and image.max() <= 1


# --- voxel arithmetic ----------------------------------------------------------------------


def _events(t: list[int], x: list[int], y: list[int], p: list[int]) -> EventArray:
    ev = np.empty(len(t), dtype=EVENT_DTYPE)
    ev["t"], ev["x"], ev["y"], ev["p"] = t, x, y, p
    return ev


def test_rpg_e2vid_arithmetic_puts_a_tiny_weight_past_a_bin_boundary() -> None:
    # 6, 2506 and 10006 µs: the middle event lies exactly on the boundary of bins 1 and 2.
    # In seconds, 4·(0.002506 − 0.000006)/(0.010006 − 0.000006) rounds to 1 + 2.2e-16.
    ev = _events([6, 2506, 10_006], [0, 1, 2], [0, 0, 0], [1, 0, 1])
    exact = voxel_grid(ev, (3, 1), arithmetic="exact_us")
    rpg = voxel_grid(ev, (3, 1), arithmetic="rpg_e2vid")
    assert exact[:, 0].tolist() == [[1, 0, 0], [0, -1, 0], [0, 0, 0], [0, 0, 0], [0, 0, 1]]
    assert np.count_nonzero(exact) == 3 and np.count_nonzero(rpg) == 4
    tiny = float(rpg[2, 0, 1])
    assert -1e-15 < tiny < 0 and abs(tiny + 2.220446e-16) < 1e-21  # OFF: negative
    assert rpg[1, 0, 1] == -1.0  # 1 − 2.2e-16 is 1 in float32
    np.testing.assert_array_equal(np.where(rpg == tiny, 0, rpg), exact)
    # the legacy normalisation counts the tiny voxel: 4 values, mean 1/4
    n_rpg, n_exact = normalise_voxels(rpg), normalise_voxels(exact)
    std4, std3 = math.sqrt(3 / 4 - 1 / 16), math.sqrt(1 - 1 / 9)
    assert n_rpg[2, 0, 1] == pytest.approx(-0.25 / std4, rel=1e-6)
    assert n_rpg[0, 0, 0] == pytest.approx(0.75 / std4, rel=1e-6)
    assert n_exact[0, 0, 0] == pytest.approx((2 / 3) / std3, rel=1e-6)
    assert n_exact[2, 0, 1] == 0


@pytest.mark.parametrize("origin_us", [0, T0_US])
def test_rpg_e2vid_arithmetic_is_float_seconds_and_float32_sums_in_event_order(
    origin_us: int,
) -> None:
    # Few pixels and many events: voxels collect dozens of weights, whose float32 sum
    # depends on the order of the additions.
    events = random_events(3000, seed=7, span_us=20_000, sensor_size=(3, 2))
    grid = voxel_grid(events, (3, 2), arithmetic="rpg_e2vid", time_origin_us=origin_us)
    assert grid.dtype == np.float32
    s = (events["t"] - origin_us) / 1e6
    ts = 4 * (s - s[0]) / (s[-1] - s[0])
    ref = np.zeros((5, 2, 3), np.float32)
    lefts: list[tuple[tuple[int, int, int], np.float32]] = []
    rights: list[tuple[tuple[int, int, int], np.float32]] = []
    for i, (x, y, p) in enumerate(events[["x", "y", "p"]].tolist()):
        b = math.floor(ts[i])
        dt = np.float32(ts[i] - b)
        pol = np.float32(1 if p else -1)
        lefts.append(((b, y, x), pol * (np.float32(1) - dt)))
        if b + 1 < 5:
            rights.append(((b + 1, y, x), pol * dt))
    for vox, w in lefts + rights:  # left weights first, then right, each in event order
        ref[vox] = np.float32(ref[vox] + w)
    np.testing.assert_array_equal(grid, ref)
    # float64 sums rounded once differ from the in-order float32 ones (the test can fail)
    f64 = np.zeros((5, 2, 3))
    for vox, w in lefts + rights:
        f64[vox] += float(w)
    assert not np.array_equal(f64.astype(np.float32), ref)
    # exact µs arithmetic agrees to float32 rounding when times are near the origin
    if origin_us == T0_US:
        np.testing.assert_allclose(grid, voxel_grid(events, (3, 2)), atol=1e-4)


def test_voxel_arithmetic_is_a_checked_option(tmp_path: Path) -> None:
    save_firenet_npz(random_weights(), tmp_path / "w.npz")
    weights = str(tmp_path / "w.npz")
    with pytest.raises(EvalError, match=r"voxel_arithmetic' is 'float'; valid values: "
                                        r"'rpg_e2vid' or 'exact_us'"):
        make_reconstruction("firenet", {"weights": weights, "voxel_arithmetic": "float"},
                            sensor_size=(16, 16))
    ev = _events([6, 2506, 10_006], [0, 1, 2], [0, 0, 0], [1, 0, 1])
    paper = make_reconstruction("firenet", {"weights": weights}, sensor_size=(16, 16))
    exact = make_reconstruction("firenet", {"weights": weights, "voxel_arithmetic": "exact_us"},
                                sensor_size=(16, 16))
    assert isinstance(paper, FireNetReconstruction) and isinstance(exact, FireNetReconstruction)
    assert paper.config.voxel_arithmetic == "rpg_e2vid"  # the reference's, by default
    assert np.count_nonzero(paper.network_input(ev)) == 4  # 16×16: no padding
    np.testing.assert_array_equal(  # exact µs: the grid as before, normalised and padded
        exact.network_input(ev), exact.padding.pad(normalise_voxels(voxel_grid(ev, (16, 16)))))
    assert paper.config_hash() != exact.config_hash()


# --- batched warm-up -----------------------------------------------------------------------


def _engines() -> list[str]:
    return ["numpy", "torch"] if HAS_TORCH else ["numpy"]


@pytest.mark.parametrize("engine", _engines())
def test_a_batched_step_equals_stepping_each_sequence_alone(engine: str) -> None:
    w = random_weights(3)
    net = NumpyFireNet(w) if engine == "numpy" else TorchFireNet(w)
    rng = np.random.default_rng(8)
    # (below 32×48 oneDNN convolves a batch with other kernels than one image)
    seqs = rng.standard_normal((4, 3, 5, 32, 48)).astype(np.float32)  # step, place, …
    batch_state: list[Any] | None = None
    alone: list[list[Any] | None] = [None] * 3
    for step in seqs:
        out_b, batch_state = net.forward_batch(step, batch_state)
        assert out_b.shape == (3, 32, 48)
        for i in range(3):
            out_i, alone[i] = net.forward(step[i], alone[i])
            assert np.abs(out_b[i] - out_i).max() <= 1e-6
    assert batch_state is not None
    for i, states in enumerate(alone):
        assert states is not None
        for s_alone, s_batch in zip(states, batch_state, strict=True):
            a = np.asarray(s_alone).reshape(16, 32, 48)
            b = np.asarray(s_batch)[i] if engine == "torch" else np.asarray(s_batch)[:, i]
            assert np.abs(a - b).max() <= 1e-6


def _one_by_one(method: FireNetReconstruction, src: ArraySource, table: Any, k: int,
                wanted: list[int]) -> dict[int, np.ndarray]:
    out = {}
    for target in wanted:
        state = method.initial_state()
        for _w, events in iter_windows(src, table, max(0, target - k), target):
            image, state = method.step(events, state)
        out[target] = image
    return out


@pytest.mark.parametrize("engine", _engines())
@pytest.mark.parametrize("auto_hdr", [False, True])
def test_batched_warm_up_equals_one_by_one_stepping(tmp_path: Path, engine: str,
                                                    auto_hdr: bool) -> None:
    save_firenet_npz(random_weights(4), tmp_path / "w.npz")
    sensor = (45, 30)  # padded to 48×32
    events = random_events(13_500, seed=9, span_us=300_000, sensor_size=sensor)
    src = ArraySource(events, sensor)
    table = build_window_table(src, WindowSpec("count", 0.5))  # 675 events, 20 windows
    wanted = [1, 2, 6, 7, 9, 15, 19]  # 1 and 2: shorter warm-ups; 6 and 7 overlap
    cfg = {"weights": str(tmp_path / "w.npz"), "engine": engine, "warmup_windows": 3,
           "auto_hdr": auto_hdr, "unsharp_amount": 0.3}
    ref_method = make_reconstruction("firenet", cfg | {"batch_places": 1}, sensor_size=sensor)
    assert isinstance(ref_method, FireNetReconstruction)
    ref = _one_by_one(ref_method, src, table, 3, wanted)
    for batch in (2, 4, None):
        method = make_reconstruction("firenet", cfg | {"batch_places": batch},
                                     sensor_size=sensor)
        assert method.warmup_batch_size == (batch or 4)  # type: ignore[attr-defined]
        ticks: list[int] = []
        got = list(reconstruct_windows(method, src, table, wanted, on_window=ticks.append))
        assert [w for w, _ in got] == wanted
        assert sum(ticks) == 2 + 3 + 4 * 5 and max(ticks) == min(batch or 4, 4)
        for w, image in got:
            assert np.abs(image - ref[w]).max() <= 1e-6, (batch, w)
        assert method.config_hash() == ref_method.config_hash()


@pytest.mark.parametrize("engine", _engines())
def test_batched_warm_up_equals_one_by_one_on_real_weights_and_events(
    shared_dir: Path, engine: str,
) -> None:
    d = weights_dir(shared_dir)
    src = ArraySource(ecd_events(shared_dir), (240, 180))
    table = build_window_table(src, WindowSpec("count", 0.05))  # 2160 events
    cfg = {"weights": str(d / "firenet_1000_state_dict.npz"), "engine": engine,
           "warmup_windows": 2}
    method = make_reconstruction("firenet", cfg, sensor_size=(240, 180))
    assert isinstance(method, FireNetReconstruction) and method.warmup_batch_size == 4
    wanted = [5, 9, 20]
    ref = _one_by_one(method, src, table, 2, wanted)
    raw_worst = 0.0
    seqs = [[ev for _w, ev in iter_windows(src, table, w - 2, w)] for w in wanted]
    hidden = None
    for step in range(3):
        raw_b, hidden = method.engine.forward_batch(
            np.stack([method.network_input(s[step]) for s in seqs]), hidden)
    for i, s in enumerate(seqs):
        state = method.initial_state()
        for ev in s:
            raw_i, state = method.raw_step(ev, state)
        raw_worst = max(raw_worst, float(np.abs(raw_b[i] - raw_i).max()))
    assert raw_worst <= 1e-6
    for w, image in reconstruct_windows(method, src, table, wanted):
        assert np.abs(image - ref[w]).max() <= 1e-6


def test_batched_warm_up_reads_a_recording_as_it_reads_an_array(tmp_path: Path) -> None:
    # Several warm-up sequences read the same file at once, chunk by chunk.
    from evpr_dataset.recording import RecordingReader, RecordingWriter

    save_firenet_npz(random_weights(5), tmp_path / "w.npz")
    sensor = (45, 30)
    events = random_events(13_500, seed=10, span_us=300_000, sensor_size=sensor)
    with RecordingWriter(tmp_path / "r.mcap", sensor_size=sensor, chunk_bytes=4096) as rec:
        rec.write_events(events)
    cfg = {"weights": str(tmp_path / "w.npz"), "engine": "numpy", "warmup_windows": 3}
    method = make_reconstruction("firenet", cfg, sensor_size=sensor)
    assert isinstance(method, FireNetReconstruction)
    src = ArraySource(events, sensor)
    table = build_window_table(src, WindowSpec("count", 0.5))
    wanted = [4, 5, 11, 12, 19]
    ref = _one_by_one(method, src, table, 3, wanted)
    with RecordingReader(tmp_path / "r.mcap") as reader:
        got = dict(reconstruct_windows(method, reader, build_window_table(
            reader, WindowSpec("count", 0.5)), wanted))
    assert sorted(got) == wanted
    for w in wanted:
        np.testing.assert_array_equal(got[w], ref[w])
