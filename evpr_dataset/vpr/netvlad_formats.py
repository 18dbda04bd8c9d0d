"""NetVLAD weight files as users have them, mapped onto one set of arrays.

===============  ===========================================  ===========  =================
format           file                                         flatten      whitening
===============  ===========================================  ===========  =================
``matlab``       Relja Arandjelović's MatConvNet ``.mat``:    ``(D, K)``:  ``WPCA`` conv
                 the original release (MAT v7.3 = HDF5, the   ``d·K + k``  32768→4096
                 VLAD layer a ``layerVLAD`` class object), or
                 as converted by netvlad_tf_open's
                 ``net_class2struct.m`` (hloc's
                 ``Pitts30K_struct.mat``; v5, or v7.3)
``tensorflow``   netvlad_tf_open's TF1 checkpoint             ``(D, K)``   ``WPCA`` conv
                 (``NAME.index`` + ``NAME.data-00000-of-00001``,
                 read without TensorFlow)
``nanne``        Nanne/pytorch-NetVlad ``.pth.tar``           ``(K, D)``:  none (32768-D)
                                                              ``k·D + d``
``patchnetvlad`` Patch-NetVLAD ``*_WPCA*.pth.tar``            ``(K, D)``   ``WPCA.0`` conv
===============  ===========================================  ===========  =================

MatConvNet stores a convolution kernel as H×W×Cin×Cout and TensorFlow as HWIO, so both
become OIHW by ``transpose(3, 2, 0, 1)``.  The VLAD layer's second weight (MatConvNet) and
TensorFlow's ``cluster_centers`` are **minus** the centroids (both add them to the
features), stored D×K.  A whitening matrix only fits the flatten order it was trained
with, so the format travels with the weights.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from evpr_dataset.errors import EvalError
from evpr_dataset.vpr._common import require_torch
from evpr_dataset.vpr.matlab_netvlad import from_matlab
from evpr_dataset.vpr.netvlad_common import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    NANNE_ENCODER_INDICES,
    NetVladWeights,
    expect,
    vgg_shapes,
)
from evpr_dataset.vpr.tf_checkpoint import TfCheckpoint, checkpoint_prefix
from evpr_dataset.vpr.torchfile import WeightsError

FormatOption = Literal["auto", "matlab", "tensorflow", "nanne", "patchnetvlad"]

TF_CONV_NAMES = ("conv1_1", "conv1_2", "conv2_1", "conv2_2", "conv3_1", "conv3_2", "conv3_3",
                 "conv4_1", "conv4_2", "conv4_3", "conv5_1", "conv5_2", "conv5_3")
"""netvlad_tf_open's VGG16 layer names (``tf.layers.conv2d(..., name=...)``)."""

TF_SCOPE = "vgg16_netvlad_pca"
"""netvlad_tf_open's variable scope (``nets.vgg16NetvladPca``)."""

FORMAT_NAMES = {
    "matlab": "MatConvNet .mat (Arandjelović's NetVLAD release)",
    "tensorflow": "TensorFlow checkpoint (netvlad_tf_open vgg16NetvladPca)",
    "nanne": "PyTorch state dict (Nanne/pytorch-NetVlad)",
    "patchnetvlad": "PyTorch state dict with WPCA (Patch-NetVLAD)",
}

_ZIP = b"PK\x03\x04"
_TORCH_LEGACY = b"\x80\x02\x8a\x0a\x6c\xfc\x9c\x46\xf9\x20\x6a\xa8"  # pickle of the magic


