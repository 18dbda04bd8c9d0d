"""Colour reconstruction from a colour DAVIS346's events, as rpg_e2vid's ``--color`` does it.

Every DVS pixel of a colour DAVIS346 sits under one filter of the 2×2 tile
(:mod:`evpr_dataset.color_filter`), so the events of the pixels at one tile position form a
half-resolution event camera that sees one colour.  Colour mode runs the recurrent
network (FireNet, E2VID) **five times per window**, each pass with its own recurrent
state:

1. the full-resolution grey pass, as without colour;
2. one pass per sub-grid, R, G, W (the second green, or white) and B: the window's voxel
   grid (built and normalised at full resolution, as rpg_e2vid does before it slices its
   tensor) at that sub-grid's pixels, ``grid[:, dy::2, dx::2]``, which is the voxel grid
   of the sub-grid's events with their coordinates halved (:func:`split_events`) binned
   over the whole window's time span; each is reflection-padded like the grey input
   (346×260 → 173×130 → 176×144 for FireNet) and post-processed alike (unsharp mask,
   rescaling to [0, 1], crop).

Auto-HDR is off in colour mode, as rpg_e2vid turns it off whenever ``--color`` is set.
The five images are merged (:func:`merge_channels`) in 8-bit OpenCV arithmetic, as
rpg_e2vid's ``merge_channels_into_color_image``:

* each image becomes uint8 ``floor(255·x)`` (rpg_e2vid's ``IntensityRescaler`` output);
* each channel is upsampled ×2, ``cv2.resize(fx=2, fy=2, INTER_LINEAR)``, and shifted by
  its tile position (dy, dx) (``np.roll``, the rows/columns rolled in set to 0): for
  ``RGBG``, G by dx = 1, W by dy = 1, B by (1, 1);
* ``BGR = (B, cv2.addWeighted(G, 0.5, W, 0.5, 0, dtype=CV_8U), R)``;
* ``cv2.cvtColor(BGR, COLOR_BGR2LAB)``, its L channel replaced by the grey image's uint8
  values, and back with ``COLOR_LAB2BGR``;
* returned as a float32 ``(H, W, 3)`` **RGB** image ``u8 / 255`` (which
  :func:`~evpr_dataset.vpr.pipeline.to_uint8` turns back into the same uint8 values).

The cost is the grey pass plus four quarter-size passes, about twice the network work
of a grey window (measured in the README).  The sensor's width and height must be even.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.color_filter import Channel, ColorFilter, ColorFilterError, parse_color_filter
from evpr_dataset.errors import EvalError
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.vpr._common import chunks

F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]

CHANNELS: tuple[Channel, ...] = ("R", "G", "W", "B")
"""The sub-grid passes, in the order they are batched."""

DEFAULT_LAYOUT = "RGBG"
"""The layout assumed when none is given: the DAVIS346 colour's, the one rpg_e2vid assumes."""


def colour_layout(name: str | None) -> ColorFilter:
    """Return the colour layout for a reconstruction's ``color_filter`` option.

    Raises:
        EvalError: an unknown name, or ``mono`` (a camera without colour filters).

    """
    try:
        layout = parse_color_filter(DEFAULT_LAYOUT if name is None else name)
    except ColorFilterError as exc:
        raise EvalError(str(exc)) from None
    if not layout.is_color:
        raise EvalError("color: true needs a colour camera's layout; color_filter is 'mono'")
    return layout


def split_events(events: EventArray, layout: ColorFilter) -> dict[Channel, EventArray]:
    """Return each sub-grid's events, coordinates halved (x // 2, y // 2), in event order."""
    out: dict[Channel, EventArray] = {}
    x, y = events["x"], events["y"]
    for role, (dy, dx) in layout.offsets().items():
        mine = events[((x & 1) == dx) & ((y & 1) == dy)].copy()
        mine["x"] //= 2
        mine["y"] //= 2
        out[role] = mine
    return out


def subgrid_voxels(grid: F32, layout: ColorFilter) -> F32:
    """Return the ``(4, bins, H/2, W/2)`` sub-grid voxels of a ``(bins, H, W)`` grid (RGWB)."""
    off = layout.offsets()
    out: F32 = np.stack([grid[:, off[c][0]::2, off[c][1]::2] for c in CHANNELS])
    return out


def check_even(sensor_size: SensorSize) -> tuple[int, int]:
    """Return the sub-grid size ``(W/2, H/2)``; colour mode needs an even width and height."""
    width, height = sensor_size
    if width % 2 or height % 2:
        raise EvalError(f"colour reconstruction needs an even sensor size, got {width}x{height}")
    return width // 2, height // 2


def _u8(image: F32) -> U8:
    out: U8 = (np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
    return out


def _shift(image: U8, dy: int, dx: int) -> U8:
    out = np.roll(image, (dy, dx), axis=(0, 1))
    out[:dy, :] = 0
    out[:, :dx] = 0
    return out


def upsampled_channels(channels: Mapping[Channel, F32], layout: ColorFilter
                       ) -> dict[Channel, U8]:
    """Return each channel as uint8, upsampled ×2 and shifted by its tile position."""
    import cv2

    off = layout.offsets()
    up: dict[Channel, U8] = {}
    for c in CHANNELS:
        big = cv2.resize(_u8(channels[c]), None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)
        up[c] = _shift(np.asarray(big, dtype=np.uint8), *off[c])
    return up


def merge_channels(grey: F32, channels: Mapping[Channel, F32], layout: ColorFilter) -> F32:
    """Merge the grey image and the four sub-grid images into one RGB image (see the module)."""
    import cv2

    up = upsampled_channels(channels, layout)
    green = cv2.addWeighted(up["G"], 0.5, up["W"], 0.5, 0.0, dtype=cv2.CV_8U)
    bgr = np.ascontiguousarray(np.dstack([up["B"], green, up["R"]]))
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB)
    lab[:, :, 0] = _u8(grey)
    rgb = cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)
    out: F32 = rgb.astype(np.float32) / np.float32(255.0)
    return out


