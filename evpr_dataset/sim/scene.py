"""The simulated DAVIS346 on a traverse: a :class:`evpr_dataset.samples.Scene`.

:class:`TraverseScene` renders the camera view along the traverse and produces, for any
interval asked of it, the events, APS frames and IMU samples of that interval (times in
µs from the traverse's start).  Rendering happens at steps that follow the motion (a new
image every ``step_m`` of travel or ``step_px`` of image motion from turning and
pitching, between ``min_step_us`` and ``max_step_us`` apart), so a car waiting at a red
light costs little.  The steps, the noise and the frames do not depend on how the time
is cut into chunks: the same seed gives the same data for any sequence of intervals.

A frame belongs to the chunk in which its exposure ends (that is when its data exists).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from evpr_dataset.events import EVENT_DTYPE, EventArray, empty_events
from evpr_dataset.samples import Frame, SensorChunk, empty_special
from evpr_dataset.sim._errors import SimError
from evpr_dataset.sim.aps import ApsConfig, ApsModel
from evpr_dataset.sim.dvs import DvsConfig, DvsState, make_flaws
from evpr_dataset.sim.imu import ImuConfig, ImuModel
from evpr_dataset.sim.render import CameraModel, Renderer
from evpr_dataset.sim.route import DEFAULT_ROUTE_M, make_route
from evpr_dataset.sim.traverse import Traverse

F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]

_READOUT_US = 1000


@dataclass(frozen=True)
class SensorConfig:
    """Everything about the simulated camera (not the drive).

    ``camera_seed`` fixes the camera's own flaws (thresholds, hot pixels, fixed pattern
    noise, IMU bias), which stay the same for every traverse recorded with it.
    """

    camera: CameraModel = field(default_factory=CameraModel)
    dvs: DvsConfig = field(default_factory=DvsConfig)
    aps: ApsConfig = field(default_factory=ApsConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    camera_seed: int = 0
    step_m: float = 0.08
    step_px: float = 1.5
    min_step_us: int = 2000
    max_step_us: int = 20_000

    def __post_init__(self) -> None:
        if self.step_m <= 0 or self.step_px <= 0:
            raise SimError(
                f"step_m and step_px must be > 0 (m and px between renders), got "
                f"{self.step_m} and {self.step_px}"
            )
        if not 1000 <= self.min_step_us <= self.max_step_us:
            raise SimError(
                f"need 1000 µs <= min_step_us <= max_step_us, got {self.min_step_us} and "
                f"{self.max_step_us}"
            )
        if self.min_step_us % 1000 or self.max_step_us % 1000:
            raise SimError(
                f"min_step_us and max_step_us must be whole milliseconds, got "
                f"{self.min_step_us} and {self.max_step_us}"
            )


class TraverseScene:
    """A traverse seen by a simulated DAVIS346; implements the ``Scene`` protocol.

    ``chunk(start_us, end_us)`` is normally called with consecutive intervals; an
    interval ahead of the last one skips forward, one before it replays from the start
    (both give exactly the data a continuous run would).
    """

    def __init__(self, traverse: Traverse, config: SensorConfig | None = None) -> None:
        cfg = config or SensorConfig()
        self.traverse = traverse
        self.config = cfg
        cam = cfg.camera
        self._shape = (cam.height, cam.width)
        self.renderer = Renderer(traverse.route, traverse.primitives, traverse.condition, cam)
        self.flaws = make_flaws(cfg.dvs, cam.width * cam.height, cfg.camera_seed, cam.width)
        cond = traverse.condition
        self.aps = ApsModel(cfg.aps, self._shape, cfg.camera_seed, cond.aps_read_noise)
        self.imu = ImuModel(cfg.imu, traverse.trajectory, cam.mount_pitch_rad, traverse.seed,
                            cfg.camera_seed)
        self._exposure_us = cfg.aps.exposure_us or cond.exposure_us
        self._interval_us = cfg.aps.frame_interval_us
        if self._exposure_us > self._interval_us:
            raise SimError(
                f"APS exposure {self._exposure_us} µs is longer than the frame interval "
                f"{self._interval_us} µs; lengthen the interval or shorten the exposure"
            )
        self._k = 0
        self._burst_k = 0
        self._cursor = 0
        self._frame_index = 0
        self._frame_start = 0
        self._pending: deque[tuple[I64, I64, npt.NDArray[np.uint8], npt.NDArray[np.uint8]]] = (
            deque())
        self._labels = np.zeros(0, np.uint8)
        self._frame_cache: dict[int, F32] = {}
        self._frame_times = self._frame_sample_times()
        self.step_us = self._schedule_steps()
        self.burst_us, self._burst_seed = self._schedule_bursts()
        self._reset()

    # -- the Scene protocol ----------------------------------------------------------------

    @property
    def sensor_size(self) -> tuple[int, int]:
        """``(width, height)`` of the simulated sensor."""
        return (self.config.camera.width, self.config.camera.height)

    @property
    def duration_us(self) -> int:
        """Length of the traverse in µs."""
        return self.traverse.duration_us

    def chunk(self, start_us: int, end_us: int) -> SensorChunk:
        """Produce the events, frames and IMU samples of ``[start_us, end_us)``."""
        if start_us < 0 or end_us < start_us:
            raise SimError(
                f"chunk interval [{start_us}, {end_us}) µs is invalid; ask for 0 <= start <= end"
            )
        if start_us < self._cursor:
            self._reset()
        if start_us > self._cursor:
            self._events_until(start_us)
            self._frames_until(start_us)
        events, self._labels = self._events_until(end_us)
        frames = self._frames_until(end_us)
        imu = (self.imu.samples(start_us, end_us) if self.config.imu.enabled
               else self.imu.samples(0, 0))
        self._cursor = end_us
        return SensorChunk(start_us=start_us, end_us=end_us, events=events, frames=frames,
                           imu=imu, special=empty_special())

    # -- extras ----------------------------------------------------------------------------

    def labelled_chunk(self, start_us: int, end_us: int
                       ) -> tuple[SensorChunk, npt.NDArray[np.uint8]]:
        """:meth:`chunk`, with each event's label (an index into ``sim.dvs.LABELS``)."""
        chunk = self.chunk(start_us, end_us)
        return chunk, self._labels

    def iter_chunks(self, chunk_us: int = 100_000) -> Iterator[SensorChunk]:
        """Yield consecutive chunks of ``chunk_us`` from the start to the end of the traverse."""
        if chunk_us <= 0:
            raise SimError(f"chunk_us must be a positive number of µs, got {chunk_us}")
        t = 0
        while t < self.duration_us:
            end = min(t + chunk_us, self.duration_us)
            yield self.chunk(t, end)
            t = end

    @property
    def exposure_us(self) -> int:
        """The APS exposure of the frames to come (µs)."""
        return self._exposure_us

    @property
    def frame_interval_us(self) -> int:
        """The APS frame interval of the frames to come (µs)."""
        return self._interval_us

    def set_aps_timing(self, exposure_us: int, frame_interval_us: int) -> None:
        """Follow the camera's APS exposure and frame interval (µs) from the next frame on.

        The mocked camera calls this when the driver writes the APS registers.  As on the
        chip, the frame interval is a minimum: frames start no closer than the exposure
        plus a 1 ms readout.  A replay (asking for an interval before the last one) uses
        the settings in force then.
        """
        exp = max(1, int(exposure_us))
        interval = max(int(frame_interval_us), exp + _READOUT_US)
        if (exp, interval) == (self._exposure_us, self._interval_us):
            return
        self._exposure_us, self._interval_us = exp, interval
        if self._cursor == 0 and self._k == 0:
            # Nothing produced yet: line the render steps up with the new frame times.
            self._frame_times = self._frame_sample_times()
            self.step_us = self._schedule_steps()
            self._frame_cache.clear()

    @property
    def hot_pixels(self) -> npt.NDArray[np.int64]:
        """The camera's hot pixels as an ``(n, 2)`` array of ``(x, y)``."""
        w = self.config.camera.width
        hot = self.flaws.hot_pixels
        return np.stack([hot % w, hot // w], axis=1)

    # -- internals -------------------------------------------------------------------------

    def _schedule_steps(self) -> I64:
        cfg = self.config
        tr = self.traverse.trajectory
        f = cfg.camera.focal_px
        rate = np.maximum(tr.speed / cfg.step_m,
                          (np.abs(tr.yaw_rate) + np.abs(tr.pitch_rate)) * f / cfg.step_px)
        rate = np.clip(rate, 1e6 / cfg.max_step_us, 1e6 / cfg.min_step_us)
        phase = np.cumsum(rate * (tr.t_us[1] - tr.t_us[0]) * 1e-6)
        marks = np.searchsorted(phase, np.arange(1, int(phase[-1]) + 1), side="left")
        steps = np.unique(np.concatenate([[0], tr.t_us[np.minimum(marks, tr.t_us.size - 1)],
                                          [self.duration_us]])).astype(np.int64)
        # Move the nearest step onto each time an APS frame samples the scene, so that the
        # frame reuses that step's image instead of rendering its own.
        ft = np.asarray(sorted(self._frame_times), dtype=np.int64)
        ft = ft[(ft > 0) & (ft < self.duration_us)]
        if ft.size and steps.size > 2:
            j = np.clip(np.searchsorted(steps, ft), 1, steps.size - 1)
            j = np.where((j > 1) & (ft - steps[j - 1] < steps[j] - ft), j - 1, j)
            j = np.minimum(j, steps.size - 2)
            first = np.concatenate([[True], j[1:] != j[:-1]])
            moved = steps.copy()
            moved[j[first]] = ft[first]
            # Sorted times moved onto sorted boundaries stay in order; a second frame time
            # for the same boundary becomes a step of its own.
            steps = np.unique(np.concatenate([moved, ft[~first]]))
        return steps

    def _frame_sample_times(self) -> set[int]:
        """Return the times at which the frames of the current APS settings sample the scene."""
        if not self.config.aps.enabled:
            return set()
        exp, interval = self._exposure_us, self._interval_us
        starts = np.arange(0, max(self.duration_us - exp + 1, 0), interval, dtype=np.int64)
        n = self._blur_samples(exp)
        offs = np.rint((np.arange(n) + 0.5) * exp / n).astype(np.int64)
        return set((starts[:, None] + offs[None, :]).ravel().tolist())

    def _blur_samples(self, exposure_us: int) -> int:
        return max(1, min(8, math.ceil(exposure_us / self.config.aps.blur_step_us)))

    def _schedule_bursts(self) -> tuple[I64, int]:
        cfg = self.config.dvs
        seed = self.traverse.seed
        rng = np.random.default_rng([seed, int(self.config.camera_seed), 0x4275727374])
        n = int(rng.poisson(cfg.burst_rate_hz * self.duration_us * 1e-6))
        t = np.sort(rng.integers(0, max(self.duration_us - cfg.burst_us, 1), n))
        return t.astype(np.int64), int(rng.integers(0, 2**31))

    def _reset(self) -> None:
        tr = self.traverse
        cfg = self.config
        self._k = 0
        self._burst_k = 0
        self._pending.clear()
        self._cursor = 0
        self._frame_index = 0
        self._frame_start = 0
        self._frame_cache.clear()
        self._rng = np.random.default_rng([tr.seed, int(cfg.camera_seed), 0x445653])
        self._burst_rng = np.random.default_rng(self._burst_seed)
        self._dvs = DvsState(cfg.dvs, self.flaws, self._log_image(0), self._rng,
                             ba_rate_hz=tr.condition.ba_rate_hz,
                             photoreceptor_hz=tr.condition.photoreceptor_hz)

    def _radiance(self, t_us: float) -> F32:
        x, y, heading, pitch, s = self.traverse.trajectory.pose(t_us)
        return self.renderer.render(x, y, heading, pitch, s)

    def _log_image(self, t_us: int) -> F32:
        img = self._radiance(t_us)
        if t_us in self._frame_times:
            self._frame_cache[t_us] = img.copy()
        img += np.float32(self.config.dvs.dark_radiance)
        np.log(img, out=img)
        return img

    def _events_until(self, end_us: int) -> tuple[EventArray, npt.NDArray[np.uint8]]:
        """Run the DVS through every step that starts before ``end_us``; pop events < end.

        Returns the events and their labels.
        """
        steps = self.step_us
        n_pix = self._shape[0] * self._shape[1]
        frac = self.config.dvs.burst_fraction
        while self._k < steps.size - 1 and steps[self._k] < end_us:
            t1 = int(steps[self._k + 1])
            bursts = []
            while self._burst_k < self.burst_us.size and self.burst_us[self._burst_k] < t1:
                n = int(frac * n_pix)
                bursts.append((int(self.burst_us[self._burst_k]),
                               self._burst_rng.choice(n_pix, n, replace=False).astype(np.int64)))
                self._burst_k += 1
            ev = self._dvs.step_labelled(self._log_image(t1), t1, bursts)
            if ev[0].size:
                self._pending.append(ev)
            self._k += 1
        parts_t: list[I64] = []
        parts_i: list[I64] = []
        parts_p: list[npt.NDArray[np.uint8]] = []
        parts_l: list[npt.NDArray[np.uint8]] = []
        while self._pending:
            t, i, p, lab = self._pending[0]
            if t[-1] < end_us:
                parts_t.append(t)
                parts_i.append(i)
                parts_p.append(p)
                parts_l.append(lab)
                self._pending.popleft()
                continue
            cut = int(np.searchsorted(t, end_us, side="left"))
            if cut:
                parts_t.append(t[:cut])
                parts_i.append(i[:cut])
                parts_p.append(p[:cut])
                parts_l.append(lab[:cut])
                self._pending[0] = (t[cut:], i[cut:], p[cut:], lab[cut:])
            break
        if not parts_t:
            return empty_events(), np.zeros(0, np.uint8)
        t = np.concatenate(parts_t)
        i = np.concatenate(parts_i)
        w = self._shape[1]
        out = np.empty(t.size, dtype=EVENT_DTYPE)
        out["t"] = t
        out["x"] = i % w
        out["y"] = i // w
        out["p"] = np.concatenate(parts_p)
        return out, np.concatenate(parts_l)

    def _frames_until(self, end_us: int) -> tuple[Frame, ...]:
        if not self.config.aps.enabled:
            return ()
        frames = []
        while True:
            start = self._frame_start
            stop = start + self._exposure_us
            if stop >= end_us or stop > self.duration_us:
                break
            frames.append(self._frame(start, stop, self._frame_index))
            self._frame_index += 1
            self._frame_start = start + self._interval_us
        return tuple(frames)

    def _frame(self, start_us: int, stop_us: int, index: int) -> Frame:
        exposure = stop_us - start_us
        n = self._blur_samples(exposure)
        acc = np.zeros(self._shape, dtype=np.float32)
        for j in range(n):
            t = start_us + round((j + 0.5) * exposure / n)
            img = self._frame_cache.pop(t, None)
            acc += self._radiance(t) if img is None else img
        acc /= np.float32(n)
        if len(self._frame_cache) > 64:
            for old in [t for t in self._frame_cache if t < stop_us]:
                del self._frame_cache[old]
        rng = np.random.default_rng([self.traverse.seed, int(self.config.camera_seed),
                                     0x4652414D45, index])
        image = self.aps.expose(acc, exposure, rng)
        return Frame(t_us=start_us, image=image, exposure_start_us=start_us,
                     exposure_end_us=stop_us, encoding="mono16", index=index)


def route_scene(*, condition: str = "day", seed: int = 0, route_m: float = DEFAULT_ROUTE_M,
                route_seed: int = 0, camera_seed: int = 0, exposure_us: int | None = None,
                frame_interval_us: int | None = None) -> TraverseScene:
    """Build the scene of one traverse from plain values (as a ``mock://`` URL gives them).

    Two traverses of the same place share ``route_m`` and ``route_seed`` and differ in
    ``condition`` and ``seed`` (the drive); ``camera_seed`` is the camera.
    """
    route = make_route(route_m, route_seed)
    aps = ApsConfig()
    if exposure_us is not None:
        aps = replace(aps, exposure_us=int(exposure_us))
    if frame_interval_us is not None:
        aps = replace(aps, frame_interval_us=int(frame_interval_us))
    return TraverseScene(Traverse(route, condition, seed),
                         SensorConfig(aps=aps, camera_seed=camera_seed))
