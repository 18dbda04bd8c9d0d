"""NetVLAD from Arandjelović's MatConvNet (SimpleNN) ``.mat`` files.

``net.layers`` is a cell array: VGG16's ``conv``/``relu``/``pool`` structs, a
``normalize`` (preL2), the VLAD layer, intra-normalisation, ``postL2``, the ``WPCA`` conv
struct and ``finalL2`` (hloc reads index 30 and 33).  ``conv`` weights are
``{H×W×Cin×Cout, Cout×1}``; the VLAD layer's are ``{1×1×D×K assignment, 1×1×D×K minus the
centroids}``; ``WPCA``'s ``{1×1×(K·D)×out, out×1}`` (``-U'μ`` as bias).  The input is
RGB 0–255 minus ``net.meta.normalization.averageImage``.

Two files exist.  The **original release** (``vd16_pitts30k_conv5_3_vlad_preL2_intra_white
.mat``) is written by the NetVLAD code's ``relja_netSave`` with ``save -v7.3``, i.e. HDF5,
and its custom layers (VLAD, L2 normalisations) are ``classdef`` objects, whose properties
MATLAB keeps in the file's MCOS subsystem rather than in ``net.layers``; scipy cannot read
v7.3 at all.  The VLAD layer's ``weights`` cell is found there as the one cell of two
equal-shape ``1×1×512×K`` arrays, without decoding MATLAB's undocumented object metadata.
The **converted struct** (netvlad_tf_open's ``net_class2struct.m``, hloc's
``Pitts30K_struct.mat``) turns every layer into a plain struct and is saved with MATLAB's
default format (v5/v7, read by scipy) — or v7.3 if the user's MATLAB saves that way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evpr_dataset.errors import EvalError
from evpr_dataset.vpr.mat73 import MatObject, is_mat73, read_mat73, read_mat73_subsystem
from evpr_dataset.vpr.netvlad_common import NetVladWeights, expect, vgg_shapes
from evpr_dataset.vpr.torchfile import WeightsError

CONVERT_HINT = ("load it in MATLAB and convert its layers to structs with netvlad_tf_open's "
                "matlab/net_class2struct.m")


@dataclass(frozen=True)
class _Layer:
    type: str
    name: str
    weights: list[Any]
    object_class: str | None = None  # set for a class object (MCOS)


def _weights_list(w: Any) -> list[Any]:
    if isinstance(w, np.ndarray) and w.dtype == object:
        return list(w.ravel(order="F"))
    if isinstance(w, list | tuple):
        return list(w)
    if isinstance(w, np.ndarray) and w.size:
        return [w]  # a one-element cell squeezed by scipy
    return []


def _opaque_class(layer: Any) -> str:
    names = getattr(getattr(layer, "dtype", None), "names", None) or ()
    for field in ("_Class", "s2", "classname"):
        if field in names:
            value = np.asarray(layer[field]).reshape(-1)[0]
            return value.decode() if isinstance(value, bytes) else str(value)
    return "unknown"


def _v5_layers(path: Path, what: str) -> tuple[list[_Layer], Any]:
    try:
        from scipy.io import loadmat
        from scipy.io.matlab import MatlabOpaque
    except ImportError as exc:
        raise EvalError("reading MATLAB NetVLAD weights needs scipy (pip install scipy)") from exc
    try:
        mat = loadmat(str(path), struct_as_record=False, squeeze_me=True)
        net = mat["net"]
        raw = np.atleast_1d(np.asarray(net.layers, dtype=object)).ravel()
        meta = getattr(net, "meta", None)
        norm: Any = getattr(meta, "normalization", None) or net.normalization
        average = norm.averageImage
    except (KeyError, AttributeError, ValueError, TypeError, OSError) as exc:
        raise WeightsError(
            f"{what} is not a NetVLAD MATLAB struct file (net.layers, net.meta): {exc}"
        ) from exc
    layers = []
    for layer in raw:
        if isinstance(layer, MatlabOpaque):
            layers.append(_Layer("object", "", [], _opaque_class(layer)))
        else:
            layers.append(_Layer(str(getattr(layer, "type", "")), str(getattr(layer, "name", "")),
                                 _weights_list(getattr(layer, "weights", None))))
    return layers, average


def _v73_layers(path: Path, what: str) -> tuple[list[_Layer], Any]:
    try:
        net = read_mat73(path, "net")
        raw = np.asarray(net["layers"], dtype=object).ravel(order="F")
        meta = net.get("meta", {})
        norm = meta.get("normalization") if isinstance(meta, dict) else None
        average = (norm or net.get("normalization", {}))["averageImage"]
    except (KeyError, TypeError, ValueError, OSError) as exc:
        raise WeightsError(
            f"{what} is not a NetVLAD MATLAB v7.3 file (net.layers, net.meta.normalization): "
            f"{exc}") from exc
    layers = []
    for layer in raw:
        if isinstance(layer, MatObject):
            layers.append(_Layer("object", "", [], layer.class_name))
        elif isinstance(layer, dict):
            layers.append(_Layer(str(layer.get("type", "")), str(layer.get("name", "")),
                                 _weights_list(layer.get("weights"))))
        else:
            layers.append(_Layer("", "", []))
    return layers, average


def _dk(w: Any) -> np.ndarray | None:
    """Return a VLAD weight as D×K, from D×K (scipy squeezes) or 1×1×D×K; None if neither."""
    if not isinstance(w, np.ndarray) or w.dtype == object:
        return None
    if w.ndim == 4 and w.shape[:2] == (1, 1):
        w = w[0, 0]
    return w if w.ndim == 2 and w.shape[0] == 512 else None


def _vlad_cells(value: Any, found: list[list[np.ndarray]], depth: int = 0) -> None:
    """Collect every cell of two equal-shape D×K arrays reachable from ``value``."""
    if depth > 16:
        return
    if isinstance(value, dict):
        for v in value.values():
            _vlad_cells(v, found, depth + 1)
    elif isinstance(value, np.ndarray) and value.dtype == object:
        items = list(value.ravel(order="F"))
        pair = [_dk(v) for v in items]
        if len(items) == 2 and pair[0] is not None and pair[1] is not None \
                and pair[0].shape == pair[1].shape:
            found.append([pair[0], pair[1]])
            return
        for v in items:
            _vlad_cells(v, found, depth + 1)


def _vlad_from_subsystem(path: Path, what: str, cls: str) -> list[np.ndarray]:
    found: list[list[np.ndarray]] = []
    for cell in read_mat73_subsystem(path):
        _vlad_cells(cell, found)
    if len(found) != 1:
        raise WeightsError(
            f"{what}: its VLAD layer is a MATLAB {cls} object and its weights could not be "
            f"told apart in the file's object store ({len(found)} candidate cells of two "
            f"512×K arrays); {CONVERT_HINT}")
    return found[0]


def _find_vlad(layers: list[_Layer], start: int, what: str) -> int:
    for i in range(start, len(layers)):
        layer = layers[i]
        if layer.type == "conv":
            break
        if (layer.object_class or "").startswith("layerVLAD") or len(layer.weights) >= 2:
            return i
    raise WeightsError(f"{what} has no VLAD layer after conv5_3 (a layer with two weights, "
                       "assignment and centroids)")


def from_matlab(path: Path, what: str, whiten: bool) -> NetVladWeights:
    """Load a MatConvNet NetVLAD ``.mat`` (v5 or v7.3; original or converted struct).

    Raises:
        WeightsError: not a NetVLAD network, a missing layer, or a wrong shape (named).
        EvalError: scipy is missing (v5 files).

    """
    v73 = is_mat73(path)
    layers, average = (_v73_layers if v73 else _v5_layers)(path, what)
    conv_at = [i for i, layer in enumerate(layers) if layer.type == "conv"]
    if len(conv_at) < 13:
        raise WeightsError(f"{what} has {len(conv_at)} conv layers, VGG16-NetVLAD needs 13 "
                           "before the VLAD layer")
    convs = []
    for i, (o, c) in zip(conv_at[:13], vgg_shapes(), strict=True):
        layer = layers[i]
        label = f"layer {i} ({layer.name or 'conv'})"
        if len(layer.weights) != 2:
            raise WeightsError(f"{what}: {label} has {len(layer.weights)} weights, a conv "
                               "layer needs {kernel, bias}")
        w4 = expect(f"{label} weights[0]", layer.weights[0], (3, 3, c, o), what)  # H W Cin Cout
        convs.append((np.ascontiguousarray(w4.transpose(3, 2, 0, 1)),
                      expect(f"{label} weights[1]", np.ravel(layer.weights[1]), (o,), what)))
    v_at = _find_vlad(layers, conv_at[12] + 1, what)
    vlad = layers[v_at]
    label = f"layer {v_at} ({vlad.name or vlad.object_class or 'VLAD'})"
    if vlad.object_class is not None:
        if vlad.object_class != "layerVLAD":
            raise WeightsError(f"{what}: {label} is a {vlad.object_class} object; only the "
                               "released layerVLAD (vlad_preL2_intra) is supported")
        if not v73:
            raise WeightsError(f"{what}: {label} is a MATLAB class object, which a MAT v5/v7 "
                               f"file keeps where scipy cannot read it; {CONVERT_HINT}")
        vw: list[Any] = _vlad_from_subsystem(path, what, vlad.object_class)
    else:
        vw = vlad.weights
        if len(vw) != 2:
            raise WeightsError(f"{what}: {label} has {len(vw)} weights; only NetVLAD without "
                               "assignment bias ({assignment, centroids}) is supported")
    score_raw = _dk(np.asarray(vw[0], dtype=np.float32))
    score = expect(f"{label} weights[0]", vw[0] if score_raw is None else score_raw,
                   (512, None), what)  # D x K
    k = score.shape[1]
    cent_raw = _dk(np.asarray(vw[1], dtype=np.float32))
    centres = -expect(f"{label} weights[1]", vw[1] if cent_raw is None else cent_raw,
                      (512, k), what)
    ww = wb = None
    if whiten:
        ww, wb = _whitening(layers, v_at, k, what)
    mean = np.asarray(average, dtype=np.float64)
    mean = mean.reshape(-1, 3)[0] if mean.size >= 3 and mean.shape[-1] == 3 else \
        np.resize(mean.reshape(-1), 3)
    kind = ("original release (MAT v7.3, VLAD layer from the object store)"
            if vlad.object_class else f"struct (MAT {'v7.3' if v73 else 'v5'})")
    return NetVladWeights(
        format="matlab", convs=tuple(convs), assign_weight=np.ascontiguousarray(score.T),
        assign_bias=None, centroids=np.ascontiguousarray(centres.T), whiten_weight=ww,
        whiten_bias=wb, mean=(float(mean[0]), float(mean[1]), float(mean[2])),
        std=(1.0, 1.0, 1.0), scale=255.0, source=f"MatConvNet .mat, {kind}",
    )


def _whitening(layers: list[_Layer], v_at: int, k: int, what: str
               ) -> tuple[np.ndarray, np.ndarray]:
    at = next((i for i in range(v_at + 1, len(layers)) if layers[i].type == "conv"), None)
    if at is None:
        raise WeightsError(f"{what} has no whitening (WPCA conv) layer after the VLAD layer; "
                           "set whiten: false")
    layer = layers[at]
    label = f"layer {at} ({layer.name or 'WPCA'})"
    if len(layer.weights) != 2:
        raise WeightsError(f"{what}: {label} has {len(layer.weights)} weights, needs "
                           "{projection, bias}")
    w = np.asarray(layer.weights[0], dtype=np.float32)
    if w.ndim not in (2, 4) or (w.ndim == 4 and w.shape[:2] != (1, 1)) or \
            w.shape[-2] != k * 512:
        raise WeightsError(f"{what}: tensor '{label} weights[0]' has shape {tuple(w.shape)}, "
                           f"NetVLAD expects (1, 1, {k * 512}, ?) or ({k * 512}, ?)")
    # Indexing rather than reshaping keeps the (out, K·D) matrix a view of what the file
    # holds (both scipy's Fortran-ordered arrays and v7.3's reversed axes), so the 0.5 GB
    # projection is not copied more than once.
    ww = np.ascontiguousarray((w[0, 0] if w.ndim == 4 else w).T)
    wb = expect(f"{label} weights[1]", np.ravel(layer.weights[1]), (ww.shape[0],), what)
    return ww, wb