def _from_state_dict(state: Mapping[str, Any], what: str, fmt: str) -> NetVladWeights:
    clean: dict[str, Any] = {}
    for k, v in state.items():
        name = str(k).replace(".module.", ".").removeprefix("module.")
        clean[name] = v.detach().cpu().numpy() if hasattr(v, "detach") else v
    has_wpca = "WPCA.0.weight" in clean
    if fmt == "auto":
        fmt = "patchnetvlad" if has_wpca else "nanne"
    needed = [f"encoder.{i}.{p}" for i in NANNE_ENCODER_INDICES for p in ("weight", "bias")]
    needed += ["pool.centroids", "pool.conv.weight"]
    if fmt == "patchnetvlad":
        needed += ["WPCA.0.weight", "WPCA.0.bias"]
    missing = [n for n in needed if n not in clean]
    if missing:
        raise WeightsError(
            f"{what} is not a {fmt} NetVLAD state dict: tensor {missing[0]!r} is missing "
            f"({len(missing)} missing); expected the keys of Nanne/pytorch-NetVlad"
            + (" plus WPCA.0.*" if fmt == "patchnetvlad" else "")
        )
    convs = []
    for i, (o, c) in zip(NANNE_ENCODER_INDICES, vgg_shapes(), strict=True):
        convs.append((expect(f"encoder.{i}.weight", clean[f"encoder.{i}.weight"], (o, c, 3, 3),
                             what),
                      expect(f"encoder.{i}.bias", clean[f"encoder.{i}.bias"], (o,), what)))
    cent = expect("pool.centroids", clean["pool.centroids"], (None, 512), what)
    k = cent.shape[0]
    assign = expect("pool.conv.weight", clean["pool.conv.weight"], (k, 512, 1, 1), what)
    bias = clean.get("pool.conv.bias")
    ww = wb = None
    if fmt == "patchnetvlad":
        ww = expect("WPCA.0.weight", clean["WPCA.0.weight"], (None, k * 512, 1, 1), what)
        ww = ww.reshape(ww.shape[0], -1)
        wb = expect("WPCA.0.bias", clean["WPCA.0.bias"], (ww.shape[0],), what)
    patch = fmt == "patchnetvlad"
    return NetVladWeights(
        format="patchnetvlad" if patch else "nanne", convs=tuple(convs),
        assign_weight=assign.reshape(k, 512),
        assign_bias=None if bias is None else expect("pool.conv.bias", bias, (k,), what),
        centroids=cent, whiten_weight=ww, whiten_bias=wb, mean=IMAGENET_MEAN,
        std=IMAGENET_STD, scale=1.0,
        source=FORMAT_NAMES["patchnetvlad" if patch else "nanne"],
    )


def _from_torch_file(p: Path, what: str, fmt: str) -> NetVladWeights:
    if p.suffix == ".npz":
        with np.load(p, allow_pickle=False) as z:
            state: Mapping[str, Any] = {k: z[k] for k in z.files}
        return _from_state_dict(state, what, fmt)
    torch = require_torch("NetVLAD")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types (UnpicklingError, RuntimeError)
        raise WeightsError(
            f"{what} could not be loaded with torch.load(weights_only=True): "
            f"{str(exc).splitlines()[0]}"
        ) from exc
    state = obj.get("state_dict", obj) if isinstance(obj, Mapping) else {}
    if not state:
        raise WeightsError(f"{what} holds no state dict")
    return _from_state_dict(state, what, fmt)


def _tf_scope(names: list[str]) -> str:
    """Return the scope in front of ``conv1_1/kernel`` (netvlad_tf_open: ``vgg16_netvlad_pca/``)."""
    for name in names:
        if name.endswith("conv1_1/kernel"):
            return name[: -len("conv1_1/kernel")]
    return TF_SCOPE + "/"


def _from_tensorflow(path: Path, what: str, whiten: bool) -> NetVladWeights:
    ckpt = TfCheckpoint(path)
    what = f"TensorFlow checkpoint {str(ckpt.prefix)!r}"
    scope = _tf_scope(list(ckpt.entries))
    needed = [f"{scope}{c}/{p}" for c in TF_CONV_NAMES for p in ("kernel", "bias")]
    needed += [f"{scope}assignment/kernel", f"{scope}cluster_centers", f"{scope}average_rgb"]
    if whiten:
        needed += [f"{scope}WPCA/kernel", f"{scope}WPCA/bias"]
    missing = [n for n in needed if n not in ckpt.entries]
    if missing:
        hint = " (or set whiten: false)" if missing[0].startswith(f"{scope}WPCA") else ""
        raise WeightsError(
            f"{what} has no variable {missing[0]!r} ({len(missing)} of netvlad_tf_open's "
            f"vgg16NetvladPca variables missing){hint}")

    def get(name: str, shape: tuple[int | None, ...]) -> np.ndarray:
        return expect(scope + name, ckpt.tensor(scope + name), shape, what)

    convs = []
    for name, (o, c) in zip(TF_CONV_NAMES, vgg_shapes(), strict=True):
        kernel = get(f"{name}/kernel", (3, 3, c, o))  # HWIO
        convs.append((np.ascontiguousarray(kernel.transpose(3, 2, 0, 1)),
                      get(f"{name}/bias", (o,))))
    assign = get("assignment/kernel", (1, 1, 512, None))[0, 0]  # D x K
    k = assign.shape[1]
    centres = -get("cluster_centers", (1, 1, 1, 512, k))[0, 0, 0]  # stored as minus, D x K
    ww = wb = None
    if whiten:
        ww = np.ascontiguousarray(get("WPCA/kernel", (1, 1, 512 * k, None))[0, 0].T)
        wb = get("WPCA/bias", (ww.shape[0],))
    mean = get("average_rgb", (3,))
    return NetVladWeights(
        format="tensorflow", convs=tuple(convs), assign_weight=np.ascontiguousarray(assign.T),
        assign_bias=None, centroids=np.ascontiguousarray(centres.T), whiten_weight=ww,
        whiten_bias=wb, mean=(float(mean[0]), float(mean[1]), float(mean[2])),
        std=(1.0, 1.0, 1.0), scale=255.0, source=FORMAT_NAMES["tensorflow"],
    )


