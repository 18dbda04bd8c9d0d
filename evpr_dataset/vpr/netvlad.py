"""NetVLAD (Arandjelović et al., CVPR 2016): VGG16 conv5_3 + NetVLAD + whitening; torch only.

Weights are user-supplied, in one of three layouts.  They differ in the order in which
the K×D VLAD matrix is flattened, and a whitening matrix is only valid with the order it
was trained with, so the layout is a property of the file (``format``):

===============  =====================================  ==================  =============
format           file                                   flatten order       whitening
===============  =====================================  ==================  =============
``matlab``       ``*.mat`` (Relja's MATLAB models as    ``(D, K)``:         Linear
                 converted by netvlad_tf_open's         ``d·K + k``         32768→4096
                 ``net_class2struct.m``; read like
                 hloc ``extractors/netvlad.py``)
``nanne``        Nanne/pytorch-NetVlad ``.pth.tar``     ``(K, D)``:         none (32768-D)
                 (``encoder.*``, ``pool.centroids``,    ``k·D + d``
                 ``pool.conv.*``)
``patchnetvlad`` Patch-NetVLAD ``*_WPCA*.pth.tar``      ``(K, D)``          1×1 conv to
                 (Nanne's keys + ``WPCA.0.*``)                              ``num_pcs``
===============  =====================================  ==================  =============

Pipeline: RGB image (a colour reconstruction's channels as they are; a grey image
replicated to the three channels) → preprocessing (``matlab``: 0–255 minus the
model's ``averageImage``; the others: 0–1, ImageNet mean/std) → VGG16 to conv5_3 without
its ReLU → L2 over channels → soft-assignment (1×1 conv, softmax over K) → residuals to
the centroids summed per cluster → intra-normalisation over D → flatten → L2 →
whitening → L2.  ``.pth`` files are read with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from evpr_dataset.errors import EvalError
from evpr_dataset.events import SensorSize
from evpr_dataset.vpr._common import config_dict, file_sha256, require_file, require_torch
from evpr_dataset.vpr.descriptors import Descriptor, Descriptors, Images, is_colour, resize
from evpr_dataset.vpr.torchfile import WeightsError

VGG16_CHANNELS = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M",
                  512, 512, 512)
"""VGG16's convolutional part up to conv5_3 (``M`` = 2×2 max pooling)."""

NANNE_ENCODER_INDICES = (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)
"""``encoder.<i>`` of the 13 convolutions in torchvision's ``vgg16().features[:-2]``."""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
MATLAB_NETVLAD_LAYER = 30  # hloc: mat['net'].layers[30] is NetVLAD, [33] the whitening
MATLAB_WHITEN_LAYER = 33

Format = Literal["matlab", "nanne", "patchnetvlad"]


@dataclass(frozen=True)
class NetVladWeights:
    """Loaded NetVLAD parameters (numpy, float32).

    Attributes:
        format: the file layout (decides preprocessing and flatten order).
        convs: 13 ``(weight (O, I, 3, 3), bias (O,))`` pairs of VGG16.
        assign_weight: ``(K, D)`` soft-assignment projection.
        assign_bias: ``(K,)`` or None.
        centroids: ``(K, D)`` cluster centres.
        whiten_weight: ``(out, K·D)`` or None.
        whiten_bias: ``(out,)`` or None.
        mean: per-channel value subtracted from the input.
        std: per-channel divisor.
        scale: the input's range (255 for ``matlab``, 1 otherwise).

    """

    format: Format
    convs: tuple[tuple[np.ndarray, np.ndarray], ...]
    assign_weight: np.ndarray
    assign_bias: np.ndarray | None
    centroids: np.ndarray
    whiten_weight: np.ndarray | None
    whiten_bias: np.ndarray | None
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    scale: float

    @property
    def dim(self) -> int:
        """Descriptor length."""
        if self.whiten_weight is not None:
            return int(self.whiten_weight.shape[0])
        return int(self.centroids.size)


