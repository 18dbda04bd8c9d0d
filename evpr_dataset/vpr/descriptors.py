"""Place descriptors: a registry of named methods turning images into vectors.

Every descriptor takes a stack of uint8 grey images ``(n, height, width)`` (as the
reconstructions are stored) and returns float32 ``(n, d)``.  Colour images
``(n, height, width, 3)`` (RGB, from a colour reconstruction) are turned grey first by
OpenCV's ``cv2.cvtColor(RGB2GRAY)``, BT.601 luma ``0.299 R + 0.587 G + 0.114 B`` rounded to
uint8 (:func:`to_grey`), except by ``netvlad``, which takes the RGB channels as they are.

* ``sad`` — SeqSLAM patch normalisation at low resolution, VPR_Tutorial's ``SAD``
  (``feature_extraction/feature_extractor_holistic.py``): resize so that about
  ``n_pixels = 2048`` pixels remain, each side a multiple of ``patch = 8`` (48×40 for
  346×260 and for 240×180), bilinear with antialiasing as PIL does it; then each 8×8 patch
  becomes ``round(255·(p − min)/(max − min))``.  A flat patch is NaN (VPR_Tutorial), which
  the SAD distance skips; ``flat_patch = "zero"`` gives 0 instead.
* ``hog`` — VPR-Bench's HOG (``VPR_Techniques/HOG_VPR.py``): resize to 512×512,
  ``cv2.HOGDescriptor((512,512), (16,16), (8,8), (16,16), 9)``, 35,721-D, compared with the
  cosine distance.  Computed here in numpy (OpenCV 5 has no ``HOGDescriptor``), following
  OpenCV's defaults: [−1, 0, 1] gradients with reflected borders, unsigned orientations
  with linear interpolation between 9 bins, a Gaussian block window of σ = (16 + 16)/8,
  L2-Hys block normalisation clipped at 0.2.  Values are close to, not bit-identical with,
  OpenCV's.
* ``pixels`` — the downsampled image itself (default 64 pixels wide), optionally
  standardised or L2-normalised.
* ``netvlad`` — VGG16 + NetVLAD (+ whitening) with user-supplied weights; needs torch
  (:mod:`evpr_dataset.vpr.netvlad`).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar, Literal

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError
from evpr_dataset.events import SensorSize
from evpr_dataset.vpr._common import config_dict, stable_hash
from evpr_dataset.vpr.registry import Registry

Images = npt.NDArray[np.uint8]
"""A ``(n, height, width)`` stack of uint8 grey images."""

Descriptors = npt.NDArray[np.float32]
"""A ``(n, d)`` float32 array, one descriptor per image."""


class Descriptor(abc.ABC):
    """Base of all descriptors.

    Args:
        config: the descriptor's config dataclass (:attr:`config_type`).
        image_size: ``(width, height)`` of the images it will be given.

    """

    name: ClassVar[str]
    config_type: ClassVar[type[Any]]
    version: ClassVar[int] = 1
    """Bumped when a change alters the descriptors, so cached ones are recomputed."""

    def __init__(self, config: Any, image_size: SensorSize) -> None:
        self.config = config
        self.image_size = (int(image_size[0]), int(image_size[1]))

    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """Length of one descriptor."""

    @abc.abstractmethod
    def describe(self, images: Images) -> Descriptors:
        """Descriptors of a stack of images."""

    def cache_key(self) -> dict[str, Any]:
        """Return what identifies this descriptor's output (name, version, config)."""
        return {"name": self.name, "version": self.version, "config": config_dict(self.config),
                "image_size": list(self.image_size)}

    def config_hash(self) -> str:
        """Short hash of :meth:`cache_key`."""
        return stable_hash(self.cache_key())

    def _check(self, images: Images) -> npt.NDArray[np.float64]:
        a = np.asarray(images)
        width, height = self.image_size
        if is_colour(a, height, width):
            a = to_grey(a)
        if a.ndim == 2:
            a = a[None]
        if a.ndim != 3 or a.shape[1:] != (height, width):
            raise EvalError(
                f"descriptor {self.name!r} expects images of shape (n, {height}, {width}), got "
                f"{a.shape}"
            )
        return a.astype(np.float64)


def is_colour(images: npt.NDArray[Any], height: int, width: int) -> bool:
    """Whether ``images`` is an RGB image ``(H, W, 3)`` or a stack of them ``(n, H, W, 3)``."""
    return images.shape[-3:] == (height, width, 3) and images.ndim in (3, 4)