@dataclass
class ColourState:
    """The recurrent states of the grey pass and of the four sub-grid passes (batched)."""

    grey: Any
    sub: Any


ForwardBatch = Callable[[F32, Any], tuple[F32, Any]]
"""``(B, bins, H, W)`` padded voxels and a batched state (None: zero) → raw outputs, state."""


class ColourPasses:
    """The five passes of colour mode for one network, one window at a time or batched.

    Args:
        layout: the colour filter layout.
        sensor_size: full-resolution ``(width, height)`` (even).
        voxels: a window's events → its normalised, unpadded ``(bins, H, W)`` voxel grid.
        forward_batch: the network (see :data:`ForwardBatch`); it gets the grey inputs of
            a batch in one call and the four sub-grid inputs of each window (R, G, W, B,
            window after window) in another.
        pad_grey: pads a grey input; ``pad_sub``: pads a sub-grid input.
        finish_grey: a raw padded grey output → its ``(H, W)`` image in [0, 1];
            ``finish_sub``: the same for a sub-grid output (auto-HDR off in both).

    """

    def __init__(self, layout: ColorFilter, sensor_size: SensorSize, *,
                 voxels: Callable[[EventArray], F32], forward_batch: ForwardBatch,
                 pad_grey: Callable[[F32], F32], pad_sub: Callable[[F32], F32],
                 finish_grey: Callable[[F32], F32], finish_sub: Callable[[F32], F32]) -> None:
        check_even(sensor_size)
        self.layout = layout
        self.voxels = voxels
        self.forward_batch = forward_batch
        self.pad_grey, self.pad_sub = pad_grey, pad_sub
        self.finish_grey, self.finish_sub = finish_grey, finish_sub

    def inputs(self, windows: Sequence[EventArray]) -> tuple[F32, F32]:
        """Return the padded grey ``(B, bins, H, W)`` and sub-grid ``(4B, ...)`` inputs."""
        grids = [self.voxels(ev) for ev in windows]
        grey = np.stack([self.pad_grey(g) for g in grids])
        sub = np.concatenate([self.pad_sub(subgrid_voxels(g, self.layout)) for g in grids])
        return np.ascontiguousarray(grey), np.ascontiguousarray(sub)

    def forward(self, windows: Sequence[EventArray], state: ColourState
                ) -> tuple[F32, F32, ColourState]:
        """Step a batch of windows (one per sequence): raw grey and sub-grid outputs."""
        grey_in, sub_in = self.inputs(windows)
        grey_raw, grey_state = self.forward_batch(grey_in, state.grey)
        sub_raw, sub_state = self.forward_batch(sub_in, state.sub)
        return grey_raw, sub_raw, ColourState(grey_state, sub_state)

    def images(self, grey_raw: F32, sub_raw: F32, i: int) -> tuple[F32, dict[Channel, F32]]:
        """Return the grey and the four channel images of sequence ``i`` of a batch."""
        channels = {c: self.finish_sub(sub_raw[4 * i + k]) for k, c in enumerate(CHANNELS)}
        return self.finish_grey(grey_raw[i]), channels

    def step_channels(self, events: EventArray, state: ColourState
                      ) -> tuple[F32, dict[Channel, F32], ColourState]:
        """One window: its grey image, its four channel images and the new state."""
        grey_raw, sub_raw, state = self.forward([events], state)
        grey, channels = self.images(grey_raw, sub_raw, 0)
        return grey, channels, state

    def step(self, events: EventArray, state: ColourState) -> tuple[F32, ColourState]:
        """One window → its ``(H, W, 3)`` RGB image and the new state."""
        grey, channels, state = self.step_channels(events, state)
        return merge_channels(grey, channels, self.layout), state

    def warmup_images(self, sequences: Sequence[Iterable[EventArray]], batch_size: int,
                      tick: Callable[[int], None]) -> list[F32]:
        """Step equal-length sequences together, ``batch_size`` at a time; last images."""
        out: list[F32] = []
        for batch in chunks(list(sequences), batch_size):
            state = ColourState(None, None)
            raw: tuple[F32, F32] | None = None
            for windows in zip(*batch, strict=True):
                grey_raw, sub_raw, state = self.forward(list(windows), state)
                raw = (grey_raw, sub_raw)
                tick(len(batch))
            if raw is not None:
                for i in range(len(batch)):
                    grey, channels = self.images(*raw, i)
                    out.append(merge_channels(grey, channels, self.layout))
        return out


def one_by_one(forward: Callable[[F32, Any], tuple[F32, Any]]) -> ForwardBatch:
    """Return a :data:`ForwardBatch` of a one-input network (each item its own state)."""

    def batched(x: F32, states: Any) -> tuple[F32, Any]:
        prev = [None] * len(x) if states is None else states
        outs, new = [], []
        for item, st in zip(x, prev, strict=True):
            out, st2 = forward(np.ascontiguousarray(item), st)
            outs.append(out)
            new.append(st2)
        return np.stack(outs), new

    return batched
