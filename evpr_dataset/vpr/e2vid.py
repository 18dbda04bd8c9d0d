"""E2VID (Rebecq et al., TPAMI 2019): the recurrent UNet of rpg_e2vid; torch only.

The network (``uzh-rpg/rpg_e2vid`` ``model/unet.py`` ``UNetRecurrent``), all layers with
ReLU unless noted, key names under ``unetrecurrent.``::

    head       conv 5×5, bins → B                             head.conv2d.*
    encoder i  conv 5×5 stride 2, B·2^i → B·2^(i+1), then a    encoders.<i>.conv.conv2d.*
               ConvLSTM (3×3 gates, i, f, o, g order)         encoders.<i>.recurrent_block.Gates.*
               (or a ConvGRU: reset/update/out gates)
    residual   residual blocks at B·2^n channels             resblocks.<j>.conv{1,2}.*
    decoder i  bilinear ×2 + conv 5×5 (UpsampleConvLayer)     decoders.<i>.conv2d.*
               or transposed conv 5×5 stride 2              decoders.<i>.transposed_conv2d.*
               on (x + skip), channels halved
    pred       conv 1×1 on (x + head), then sigmoid           pred.conv2d.*

The checkpoint (``*.pth.tar``, user-supplied; read with ``torch.load(weights_only=True)``)
holds ``arch`` (``E2VIDRecurrent``), its ``model`` config (``num_bins``, ``num_encoders``,
``base_num_channels``, ``num_residual_blocks``, ``skip_type``, ``recurrent_block_type``,
``norm``) and ``state_dict``; the decoder kind is read from the keys.  Input and output
processing are FireNet's (:mod:`evpr_dataset.vpr.firenet`): a 5-bin voxel grid with the
legacy normalisation, reflection padding to a multiple of 2^num_encoders, unsharp mask,
rescaling, crop.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evpr_dataset.errors import EvalError
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.vpr._common import config_dict, file_sha256, require_file, require_torch
from evpr_dataset.vpr.firenet import (
    F32,
    FireNetState,
    Padding,
    finisher,
    normalise_voxels,
    postprocess,
    voxel_grid,
)
from evpr_dataset.vpr.reconstruction import FloatImage, RecurrentReconstruction
from evpr_dataset.vpr.torchfile import WeightsError


@dataclass(frozen=True)
class E2VidArchitecture:
    """The UNetRecurrent hyper-parameters of a checkpoint."""

    num_bins: int = 5
    num_encoders: int = 4
    base_num_channels: int = 32
    num_residual_blocks: int = 2
    skip_type: str = "sum"
    recurrent_block_type: str = "convlstm"
    use_upsample_conv: bool = True

    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Every tensor of the state dict (without the ``unetrecurrent.`` prefix)."""
        b, n = self.base_num_channels, self.num_encoders
        cat = 2 if self.skip_type == "concat" else 1
        out: dict[str, tuple[int, ...]] = {
            "head.conv2d.weight": (b, self.num_bins, 5, 5), "head.conv2d.bias": (b,)}
        for i in range(n):
            c_in, c_out = b * 2 ** i, b * 2 ** (i + 1)
            pre = f"encoders.{i}."
            out[pre + "conv.conv2d.weight"] = (c_out, c_in, 5, 5)
            out[pre + "conv.conv2d.bias"] = (c_out,)
            if self.recurrent_block_type == "convlstm":
                out[pre + "recurrent_block.Gates.weight"] = (4 * c_out, 2 * c_out, 3, 3)
                out[pre + "recurrent_block.Gates.bias"] = (4 * c_out,)
            else:
                for g in ("reset_gate", "update_gate", "out_gate"):
                    out[pre + f"recurrent_block.{g}.weight"] = (c_out, 2 * c_out, 3, 3)
                    out[pre + f"recurrent_block.{g}.bias"] = (c_out,)
        top = b * 2 ** n
        for j in range(self.num_residual_blocks):
            for k in (1, 2):
                out[f"resblocks.{j}.conv{k}.weight"] = (top, top, 3, 3)
                out[f"resblocks.{j}.conv{k}.bias"] = (top,)
        for i in range(n):
            c_in = b * 2 ** (n - i)
            if self.use_upsample_conv:
                out[f"decoders.{i}.conv2d.weight"] = (c_in // 2, cat * c_in, 5, 5)
                out[f"decoders.{i}.conv2d.bias"] = (c_in // 2,)
            else:  # ConvTranspose2d weights are (in, out, k, k)
                out[f"decoders.{i}.transposed_conv2d.weight"] = (cat * c_in, c_in // 2, 5, 5)
                out[f"decoders.{i}.transposed_conv2d.bias"] = (c_in // 2,)
        out["pred.conv2d.weight"] = (1, cat * b, 1, 1)
        out["pred.conv2d.bias"] = (1,)
        return out


def load_e2vid_checkpoint(path: str | Path) -> tuple[E2VidArchitecture, dict[str, Any]]:
    """Load an rpg_e2vid checkpoint: its architecture and checked torch tensors.

    Raises:
        WeightsError: not an ``E2VIDRecurrent`` checkpoint, an unsupported option (batch or
            instance norm), or a missing, unexpected or mis-shaped tensor (named).
        EvalError: torch is not installed.

    """
    torch = require_torch("reconstruction 'e2vid'")
    what = f"E2VID weight file {str(path)!r}"
    try:
        ckpt = torch.load(Path(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types (UnpicklingError, RuntimeError)
        raise WeightsError(f"{what} could not be loaded with torch.load(weights_only=True): "
                           f"{str(exc).splitlines()[0]}") from exc
    if not isinstance(ckpt, Mapping) or "state_dict" not in ckpt:
        raise WeightsError(f"{what} is not an rpg_e2vid checkpoint (no 'state_dict')")
    arch = ckpt.get("arch")
    if arch != "E2VIDRecurrent":
        raise WeightsError(f"{what} holds arch {arch!r}; this loader reads 'E2VIDRecurrent' "
                           "(use reconstruction 'firenet' for FireNet weights)")
    model = ckpt.get("model") or (ckpt.get("config") or {}).get("model") or {}
    norm = model.get("norm")
    if norm not in (None, "none", "None"):
        raise WeightsError(f"{what} uses norm {norm!r}; only norm None is supported")
    state = {str(k).removeprefix("module.").removeprefix("unetrecurrent."): v
             for k, v in ckpt["state_dict"].items()}
    upsample = any(k.startswith("decoders.") and ".conv2d." in k for k in state)
    a = E2VidArchitecture(
        num_bins=int(model.get("num_bins", 5)), num_encoders=int(model.get("num_encoders", 4)),
        base_num_channels=int(model.get("base_num_channels", 32)),
        num_residual_blocks=int(model.get("num_residual_blocks", 2)),
        skip_type=str(model.get("skip_type", "sum")),
        recurrent_block_type=str(model.get("recurrent_block_type", "convlstm")),
        use_upsample_conv=upsample,
    )
    if a.skip_type not in ("sum", "concat") or a.recurrent_block_type not in ("convlstm",
                                                                              "convgru"):
        raise WeightsError(f"{what} has skip_type {a.skip_type!r} / recurrent_block_type "
                           f"{a.recurrent_block_type!r}, which UNetRecurrent does not define")
    shapes = a.shapes()
    missing = [k for k in shapes if k not in state]
    unexpected = sorted(k for k in state if k not in shapes)
    if missing or unexpected:
        first = f"missing {missing[0]!r}" if missing else f"unexpected {unexpected[0]!r}"
        raise WeightsError(f"{what} does not match its own config {a}: tensor {first} "
                           f"({len(missing)} missing, {len(unexpected)} unexpected)")
    for k, shape in shapes.items():
        if tuple(state[k].shape) != shape:
            raise WeightsError(f"{what}: tensor {k!r} has shape {tuple(state[k].shape)}, the "
                               f"config expects {shape}")
    return a, {k: state[k].float() for k in shapes}


class TorchE2Vid:
    """UNetRecurrent forward pass with ``torch.nn.functional``."""

    def __init__(self, arch: E2VidArchitecture, weights: dict[str, Any],
                 device: str = "cpu") -> None:
        from evpr_dataset.vpr.firenet import torch_device

        self.torch = require_torch("reconstruction 'e2vid'")
        self.arch = arch
        self.device = torch_device(self.torch, device)
        self.w = {k: v.to(self.device) for k, v in weights.items()}

    def _conv(self, x: Any, name: str, padding: int, stride: int = 1) -> Any:
        return self.torch.nn.functional.conv2d(x, self.w[name + ".weight"], self.w[name + ".bias"],
                                               stride=stride, padding=padding)

    def _recurrent(self, pre: str, x: Any, state: Any) -> tuple[Any, Any]:
        torch = self.torch
        if self.arch.recurrent_block_type == "convlstm":
            h, c = (torch.zeros_like(x), torch.zeros_like(x)) if state is None else state
            gates = self._conv(torch.cat([x, h], dim=1), pre + "Gates", 1)
            i, f, o, g = gates.chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            return h, (h, c)
        h = torch.zeros_like(x) if state is None else state
        stacked = torch.cat([x, h], dim=1)
        u = torch.sigmoid(self._conv(stacked, pre + "update_gate", 1))
        r = torch.sigmoid(self._conv(stacked, pre + "reset_gate", 1))
        o = torch.tanh(self._conv(torch.cat([x, h * r], dim=1), pre + "out_gate", 1))
        h = h * (1 - u) + o * u
        return h, h

    def _skip(self, x: Any, y: Any) -> Any:
        return x + y if self.arch.skip_type == "sum" else self.torch.cat([x, y], dim=1)

    def forward(self, voxels: F32, states: list[Any] | None) -> tuple[F32, list[Any]]:
        """One step: ``(bins, H, W)`` padded voxels → ``(H, W)`` output in [0, 1], new states."""
        torch = self.torch
        fn = torch.nn.functional
        a = self.arch
        prev = states if states is not None else [None] * a.num_encoders
        with torch.inference_mode():
            x = torch.relu(self._conv(torch.from_numpy(voxels)[None].to(self.device),
                                        "head.conv2d", 2))
            head = x
            blocks, new_states = [], []
            for i in range(a.num_encoders):
                x = torch.relu(self._conv(x, f"encoders.{i}.conv.conv2d", 2, stride=2))
                x, st = self._recurrent(f"encoders.{i}.recurrent_block.", x, prev[i])
                blocks.append(x)
                new_states.append(st)
            for j in range(a.num_residual_blocks):
                y = torch.relu(self._conv(x, f"resblocks.{j}.conv1", 1))
                x = torch.relu(self._conv(y, f"resblocks.{j}.conv2", 1) + x)
            for i in range(a.num_encoders):
                x = self._skip(x, blocks[a.num_encoders - i - 1])
                if a.use_upsample_conv:
                    x = fn.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
                    x = torch.relu(self._conv(x, f"decoders.{i}.conv2d", 2))
                else:
                    name = f"decoders.{i}.transposed_conv2d"
                    x = torch.relu(fn.conv_transpose2d(
                        x, self.w[name + ".weight"], self.w[name + ".bias"], stride=2,
                        padding=2, output_padding=1))
            img = torch.sigmoid(self._conv(self._skip(x, head), "pred.conv2d", 0))
        out: F32 = img[0, 0].cpu().numpy()
        return out, new_states


@dataclass(frozen=True)
class E2VidConfig:
    """Options of ``e2vid``.

    Attributes:
        weights: path of the user-supplied rpg_e2vid checkpoint (``*.pth.tar``).
        warmup_windows: K windows from a fresh state before each place window; None runs
            the whole stream.
        normalize: the legacy voxel normalisation (rpg_e2vid's default).
        unsharp_amount: unsharp-mask amount (0 disables it).
        unsharp_sigma: unsharp-mask σ, px.
        auto_hdr: rpg_e2vid's auto-HDR rescaling.
        color: colour mode (:mod:`evpr_dataset.vpr.colour`): 5 network passes per window,
            an ``(H, W, 3)`` RGB image; auto-HDR off.  The sub-grid passes are stepped one
            after the other (this engine takes one input at a time).
        color_filter: the colour filter layout; None: the recording's, else ``RGBG``.
        device: where the network runs: ``cpu``, ``cuda`` or ``cuda:N`` (not part of the
            cache key).

    """

    weights: str | None = None
    warmup_windows: int | None = 20
    normalize: bool = True
    unsharp_amount: float = 0.3
    unsharp_sigma: float = 1.0
    auto_hdr: bool = False
    color: bool = False
    color_filter: str | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.color:
            from evpr_dataset.vpr.colour import colour_layout

            colour_layout(self.color_filter)
        if self.warmup_windows is not None and self.warmup_windows < 0:
            raise EvalError(f"e2vid warmup_windows {self.warmup_windows} must be >= 0 or None")
        if self.unsharp_amount < 0 or not self.unsharp_sigma > 0:
            raise EvalError("e2vid unsharp_amount must be >= 0 and unsharp_sigma > 0 px")


class E2VidReconstruction(RecurrentReconstruction):
    """E2VID images of event windows (torch; see the module docstring)."""

    name = "e2vid"
    config_type = E2VidConfig

    def __init__(self, config: E2VidConfig, sensor_size: SensorSize) -> None:
        super().__init__(config, sensor_size)
        require_torch("reconstruction 'e2vid'")
        path = require_file(config.weights, "reconstruction 'e2vid'")
        self.weights_sha256 = file_sha256(path)
        arch, weights = load_e2vid_checkpoint(path)
        self.arch = arch
        self.engine = TorchE2Vid(arch, weights, config.device)
        self.padding = Padding.for_size(*self.sensor_size, multiple=2 ** arch.num_encoders)
        self.colour = None if not config.color else self._colour_passes()

    def _colour_passes(self) -> Any:
        from evpr_dataset.vpr.colour import ColourPasses, check_even, colour_layout, one_by_one

        cfg: E2VidConfig = self.config
        sub = Padding.for_size(*check_even(self.sensor_size),
                               multiple=2 ** self.arch.num_encoders)
        grey_done = finisher(self.padding, cfg.unsharp_amount, cfg.unsharp_sigma)
        sub_done = finisher(sub, cfg.unsharp_amount, cfg.unsharp_sigma)
        return ColourPasses(
            colour_layout(cfg.color_filter), self.sensor_size, voxels=self.voxels,
            forward_batch=one_by_one(self.engine.forward), pad_grey=self.padding.pad,
            pad_sub=sub.pad, finish_grey=grey_done, finish_sub=sub_done)

    @property
    def channels(self) -> int:
        """3 (RGB) in colour mode, else 1."""
        return 1 if self.colour is None else 3

    @property
    def warmup_windows(self) -> int | None:
        """K of the config."""
        cfg: E2VidConfig = self.config
        return cfg.warmup_windows

    def cache_key(self) -> dict[str, Any]:
        """Name, version, config with the weights identified by content."""
        cfg = config_dict(self.config)
        cfg["weights"] = self.weights_sha256
        cfg.pop("device")  # where it ran, not what it computed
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

    def voxels(self, events: EventArray) -> F32:
        """Return the normalised, unpadded voxel grid of one window."""
        cfg: E2VidConfig = self.config
        grid = voxel_grid(events, self.sensor_size, self.arch.num_bins)
        return normalise_voxels(grid) if cfg.normalize else grid

    def raw_step(self, events: EventArray, state: FireNetState) -> tuple[F32, FireNetState]:
        """Run the network on one window: its padded output in [0, 1] and state."""
        grid = self.voxels(events)
        out, hidden = self.engine.forward(np.ascontiguousarray(self.padding.pad(grid)),
                                          state.hidden)
        return out, FireNetState(hidden, state.bounds)

    def step(self, events: EventArray, state: Any) -> tuple[FloatImage, Any]:
        """One window → its image in [0, 1] (RGB in colour mode) and the new state."""
        cfg: E2VidConfig = self.config
        if self.colour is not None:
            image: FloatImage
            image, state = self.colour.step(events, state)
            return image, state
        raw, state = self.raw_step(events, state)
        return postprocess(raw, state, self.padding, cfg.unsharp_amount, cfg.unsharp_sigma,
                           cfg.auto_hdr)
