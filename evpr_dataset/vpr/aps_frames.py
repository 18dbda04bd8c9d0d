"""APS frames as a benchmark member: the frame nearest each place, described like the events.

The 2020 code can start its ensemble from the DAVIS frames' distance matrix
(``ensemble_init_kind = 'frames'``) and reports the frames on their own as a baseline.
Here each place takes the APS frame whose **exposure midpoint** is nearest the place time
(the image integrates light over its exposure, so the midpoint is the instant it shows;
ties go to the earlier frame), converted to 8-bit grey and passed to the same descriptor
as the event reconstructions.

Grey conversion by encoding: ``mono16`` (the 10-bit ADC value shifted to 16 bits) keeps
its top 8 bits; ``mono8`` is used as is; ``rgb8``/``bgr8`` use BT.601 luma; a raw Bayer
mosaic (colour DAVIS346) averages each 2×2 quad, which holds one R, two G and one B
whatever the pattern, and repeats it over the quad, so the image keeps its size.

With ``color`` (the colour reconstructions' counterpart) each frame is RGB instead
(:func:`frame_to_rgb8`): a ``bayer_*`` mosaic is demosaiced with OpenCV
(:func:`evpr_dataset.color_filter.demosaic`), as is a ``mono*`` frame of a recording whose
metadata names a colour filter layout (a mosaic stored as grey, e.g. DDD-17's colour
frames); ``rgb8``/``bgr8`` are used as they are; a grey camera's frame is replicated to
the three channels.  16-bit values keep their top 8 bits.

Frames are read in one streaming pass; memory holds one frame plus the selected 8-bit
images, described in batches.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.color_filter import ColorFilter, demosaic, encoding_pattern
from evpr_dataset.errors import EvalError
from evpr_dataset.recording import RecordingReader
from evpr_dataset.samples import Frame

DEFAULT_MAX_OFFSET_US = 1_000_000
"""A place whose nearest frame is farther than this (1 s, one place at 1 Hz) is refused."""


def _u8(values: npt.NDArray[Any]) -> npt.NDArray[np.uint8]:
    out: npt.NDArray[np.uint8] = np.clip(np.rint(values), 0, 255).astype(np.uint8)
    return out


def frame_to_grey8(frame: Frame) -> npt.NDArray[np.uint8]:
    """Return the frame as a ``(height, width)`` uint8 grey image (see the module docstring)."""
    img = np.asarray(frame.image)
    enc = frame.encoding
    if enc == "mono8":
        return _u8(img)
    if enc == "mono16":
        return _u8(img.astype(np.uint16) >> 8)
    if enc in ("rgb8", "bgr8"):
        rgb = img.astype(np.float64)
        if enc == "bgr8":
            rgb = rgb[..., ::-1]
        return _u8(rgb @ np.array([0.299, 0.587, 0.114]))
    if enc.startswith("bayer_"):
        scale = 256.0 if enc.endswith("16") else 1.0
        h, w = img.shape
        even = img[: h - h % 2, : w - w % 2].astype(np.float64) / scale
        quads = even.reshape(h // 2, 2, w // 2, 2).mean(axis=(1, 3))
        full = np.repeat(np.repeat(quads, 2, axis=0), 2, axis=1)
        out = np.zeros((h, w), dtype=np.float64)
        out[: full.shape[0], : full.shape[1]] = full
        if h % 2:
            out[-1, :] = out[-2, :]
        if w % 2:
            out[:, -1] = out[:, -2]
        return _u8(out)
    raise EvalError(f"APS frame encoding {enc!r} cannot be turned into a grey image")


def _top8(img: npt.NDArray[Any]) -> npt.NDArray[np.uint8]:
    if img.dtype == np.uint16:
        out: npt.NDArray[np.uint8] = (img >> 8).astype(np.uint8)
        return out
    return _u8(img)


def frame_to_rgb8(frame: Frame, color_filter: ColorFilter | None = None
                  ) -> npt.NDArray[np.uint8]:
    """Return the frame as an ``(height, width, 3)`` uint8 RGB image (see the module docstring).

    ``color_filter``: the recording's layout, which says that a ``mono*`` frame is a raw
    mosaic (None or ``mono``: a grey frame).
    """
    img = np.asarray(frame.image)
    enc = frame.encoding
    pattern = encoding_pattern(enc)
    if pattern is None and enc in ("mono8", "mono16") and color_filter is not None \
            and color_filter.is_color:
        pattern = color_filter.bayer_pattern()
    if pattern is not None:
        return _top8(demosaic(img.astype(np.uint16 if img.dtype == np.uint16 else np.uint8),
                              pattern))
    if enc == "rgb8":
        return _u8(img)
    if enc == "bgr8":
        return _u8(img[..., ::-1])
    grey = frame_to_grey8(frame)
    out: npt.NDArray[np.uint8] = np.repeat(grey[..., None], 3, axis=2)
    return out


def nearest_frames(
    recording: str | os.PathLike[str],
    place_times_us: npt.ArrayLike,
    *,
    max_offset_us: int = DEFAULT_MAX_OFFSET_US,
    color: bool = False,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64]]:
    """Return grey images ``(n_places, height, width)`` of each place's nearest frame and its index.

    With ``color``, RGB images ``(n_places, height, width, 3)`` (:func:`frame_to_rgb8`,
    the recording's colour filter layout from its metadata).

    Raises:
        EvalError: the recording has no frames, or a place is farther than
            ``max_offset_us`` from every frame.

    """
    times = np.asarray(place_times_us)
    if times.ndim != 1 or times.size == 0 or not np.issubdtype(times.dtype, np.integer):
        raise EvalError(
            f"place times must be a non-empty 1-D array of integer µs, got {times.dtype} "
            f"{times.shape}"
        )
    times = times.astype(np.int64)
    order = np.argsort(times, kind="stable")
    sorted_t = times[order]
    images: npt.NDArray[np.uint8] | None = None
    chosen = np.full(times.size, -1, dtype=np.int64)
    offset = np.zeros(times.size, dtype=np.int64)
    prev: tuple[int, int, npt.NDArray[np.uint8]] | None = None  # (mid time, index, image)
    nxt = 0  # next place (in time order) without a frame
    count = 0
    with RecordingReader(recording) as reader:
        if not reader.has("image"):
            raise EvalError(
                f"recording {os.fspath(recording)} has no APS frames (/dvs/image_raw); set "
                "aps_frames: false"
            )
        layout = reader.color_filter if color else None
        for frame in reader.iter_frames():
            mid = (frame.exposure_start_us + frame.exposure_end_us) // 2
            grey = frame_to_rgb8(frame, layout) if color else frame_to_grey8(frame)
            if images is None:
                images = np.zeros((times.size, *grey.shape), dtype=np.uint8)
            elif grey.shape != images.shape[1:]:
                raise EvalError(
                    f"APS frame {count} of {os.fspath(recording)} is {grey.shape} but earlier "
                    f"frames are {images.shape[1:]}"
                )
            # places up to this frame's midpoint are settled: this frame or the previous
            stop = int(np.searchsorted(sorted_t, mid, side="right"))
            for k in range(nxt, stop):
                t = int(sorted_t[k])
                use_prev = prev is not None and t - prev[0] <= mid - t
                src = prev if use_prev and prev is not None else (mid, count, grey)
                place = int(order[k])
                images[place] = src[2]
                chosen[place] = src[1]
                offset[place] = abs(t - src[0])
            nxt = max(nxt, stop)
            prev = (mid, count, grey)
            count += 1
    if images is None or prev is None:
        raise EvalError(
            f"recording {os.fspath(recording)} has no APS frames (/dvs/image_raw is empty); "
            "set aps_frames: false"
        )
    for k in range(nxt, times.size):  # places after the last frame's midpoint
        place = int(order[k])
        images[place] = prev[2]
        chosen[place] = prev[1]
        offset[place] = int(sorted_t[k]) - prev[0]
    bad = np.flatnonzero(offset > max_offset_us)
    if bad.size:
        i = int(bad[0])
        raise EvalError(
            f"place {i} at t={int(times[i])} µs is {int(offset[i])} µs from the nearest APS "
            f"frame of {os.fspath(recording)} (limit {max_offset_us} µs); the recording has "
            "too few frames there"
        )
    return images, chosen


def describe_frames(
    recording: str | os.PathLike[str],
    place_times_us: npt.ArrayLike,
    *,
    descriptor: str = "sad",
    descriptor_config: Mapping[str, Any] | None = None,
    max_offset_us: int = DEFAULT_MAX_OFFSET_US,
    batch: int = 64,
    color: bool = False,
) -> npt.NDArray[np.float32]:
    """Descriptors ``(n_places, d)`` of the nearest APS frame per place (RGB with ``color``)."""
    from evpr_dataset.vpr.descriptors import make_descriptor

    images, _ = nearest_frames(recording, place_times_us, max_offset_us=max_offset_us,
                               color=color)
    height, width = images.shape[1:3]
    desc = make_descriptor(descriptor, descriptor_config, image_size=(width, height))
    parts = [desc.describe(images[i:i + batch]) for i in range(0, images.shape[0], batch)]
    return np.concatenate(parts).astype(np.float32)
