"""NetVLAD weights in each published format land where they should.

Each test writes a synthetic network in the format's own layout (full VGG16 shapes, few
clusters, a small whitening), loads it through the descriptor and compares its output with
a plain-numpy NHWC forward pass of the same weights (``netvlad_writers``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evpr_dataset.errors import EvalConfigError
from evpr_dataset.vpr.descriptors import make_descriptor
from evpr_dataset.vpr.netvlad import (
    NETVLAD_FALLBACK_NOTE,
    NetVladDescriptor,
    load_netvlad_weights,
    resolve_netvlad,
    resolve_weights_path,
)
from evpr_dataset.vpr.tf_checkpoint import CheckpointError, TfCheckpoint, crc32c
from evpr_dataset.vpr.torchfile import WeightsError
from tests.vpr.netvlad_writers import (
    crc32c_bitwise,
    make_network,
    reference_descriptor,
    tf_tensors,
    write_mat73,
    write_tf_checkpoint,
)

HAS_TORCH = True
try:
    import torch  # noqa: F401
except ImportError:  # the learned extra is optional
    HAS_TORCH = False
needs_torch = pytest.mark.skipif(not HAS_TORCH, reason="torch is not installed")

K, OUT = 3, 5
SIZE = (48, 40)


@pytest.fixture(scope="module")
def net() -> dict[str, Any]:
    return make_network(K, OUT, seed=11)


@pytest.fixture(scope="module")
def grey() -> np.ndarray:
    rng = np.random.default_rng(4)
    return rng.integers(0, 256, (2, SIZE[1], SIZE[0])).astype(np.uint8)


@pytest.fixture(scope="module")
def expected(net: dict[str, Any], grey: np.ndarray) -> np.ndarray:
    return np.stack([reference_descriptor(g, net) for g in grey])


def check(path: Path, grey: np.ndarray, expected: np.ndarray, fmt: str, **config: Any) -> str:
    desc = make_descriptor("netvlad", {"weights": str(path), **config}, image_size=SIZE)
    assert isinstance(desc, NetVladDescriptor)
    assert desc.params.format == fmt and desc.dim == OUT
    np.testing.assert_allclose(desc.describe(grey), expected, atol=2e-5)
    return desc.source


def test_crc32c_matches_its_definition() -> None:
    assert crc32c(b"123456789") == 0xE3069283  # the check value of CRC-32C
    rng = np.random.default_rng(0)
    for n in (0, 1, 1023, 2048, 3 * 1024 + 5, 9000):  # across the lane boundaries
        data = rng.integers(0, 256, n).astype(np.uint8).tobytes()
        assert crc32c(data) == crc32c_bitwise(data), n


@needs_torch
def test_tensorflow_checkpoint(tmp_path: Path, net: dict[str, Any], grey: np.ndarray,
                               expected: np.ndarray) -> None:
    write_tf_checkpoint(tmp_path / "model", tf_tensors(net), crc=crc32c)
    assert load_netvlad_weights(tmp_path / "model").format == "tensorflow"
    # the prefix, either file or the folder name the same checkpoint
    source = check(tmp_path / "model", grey, expected, "tensorflow")
    assert "TensorFlow checkpoint" in source
    for other in ("model.index", "model.data-00000-of-00001", "."):
        assert resolve_weights_path(str(tmp_path / other)) == tmp_path / "model"
    without = make_descriptor("netvlad", {"weights": str(tmp_path), "whiten": False,
                                          "format": "tensorflow"}, image_size=SIZE)
    np.testing.assert_allclose(without.describe(grey), np.stack(
        [reference_descriptor(g, net, whiten=False) for g in grey]), atol=2e-5)


@needs_torch
def test_original_matlab_release_v73(tmp_path: Path, net: dict[str, Any], grey: np.ndarray,
                                     expected: np.ndarray) -> None:
    path = tmp_path / "vd16_pitts30k_conv5_3_vlad_preL2_intra_white.mat"
    write_mat73(path, net, original=True)
    source = check(path, grey, expected, "matlab")
    assert "original release" in source


@needs_torch
def test_converted_matlab_struct_v73(tmp_path: Path, net: dict[str, Any], grey: np.ndarray,
                                     expected: np.ndarray) -> None:
    write_mat73(tmp_path / "Pitts30K_struct.mat", net, original=False)
    assert "struct (MAT v7.3)" in check(tmp_path / "Pitts30K_struct.mat", grey, expected,
                                        "matlab")


def write_v5_struct(path: Path, net: dict[str, Any]) -> None:
    """The converted struct as MATLAB's default ``save`` writes it (MAT v5)."""
    from scipy.io import savemat

    from tests.vpr.netvlad_writers import matconvnet_layers

    def cell(items: list[Any]) -> np.ndarray:
        out = np.empty(len(items), dtype=object)
        for i, item in enumerate(items):
            out[i] = item
        return out

    vlad = {"type": "custom", "name": "vlad_core", "weights": [
        net["assign"].reshape(1, 1, 512, K), net["minus_centres"].reshape(1, 1, 512, K)]}
    layers = matconvnet_layers(net, vlad, lambda name: {"type": "custom", "name": name,
                                                        "weights": []})
    for layer in layers:
        layer["weights"] = cell(layer["weights"])
    savemat(path, {"net": {"layers": cell(layers), "meta": {
        "normalization": {"averageImage": net["average"].astype(np.float64).reshape(1, 1, 3)}}}})