def sniff_format(path: str | Path) -> str:
    """Return the format of a weight file from its bytes (``matlab``, ``tensorflow``, ``torch``).

    ``torch`` covers ``nanne`` and ``patchnetvlad`` (told apart by their keys).

    Raises:
        WeightsError: a file of none of the formats (named, with the formats accepted).

    """
    p = Path(path).expanduser()
    if checkpoint_prefix(p) is not None:
        return "tensorflow"
    if not p.is_file():
        raise WeightsError(f"NetVLAD weight file {str(p)!r} does not exist")
    with open(p, "rb") as f:
        head = f.read(520)
    if head.startswith(b"MATLAB") or head[512:520] == b"\x89HDF\r\n\x1a\n":
        return "matlab"
    if head.startswith(_ZIP) or head.startswith(_TORCH_LEGACY):
        return "torch"
    raise WeightsError(
        f"NetVLAD weight file {str(p)!r} is none of the formats accepted: a MatConvNet .mat "
        "(MAT v5 or v7.3), a TensorFlow checkpoint (NAME.index + NAME.data-00000-of-00001), "
        "or a PyTorch .pth/.pth.tar (Nanne/pytorch-NetVlad, Patch-NetVLAD)")


def weight_files(path: str | Path) -> list[Path]:
    """Return the files that make up the weights ``path`` names (a checkpoint is several)."""
    p = Path(path).expanduser()
    prefix = checkpoint_prefix(p)
    if prefix is None:
        return [p]
    ckpt = TfCheckpoint(prefix)
    missing = [s for s in ckpt.shard_paths() if not s.is_file()]
    if missing:
        raise WeightsError(
            f"TensorFlow checkpoint {str(prefix)!r}: data shard {str(missing[0])!r} is "
            "missing; copy it next to the .index file")
    return [ckpt.index_path, *ckpt.shard_paths()]


def load_netvlad_weights(path: str | Path, format: FormatOption = "auto", *,
                         whiten: bool = True) -> NetVladWeights:
    """Load NetVLAD weights from any of the formats above (detected, or given).

    Args:
        path: a ``.mat``, ``.pth``/``.pth.tar``/``.npz`` file, or a TensorFlow checkpoint
            (its prefix, ``.index`` or data file, or its folder).
        format: ``auto`` or one of ``matlab``, ``tensorflow``, ``nanne``, ``patchnetvlad``.
        whiten: keep the file's whitening (PCA) layer.

    Raises:
        WeightsError: a file of none of the formats, a missing variable or tensor, a wrong
            shape (each named), a damaged or incomplete checkpoint.
        EvalError: torch (``.pth``) or scipy (v5 ``.mat``) is missing.

    """
    p = Path(path).expanduser()
    what = f"NetVLAD weight file {str(p)!r}"
    kind = sniff_format(p) if format == "auto" else format
    if kind == "matlab":
        loaded = from_matlab(p, what, whiten)
    elif kind == "tensorflow":
        loaded = _from_tensorflow(p, what, whiten)
    elif kind in ("torch", "nanne", "patchnetvlad"):
        loaded = _from_torch_file(p, what, "auto" if kind == "torch" else kind)
    else:
        raise EvalError(f"unknown NetVLAD weight format {format!r}; choose auto, "
                        + ", ".join(FORMAT_NAMES))
    if not whiten and loaded.whiten_weight is not None:
        loaded = dataclasses.replace(loaded, whiten_weight=None, whiten_bias=None)
    return loaded
