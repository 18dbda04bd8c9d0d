"""NetVLAD (Arandjelović et al., CVPR 2016): VGG16 conv5_3 + NetVLAD + whitening; torch only.

Weights are user-supplied, in any of four layouts (:mod:`evpr_dataset.vpr.netvlad_formats`:
the MatConvNet ``.mat`` of the original release or as converted to a struct, the
TensorFlow checkpoint of netvlad_tf_open, Nanne/pytorch-NetVlad and Patch-NetVLAD
``.pth.tar``).  They differ in the order in which the K×D VLAD matrix is flattened, and a
whitening matrix is only valid with the order it was trained with, so the layout is a
property of the file (``format``, detected from its bytes).

Pipeline: RGB image (a colour reconstruction's channels as they are; a grey image
replicated to the three channels) → preprocessing (``matlab``, ``tensorflow``: 0–255
minus the model's average colour; the others: 0–1, ImageNet mean/std) → VGG16 to conv5_3
without its ReLU → L2 over channels → soft-assignment (1×1 conv, softmax over K) →
residuals to the centroids summed per cluster → intra-normalisation over D → flatten → L2
→ whitening → L2.  ``.pth`` files are read with ``torch.load(weights_only=True)``.

Without weights nothing NetVLAD can run: :func:`resolve_netvlad` turns an optional path
into a descriptor choice, SAD when there is none, with a note for the report.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evpr_dataset.errors import EvalConfigError, EvalError
from evpr_dataset.events import SensorSize
from evpr_dataset.vpr._common import config_dict, file_sha256, require_torch
from evpr_dataset.vpr.descriptors import Descriptor, Descriptors, Images, is_colour, resize
from evpr_dataset.vpr.netvlad_common import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    NANNE_ENCODER_INDICES,
    VGG16_CHANNELS,
    Format,
    NetVladWeights,
    vgg_shapes,
)
from evpr_dataset.vpr.netvlad_formats import (
    FORMAT_NAMES,
    FormatOption,
    load_netvlad_weights,
    sniff_format,
    weight_files,
)
from evpr_dataset.vpr.tf_checkpoint import checkpoint_prefix
from evpr_dataset.vpr.torchfile import WeightsError

__all__ = ["FORMAT_NAMES", "IMAGENET_MEAN", "IMAGENET_STD", "NANNE_ENCODER_INDICES",
           "NETVLAD_FALLBACK_NOTE", "VGG16_CHANNELS", "Format", "NetVladChoice",
           "NetVladConfig", "NetVladDescriptor", "NetVladWeights", "WeightsError",
           "load_netvlad_weights", "resolve_netvlad", "resolve_weights_path", "weights_sha256"]

_vgg_shapes = vgg_shapes  # the name the tests and benchmarks import

NETVLAD_FALLBACK_NOTE = (
    "no NetVLAD weights given (--netvlad PATH): descriptors are SAD instead of the paper's "
    "VGG16-NetVLAD (Pitts30k, 4096-D), so the results are not comparable with its NetVLAD "
    "figures; nothing is downloaded, see README 'NetVLAD weights' for where to get them")
"""What a report says when a preset that wants NetVLAD falls back to SAD."""


def resolve_weights_path(path: str | None, what: str = "descriptor 'netvlad'") -> Path:
    """Return the weights ``path`` names: a file, or a TensorFlow checkpoint's prefix.

    Raises:
        EvalConfigError: no path given, or nothing there.

    """
    if not path:
        raise EvalConfigError(
            f"{what} needs user-supplied weights: pass the 'weights' option with the path of "
            "the weight file (nothing is downloaded)")
    p = Path(path).expanduser()
    prefix = checkpoint_prefix(p)
    if prefix is not None:
        return prefix
    if not p.is_file():
        raise EvalConfigError(f"{what} weight file {str(p)!r} does not exist or is not a file")
    return p


def weights_sha256(path: str | Path) -> str:
    """Return the SHA-256 that identifies the weights.

    That of the file, or for a checkpoint of several files the hash of their hashes in
    order (index, then shards).
    """
    files = weight_files(path)
    if len(files) == 1:
        return file_sha256(files[0])
    return hashlib.sha256("".join(file_sha256(f) for f in files).encode()).hexdigest()


@dataclass(frozen=True)
class NetVladChoice:
    """What a preset runs for "NetVLAD if given".

    Attributes:
        descriptor: ``netvlad``, or ``sad`` without weights.
        config: that descriptor's options.
        format: the weights' format (None without weights).
        note: one sentence for the report.

    """

    descriptor: str
    config: dict[str, Any] = field(default_factory=dict)
    format: str | None = None
    note: str = ""


def resolve_netvlad(path: str | None, format: FormatOption = "auto") -> NetVladChoice:
    """Turn ``--netvlad PATH`` (or None) into the descriptor a preset should run.

    The file's format is checked here, from its bytes, so a wrong file fails before any
    reconstruction runs; the weights themselves are loaded by the descriptor.

    Raises:
        EvalConfigError: the path names nothing.
        WeightsError: a file of none of the formats, or a checkpoint with a shard missing.

    """
    if not path:
        return NetVladChoice("sad", {}, None, NETVLAD_FALLBACK_NOTE)
    p = resolve_weights_path(path, "--netvlad")
    kind = sniff_format(p) if format == "auto" else format
    weight_files(p)  # a checkpoint's data shards must all be there
    name = FORMAT_NAMES.get(kind, "PyTorch state dict (Nanne/pytorch-NetVlad or Patch-NetVLAD)")
    return NetVladChoice("netvlad", {"weights": str(p), "format": format}, kind,
                         f"NetVLAD weights {str(p)!r}: {name}")


@dataclass(frozen=True)
class NetVladConfig:
    """Options of ``netvlad``.

    Attributes:
        weights: path of the user-supplied weights (``.mat``, ``.pth``, ``.pth.tar``,
            ``.npz``, or a TensorFlow checkpoint: its prefix, ``.index`` or folder).
        format: ``"auto"`` (from the file's bytes and keys), ``"matlab"``,
            ``"tensorflow"``, ``"nanne"`` or ``"patchnetvlad"``.
        whiten: apply the file's whitening (``matlab``, ``tensorflow``, ``patchnetvlad``).
        size: resize images to ``(width, height)`` first; None keeps their size.
        batch_size: images per forward pass.

    """

    weights: str | None = None
    format: FormatOption = "auto"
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
        path = resolve_weights_path(config.weights)
        self.weights_sha256 = weights_sha256(path)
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

    @property
    def source(self) -> str:
        """The weights' format in words, for reports (e.g. "MatConvNet .mat, struct")."""
        return self.params.source or FORMAT_NAMES[self.params.format]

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
            # (D, K): index d·K + k; (K, D): index k·D + d
            vec = vlad.transpose(1, 2).reshape(n, -1) if p.flatten_dk else vlad.reshape(n, -1)
            vec = fn.normalize(vec, p=2, dim=1)
            if self._ww is not None:
                vec = vec @ self._ww.T
                if self._wb is not None:
                    vec = vec + self._wb
                vec = fn.normalize(vec, p=2, dim=1)
        out: np.ndarray = vec.numpy()
        return out