def _expect(name: str, arr: Any, shape: tuple[int | None, ...], what: str) -> np.ndarray:
    a = np.asarray(arr, dtype=np.float32)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape,
                                                                              strict=True)):
        want = tuple("?" if s is None else s for s in shape)
        raise WeightsError(
            f"{what}: tensor {name!r} has shape {tuple(a.shape)}, NetVLAD expects {want}; the "
            "file belongs to another architecture or format"
        )
    return a


def _vgg_shapes() -> list[tuple[int, int]]:
    out, c_in = [], 3
    for c in VGG16_CHANNELS:
        if isinstance(c, str):  # a pooling layer
            continue
        out.append((c, c_in))
        c_in = c
    return out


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
    for i, (o, c) in zip(NANNE_ENCODER_INDICES, _vgg_shapes(), strict=True):
        convs.append((_expect(f"encoder.{i}.weight", clean[f"encoder.{i}.weight"], (o, c, 3, 3),
                              what),
                      _expect(f"encoder.{i}.bias", clean[f"encoder.{i}.bias"], (o,), what)))
    cent = _expect("pool.centroids", clean["pool.centroids"], (None, 512), what)
    k = cent.shape[0]
    assign = _expect("pool.conv.weight", clean["pool.conv.weight"], (k, 512, 1, 1), what)
    bias = clean.get("pool.conv.bias")
    ww = wb = None
    if fmt == "patchnetvlad":
        ww = _expect("WPCA.0.weight", clean["WPCA.0.weight"], (None, k * 512, 1, 1), what)
        ww = ww.reshape(ww.shape[0], -1)
        wb = _expect("WPCA.0.bias", clean["WPCA.0.bias"], (ww.shape[0],), what)
    return NetVladWeights(
        format="patchnetvlad" if fmt == "patchnetvlad" else "nanne", convs=tuple(convs),
        assign_weight=assign.reshape(k, 512),
        assign_bias=None if bias is None else _expect("pool.conv.bias", bias, (k,), what),
        centroids=cent, whiten_weight=ww, whiten_bias=wb, mean=IMAGENET_MEAN,
        std=IMAGENET_STD, scale=1.0,
    )


def _from_matlab(path: Path, what: str, whiten: bool) -> NetVladWeights:
    try:
        from scipy.io import loadmat
    except ImportError as exc:
        raise EvalError("reading MATLAB NetVLAD weights needs scipy (pip install scipy)") from exc
    try:
        mat = loadmat(str(path), struct_as_record=False, squeeze_me=True)
        layers = list(mat["net"].layers)
        average = np.asarray(mat["net"].meta.normalization.averageImage, dtype=np.float64)
    except (KeyError, AttributeError, ValueError, TypeError, OSError) as exc:
        raise WeightsError(
            f"{what} is not a NetVLAD MATLAB struct file (net.layers, net.meta): {exc}"
        ) from exc
    convs = []
    for layer in layers[:MATLAB_NETVLAD_LAYER]:
        weights = getattr(layer, "weights", None)
        arrays = list(weights) if isinstance(weights, np.ndarray) and weights.dtype == object \
            else []
        if len(arrays) == 2 and np.ndim(arrays[0]) == 4:
            convs.append((arrays[0], arrays[1]))
    if len(convs) != 13:
        raise WeightsError(f"{what} has {len(convs)} convolution layers before NetVLAD, not 13")
    out = []
    for i, ((w, b), (o, c)) in enumerate(zip(convs, _vgg_shapes(), strict=True)):
        w4 = _expect(f"layers[conv {i}].weights[0]", w, (3, 3, c, o), what)
        out.append((np.ascontiguousarray(w4.transpose(3, 2, 0, 1)),
                    _expect(f"layers[conv {i}].weights[1]", np.ravel(b), (o,), what)))
    try:
        vlad = layers[MATLAB_NETVLAD_LAYER].weights
        score = _expect("layers[30].weights[0]", vlad[0], (512, None), what)  # D x K
        centres = -_expect("layers[30].weights[1]", vlad[1], (512, score.shape[1]), what)
    except (IndexError, AttributeError) as exc:
        raise WeightsError(f"{what} has no NetVLAD layer at index 30") from exc
    k = score.shape[1]
    ww = wb = None
    if whiten:
        try:
            wl = layers[MATLAB_WHITEN_LAYER].weights
        except (IndexError, AttributeError) as exc:
            raise WeightsError(
                f"{what} has no whitening layer at index 33; pass whiten=false"
            ) from exc
        w2 = np.asarray(wl[0], dtype=np.float32).reshape(k * 512, -1)
        ww = np.ascontiguousarray(w2.T)
        wb = _expect("layers[33].weights[1]", np.ravel(wl[1]), (ww.shape[0],), what)
    mean = average.reshape(-1, 3)[0] if average.size >= 3 else np.zeros(3)
    return NetVladWeights(
        format="matlab", convs=tuple(out), assign_weight=np.ascontiguousarray(score.T),
        assign_bias=None, centroids=np.ascontiguousarray(centres.T), whiten_weight=ww,
        whiten_bias=wb, mean=(float(mean[0]), float(mean[1]), float(mean[2])),
        std=(1.0, 1.0, 1.0), scale=255.0,
    )


