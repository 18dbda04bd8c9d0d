"""What every NetVLAD weight format maps onto: the arrays, their expected shapes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from evpr_dataset.vpr.torchfile import WeightsError

VGG16_CHANNELS = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M",
                  512, 512, 512)
"""VGG16's convolutional part up to conv5_3 (``M`` = 2×2 max pooling)."""

NANNE_ENCODER_INDICES = (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)
"""``encoder.<i>`` of the 13 convolutions in torchvision's ``vgg16().features[:-2]``."""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

Format = Literal["matlab", "tensorflow", "nanne", "patchnetvlad"]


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
        scale: the input's range (255 for ``matlab`` and ``tensorflow``, 1 otherwise).
        source: what the file was, in words (for reports).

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
    source: str = ""

    @property
    def dim(self) -> int:
        """Descriptor length."""
        if self.whiten_weight is not None:
            return int(self.whiten_weight.shape[0])
        return int(self.centroids.size)

    @property
    def flatten_dk(self) -> bool:
        """Whether the VLAD matrix is flattened ``(D, K)`` (index ``d·K + k``).

        MatConvNet and netvlad_tf_open do; the PyTorch ports flatten ``(K, D)``.
        """
        return self.format in ("matlab", "tensorflow")


def expect(name: str, arr: Any, shape: tuple[int | None, ...], what: str) -> np.ndarray:
    """Return ``arr`` as float32 if its shape is ``shape`` (None: any).

    Raises:
        WeightsError: another shape; names the tensor and both shapes.

    """
    a = np.asarray(arr, dtype=np.float32)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape,
                                                                              strict=True)):
        want = tuple("?" if s is None else s for s in shape)
        raise WeightsError(
            f"{what}: tensor {name!r} has shape {tuple(a.shape)}, NetVLAD expects {want}; the "
            "file belongs to another architecture or format"
        )
    return a


def vgg_shapes() -> list[tuple[int, int]]:
    """``(out, in)`` channels of VGG16's 13 convolutions."""
    out, c_in = [], 3
    for c in VGG16_CHANNELS:
        if isinstance(c, str):  # a pooling layer
            continue
        out.append((c, c_in))
        c_in = c
    return out
