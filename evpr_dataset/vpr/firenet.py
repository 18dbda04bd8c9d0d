"""FireNet (Scheerlinck et al., WACV 2020), the legacy ``firenet_1000`` model, two engines.

The network (``cedric-scheerlinck/rpg_e2vid``, branch ``cedric/firenet``, ``UNetFire``),
37,777 parameters, all convolutions 3×3 with zero padding unless noted::

    head      conv 5→16 + ReLU, then ConvGRU(16)          keys net.head.conv.conv2d.*,
                                                               net.head.recurrent_block.*
    resblock0 residual block (conv, ReLU, conv, +x, ReLU),  net.resblocks.0.conv.conv{1,2}.*,
              then ConvGRU(16)                                 net.resblocks.0.recurrent_block.*
    resblock1 residual block                               net.resblocks.1.conv{1,2}.*
    pred      conv 1×1 16→1, no activation                 net.pred.conv2d.*

    ConvGRU(x, h): u = σ(W_u * [x, h]), r = σ(W_r * [x, h]),
                   o = tanh(W_o * [x, r·h]),  h' = (1 − u)·h + u·o  (h = 0 at the start)

Checkpoints of ``event_cnn_minimal`` (keys ``head``, ``G1``, ``R1``, ``G2``, ``R2``, ``pred``)
have the same topology and are mapped onto these names.

Input and output as the reference ``ImageReconstructor`` does them:

* a **voxel grid** of 5 bins spanning the window's first to last event, bilinear in time,
  polarity 0 → −1 (``events_to_voxel_grid``), by default in the reference's own arithmetic
  (float seconds, float32 sums in event order; ``voxel_arithmetic``, see
  :func:`voxel_grid`);
* the **legacy normalisation**: mean and population std of the non-zero voxels, over all
  bins, ``v ← mask·(v − mean)/std`` (zeros stay zero);
* **reflection padding** to a multiple of 16 (346×260 → 352×272), the recurrent state
  living at the padded size;
* an **unsharp mask** (amount 0.3, σ 1, 5×5 kernel, zero padding) on the padded output,
  the 0–1 range clamped (``Imin = 0``, ``Imax = 1``; optional auto-HDR), then cropped.

Engines: :class:`NumpyFireNet` (no torch needed: each 3×3 convolution is a matrix
product over an unrolled, padded image) and :class:`TorchFireNet` (``torch.nn.functional``;
used by default when torch is installed).  They agree to about 1e-6.  Both step a batch
of sequences at once (``forward_batch``): the warm-ups of several places, each from its
own zero state, go through the network together (:meth:`FireNetReconstruction.warmup_images`),
with the images of stepping them one by one.

``color: true`` is colour mode for a colour DAVIS346 (:mod:`evpr_dataset.vpr.colour`): the
grey pass plus one pass per colour-filter sub-grid, each with its own recurrent state
(5 network passes per window, the four sub-grid ones batched together), merged into an
RGB image; auto-HDR is off.

Weights are user-supplied: the legacy ``.pth``/``.pth.tar`` (read with
``torch.load(weights_only=True)`` when torch is present, otherwise with
:mod:`evpr_dataset.vpr.torchfile`, which accepts nothing but tensors) or an ``.npz`` of the
state dict.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.vpr._common import (
    chunks,
    config_dict,
    file_sha256,
    require_file,
    require_torch,
    torch_available,
)
from evpr_dataset.vpr.reconstruction import FloatImage, RecurrentReconstruction
from evpr_dataset.vpr.torchfile import WeightsError, load_tensors

F32 = npt.NDArray[np.float32]

NUM_BINS = 5
CHANNELS = 16
PAD_MULTIPLE = 16  # FireNet inherits num_encoders = 4 from BaseE2VID: pad to 2^4
_STRIP_FLOATS = 1 << 22  # unrolled strip of the numpy convolution (16 MiB)

_GRU = ("reset_gate", "update_gate", "out_gate")
FIRENET_SHAPES: dict[str, tuple[int, ...]] = {
    "net.head.conv.conv2d.weight": (CHANNELS, NUM_BINS, 3, 3),
    "net.head.conv.conv2d.bias": (CHANNELS,),
    **{f"net.head.recurrent_block.{g}.{p}": s
       for g in _GRU for p, s in (("weight", (CHANNELS, 2 * CHANNELS, 3, 3)),
                                   ("bias", (CHANNELS,)))},
    **{f"net.resblocks.0.conv.conv{i}.{p}": s
       for i in (1, 2) for p, s in (("weight", (CHANNELS, CHANNELS, 3, 3)),
                                     ("bias", (CHANNELS,)))},
    **{f"net.resblocks.0.recurrent_block.{g}.{p}": s
       for g in _GRU for p, s in (("weight", (CHANNELS, 2 * CHANNELS, 3, 3)),
                                   ("bias", (CHANNELS,)))},
    **{f"net.resblocks.1.conv{i}.{p}": s
       for i in (1, 2) for p, s in (("weight", (CHANNELS, CHANNELS, 3, 3)),
                                     ("bias", (CHANNELS,)))},
    "net.pred.conv2d.weight": (1, CHANNELS, 1, 1),
    "net.pred.conv2d.bias": (1,),
}
"""Every tensor of the legacy ``firenet_1000`` state dict and its shape."""

_MINIMAL_PREFIXES = {
    "head.conv2d.": "net.head.conv.conv2d.",
    "G1.": "net.head.recurrent_block.",
    "R1.": "net.resblocks.0.conv.",
    "G2.": "net.resblocks.0.recurrent_block.",
    "R2.": "net.resblocks.1.",
    "pred.conv2d.": "net.pred.conv2d.",
}

Weights = dict[str, F32]


# --- weights ------------------------------------------------------------------------------


def _state_dict_of(obj: Any, what: str) -> Mapping[str, Any]:
    if isinstance(obj, Mapping):
        for key in ("state_dict", "model_state_dict", "model"):
            inner = obj.get(key)
            if isinstance(inner, Mapping) and inner and all(isinstance(k, str) for k in inner):
                return inner
        return obj
    raise WeightsError(f"{what} holds a {type(obj).__name__}, not a state dict")


def _to_numpy(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value
    if hasattr(value, "detach") and hasattr(value, "numpy"):  # a torch tensor
        return value.detach().cpu().numpy()
    return value


def normalise_state_dict(state: Mapping[str, Any], what: str) -> Weights:
    """Map a FireNet state dict onto the legacy key names and check every tensor.

    Accepts the legacy names, a ``module.`` prefix (DataParallel) and the
    ``event_cnn_minimal`` names.

    Raises:
        WeightsError: a missing or unexpected tensor (wrong architecture) or a tensor of the
            wrong shape, naming it.

    """
    tensors: dict[str, Any] = {}
    for key, value in state.items():
        name = str(key)
        name = name.removeprefix("module.")
        for old, new in _MINIMAL_PREFIXES.items():
            if name.startswith(old):
                name = new + name[len(old):]
                break
        tensors[name] = _to_numpy(value)
    missing = [k for k in FIRENET_SHAPES if k not in tensors]
    unexpected = sorted(k for k in tensors if k not in FIRENET_SHAPES)
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} tensor(s), first {missing[0]!r}")
        if unexpected:
            parts.append(f"has {len(unexpected)} unexpected tensor(s), first {unexpected[0]!r}")
        raise WeightsError(
            f"{what} is not a firenet_1000 FireNet state dict: it {' and '.join(parts)}; "
            "use the legacy FireNet weights (37,777 parameters)"
        )
    out: Weights = {}
    for name, shape in FIRENET_SHAPES.items():
        arr = tensors[name]
        if not isinstance(arr, np.ndarray) or not np.issubdtype(arr.dtype, np.floating):
            raise WeightsError(f"{what}: tensor {name!r} is not a floating-point array")
        if arr.shape != shape:
            raise WeightsError(
                f"{what}: tensor {name!r} has shape {tuple(arr.shape)}, FireNet (firenet_1000) "
                f"expects {shape}; these weights belong to another architecture"
            )
        out[name] = np.ascontiguousarray(arr, dtype=np.float32)
    return out


def load_firenet_weights(path: str | Path) -> Weights:
    """Load and check FireNet weights from ``.npz`` or a torch checkpoint.

    Raises:
        WeightsError: unreadable, unsafe or mismatched weights.

    """
    p = Path(path)
    what = f"FireNet weight file {str(p)!r}"
    if p.suffix == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                state: Mapping[str, Any] = {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise WeightsError(f"{what} is not a readable .npz of tensors: {exc}") from exc
        return normalise_state_dict(state, what)
    if torch_available():
        import torch

        try:
            obj = torch.load(p, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many types (UnpicklingError, RuntimeError)
            raise WeightsError(
                f"{what} could not be loaded with torch.load(weights_only=True): "
                f"{str(exc).splitlines()[0]}"
            ) from exc
    else:
        obj = load_tensors(p)
    return normalise_state_dict(_state_dict_of(obj, what), what)


def save_firenet_npz(weights: Weights, path: str | Path) -> None:
    """Write checked weights as a torch-free ``.npz`` (legacy key names)."""
    np.savez(Path(path), **weights)  # type: ignore[arg-type]


# --- pre- and post-processing (shared by both engines) ------------------------------------


VoxelArithmetic = Literal["rpg_e2vid", "exact_us"]
"""How :func:`voxel_grid` computes bin positions and sums (see there)."""


def voxel_grid(
    events: EventArray, sensor_size: SensorSize, num_bins: int = NUM_BINS, *,
    arithmetic: VoxelArithmetic = "exact_us", time_origin_us: int = 0,
) -> F32:
    """Build the ``(num_bins, H, W)`` voxel grid of rpg_e2vid's ``events_to_voxel_grid``.

    Times are scaled to ``[0, num_bins − 1]`` between the first and last event; each
    event adds ``p·(1 − dt)`` to bin ``⌊t⌋`` and ``p·dt`` to bin ``⌊t⌋ + 1`` (p = ±1).

    ``arithmetic`` says how:

    * ``"exact_us"``: positions from the integer µs times in float64, the weights summed
      in float64 and rounded once to float32.  An event exactly on a bin boundary puts
      its whole weight in that bin.
    * ``"rpg_e2vid"``: as rpg_e2vid's default (torch) path computes it, from float64
      seconds ``(t − time_origin_us)/1e6`` (what its text reader parses from a file with
      that origin; 0: Unix seconds, as ROS-bag extraction and ``export e2vid`` write):
      ``4·(s − s0)/(s1 − s0)`` in float64, ``dt`` rounded to float32, float32 weights
      added one by one in event order (all left weights, then all right weights), as
      ``index_add_`` does.  Rounding can put a boundary event just past the boundary: a
      weight of ~1e-16 then lands in the next bin, where the legacy normalisation counts
      it as a non-zero voxel.  Far from the origin (Unix seconds, ~0.24 µs resolution)
      every position carries that rounding.
    """
    width, height = sensor_size
    size = width * height
    if not events.size:
        return np.zeros((num_bins, height, width), dtype=np.float32)
    pix = events["y"].astype(np.int64) * width + events["x"]
    if arithmetic == "rpg_e2vid":
        return _rpg_e2vid_grid(events, pix, num_bins, size, time_origin_us).reshape(
            num_bins, height, width)
    grid = np.zeros(num_bins * size, dtype=np.float64)
    t = events["t"]
    span = float(int(t[-1]) - int(t[0])) or 1.0
    ts = (num_bins - 1) * (t - t[0]).astype(np.float64) / span
    ti = ts.astype(np.int64)
    dt = ts - ti
    pol = events["p"].astype(np.float64) * 2 - 1
    left = ti < num_bins
    grid += np.bincount(pix[left] + ti[left] * size, weights=(pol * (1 - dt))[left],
                        minlength=num_bins * size)
    right = ti + 1 < num_bins
    grid += np.bincount(pix[right] + (ti[right] + 1) * size, weights=(pol * dt)[right],
                        minlength=num_bins * size)
    return grid.astype(np.float32).reshape(num_bins, height, width)


def _rpg_e2vid_grid(events: EventArray, pix: npt.NDArray[np.int64], num_bins: int,
                    size: int, time_origin_us: int) -> F32:
    """Return the flat voxel grid in rpg_e2vid's arithmetic (see :func:`voxel_grid`)."""
    # int64 µs minus the origin is exact; one division by 1e6 rounds as parsing the
    # decimal seconds of a text file does.
    s = (events["t"].astype(np.int64) - np.int64(time_origin_us)).astype(np.float64) / 1e6
    delta = s[-1] - s[0]
    if delta == 0:
        delta = 1.0
    ts = (num_bins - 1) * (s - s[0]) / delta  # this order of operations, in float64
    ti = np.floor(ts)
    dt = (ts - ti).astype(np.float32)
    pol = np.where(events["p"] > 0, np.float32(1.0), np.float32(-1.0))
    bins = ti.astype(np.int64)
    grid = np.zeros(num_bins * size, dtype=np.float32)
    # np.add.at adds unbuffered, one index after the other, in the array's float32: the
    # same roundings as index_add_ over the events in order (np.bincount would sum in
    # float64, which rounds differently where several events share a voxel).
    left = (ti < num_bins) & (ti >= 0)
    np.add.at(grid, pix[left] + bins[left] * size, (pol * (np.float32(1.0) - dt))[left])
    right = (ti + 1 < num_bins) & (ti >= 0)
    np.add.at(grid, pix[right] + (bins[right] + 1) * size, (pol * dt)[right])
    return grid