def load_netvlad_weights(
    path: str | Path, format: Literal["auto", "matlab", "nanne", "patchnetvlad"] = "auto",
    *, whiten: bool = True,
) -> NetVladWeights:
    """Load NetVLAD weights from ``.mat``, ``.pth``/``.pth.tar`` or ``.npz``.

    Raises:
        WeightsError: unreadable file, wrong layout, or a tensor of the wrong shape (named).
        EvalError: torch is missing for a ``.pth`` file.

    """
    p = Path(path)
    what = f"NetVLAD weight file {str(p)!r}"
    if format == "matlab" or (format == "auto" and p.suffix == ".mat"):
        return _from_matlab(p, what, whiten)
    if p.suffix == ".npz":
        with np.load(p, allow_pickle=False) as z:
            state: Mapping[str, Any] = {k: z[k] for k in z.files}
    else:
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
    loaded = _from_state_dict(state, what, format)
    if not whiten and loaded.whiten_weight is not None:
        loaded = dataclasses.replace(loaded, whiten_weight=None, whiten_bias=None)
    return loaded


@dataclass(frozen=True)
class NetVladConfig:
    """Options of ``netvlad``.

    Attributes:
        weights: path of the user-supplied weights (``.mat``, ``.pth``, ``.pth.tar``,
            ``.npz``).
        format: ``"auto"`` (from the suffix and keys), ``"matlab"``, ``"nanne"`` or
            ``"patchnetvlad"``.
        whiten: apply the file's whitening (``matlab``, ``patchnetvlad``).
        size: resize images to ``(width, height)`` first; None keeps their size.
        batch_size: images per forward pass.

    """

    weights: str | None = None
    format: Literal["auto", "matlab", "nanne", "patchnetvlad"] = "auto"
    whiten: bool = True
    size: tuple[int, int] | None = None
    batch_size: int = 4

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise EvalError(f"netvlad batch_size {self.batch_size} must be at least 1")
        if self.size is not None and min(self.size) < 16:
            raise EvalError(f"netvlad size {self.size} px must be at least 16 on each side")


