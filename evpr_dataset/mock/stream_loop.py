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

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis import constants as k
from evpr_dataset.events import empty_events
from evpr_dataset.mock.clock import DeviceClock
from evpr_dataset.mock.faults import Faults, FaultTable
from evpr_dataset.mock.fifo import Fifo
from evpr_dataset.mock.registers import MockIdentity, RegisterFile
from evpr_dataset.mock.registry import MockError
from evpr_dataset.mock.source import StreamSource
from evpr_dataset.samples import Scene, SensorChunk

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


def render_loop(source: StreamSource, length_us: int) -> StreamLoop:
    """Render ``length_us`` of ``source``'s stream as its registers now configure it.

    The stream is the one the camera would send right after a timestamp reset, from
    the scene's start, with no faults injected.  ``source`` itself is not changed (a
    scene that follows the APS timing is told the registers' timing, as it would be).
    """
    step = LOOP_STEP_US
    if length_us <= 0 or length_us % k.TIMESTAMP_WRAP_US:
        raise MockError(f"a loop of {length_us} µs is not a whole number of timestamp wraps")
    if getattr(source.scene, "duration_us", None) is not None:
        raise MockError("loop_s needs a scene without an end (this one has duration_s)")
    clone = StreamSource(_FramesInside(source.scene, length_us), source.identity,
                         source.registers.copy(), DeviceClock(scene_origin_us=0),
                         FaultTable(Faults(), seed=0), Fifo(), step)
    cuts = [0]
    for _ in range(length_us // step):
        clone.step()
        cuts.append(len(clone.fifo))
    words = bytes(clone.fifo.data)
    w = np.frombuffer(words, dtype=np.uint16)
    code = (w >> 12) & 7
    is_dvs = ((w & 0x8000) == 0) & np.isin(code, _DVS_CODES)
    is_event = ((w & 0x8000) == 0) & ((code == 2) | (code == 3))
    word_cuts = np.asarray(cuts, dtype=np.int64) // 2
    events_before = np.concatenate([[0], np.cumsum(is_event, dtype=np.int64)])
    kept_before = np.concatenate([[0], np.cumsum(~is_dvs, dtype=np.int64)])
    return StreamLoop(words, word_cuts * 2, w[~is_dvs].tobytes(), kept_before[word_cuts] * 2,
                      np.diff(events_before[word_cuts]), step, length_us)


class LoopSource(StreamSource):
    """A source that renders its stream once (:func:`render_loop`) and replays it.

    Steps are :data:`LOOP_STEP_US`.  Until a loop is rendered for the registers as they
    are, and again after a timestamp reset until the next wrap, steps carry timestamps
    only.  Faults that insert words and reset storms apply to the replayed words too.

    Args:
        loop_us: length of the loop, a whole number of timestamp wraps (µs).
        The others: as for :class:`~evpr_dataset.mock.source.StreamSource`.

    """

    def __init__(self, scene: Scene, identity: MockIdentity, registers: RegisterFile,
                 clock: DeviceClock, faults: FaultTable, fifo: Fifo, loop_us: int) -> None:
        if loop_us <= 0 or loop_us % k.TIMESTAMP_WRAP_US:
            raise MockError(f"loop_us = {loop_us} must be a whole number of timestamp "
                            f"wraps ({k.TIMESTAMP_WRAP_US} µs)")
        if getattr(scene, "duration_us", None) is not None:
            raise MockError("a looping mock needs a scene without an end (drop "
                            "duration_s)")
        super().__init__(scene, identity, registers, clock, faults, fifo, LOOP_STEP_US)
        self.loop_us = loop_us
        self.loop: StreamLoop | None = None
        self._loop_key: tuple[int, ...] = ()
        self._loop_start: int | None = None

    def timestamp_reset(self) -> None:
        """Reset the timestamps; the loop starts again at the next wrap."""
        self._loop_start = None
        super().timestamp_reset()

    def wants_render(self) -> bool:
        """Whether a loop must be rendered: the camera streams, and none fits the registers."""
        regs = self.registers
        return (regs.streaming() and regs.producing()
                and (self.loop is None or self._loop_key != regs.content_key()))

    def render(self) -> StreamLoop:
        """Render the loop for the registers as they are (touches nothing of this source)."""
        return render_loop(self, self.loop_us)

    def install(self, loop: StreamLoop, key: tuple[int, ...]) -> None:
        """Replay ``loop``, rendered while the registers' content key was ``key``."""
        self.loop, self._loop_key, self._loop_start = loop, key, None

    def step(self, *, drop_dvs: bool = False) -> int:
        """One step: the loop's words, or timestamps until it starts."""
        c = self.clock
        regs = self.registers
        step = self.step_us
        t0, t1 = c.device_us, c.device_us + step
        if self.faults.reset_due(step):
            self.timestamp_reset()
        if self.loop is not None and self._loop_key != regs.content_key():
            self.loop = None  # the configuration changed: render again
        if self.wants_render():
            # Only a camera that makes data as it is read gets here: the producer thread
            # renders before it steps, outside the camera's lock.
            self.install(self.render(), regs.content_key())
        rel0 = t0 - c.ts_base_us
        loop = self.loop
        if loop is not None and (self._loop_start is None or rel0 < self._loop_start):
            # Start on a wrap, on a step that is on time by a real-time clock: rendering
            # took time, and the steps a clock that ran on meanwhile missed carry only
            # timestamps (made back to back, events would flood the buffer).
            start, late = rel0, False
            if c.paced:
                ahead = int(c.allowed_us(c.clock.now())) - c.ts_base_us
                late = ahead > rel0 + 3 * step
                start = max(start, ahead + step)
            if self._loop_start is None or late:
                wrap = k.TIMESTAMP_WRAP_US
                self._loop_start = -(-start // wrap) * wrap
        if loop is not None and self._loop_start is not None and rel0 >= self._loop_start:
            drop = drop_dvs and regs.on(k.Module.MUX, k.Mux.DROP_DVS_ON_TRANSFER_STALL)
            data, events = loop.step((rel0 - self._loop_start) // step, drop_dvs=drop)
            if drop:
                self.dvs_dropped += events
            if self.faults.corrupts_words:
                data = self.faults.inject(np.frombuffer(data, dtype=np.uint16), step).tobytes()
            self.encoder.resume_at(t1 - c.ts_base_us)
        else:
            data = self.encoder.encode(empty_events(), until_us=t1 - c.ts_base_us).tobytes()
        self.fifo.append(data)
        c.device_us = t1
        return len(data)