@needs_torch
def test_converted_matlab_struct_v5(tmp_path: Path, net: dict[str, Any], grey: np.ndarray,
                                    expected: np.ndarray) -> None:
    write_v5_struct(tmp_path / "s.mat", net)
    assert "struct (MAT v5)" in check(tmp_path / "s.mat", grey, expected, "matlab")


def test_v5_file_with_class_objects_says_how_to_convert(
        tmp_path: Path, net: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    """An original network saved as v5/v7: scipy gives its VLAD layer as an opaque object."""
    import scipy.io
    from scipy.io.matlab import MatlabOpaque

    write_v5_struct(tmp_path / "o.mat", net)
    real = scipy.io.loadmat

    def with_objects(*args: Any, **kwargs: Any) -> Any:
        mat = real(*args, **kwargs)
        vlad_at = next(i for i, layer in enumerate(mat["net"].layers)
                       if getattr(layer, "name", "") == "vlad_core")
        opaque = np.zeros((), dtype=[(n, object) for n in ("s0", "s1", "s2", "arr")])
        opaque["s1"], opaque["s2"] = "MCOS", "layerVLAD"
        mat["net"].layers[vlad_at] = opaque.view(MatlabOpaque)
        return mat

    monkeypatch.setattr(scipy.io, "loadmat", with_objects)
    with pytest.raises(WeightsError, match=r"layer 30 \(layerVLAD\) is a MATLAB class object, "
                                           r"which a MAT v5/v7 file keeps where scipy cannot "
                                           r"read it; load it in MATLAB .*net_class2struct"):
        load_netvlad_weights(tmp_path / "o.mat")


# --- errors ---------------------------------------------------------------------------------


def test_a_file_of_no_format_is_named(tmp_path: Path) -> None:
    junk = tmp_path / "weights.bin"
    junk.write_bytes(b"not weights at all" * 10)
    with pytest.raises(WeightsError, match=r"weights\.bin' is none of the formats accepted: "
                                           r"a MatConvNet \.mat"):
        load_netvlad_weights(junk)
    with pytest.raises(WeightsError, match="none of the formats"):
        resolve_netvlad(str(junk))


def small_tensors(net: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint's variables with a tiny conv1_1 and nothing else big: enough for the
    errors raised before conv1_2 is read."""
    t = tf_tensors(net)
    return {k: v for k, v in t.items() if "conv" not in k or "conv1_1" in k} | {
        f"vgg16_netvlad_pca/{c}/{p}": np.zeros(1, np.float32)
        for c in ("conv1_2", "conv2_1", "conv2_2", "conv3_1", "conv3_2", "conv3_3", "conv4_1",
                  "conv4_2", "conv4_3", "conv5_1", "conv5_2", "conv5_3")
        for p in ("kernel", "bias")}


def test_checkpoint_missing_a_variable_names_it(tmp_path: Path, net: dict[str, Any]) -> None:
    tensors = small_tensors(net)
    del tensors["vgg16_netvlad_pca/cluster_centers"]
    write_tf_checkpoint(tmp_path / "m", tensors)
    with pytest.raises(WeightsError, match=r"has no variable 'vgg16_netvlad_pca/"
                                           r"cluster_centers' \(1 of netvlad_tf_open"):
        load_netvlad_weights(tmp_path / "m")


def test_checkpoint_wrong_shape_names_layer_and_shapes(tmp_path: Path,
                                                       net: dict[str, Any]) -> None:
    tensors = small_tensors(net)
    tensors["vgg16_netvlad_pca/conv1_1/kernel"] = np.zeros((3, 3, 1, 64), np.float32)
    write_tf_checkpoint(tmp_path / "m", tensors)
    with pytest.raises(WeightsError, match=r"tensor 'vgg16_netvlad_pca/conv1_1/kernel' has "
                                           r"shape \(3, 3, 1, 64\), NetVLAD expects "
                                           r"\(3, 3, 3, 64\)"):
        load_netvlad_weights(tmp_path / "m")


def test_checkpoint_without_its_data_shard(tmp_path: Path, net: dict[str, Any]) -> None:
    write_tf_checkpoint(tmp_path / "m", small_tensors(net))
    (tmp_path / "m.data-00000-of-00001").unlink()
    with pytest.raises(WeightsError, match=r"data shard '.*m\.data-00000-of-00001' is missing"):
        resolve_netvlad(str(tmp_path / "m.index"))
    with pytest.raises(CheckpointError, match=r"data shard .* is missing \(variable "
                                              r"'vgg16_netvlad_pca/average_rgb' lies in it\)"):
        TfCheckpoint(tmp_path / "m").tensor("vgg16_netvlad_pca/average_rgb")


def test_damaged_checkpoint(tmp_path: Path, net: dict[str, Any]) -> None:
    write_tf_checkpoint(tmp_path / "m", small_tensors(net))
    ckpt = TfCheckpoint(tmp_path / "m")
    np.testing.assert_array_equal(ckpt.tensor("vgg16_netvlad_pca/average_rgb"), net["average"])
    entry = ckpt.entries["vgg16_netvlad_pca/average_rgb"]
    data = bytearray((tmp_path / "m.data-00000-of-00001").read_bytes())
    data[entry.offset + 1] ^= 0x40
    (tmp_path / "m.data-00000-of-00001").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="'vgg16_netvlad_pca/average_rgb' fails its "
                                              "CRC-32C check"):
        TfCheckpoint(tmp_path / "m").tensor("vgg16_netvlad_pca/average_rgb")
    index = (tmp_path / "m.index").read_bytes()
    (tmp_path / "m.index").write_bytes(index[:-20])
    with pytest.raises(CheckpointError, match="not a TensorFlow checkpoint index"):
        TfCheckpoint(tmp_path / "m")
    (tmp_path / "m.index").write_bytes(index[:40] + bytes([index[40] ^ 1]) + index[41:])
    with pytest.raises(CheckpointError, match="fails its CRC-32C check"):
        TfCheckpoint(tmp_path / "m")


def test_matlab_wrong_shape_names_layer(tmp_path: Path, net: dict[str, Any]) -> None:
    bad = dict(net)
    bad["convs"] = list(net["convs"])
    bad["convs"][2] = (np.zeros((3, 3, 32, 128), np.float32), net["convs"][2][1])
    write_mat73(tmp_path / "m.mat", bad, original=True)
    with pytest.raises(WeightsError, match=r"tensor 'layer 5 \(conv2_1\) weights\[0\]' has "
                                           r"shape \(3, 3, 32, 128\), NetVLAD expects "
                                           r"\(3, 3, 64, 128\)"):
        load_netvlad_weights(tmp_path / "m.mat")


def test_original_release_with_an_unclear_object_store(tmp_path: Path,
                                                       net: dict[str, Any]) -> None:
    """Two candidate weight cells: refuse rather than guess, and say how to convert."""
    decoy = [np.zeros((1, 1, 512, 2), np.float32), np.zeros((1, 1, 512, 2), np.float32)]
    write_mat73(tmp_path / "m.mat", net, original=True, extra_subsystem=[decoy])
    with pytest.raises(WeightsError, match=r"layerVLAD object .* \(2 candidate cells .*\); "
                                           r"load it in MATLAB .*net_class2struct\.m"):
        load_netvlad_weights(tmp_path / "m.mat")


# --- the preset's choice ---------------------------------------------------------------------


def test_no_weights_falls_back_to_sad_and_says_so() -> None:
    choice = resolve_netvlad(None)
    assert choice.descriptor == "sad" and choice.config == {} and choice.format is None
    assert choice.note == NETVLAD_FALLBACK_NOTE
    assert "SAD instead of the paper's VGG16-NetVLAD" in choice.note


def test_weights_given_name_their_format(tmp_path: Path, net: dict[str, Any]) -> None:
    write_tf_checkpoint(tmp_path / "m", small_tensors(net))
    choice = resolve_netvlad(str(tmp_path))
    assert choice.descriptor == "netvlad" and choice.format == "tensorflow"
    assert choice.config == {"weights": str(tmp_path / "m"), "format": "auto"}
    assert "TensorFlow checkpoint (netvlad_tf_open vgg16NetvladPca)" in choice.note
    with pytest.raises(EvalConfigError, match=r"--netvlad weight file '.*nowhere' does not "
                                              r"exist"):
        resolve_netvlad(str(tmp_path / "nowhere"))