def to_grey(images: npt.NDArray[Any]) -> npt.NDArray[np.uint8]:
    """RGB uint8 images ``(..., H, W, 3)`` → grey ``(..., H, W)`` by ``cv2.cvtColor(RGB2GRAY)``."""
    import cv2

    a = np.ascontiguousarray(images, dtype=np.uint8)
    lead, (h, w) = a.shape[:-3], a.shape[-3:-1]
    flat = a.reshape(-1, w, 3)  # one tall image: the conversion is per pixel
    grey = np.asarray(cv2.cvtColor(flat, cv2.COLOR_RGB2GRAY), dtype=np.uint8)
    return grey.reshape(*lead, h, w)


# --- resampling ---------------------------------------------------------------------------


@lru_cache(maxsize=64)
def resample_matrix(n_in: int, n_out: int) -> npt.NDArray[np.float64]:
    """``(n_out, n_in)`` weights of PIL's BILINEAR resize along one axis.

    A triangle filter whose support widens with the downscale factor (so downscaling
    averages, like PIL's ``Image.resize``, which VPR_Tutorial's torchvision ``Resize``
    calls), pixel centres at ``i + 0.5``, weights renormalised at the borders.
    """
    if n_in < 1 or n_out < 1:
        raise EvalError(f"cannot resample {n_in} pixels to {n_out}")
    scale = n_in / n_out
    support = max(scale, 1.0)
    centres = (np.arange(n_out) + 0.5) * scale
    x = np.arange(n_in) + 0.5
    w: npt.NDArray[np.float64] = np.maximum(
        0.0, 1.0 - np.abs(x[None, :] - centres[:, None]) / support)
    w /= w.sum(axis=1, keepdims=True)
    return w


def resize(images: npt.NDArray[Any], size: tuple[int, int]) -> npt.NDArray[np.float64]:
    """Resize ``(n, H, W)`` (or ``(H, W)``) images to ``size = (width, height)``, float64.

    Rows are resampled first, then columns, each as **one** matrix product for the whole
    stack: the images side by side, ``(H, n·W)``, then their resampled rows stacked,
    ``(n·h, W)``.  Every output value is the same dot product (same operands, same length)
    as image by image; one large product avoids a BLAS call per image (and the threads
    each call wakes), which cost about 20× more than the arithmetic.  BLAS may round the
    products of tiny matrices differently (by ~1e-14); at sensor sizes (346×260, 240×180
    to the SAD thumbnail, to HOG's 512×512) the values were bit-identical to image by image.
    """
    a = np.asarray(images)
    width, height = size
    ry = resample_matrix(a.shape[-2], height)
    rx = resample_matrix(a.shape[-1], width)
    if a.ndim != 3:
        out: npt.NDArray[np.float64] = (ry @ a.astype(np.float64, copy=False)) @ rx.T
        return out
    n, h, w = a.shape
    side_by_side = np.ascontiguousarray(a.transpose(1, 0, 2), dtype=np.float64).reshape(h, n * w)
    rows = (ry @ side_by_side).reshape(height * n, w)
    stacked: npt.NDArray[np.float64] = np.ascontiguousarray(
        (rows @ rx.T).reshape(height, n, width).transpose(1, 0, 2))
    return stacked


def sad_size(image_size: SensorSize, n_pixels: int = 2048, patch: int = 8) -> tuple[int, int]:
    """VPR_Tutorial's SAD target ``(width, height)``: 48×40 for 346×260.

    k = √(n_pixels/(H·W)); each side ceil(k·side) rounded down to a multiple of ``patch``;
    one patch larger on both sides if that is closer to ``n_pixels``.
    """
    width, height = image_size
    k = math.sqrt(n_pixels / (width * height))
    h = math.ceil(k * height) // patch * patch
    w = math.ceil(k * width) // patch * patch
    if abs((h + patch) * (w + patch) - n_pixels) < abs(h * w - n_pixels):
        h, w = h + patch, w + patch
    if h < patch or w < patch:
        raise EvalError(
            f"SAD size for {width}x{height} with n_pixels={n_pixels} is below one {patch}x"
            f"{patch} patch; raise n_pixels"
        )
    return w, h


# --- SAD ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SadConfig:
    """Options of ``sad`` (VPR_Tutorial's ``SAD``: ``nPixels = 2048``, ``patchLength = 8``).

    Attributes:
        n_pixels: target pixel count of the thumbnail.
        patch: side of the normalisation patches, px.
        size: explicit thumbnail ``(width, height)``, overriding ``n_pixels``; both sides
            must be multiples of ``patch``.
        flat_patch: value of a patch with max = min: ``"nan"`` (VPR_Tutorial; the SAD
            distance skips it) or ``"zero"``.

    """

    n_pixels: int = 2048
    patch: int = 8
    size: tuple[int, int] | None = None
    flat_patch: Literal["nan", "zero"] = "nan"

    def __post_init__(self) -> None:
        if self.patch < 1 or self.n_pixels < 1:
            raise EvalError(f"sad patch {self.patch} and n_pixels {self.n_pixels} must be >= 1")
        if self.size is not None and (
            self.size[0] % self.patch or self.size[1] % self.patch or min(self.size) < 1
        ):
            raise EvalError(
                f"sad size {self.size} must be positive multiples of patch={self.patch} px"
            )