def normalise_voxels(grid: F32) -> F32:
    """Apply the legacy normalisation: non-zero voxels to zero mean, unit population std.

    A grid whose non-zero voxels are all equal (std 0, which gives NaN in the reference)
    becomes all zeros.
    """
    mask = grid != 0
    n = int(mask.sum())
    if n == 0:
        return grid
    g = grid.astype(np.float64)
    mean = g.sum() / n
    var = (g * g).sum() / n - mean * mean
    if not var > 0:
        return np.zeros_like(grid)
    out: F32 = (mask * (g - mean) / math.sqrt(var)).astype(np.float32)
    return out


@dataclass(frozen=True)
class Padding:
    """Reflection padding to a multiple of 16 and the matching crop (``CropParameters``)."""

    top: int
    bottom: int
    left: int
    right: int

    @classmethod
    def for_size(cls, width: int, height: int, multiple: int = PAD_MULTIPLE) -> Padding:
        """Centred padding: the extra row/column goes to the top/left."""
        pw = -(-width // multiple) * multiple - width
        ph = -(-height // multiple) * multiple - height
        return cls(top=-(-ph // 2), bottom=ph // 2, left=-(-pw // 2), right=pw // 2)

    def pad(self, x: F32) -> F32:
        """Reflect-pad the last two axes."""
        if not (self.top or self.bottom or self.left or self.right):
            return x
        widths = [(0, 0)] * (x.ndim - 2) + [(self.top, self.bottom), (self.left, self.right)]
        out: F32 = np.pad(x, widths, mode="reflect")
        return out

    def padded_size(self, width: int, height: int) -> tuple[int, int]:
        """``(width, height)`` after :meth:`pad`."""
        return width + self.left + self.right, height + self.top + self.bottom

    def crop(self, x: F32) -> F32:
        """Undo :meth:`pad` on the last two axes."""
        h, w = x.shape[-2:]
        out: F32 = x[..., self.top:h - self.bottom, self.left:w - self.right]
        return out


def gaussian_kernel(size: int = 5, sigma: float = 1.0) -> npt.NDArray[np.float64]:
    """rpg_e2vid's ``gkern``: √(outer(k, k)) of a binned normal, normalised to sum 1."""
    interval = (2 * sigma + 1.0) / size
    edges = np.linspace(-sigma - interval / 2.0, sigma + interval / 2.0, size + 1)
    cdf = np.array([0.5 * (1 + math.erf(e / math.sqrt(2))) for e in edges])
    k1 = np.diff(cdf)
    raw = np.sqrt(np.outer(k1, k1))
    out: npt.NDArray[np.float64] = raw / raw.sum()
    return out


def unsharp_mask(img: F32, amount: float, sigma: float) -> F32:
    """``(1 + amount)·img − amount·blur(img)``, blur with a zero-padded 5×5 kernel."""
    if amount <= 0:
        return img
    k = gaussian_kernel(5, sigma)
    h, w = img.shape
    p = np.pad(img.astype(np.float64), 2)
    blurred = np.zeros((h, w))
    for dy in range(5):
        for dx in range(5):
            blurred += k[dy, dx] * p[dy:dy + h, dx:dx + w]
    out: F32 = ((1 + amount) * img - amount * blurred).astype(np.float32)
    return out


# --- engines ------------------------------------------------------------------------------


def _sigmoid(x: F32) -> F32:
    out: F32 = 0.5 * (np.tanh(0.5 * x) + 1.0)  # stable for large |x|
    return out


class NumpyFireNet:
    """FireNet forward pass in numpy (float32).

    A 3×3 convolution of a ``(C, H, W)`` image is computed on its zero-padded copy
    flattened to ``(C, (H + 2)·(W + 2))``, where each kernel tap is one contiguous
    slice: strip by strip of rows the nine slices are stacked into ``(9·C, L)`` and
    multiplied by the ``(O, 9·C)`` kernel; the two padding columns of each output row are
    dropped at the end.
    """

    def __init__(self, weights: Weights) -> None:
        w = weights
        self.b: dict[str, F32] = {}
        self.k: dict[str, F32] = {}
        self._add("head", w["net.head.conv.conv2d.weight"], w["net.head.conv.conv2d.bias"])
        for i in (1, 2):
            for pre, name in (("net.resblocks.0.conv.", f"r0c{i}"),
                              ("net.resblocks.1.", f"r1c{i}")):
                self._add(name, w[f"{pre}conv{i}.weight"], w[f"{pre}conv{i}.bias"])
        for pre, tag in (("net.head.recurrent_block.", "g0"),
                         ("net.resblocks.0.recurrent_block.", "g1")):
            wu, wr, wo = (w[f"{pre}{g}.weight"] for g in ("update_gate", "reset_gate", "out_gate"))
            c = CHANNELS
            # Input halves of all three gates in one product; hidden halves of u and r in
            # another; the hidden half of the out gate needs r first.
            self._add(f"{tag}x", np.concatenate([wu[:, :c], wr[:, :c], wo[:, :c]]),
                      np.concatenate([w[f"{pre}update_gate.bias"], w[f"{pre}reset_gate.bias"],
                                      w[f"{pre}out_gate.bias"]]))
            self._add(f"{tag}h", np.concatenate([wu[:, c:], wr[:, c:]]), None)
            self._add(f"{tag}o", wo[:, c:], None)
        self.pred_w = w["net.pred.conv2d.weight"].reshape(1, CHANNELS)
        self.pred_b = w["net.pred.conv2d.bias"]

    def _add(self, name: str, weight: F32, bias: F32 | None) -> None:
        o, c = weight.shape[:2]
        # column k·C + c of the unrolled kernel is weight[:, c, dy, dx], k = 3·dy + dx
        self.k[name] = np.ascontiguousarray(weight.transpose(0, 2, 3, 1).reshape(o, 9 * c))
        self.b[name] = (np.zeros(o, np.float32) if bias is None else bias).reshape(o, 1)

    def _conv(self, name: str, x: F32, bias: bool = True) -> F32:
        c, b, h, w = x.shape
        wp, hp = w + 2, h + 2
        # The B zero-padded images lie one below the other; output row y of image i reads
        # padded rows y..y + 2 of that image only.
        flat = np.zeros((c, b * hp * wp + 2), dtype=np.float32)
        flat[:, : b * hp * wp].reshape(c, b, hp, wp)[:, :, 1:-1, 1:-1] = x
        taps = self.k[name]  # (O, 9·C), see _add
        o = taps.shape[0]
        out = np.empty((o, b * hp * wp), dtype=np.float32)
        # Row strips, each unrolled (im2col) into a (9·C, strip) block that stays in
        # cache, then one product with K = 9·C: with K = C = 16 per tap the products are
        # memory-bound and several times slower.  Strips start at each image's first row,
        # so an image meets the same products whatever the batch (BLAS may round the
        # columns of a product differently by their place in it).
        rows = max(1, _STRIP_FLOATS // (9 * c * wp))
        cols = np.empty((9 * c, rows * wp), dtype=np.float32)
        for i in range(b):
            for r0 in range(0, h, rows):
                lo, hi = (i * hp + r0) * wp, (i * hp + min(h, r0 + rows)) * wp
                n = hi - lo
                for k in range(9):
                    off = (k // 3) * wp + (k % 3)
                    cols[k * c:(k + 1) * c, :n] = flat[:, lo + off:hi + off]
                np.matmul(taps, cols[:, :n], out=out[:, lo:hi])
                if bias:
                    out[:, lo:hi] += self.b[name]
        res: F32 = out.reshape(o, b, hp, wp)[:, :, :h, :w]
        return res

    def _gru(self, tag: str, x: F32, h: F32 | None) -> F32:
        c = CHANNELS
        gx = self._conv(f"{tag}x", x)
        if h is None:  # zero state: the hidden-state convolutions vanish
            u = _sigmoid(gx[:c])
            o = np.tanh(gx[2 * c:])
            return u * o
        gh = self._conv(f"{tag}h", h, bias=False)
        u = _sigmoid(gx[:c] + gh[:c])
        r = _sigmoid(gx[c:2 * c] + gh[c:])
        o = np.tanh(gx[2 * c:] + self._conv(f"{tag}o", h * r, bias=False))
        out: F32 = h * (1 - u) + o * u
        return out

    def forward_batch(self, voxels: F32, states: list[F32] | None
                      ) -> tuple[F32, list[F32]]:
        """Step B sequences at once.

        ``(B, bins, H, W)`` padded voxels → ``(B, H, W)`` raw outputs and the new states
        (two ``(16, B, H, W)`` arrays; None: zero states).
        """
        h0, h1 = (None, None) if states is None else states
        x = np.maximum(self._conv("head", np.ascontiguousarray(voxels.transpose(1, 0, 2, 3))),
                       0)
        s0 = self._gru("g0", x, h0)
        y = np.maximum(self._conv("r0c1", s0), 0)
        y = np.maximum(self._conv("r0c2", y) + s0, 0)
        s1 = self._gru("g1", y, h1)
        z = np.maximum(self._conv("r1c1", s1), 0)
        z = np.maximum(self._conv("r1c2", z) + s1, 0)
        c, b, hh, ww = z.shape
        img: F32 = (self.pred_w @ z.reshape(c, -1) + self.pred_b[:, None]).reshape(b, hh, ww)
        return img, [s0, s1]

    def forward(self, voxels: F32, states: list[F32] | None) -> tuple[F32, list[F32]]:
        """One step: ``(bins, H, W)`` padded voxels → ``(H, W)`` raw output, new states.

        The states are two ``(16, H, W)`` arrays.
        """
        batch = None if states is None else [s[:, None] for s in states]
        out, new = self.forward_batch(voxels[None], batch)
        return out[0], [s[:, 0] for s in new]


class TorchFireNet:
    """FireNet forward pass with ``torch.nn.functional`` (CPU), same interface as numpy's.

    Tensors are kept channels-last (NHWC): a 3×3 convolution 32 → 16 at 352×272 took
    10 ms of CPU per image in that layout and 15 ms in NCHW (oneDNN, one thread); a whole
    step took 0.7–0.9× the time.  The products are the same; their summation order may
    differ (~1e-7).
    """

    def __init__(self, weights: Weights, *, channels_last: bool = True,
                 device: str = "cpu") -> None:
        torch = require_torch("the torch FireNet engine")
        self.torch = torch
        self.device = torch_device(torch, device)
        self.layout = torch.channels_last if channels_last else torch.contiguous_format
        self.w = {k: torch.from_numpy(v.copy()).to(self.device) for k, v in weights.items()}
        for k, v in self.w.items():
            if v.ndim == 4:
                self.w[k] = v.contiguous(memory_format=self.layout)

    def _conv(self, x: Any, name: str, padding: int = 1) -> Any:
        f = self.torch.nn.functional
        return f.conv2d(x, self.w[f"{name}.weight"], self.w[f"{name}.bias"], padding=padding)

    def _gru(self, pre: str, x: Any, h: Any) -> Any:
        torch = self.torch
        if h is None:
            h = torch.zeros_like(x)
        stacked = torch.cat([x, h], dim=1)
        u = torch.sigmoid(self._conv(stacked, f"{pre}update_gate"))
        r = torch.sigmoid(self._conv(stacked, f"{pre}reset_gate"))
        del stacked  # bounds the memory of a batch
        o = torch.tanh(self._conv(torch.cat([x, h * r], dim=1), f"{pre}out_gate"))
        return h * (1 - u) + o * u

    def forward_batch(self, voxels: F32, states: list[Any] | None
                      ) -> tuple[F32, list[Any]]:
        """Step B sequences at once.

        ``(B, bins, H, W)`` padded voxels → ``(B, H, W)`` raw outputs and the new states
        (two ``(B, 16, H, W)`` tensors; None: zero states).
        """
        torch = self.torch
        relu = torch.relu
        with torch.inference_mode():
            h0, h1 = (None, None) if states is None else states
            v = torch.from_numpy(np.ascontiguousarray(voxels)).to(self.device).contiguous(
                memory_format=self.layout)
            x = relu(self._conv(v, "net.head.conv.conv2d"))
            s0 = self._gru("net.head.recurrent_block.", x, h0)
            y = relu(self._conv(s0, "net.resblocks.0.conv.conv1"))
            y = relu(self._conv(y, "net.resblocks.0.conv.conv2") + s0)
            s1 = self._gru("net.resblocks.0.recurrent_block.", y, h1)
            z = relu(self._conv(s1, "net.resblocks.1.conv1"))
            z = relu(self._conv(z, "net.resblocks.1.conv2") + s1)
            img = self._conv(z, "net.pred.conv2d", padding=0)
        out: F32 = np.ascontiguousarray(img[:, 0].cpu().numpy())
        return out, [s0, s1]

    def forward(self, voxels: F32, states: list[Any] | None) -> tuple[F32, list[Any]]:
        """One step: ``(bins, H, W)`` padded voxels → ``(H, W)`` raw output, new states.

        The states are two ``(1, 16, H, W)`` tensors.
        """
        out, new = self.forward_batch(voxels[None], states)
        return out[0], new


Engine = NumpyFireNet | TorchFireNet

BATCH_BYTES = 512 << 20
"""Memory for the activations of one batch of warm-up sequences."""
MAX_BATCH = 4
"""Largest automatic batch.  At 352×272 a channels-last 32→16 convolution took 9.6 ms of
CPU per image in batches of 2 or 4 and 15.9 ms in batches of 8 (one thread), whose
tensors no longer stay in cache."""
PEAK_PLANES = 320
"""Float32 ``H × W`` planes one sequence holds at the peak of a step: two states, the
ConvGRU's concatenations, gates and temporaries, and the allocators' slack.  Measured:
a step of 4 sequences at 352×272 grew the peak RSS by 450 MiB (torch) and 362 MiB
(numpy), ~112 MiB a sequence, 306 planes."""


def auto_batch_size(padded_size: tuple[int, int]) -> int:
    """Return the sequences per batch for images of ``padded_size``.

    ``BATCH_BYTES`` / (``PEAK_PLANES`` · 4 B · W · H), between 1 and ``MAX_BATCH``: 4 at
    346×260 (352×272 padded, ~117 MiB a sequence).
    """
    per_sequence = PEAK_PLANES * 4 * padded_size[0] * padded_size[1]
    return max(1, min(MAX_BATCH, BATCH_BYTES // per_sequence))


def torch_device(torch: Any, device: str) -> Any:
    """Return ``torch.device(device)``, refusing a GPU this machine does not have.

    Raises:
        EvalError: a malformed name, or ``cuda`` without a CUDA device (naming it).

    """
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError) as exc:
        raise EvalError(f"device {device!r} is not a torch device; give cpu, cuda or "
                        "cuda:N") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise EvalError(f"device {device!r}: this machine (or this torch build) has no "
                            "CUDA GPU; use device: cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise EvalError(f"device {device!r}: only {torch.cuda.device_count()} CUDA "
                            "devices here")
    elif dev.type != "cpu":
        raise EvalError(f"device {device!r}: only cpu and cuda devices are supported")
    return dev


def make_engine(weights: Weights, engine: Literal["auto", "numpy", "torch"] = "auto",
                device: str = "cpu") -> Engine:
    """Build the requested engine (``auto``: torch when installed, else numpy).

    ``device`` (``cpu``, ``cuda``, ``cuda:1``) is the torch engine's; a GPU device picks
    torch whatever ``engine`` says, and the numpy engine takes only ``cpu``.
    """
    if device != "cpu" and engine == "numpy":
        raise EvalError(f"firenet device {device!r} needs engine torch (numpy runs on cpu)")
    if engine == "torch" or device != "cpu" or (engine == "auto" and torch_available()):
        return TorchFireNet(weights, device=device)
    return NumpyFireNet(weights)


# --- the reconstruction method ------------------------------------------------------------


@dataclass(frozen=True)
class FireNetConfig:
    """Options of ``firenet``.

    Attributes:
        weights: path of the user-supplied weights (``.pth``, ``.pth.tar`` or ``.npz``).
        engine: ``"auto"`` (torch when installed), ``"numpy"`` or ``"torch"``.
        warmup_windows: K, windows run from a fresh state before each place window;
            None runs the network over every window from the stream start, as the
            reference does.  20: the smallest of 5, 10, 20, 40 whose images correlate
            with the full-stream ones at ≥ 0.98 (0.889, 0.949, 0.985, 0.998 on the
            simulated traverse of ``benchmarks/reconstruct.py``).
        normalize: the legacy voxel normalisation (on for ``firenet_1000``).
        unsharp_amount: unsharp-mask amount (0 disables it).
        unsharp_sigma: unsharp-mask σ, px.
        auto_hdr: rpg_e2vid's auto-HDR rescaling (median of the last 11 frames' clipped
            min/max); off, as in the paper's colour runs.
        voxel_arithmetic: ``"rpg_e2vid"`` (the reference's float seconds and float32
            sums, which the paper's reconstructions went through) or ``"exact_us"``
            (bin positions exact in integer µs); see :func:`voxel_grid`.
        voxel_time_origin_us: the time that is 0 s in ``rpg_e2vid`` arithmetic: 0 for
            Unix seconds (ROS-bag extraction, ``export e2vid``'s default), the first
            event's time for ``export e2vid --time-origin first``.
        batch_places: warm-up sequences stepped together through the network; None
            picks as many as :data:`BATCH_BYTES` of activations hold, at most
            :data:`MAX_BATCH`.
        color: colour mode for a colour DAVIS346 (:mod:`evpr_dataset.vpr.colour`): a
            grey pass plus one pass per sub-grid of the colour filter, 5 network passes
            per window, merged into an ``(H, W, 3)`` RGB image; auto-HDR is off, as
            rpg_e2vid turns it off with ``--color``.
        color_filter: the layout of the colour filter (libcaer's name); None: the
            recording's (``eval``), else ``RGBG``, the DAVIS346 colour's.
        device: where the torch engine runs: ``cpu``, ``cuda`` or ``cuda:N`` (a GPU
            worker of a cluster); not part of the cache key, as the engines are not.

    """

    weights: str | None = None
    engine: Literal["auto", "numpy", "torch"] = "auto"
    warmup_windows: int | None = 20
    normalize: bool = True
    unsharp_amount: float = 0.3
    unsharp_sigma: float = 1.0
    auto_hdr: bool = False
    voxel_arithmetic: VoxelArithmetic = "rpg_e2vid"
    voxel_time_origin_us: int = 0
    batch_places: int | None = None
    color: bool = False
    color_filter: str | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.color:
            from evpr_dataset.vpr.colour import colour_layout

            colour_layout(self.color_filter)
        if self.warmup_windows is not None and self.warmup_windows < 0:
            raise EvalError(f"firenet warmup_windows {self.warmup_windows} must be >= 0 or None")
        if self.unsharp_amount < 0 or not self.unsharp_sigma > 0:
            raise EvalError(
                f"firenet unsharp_amount {self.unsharp_amount} must be >= 0 and unsharp_sigma "
                f"{self.unsharp_sigma} px > 0"
            )
        if self.batch_places is not None and self.batch_places < 1:
            raise EvalError(f"firenet batch_places {self.batch_places} must be >= 1 or None")


@dataclass
class FireNetState:
    """Recurrent state: the two ConvGRU states and the auto-HDR bound history."""

    hidden: list[Any] | None
    bounds: deque[tuple[float, float]]


class FireNetReconstruction(RecurrentReconstruction):
    """FireNet images of event windows (see the module docstring)."""

    name = "firenet"
    config_type = FireNetConfig

    def __init__(self, config: FireNetConfig, sensor_size: SensorSize) -> None:
        super().__init__(config, sensor_size)
        path = require_file(config.weights, "reconstruction 'firenet'")
        self.weights_path = path
        self.weights_sha256 = file_sha256(path)
        self.engine = make_engine(load_firenet_weights(path), config.engine, config.device)
        self.padding = Padding.for_size(*self.sensor_size)
        self.colour = None if not config.color else self._colour_passes()

    def _colour_passes(self) -> Any:
        from evpr_dataset.vpr.colour import ColourPasses, check_even, colour_layout

        cfg: FireNetConfig = self.config
        sub = Padding.for_size(*check_even(self.sensor_size))
        grey_done = finisher(self.padding, cfg.unsharp_amount, cfg.unsharp_sigma)
        sub_done = finisher(sub, cfg.unsharp_amount, cfg.unsharp_sigma)
        return ColourPasses(
            colour_layout(cfg.color_filter), self.sensor_size, voxels=self.voxels,
            forward_batch=self.engine.forward_batch, pad_grey=self.padding.pad,
            pad_sub=sub.pad, finish_grey=grey_done, finish_sub=sub_done)

    @property
    def channels(self) -> int:
        """3 (RGB) in colour mode, else 1."""
        return 1 if self.colour is None else 3

    @property
    def warmup_windows(self) -> int | None:
        """K of the config."""
        cfg: FireNetConfig = self.config
        return cfg.warmup_windows

    def cache_key(self) -> dict[str, Any]:
        """Name, version, config with the weights identified by content."""
        cfg = config_dict(self.config)
        cfg["weights"] = self.weights_sha256
        # the engines, and batched or one-by-one stepping, agree to ~1e-6: a cache made
        # one way serves the others
        cfg.pop("engine")
        cfg.pop("batch_places")
        cfg.pop("device")
        if not cfg["color"]:  # grey images keep the key they had before colour mode
            cfg.pop("color")
            cfg.pop("color_filter")
        return {"name": self.name, "version": self.version, "config": cfg}

    def initial_state(self) -> Any:
        """Zero recurrent state (a :class:`~evpr_dataset.vpr.colour.ColourState` in colour)."""
        if self.colour is not None:
            from evpr_dataset.vpr.colour import ColourState

            return ColourState(None, None)
        return FireNetState(None, deque(maxlen=11))

    def raw_step(self, events: EventArray, state: FireNetState) -> tuple[F32, FireNetState]:
        """Run the network on one window: its padded, un-postprocessed output and state."""
        out, hidden = self.engine.forward(self.network_input(events), state.hidden)
        return out, FireNetState(hidden, state.bounds)

    def network_input(self, events: EventArray) -> F32:
        """Return the padded, normalised ``(bins, H, W)`` voxel grid of one window."""
        return self.padding.pad(self.voxels(events))

    def voxels(self, events: EventArray) -> F32:
        """Return the normalised, unpadded ``(bins, H, W)`` voxel grid of one window."""
        cfg: FireNetConfig = self.config
        grid = voxel_grid(events, self.sensor_size, arithmetic=cfg.voxel_arithmetic,
                          time_origin_us=cfg.voxel_time_origin_us)
        if cfg.normalize:
            grid = normalise_voxels(grid)
        return grid

    @property
    def warmup_batch_size(self) -> int:
        """Places stepped together: ``batch_places``, or as many as fit (see the config)."""
        cfg: FireNetConfig = self.config
        if cfg.batch_places is not None:
            return cfg.batch_places
        size = self.padding.padded_size(*self.sensor_size)
        if self.colour is not None:  # four quarter-size passes: twice the activations
            return max(1, auto_batch_size(size) // 2)
        return auto_batch_size(size)

    def warmup_images(self, sequences: Sequence[Iterable[EventArray]],
                      tick: Callable[[int], None]) -> list[FloatImage]:
        """Step the sequences together, :attr:`warmup_batch_size` at a time.

        Each batch is one ``(B, bins, H, W)`` input per step and a batched recurrent
        state; each sequence starts from zero and keeps its own auto-HDR history, so the
        images equal those of stepping the sequences one by one (to ~1e-6: the products
        are the same, their summation order may differ).
        """
        cfg: FireNetConfig = self.config
        if self.colour is not None:
            out: list[FloatImage] = self.colour.warmup_images(sequences,
                                                              self.warmup_batch_size, tick)
            return out
        images: list[FloatImage] = []
        for batch in chunks(list(sequences), self.warmup_batch_size):
            n = len(batch)
            hidden: list[Any] | None = None
            bounds: list[deque[tuple[float, float]]] = [deque(maxlen=11) for _ in batch]
            raw: F32 | None = None
            for windows in zip(*batch, strict=True):
                if raw is not None and cfg.auto_hdr:  # the bounds follow every frame
                    bounds = [self.finish(raw[i], FireNetState(None, bounds[i]))[1].bounds
                              for i in range(n)]
                raw, hidden = self.engine.forward_batch(
                    np.stack([self.network_input(ev) for ev in windows]), hidden)
                tick(n)
            if raw is not None:
                images.extend(self.finish(raw[i], FireNetState(None, bounds[i]))[0]
                              for i in range(n))
        return images

    def step(self, events: EventArray, state: Any) -> tuple[FloatImage, Any]:
        """One window → its image in [0, 1] and the new state."""
        if self.colour is not None:
            image: FloatImage
            image, state = self.colour.step(events, state)
            return image, state
        raw, state = self.raw_step(events, state)
        return self.finish(raw, state)

    def finish(self, raw: F32, state: FireNetState) -> tuple[FloatImage, FireNetState]:
        """Unsharp mask, intensity rescaling and crop of a raw output (updates auto-HDR)."""
        cfg: FireNetConfig = self.config
        return postprocess(raw, state, self.padding, cfg.unsharp_amount, cfg.unsharp_sigma,
                           cfg.auto_hdr)


def finisher(padding: Padding, unsharp_amount: float, unsharp_sigma: float
             ) -> Callable[[F32], FloatImage]:
    """:func:`postprocess` without auto-HDR (colour mode's), as a function of the raw output."""
    def finish(raw: F32) -> FloatImage:
        return postprocess(raw, FireNetState(None, deque(maxlen=11)), padding, unsharp_amount,
                           unsharp_sigma, False)[0]

    return finish


def postprocess(
    raw: F32, state: FireNetState, padding: Padding, unsharp_amount: float,
    unsharp_sigma: float, auto_hdr: bool,
) -> tuple[FloatImage, FireNetState]:
    """rpg_e2vid's output steps: unsharp mask, intensity rescaling, crop.

    Rescaling maps ``[Imin, Imax]`` to [0, 1] and clamps: ``Imin = 0``, ``Imax = 1``, or with
    ``auto_hdr`` the medians of the last 11 frames' min (clipped to [0, 0.45]) and max
    (clipped to [0.55, 1]), kept in ``state``.
    """
    img = unsharp_mask(raw, unsharp_amount, unsharp_sigma)
    lo, hi = 0.0, 1.0
    if auto_hdr:
        bounds = deque(state.bounds, maxlen=11)
        bounds.append((float(np.clip(img.min(), 0.0, 0.45)),
                       float(np.clip(img.max(), 0.55, 1.0))))
        lo = float(np.median([b[0] for b in bounds]))
        hi = float(np.median([b[1] for b in bounds]))
        state = FireNetState(state.hidden, bounds)
    out = np.clip((img - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)
    return padding.crop(out), state