class NetVladDescriptor(Descriptor):
    """VGG16-NetVLAD global descriptors (torch, CPU)."""

    name = "netvlad"
    config_type = NetVladConfig

    def __init__(self, config: NetVladConfig, image_size: SensorSize) -> None:
        super().__init__(config, image_size)
        torch = require_torch("the NetVLAD descriptor")
        path = require_file(config.weights, "descriptor 'netvlad'")
        self.weights_sha256 = file_sha256(path)
        self.params = load_netvlad_weights(path, config.format, whiten=config.whiten)
        self.torch = torch
        t = torch.from_numpy
        p = self.params
        self._convs = [(t(w.copy()), t(b.copy())) for w, b in p.convs]
        self._assign = t(p.assign_weight.copy())[:, :, None, None]
        self._assign_b = None if p.assign_bias is None else t(p.assign_bias.copy())
        self._centroids = t(p.centroids.copy())
        self._ww = None if p.whiten_weight is None else t(p.whiten_weight.copy())
        self._wb = None if p.whiten_bias is None else t(p.whiten_bias.copy())

    @property
    def dim(self) -> int:
        """Descriptor length (4096 for the MATLAB Pitts30k model)."""
        return self.params.dim

    def cache_key(self) -> dict[str, Any]:
        """Name, version, config with the weights identified by content."""
        key = super().cache_key()
        key["config"] = config_dict(self.config) | {"weights": self.weights_sha256}
        return key

    def describe(self, images: Images) -> Descriptors:
        """Descriptors of a stack of grey ``(n, H, W)`` or RGB ``(n, H, W, 3)`` images."""
        cfg: NetVladConfig = self.config
        width, height = self.image_size
        raw = np.asarray(images)
        if is_colour(raw, height, width):
            rgb = raw.reshape(-1, height, width, 3).transpose(0, 3, 1, 2).astype(np.float64)
            if cfg.size is not None:  # each channel resized as a grey image is
                n = rgb.shape[0]
                rgb = resize(rgb.reshape(n * 3, height, width), cfg.size).reshape(
                    n, 3, cfg.size[1], cfg.size[0])
            a = rgb
        else:
            a = self._check(images)
            if cfg.size is not None:
                a = resize(a, cfg.size)
        out = [self.aggregate(self.features(a[i:i + cfg.batch_size]))
               for i in range(0, len(a), cfg.batch_size)]
        if not out:
            return np.zeros((0, self.dim), dtype=np.float32)
        return np.concatenate(out).astype(np.float32)

    def features(self, grey: np.ndarray) -> np.ndarray:
        """VGG16 conv5_3 maps ``(n, 512, h, w)`` of images in 0–255.

        ``grey`` is ``(n, H, W)`` grey (replicated to RGB) or ``(n, 3, H, W)`` RGB.
        """
        torch = self.torch
        fn = torch.nn.functional
        p = self.params
        with torch.inference_mode():
            x = torch.from_numpy((np.asarray(grey) / 255.0 * p.scale).astype(np.float32))
            if x.ndim == 3:
                x = x[:, None].expand(-1, 3, -1, -1)
            mean = torch.tensor(p.mean, dtype=torch.float32).view(1, 3, 1, 1)
            std = torch.tensor(p.std, dtype=torch.float32).view(1, 3, 1, 1)
            x = (x - mean) / std
            ci = 0
            for spec in VGG16_CHANNELS:
                if spec == "M":
                    x = fn.max_pool2d(x, 2)
                    continue
                w, b = self._convs[ci]
                x = fn.conv2d(x, w, b, padding=1)
                ci += 1
                if ci < len(self._convs):  # no ReLU after conv5_3
                    x = torch.relu(x)
        out: np.ndarray = x.numpy()
        return out

    def aggregate(self, features: np.ndarray) -> np.ndarray:
        """NetVLAD (+ whitening) of conv5_3 maps ``(n, D, h, w)`` → ``(n, dim)``."""
        torch = self.torch
        fn = torch.nn.functional
        p = self.params
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(features, dtype=np.float32))
            n, d = x.shape[:2]
            x = fn.normalize(x, p=2, dim=1)
            soft = fn.conv2d(x, self._assign, self._assign_b).view(n, -1, x.shape[2] * x.shape[3])
            soft = fn.softmax(soft, dim=1)  # (n, K, L)
            flat = x.reshape(n, d, -1)  # (n, D, L)
            vlad = torch.bmm(soft, flat.transpose(1, 2))  # (n, K, D)
            vlad = vlad - self._centroids[None] * soft.sum(dim=2, keepdim=True)
            vlad = fn.normalize(vlad, p=2, dim=2)  # intra-normalisation over D
            if p.format == "matlab":
                vec = vlad.transpose(1, 2).reshape(n, -1)  # (D, K): d·K + k
            else:
                vec = vlad.reshape(n, -1)  # (K, D): k·D + d
            vec = fn.normalize(vec, p=2, dim=1)
            if self._ww is not None:
                vec = vec @ self._ww.T
                if self._wb is not None:
                    vec = vec + self._wb
                vec = fn.normalize(vec, p=2, dim=1)
        out: np.ndarray = vec.numpy()
        return out