class SadDescriptor(Descriptor):
    """Patch-normalised thumbnail (SeqSLAM), compared with the sum of absolute differences."""

    name = "sad"
    config_type = SadConfig

    def __init__(self, config: SadConfig, image_size: SensorSize) -> None:
        super().__init__(config, image_size)
        self.size = config.size or sad_size(image_size, config.n_pixels, config.patch)

    @property
    def dim(self) -> int:
        """Thumbnail pixel count (1920 for 346×260)."""
        return self.size[0] * self.size[1]

    def describe(self, images: Images) -> Descriptors:
        """Patch-normalised thumbnails, flattened row by row."""
        cfg: SadConfig = self.config
        small = np.clip(np.rint(resize(self._check(images), self.size)), 0, 255)
        n = small.shape[0]
        w, h = self.size
        p = cfg.patch
        blocks = small.reshape(n, h // p, p, w // p, p)
        lo = blocks.min(axis=(2, 4), keepdims=True)
        hi = blocks.max(axis=(2, 4), keepdims=True)
        span = hi - lo
        flat = span == 0
        with np.errstate(invalid="ignore", divide="ignore"):
            norm = np.rint(255.0 * (blocks - lo) / np.where(flat, 1.0, span))
        norm = np.where(flat, np.nan if cfg.flat_patch == "nan" else 0.0, norm)
        return norm.reshape(n, h, w).reshape(n, -1).astype(np.float32)


# --- HOG ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class HogConfig:
    """Options of ``hog`` (VPR-Bench defaults).

    Attributes:
        size: the image is resized to ``(width, height)`` first.
        cell: block (= cell) side, px.
        block_stride: step between blocks, px; must divide ``cell``.
        nbins: orientation bins over 0–180°.
        clip: L2-Hys clipping threshold.

    """

    size: tuple[int, int] = (512, 512)
    cell: int = 16
    block_stride: int = 8
    nbins: int = 9
    clip: float = 0.2

    def __post_init__(self) -> None:
        if self.cell < 1 or self.block_stride < 1 or self.cell % self.block_stride:
            raise EvalError(
                f"hog block_stride {self.block_stride} px must divide cell {self.cell} px"
            )
        if any((s - self.cell) % self.block_stride or s < self.cell for s in self.size):
            raise EvalError(
                f"hog size {self.size} must be cell ({self.cell}) plus a multiple of "
                f"block_stride ({self.block_stride}) on each side"
            )
        if self.nbins < 2 or not self.clip > 0:
            raise EvalError(f"hog nbins {self.nbins} must be >= 2 and clip {self.clip} > 0")


class HogDescriptor(Descriptor):
    """Histogram of oriented gradients over overlapping one-cell blocks (VPR-Bench)."""

    name = "hog"
    config_type = HogConfig

    def __init__(self, config: HogConfig, image_size: SensorSize) -> None:
        super().__init__(config, image_size)
        r = config.cell // config.block_stride
        s = config.block_stride
        sigma = (config.cell + config.cell) / 8.0  # OpenCV's default winSigma
        u = np.arange(config.cell) - (config.cell - 1) / 2.0
        gauss = np.exp(-(u[:, None] ** 2 + u[None, :] ** 2) / (2 * sigma * sigma))
        # weight of each sub-cell quadrant of a block: (r, r, s, s)
        self._quadrants = gauss.reshape(r, s, r, s).transpose(0, 2, 1, 3)
        self._r = r

    @property
    def dim(self) -> int:
        """Blocks times bins (35,721 for the defaults)."""
        cfg: HogConfig = self.config
        bx = (cfg.size[0] - cfg.cell) // cfg.block_stride + 1
        by = (cfg.size[1] - cfg.cell) // cfg.block_stride + 1
        return bx * by * cfg.nbins

    def describe(self, images: Images) -> Descriptors:
        """HOG vectors, blocks in row-major order, bins innermost."""
        cfg: HogConfig = self.config
        big = resize(self._check(images), cfg.size)
        return np.stack([self._one(img) for img in big]).astype(np.float32)

    def _one(self, img: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        cfg: HogConfig = self.config
        pad = np.pad(img, 1, mode="reflect")  # OpenCV's BORDER_REFLECT_101
        gx = pad[1:-1, 2:] - pad[1:-1, :-2]
        gy = pad[2:, 1:-1] - pad[:-2, 1:-1]
        mag = np.hypot(gx, gy)
        pos = (np.arctan2(gy, gx) % math.pi) * (cfg.nbins / math.pi) - 0.5
        b0 = np.floor(pos)
        frac = pos - b0
        b0i = b0.astype(np.int64) % cfg.nbins
        b1i = (b0i + 1) % cfg.nbins
        height, width = img.shape
        contrib = np.zeros((height * width, cfg.nbins))
        rows = np.arange(height * width)
        contrib[rows, b0i.ravel()] += (mag * (1 - frac)).ravel()
        contrib[rows, b1i.ravel()] += (mag * frac).ravel()
        s, r = cfg.block_stride, self._r
        sub = contrib.reshape(height // s, s, width // s, s, cfg.nbins)
        ny, nx = height // s - r + 1, width // s - r + 1
        blocks = np.zeros((ny, nx, cfg.nbins))
        for qy in range(r):
            for qx in range(r):
                part = np.einsum("aubvk,uv->abk", sub, self._quadrants[qy, qx])
                blocks += part[qy:qy + ny, qx:qx + nx]
        v = blocks.reshape(ny * nx, cfg.nbins)
        # OpenCV normalizeBlockHistogram: L2, clip, L2 again.
        v = v / (np.sqrt((v * v).sum(axis=1, keepdims=True)) + 0.1 * cfg.nbins)
        v = np.minimum(v, cfg.clip)
        v = v / (np.sqrt((v * v).sum(axis=1, keepdims=True)) + 1e-3)
        out: npt.NDArray[np.float64] = v.ravel()
        return out


# --- downsampled pixels -------------------------------------------------------------------


@dataclass(frozen=True)
class PixelsConfig:
    """Options of ``pixels``.

    Attributes:
        width: thumbnail width, px (height keeps the aspect ratio) unless ``size`` is set.
        size: explicit ``(width, height)``.
        normalize: ``"none"`` (0–255 grey values), ``"zscore"`` (zero mean, unit std per
            image) or ``"l2"`` (unit length).

    """

    width: int = 64
    size: tuple[int, int] | None = None
    normalize: Literal["none", "zscore", "l2"] = "none"

    def __post_init__(self) -> None:
        if self.width < 1 or (self.size is not None and min(self.size) < 1):
            raise EvalError(f"pixels width {self.width} and size {self.size} must be positive")


class PixelsDescriptor(Descriptor):
    """The downsampled grey image, flattened."""

    name = "pixels"
    config_type = PixelsConfig

    def __init__(self, config: PixelsConfig, image_size: SensorSize) -> None:
        super().__init__(config, image_size)
        if config.size is not None:
            self.size = config.size
        else:
            w, h = image_size
            self.size = (config.width, max(1, round(config.width * h / w)))

    @property
    def dim(self) -> int:
        """Thumbnail pixel count."""
        return self.size[0] * self.size[1]

    def describe(self, images: Images) -> Descriptors:
        """Flattened thumbnails."""
        cfg: PixelsConfig = self.config
        small = resize(self._check(images), self.size).reshape(len(images), -1)
        if cfg.normalize == "zscore":
            std = small.std(axis=1, keepdims=True)
            small = (small - small.mean(axis=1, keepdims=True)) / np.where(std > 0, std, 1.0)
        elif cfg.normalize == "l2":
            norm = np.linalg.norm(small, axis=1, keepdims=True)
            small = small / np.where(norm > 0, norm, 1.0)
        return small.astype(np.float32)


# --- registry -----------------------------------------------------------------------------


def _netvlad() -> type[Descriptor]:
    from evpr_dataset.vpr.netvlad import NetVladDescriptor

    return NetVladDescriptor


_REGISTRY: Registry[Descriptor] = Registry("descriptor", Descriptor, {
    "sad": lambda: SadDescriptor,
    "hog": lambda: HogDescriptor,
    "pixels": lambda: PixelsDescriptor,
    "netvlad": _netvlad,
})


def descriptor_names() -> list[str]:
    """Names of the registered descriptors."""
    return _REGISTRY.names()


def descriptor_class(name: str) -> type[Descriptor]:
    """Return the class registered under ``name``.

    Raises:
        EvalConfigError: unknown name (the valid ones are listed).

    """
    return _REGISTRY.get(name)


def make_descriptor(
    name: str, config: Mapping[str, Any] | None = None, *, image_size: SensorSize
) -> Descriptor:
    """Instantiate the descriptor ``name`` with ``config`` (checked) for ``image_size``.

    Raises:
        EvalConfigError: unknown descriptor, unknown option or bad value.
        EvalError: a torch-only descriptor without torch.

    """
    return _REGISTRY.make(name, config, image_size)


def register_descriptor(cls: type[Descriptor]) -> None:
    """Add a descriptor class to the registry under ``cls.name`` (plug-ins, tests)."""
    _REGISTRY.register(cls)
