"""A mocked camera's word stream, rendered once and replayed.

Rendering a scene and encoding it costs the host about half a core at the DAVIS346's top
rate of 12 Mev/s; a real camera does that work in its FPGA.  To measure what the *host*
can take (driver, decoder, writer), a mocked camera can instead render the first
``length_us`` of its stream once and then send those words again and again.  The words
replay verbatim, and the stream stays valid: the loop starts right after a timestamp
wrap and spans whole wraps (:data:`~evpr_dataset.davis.constants.TIMESTAMP_WRAP_US`), so
its timestamps are relative to the decoder's wrap count and every pass continues the
time of the one before; it starts with a fresh encoder, so its first DVS event carries
its row address; and frames that would still be read out at the loop's end are left
out, so no frame is cut in two.

A pass costs one copy of its bytes.  What changes: the content repeats every
``length_us`` (frames, IMU samples and events alike), and register changes that alter the
content (exposure, frame interval, ROI, IMU ranges, which producers run) make the camera
render the loop again, during which it sends only timestamps.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis import constants as k
from evpr_dataset.mock.registry import MockError
from evpr_dataset.samples import Scene, SensorChunk

if TYPE_CHECKING:
    from evpr_dataset.mock.camera import MockCamera

LOOP_STEP_US = k.TIMESTAMP_WRAP_US // 4
"""The device-time step of a looping camera (8192 µs): it must divide the wrap period."""

_READOUT_MARGIN_US = 5_000
"""Frames whose exposure ends closer than this to the loop's end are left out: their
readout (about 1 ms for a full frame) would run past it."""

_DVS_CODES = (1, 2, 3)
"""Word codes of DVS data: row address, column address with OFF and ON polarity."""


def loop_length_us(seconds: float) -> int:
    """``seconds`` rounded up to whole timestamp wraps (at least one), in µs."""
    if not seconds > 0:
        raise MockError(f"loop_s = {seconds} must be > 0 (seconds of stream to replay)")
    wraps = max(1, int(np.ceil(seconds * 1e6 / k.TIMESTAMP_WRAP_US)))
    return wraps * k.TIMESTAMP_WRAP_US


@dataclass(frozen=True)
class StreamLoop:
    """One rendered loop: its words per step, with and without the DVS data."""

    words: bytes
    cuts: npt.NDArray[np.int64]
    dvs_free: bytes
    dvs_free_cuts: npt.NDArray[np.int64]
    dvs_events: npt.NDArray[np.int64]
    step_us: int
    length_us: int

    @property
    def steps(self) -> int:
        """Steps in one pass."""
        return int(self.cuts.size - 1)

    @property
    def events(self) -> int:
        """DVS events in one pass."""
        return int(self.dvs_events.sum())

    def step(self, index: int, *, drop_dvs: bool) -> tuple[bytes, int]:
        """Return the words of step ``index`` (modulo the loop) and the DVS events in them.

        With ``drop_dvs`` the DVS words are left out (the camera's buffer is full); the
        count is then how many events were dropped.
        """
        i = index % self.steps
        if drop_dvs:
            lo, hi = int(self.dvs_free_cuts[i]), int(self.dvs_free_cuts[i + 1])
            return self.dvs_free[lo:hi], int(self.dvs_events[i])
        lo, hi = int(self.cuts[i]), int(self.cuts[i + 1])
        return self.words[lo:hi], int(self.dvs_events[i])


class _FramesInside:
    """A scene seen only up to ``length_us``: frames read out past it are left out."""

    def __init__(self, scene: Scene, length_us: int) -> None:
        self._scene = scene
        self._length = length_us
        self.sensor_size = scene.sensor_size

    @property
    def duration_us(self) -> int | None:
        return None

    def set_aps_timing(self, exposure_us: int, frame_interval_us: int) -> None:
        hook = getattr(self._scene, "set_aps_timing", None)
        if hook is not None:
            hook(exposure_us, frame_interval_us)

    def chunk(self, start_us: int, end_us: int) -> SensorChunk:
        c = self._scene.chunk(start_us, end_us)
        frames = tuple(f for f in c.frames
                       if f.exposure_end_us + _READOUT_MARGIN_US <= self._length)
        return SensorChunk(c.start_us, c.end_us, c.events, frames, c.imu, c.special)


def render_loop(camera: MockCamera, length_us: int) -> StreamLoop:
    """Render ``length_us`` of ``camera``'s stream as its registers now configure it.

    The stream is the one the camera would send right after a timestamp reset, from
    the scene's start, with no faults injected.  ``camera`` itself is not changed.
    """
    from evpr_dataset.mock.camera import MockCamera, _Stream

    step = LOOP_STEP_US
    if length_us <= 0 or length_us % k.TIMESTAMP_WRAP_US:
        raise MockError(f"a loop of {length_us} µs is not a whole number of timestamp wraps")
    if getattr(camera.scene, "duration_us", None) is not None:
        raise MockError("loop_s needs a scene without an end (this one has duration_s)")
    clone = MockCamera(_FramesInside(camera.scene, length_us), identity=camera.identity,
                       seed=0, speed=0.0, step_us=step)
    clone._regs = copy.deepcopy(camera._regs)
    clone._stream = _Stream(device_us=0, ts_base_us=0, scene_origin_us=0)
    cuts = [0]
    for _ in range(length_us // step):
        clone._step()
        cuts.append(len(clone._out))
    words = bytes(clone._out)
    w = np.frombuffer(words, dtype=np.uint16)
    code = (w >> 12) & 7
    is_dvs = ((w & 0x8000) == 0) & np.isin(code, _DVS_CODES)
    is_event = ((w & 0x8000) == 0) & ((code == 2) | (code == 3))
    word_cuts = np.asarray(cuts, dtype=np.int64) // 2
    events_before = np.concatenate([[0], np.cumsum(is_event, dtype=np.int64)])
    kept_before = np.concatenate([[0], np.cumsum(~is_dvs, dtype=np.int64)])
    return StreamLoop(words, word_cuts * 2, w[~is_dvs].tobytes(), kept_before[word_cuts] * 2,
                      np.diff(events_before[word_cuts]), step, length_us)
