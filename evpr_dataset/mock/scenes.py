"""Built-in scenes the mocked camera can stream.

:class:`SyntheticScene` composes the traffic a DAVIS346 sees: moving edges (vertical bars
sweeping across the image, as when the camera pans), background noise at a set rate, hot
pixels, bursts (every pixel firing at once, as under flicker), APS frames of a pattern
and an IMU sensing gravity and the pan's rotation.  :class:`ReplayScene` streams any
event array (and optional frames and IMU samples) as recorded.

Data is generated in blocks of ``block_us`` from a random generator seeded by
``(seed, block index)``, so a scene gives the same data however its time is cut into
chunks, with no wall clock inside.
"""

from __future__ import annotations

import functools
import itertools
import math
import statistics
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EventError
from evpr_dataset.events import EVENT_DTYPE, EventArray, empty_events, join_events, time_slice
from evpr_dataset.mock.registry import MockError, SceneOptions, register_scene
from evpr_dataset.samples import (
    IMU_DTYPE,
    Frame,
    SensorChunk,
    empty_imu,
    empty_special,
)

GRAVITY = 9.80665
FOCAL_PX = 320.0
"""Assumed focal length (pixels) linking the bars' image speed to the IMU's pan rate."""
_MEAN_EDGE_SIZE = 4.5
"""Mean events per edge transaction (sizes 1-8, uniform)."""
_EDGE_JITTER_PX = 0.7
"""Standard deviation of an edge event's x about the edge, pixels."""
_FLIP_OF_256 = 13
"""Edge events with the other polarity, in 256ths (about 5 %)."""


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of a :class:`SyntheticScene` (rates in events per second).

    APS frames integrate the scene's light over the camera's exposure: the pattern's
    values are what a pixel reads at ``exposure_us`` with ``brightness`` 1; twice the
    exposure or twice the brightness doubles them, up to the ADC's top (1023), and too
    little light reads black.  ``brightness_changes`` holds ``(t_us, brightness)`` pairs
    in time order: from ``t_us`` on the scene has that brightness (dusk, a tunnel).
    """

    sensor_size: tuple[int, int] = (346, 260)
    edge_rate_hz: float = 1e6
    noise_rate_hz: float = 5e4
    bars: int = 4
    bar_speed_px_s: float = 120.0
    hot_pixels: int = 0
    hot_rate_hz: float = 1000.0
    burst_interval_us: int = 0
    burst_duration_us: int = 500
    burst_events: int = 20_000
    frame_interval_us: int = 40_000
    exposure_us: int = 4_000
    frames: bool = True
    pattern: str = "bars"
    imu_rate_hz: float = 1000.0
    duration_us: int | None = None
    block_us: int = 10_000
    brightness: float = 1.0
    brightness_changes: tuple[tuple[int, float], ...] = ()


@functools.cache
def _normal_table() -> npt.NDArray[np.float64]:
    """Return the edge jitter (normal, sigma 0.7 px) at the 65536 quantiles of a 16-bit draw."""
    inv = statistics.NormalDist(0.0, _EDGE_JITTER_PX).inv_cdf
    return np.array([inv((i + 0.5) / 65536) for i in range(65536)])


class SyntheticScene:
    """A deterministic synthetic scene (see the module docstring)."""

    def __init__(self, config: SyntheticConfig | None = None, *, seed: int = 0) -> None:
        self.config = config or SyntheticConfig()
        self.seed = int(seed)
        cfg = self.config
        width, height = cfg.sensor_size
        rng = np.random.default_rng([self.seed, 0x5EED])
        self._bar_x0 = np.sort(rng.uniform(0, width, cfg.bars)) if cfg.bars else np.zeros(0)
        self._bar_w = rng.uniform(8, 30, cfg.bars)
        self._hot = np.stack([rng.integers(0, width, cfg.hot_pixels),
                              rng.integers(0, height, cfg.hot_pixels)], axis=1)
        self._frame_interval = cfg.frame_interval_us
        self._exposure = cfg.exposure_us
        changes = cfg.brightness_changes
        if cfg.brightness < 0 or any(b < 0 for _, b in changes):
            raise MockError("scene brightness must be >= 0 (1 = the pattern as drawn)")
        if any(b[0] <= a[0] for a, b in itertools.pairwise(changes)):
            raise MockError("brightness_changes must be in time order, one per time")
        self._light_t = np.array([t for t, _ in changes], dtype=np.int64)
        self._light = np.array([cfg.brightness, *(b for _, b in changes)], dtype=np.float64)
        self._cache: tuple[int, EventArray] | None = None
        self._noise_cache: tuple[int, npt.NDArray[np.float64]] | None = None

    # -- the Scene protocol --------------------------------------------------------------

    @property
    def sensor_size(self) -> tuple[int, int]:
        """``(width, height)`` of the simulated sensor."""
        return self.config.sensor_size

    @property
    def duration_us(self) -> int | None:
        """Length in µs, or None (never ends)."""
        return self.config.duration_us

    def set_aps_timing(self, exposure_us: int, frame_interval_us: int) -> None:
        """Follow the camera's APS settings (the mock calls this when they change)."""
        self._exposure = max(1, int(exposure_us))
        self._frame_interval = max(self._exposure + 1000, int(frame_interval_us))

    def chunk(self, start_us: int, end_us: int) -> SensorChunk:
        """Produce the data of ``[start_us, end_us)`` (µs from the scene start)."""
        if end_us < start_us:
            raise MockError(f"chunk end {end_us} µs is before its start {start_us} µs")
        dur = self.config.duration_us
        stop = end_us if dur is None else min(end_us, dur)
        if stop <= start_us:
            return SensorChunk(start_us, end_us, empty_events())
        b = self.config.block_us
        parts = []
        for block in range(start_us // b, (stop - 1) // b + 1):
            ev = self._block(block)
            lo, hi = max(start_us, block * b), min(stop, (block + 1) * b)
            if lo > block * b or hi < (block + 1) * b:
                ev = time_slice(ev, lo, hi)
            parts.append(ev)
        return SensorChunk(start_us, end_us, join_events(parts), self._frames(start_us, stop),
                           self._imu(start_us, stop))

    # -- events --------------------------------------------------------------------------

    def bar_positions(self, t_us: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Left edge x of every bar at ``t_us`` (shape ``(..., bars)``)."""
        width = self.sensor_size[0]
        t = np.asarray(t_us, dtype=np.float64)[..., None] / 1e6
        return (self._bar_x0 + self.config.bar_speed_px_s * t) % width

    def _block(self, block: int) -> EventArray:
        if self._cache is not None and self._cache[0] == block:
            return self._cache[1]
        cfg = self.config
        width, height = cfg.sensor_size
        b = cfg.block_us
        t0 = block * b
        rng = np.random.default_rng([self.seed, block])
        parts: list[EventArray] = [self._edges_and_noise(rng, t0, b, width, height)]
        if cfg.hot_pixels:
            counts = rng.poisson(cfg.hot_rate_hz * b / 1e6, cfg.hot_pixels)
            idx = np.repeat(np.arange(cfg.hot_pixels), counts)
            t_hot = t0 + rng.integers(0, b, idx.size)
            order = np.argsort(t_hot, kind="stable")
            parts.append(_events(t_hot[order], self._hot[idx[order], 0],
                                 self._hot[idx[order], 1], rng.integers(0, 2, idx.size)))
        if cfg.burst_interval_us > 0:
            phase = t0 % cfg.burst_interval_us
            if phase < cfg.burst_duration_us:
                span = min(b, cfg.burst_duration_us - phase)
                n = int(rng.poisson(cfg.burst_events * span / cfg.burst_duration_us))
                parts.append(_events(t0 + np.sort(rng.integers(0, span, n)),
                                     rng.integers(0, width, n), rng.integers(0, height, n),
                                     rng.integers(0, 2, n)))
        parts = [p for p in parts if p.size]
        ev = join_events(parts) if parts else empty_events()
        if len(parts) > 1:
            # Each part is sorted: a stable sort merges the runs in about linear time.
            ev = ev[np.argsort(ev["t"], kind="stable")]
        self._cache = (block, ev)
        return ev

    def _edges_and_noise(self, rng: np.random.Generator, t0: int, b: int, width: int,
                         height: int) -> EventArray:
        """Edge and noise events of one block, already in time order.

        The chip reads events out in row transactions: several pixels of one chip row (one
        output x) at one time.  Transactions arrive as one Poisson process per µs; each is
        an edge transaction (1-8 events) or a single noise event.

        This runs at up to 12 Mev/s in real time beside the host's decoding, so it draws
        raw 64-bit words and cuts them into the per-transaction choices (one draw feeds
        several fields) and expands transactions to events in one structured ``repeat``.
        """
        cfg = self.config
        edge_tx = cfg.edge_rate_hz / _MEAN_EDGE_SIZE if cfg.bars else 0.0
        noise_tx = cfg.noise_rate_hz
        rate = (edge_tx + noise_tx) / 1e6
        if rate <= 0:
            return empty_events()
        g = int(rng.poisson(rate * b))
        if g == 0:
            return empty_events()
        raw = rng.bit_generator.random_raw(g)
        # The positions of g Poisson arrivals are independent and uniform over the block:
        # a counting sort of uniform µs offsets gives the arrival times in order.
        when = ((raw & np.uint64(0xFFFFFFFF)) * np.uint64(b)) >> np.uint64(32)
        per_us = np.bincount(when.astype(np.intp), minlength=b)
        gt = np.repeat(np.arange(t0, t0 + b, dtype=np.int64), per_us)
        hi = (raw >> np.uint64(32)).astype(np.uint32)
        # Bits 0-15: noise or edge; 16-18: edge size - 1; 19-26: polarity flip; 27-31 and
        # the second word: which edge, noise x, noise polarity.
        noise_share = noise_tx / (edge_tx + noise_tx)
        is_noise = (hi & 0xFFFF) < round(noise_share * 65536)
        sizes = ((hi >> 16) & 7).astype(np.uint8)
        sizes += 1
        sizes[is_noise] = 1
        raw2 = rng.bit_generator.random_raw(g).view(np.uint16).reshape(g, 4)
        x = ((raw2[:, 0] * np.uint32(width)) >> np.uint32(16)).astype(np.uint16)
        pol = (raw2[:, 1] & 1).astype(np.uint8)
        if cfg.bars:
            edge = (raw2[:, 2] * np.uint32(2 * cfg.bars)) >> np.uint32(16)
            # Left and right edges of every bar at the block start, moved per µs below;
            # the shift by a whole width keeps the jittered positions positive.
            lefts = (self._bar_x0 + cfg.bar_speed_px_s * (t0 / 1e6)) % width
            edges_x = np.stack([lefts, lefts + self._bar_w], axis=1).ravel() + (width + 0.5)
            ex = edges_x[edge]
            ex += (gt - t0) * (cfg.bar_speed_px_s / 1e6)
            ex += _normal_table()[raw2[:, 3]]
            edge_x = ex.astype(np.int32)
            edge_x %= width
            np.copyto(x, edge_x, where=~is_noise, casting="unsafe")
            # A bright bar moving +x raises brightness (ON) at its leading, right edge and
            # lowers it (OFF) at its trailing edge; a few events have the other polarity.
            edge_p = ((edge & 1) ^ (((hi >> 19) & 0xFF) < _FLIP_OF_256)).astype(np.uint8)
            np.copyto(pol, edge_p, where=~is_noise)
        tx = np.empty(g, dtype=EVENT_DTYPE)
        tx["t"] = gt
        tx["x"] = x
        tx["p"] = pol
        out = np.repeat(tx, sizes)
        out["y"] = rng.integers(0, height, out.size, dtype=np.uint16)
        return out

    # -- frames and IMU ------------------------------------------------------------------

    def brightness_at(self, t_us: int) -> float:
        """Return the scene's brightness at ``t_us`` (1 = the pattern as drawn)."""
        return float(self._light[np.searchsorted(self._light_t, t_us, side="right")])

    def render(self, t_us: int) -> npt.NDArray[np.uint16]:
        """Render the APS image at ``t_us`` (10-bit values in uint16, height x width).

        The light gathered scales with the brightness and the exposure the camera set
        (:meth:`set_aps_timing`); read noise is added after, then the ADC clips.
        """
        width, height = self.sensor_size
        xs = np.arange(width, dtype=np.float64)
        ys = np.arange(height, dtype=np.float64)
        pattern = self.config.pattern
        if pattern == "bars":
            row = np.full(width, 180.0)
            for left, w in zip(self.bar_positions(t_us).tolist(), self._bar_w.tolist(),
                               strict=True):
                inside = (xs - left) % width < w
                row[inside] = 800.0
            img = np.broadcast_to(row, (height, width)) + 40.0 * (ys[:, None] / height)
        elif pattern == "checker":
            shift = self.config.bar_speed_px_s * t_us / 1e6
            cell = ((((xs[None, :] + shift) // 26) + (ys[:, None] // 26)) % 2).astype(np.float64)
            img = 200.0 + 600.0 * cell
        else:  # gradient
            img = np.broadcast_to(1023.0 * xs / max(1, width - 1), (height, width))
        gain = self.brightness_at(t_us) * self._exposure / self.config.exposure_us
        if gain != 1.0:  # exactly the drawn pattern otherwise (pinned streams keep it)
            img = img * gain
        rng = np.random.default_rng([self.seed, 0xF4A3E, int(t_us)])
        # Bounded first: a bright scene's values must not wrap around in int16.
        vals = np.rint(np.minimum(img, 4096.0)).astype(np.int16)
        vals += rng.integers(-6, 7, (height, width), dtype=np.int16)
        np.clip(vals, 0, 1023, out=vals)
        out: npt.NDArray[np.uint16] = vals.astype(np.uint16)
        out <<= 6
        return out

    def _imu_noise(self, index: npt.NDArray[np.int64], block: int = 1024
                   ) -> npt.NDArray[np.float64]:
        """Return standard normal noise, 6 channels, one fixed value per sample index."""
        out = np.empty((index.size, 6))
        for b in np.unique(index // block).tolist():
            if self._noise_cache is None or self._noise_cache[0] != b:
                rng = np.random.default_rng([self.seed, 0x1A1, b])
                self._noise_cache = (b, rng.standard_normal((block, 6)))
            sel = index // block == b
            out[sel] = self._noise_cache[1][index[sel] % block]
        return out

    def _frames(self, start_us: int, end_us: int) -> tuple[Frame, ...]:
        if not self.config.frames or self._frame_interval <= 0:
            return ()
        fi = self._frame_interval
        first = -(-start_us // fi)
        out = []
        for n in range(first, (end_us - 1) // fi + 1):
            t = n * fi
            out.append(Frame(t, self.render(t), t, t + self._exposure, "mono16", n))
        return tuple(out)

    def _imu(self, start_us: int, end_us: int) -> npt.NDArray[np.void]:
        rate = self.config.imu_rate_hz
        if rate <= 0:
            return empty_imu()
        period = 1e6 / rate
        first = math.ceil(start_us / period)
        last = math.ceil(end_us / period)
        if last <= first:
            return empty_imu()
        n_idx = np.arange(first, last)
        t = np.rint(n_idx * period).astype(np.int64)
        keep = (t >= start_us) & (t < end_us)
        t, n_idx = t[keep], n_idx[keep]
        out = np.zeros(t.size, dtype=IMU_DTYPE)
        out["t"] = t
        noise = self._imu_noise(n_idx)
        ts = t / 1e6
        # The bars' image motion is the camera panning about its vertical (y) axis.
        pan = self.config.bar_speed_px_s / FOCAL_PX
        out["gy"] = pan + 0.02 * np.sin(2 * np.pi * 0.5 * ts) + 0.002 * noise[:, 0]
        out["gx"] = 0.01 * np.sin(2 * np.pi * 1.3 * ts) + 0.002 * noise[:, 1]
        out["gz"] = 0.002 * noise[:, 2]
        out["ax"] = 0.05 * noise[:, 3]
        out["ay"] = GRAVITY + 0.05 * noise[:, 4]
        out["az"] = 0.3 * np.sin(2 * np.pi * 0.7 * ts) + 0.05 * noise[:, 5]
        out["temperature_c"] = 31.0 + 0.5 * np.sin(2 * np.pi * ts / 600.0)
        return out


def _events(t: npt.ArrayLike, x: npt.ArrayLike, y: npt.ArrayLike, p: npt.ArrayLike
            ) -> EventArray:
    t_arr = np.asarray(t)
    out = np.empty(t_arr.size, dtype=EVENT_DTYPE)
    out["t"] = t_arr
    out["x"] = x
    out["y"] = y
    out["p"] = p
    return out


class ReplayScene:
    """Stream a recorded event array (and optional frames, IMU samples, specials).

    Times are taken relative to ``t0_us`` (default: the first event), so the scene starts
    at 0; anything before ``t0_us`` is dropped.
    """

    def __init__(self, events: EventArray, *, sensor_size: tuple[int, int] = (346, 260),
                 frames: tuple[Frame, ...] = (), imu: npt.NDArray[np.void] | None = None,
                 special: npt.NDArray[np.void] | None = None, t0_us: int | None = None,
                 loop: bool = False) -> None:
        if not isinstance(events, np.ndarray) or events.dtype != EVENT_DTYPE:
            raise EventError("ReplayScene needs an EVENT_DTYPE array (see evpr_dataset.events)")
        if events.size > 1 and np.any(np.diff(events["t"]) < 0):
            raise EventError("ReplayScene events must be sorted by t")
        width, height = sensor_size
        if events.size and (int(events["x"].max()) >= width or int(events["y"].max()) >= height):
            raise EventError(f"replayed events lie outside the {width}x{height} sensor")
        t0 = int(events["t"][0]) if t0_us is None and events.size else int(t0_us or 0)
        ev = time_slice(events, t0, None).copy()
        ev["t"] -= t0
        self._events = ev
        # Contiguous, because searchsorted copies a strided field on every call.
        self._t = np.ascontiguousarray(ev["t"])
        self._frames = tuple(
            Frame(f.t_us - t0, f.image, f.exposure_start_us - t0, f.exposure_end_us - t0,
                  f.encoding, f.index) for f in frames if f.exposure_start_us >= t0)
        self._imu = _shift(imu if imu is not None else empty_imu(), t0)
        self._special = _shift(special if special is not None else empty_special(), t0)
        self._size = (width, height)
        self._loop = loop
        self._length = int(ev["t"][-1]) + 1 if ev.size else 0

    @property
    def sensor_size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return self._size

    @property
    def duration_us(self) -> int | None:
        """Length in µs (None when looping)."""
        return None if self._loop else self._length

    def chunk(self, start_us: int, end_us: int) -> SensorChunk:
        """Return the recorded data of ``[start_us, end_us)``."""
        if self._loop and self._length:
            if start_us // self._length == (end_us - 1) // self._length:
                off = (start_us // self._length) * self._length
                base = self._slice(start_us - off, end_us - off)
                return _offset(base, off, start_us, end_us)
            cut = (start_us // self._length + 1) * self._length
            a, b = self.chunk(start_us, cut), self.chunk(cut, end_us)
            return SensorChunk(start_us, end_us, join_events([a.events, b.events]),
                               a.frames + b.frames, np.concatenate([a.imu, b.imu]),
                               np.concatenate([a.special, b.special]))
        return self._slice(start_us, end_us)

    def _slice(self, start_us: int, end_us: int) -> SensorChunk:
        lo, hi = np.searchsorted(self._t, (start_us, end_us), side="left").tolist()
        ev = self._events[lo: max(lo, hi)]
        frames = tuple(f for f in self._frames if start_us <= f.exposure_start_us < end_us)
        imu = self._imu[(self._imu["t"] >= start_us) & (self._imu["t"] < end_us)]
        sp = self._special[(self._special["t"] >= start_us) & (self._special["t"] < end_us)]
        return SensorChunk(start_us, end_us, ev, frames, imu, sp)


def _shift(arr: npt.NDArray[np.void], t0: int) -> npt.NDArray[np.void]:
    out = arr[arr["t"] >= t0].copy()
    out["t"] -= t0
    return out


def _offset(c: SensorChunk, off: int, start_us: int, end_us: int) -> SensorChunk:
    ev = c.events.copy()
    ev["t"] += off
    imu = c.imu.copy()
    imu["t"] += off
    sp = c.special.copy()
    sp["t"] += off
    frames = tuple(Frame(f.t_us + off, f.image, f.exposure_start_us + off,
                         f.exposure_end_us + off, f.encoding, f.index) for f in c.frames)
    return SensorChunk(start_us, end_us, ev, frames, imu, sp)


# --- registered scenes --------------------------------------------------------------------


def _synthetic(opts: SceneOptions, *, moving: bool, rate: float, pattern: str
               ) -> SyntheticScene:
    total = opts.get_float("rate", rate, unit="events/s", minimum=0, maximum=50e6)
    if moving:
        noise = opts.get_float("noise_rate", total * 0.05, unit="events/s", minimum=0,
                               maximum=total)
        edges, bars = total - noise, opts.get_int("bars", 4, minimum=1, maximum=64)
        speed = opts.get_float("speed_px_s", 120.0, unit="px/s", minimum=-5000, maximum=5000)
    else:
        noise, edges, bars, speed = total, 0.0, 0, 0.0
    duration_s = opts.get_float("duration_s", 0.0, unit="s", minimum=0)
    burst_ms = opts.get_float("burst_every_ms", 0.0, unit="ms", minimum=0)
    cfg = SyntheticConfig(
        sensor_size=opts.sensor_size,
        edge_rate_hz=edges,
        noise_rate_hz=noise,
        bars=bars,
        bar_speed_px_s=speed,
        hot_pixels=opts.get_int("hot_pixels", 0, minimum=0, maximum=10_000),
        hot_rate_hz=opts.get_float("hot_rate", 1000.0, unit="events/s per pixel", minimum=0),
        burst_interval_us=int(burst_ms * 1000),
        burst_duration_us=int(opts.get_float("burst_ms", 0.5, unit="ms", minimum=0.001) * 1000),
        burst_events=opts.get_int("burst_events", 20_000, minimum=0),
        frames=opts.get_bool("frames", True),
        pattern=opts.get_choice("pattern", ("bars", "checker", "gradient"), pattern),
        imu_rate_hz=opts.get_float("imu_rate", 1000.0, unit="Hz", minimum=0, maximum=8000),
        duration_us=int(duration_s * 1e6) if duration_s else None,
        brightness=opts.get_float("brightness", 1.0, unit="x the drawn light",
                                  minimum=0, maximum=1000),
    )
    return SyntheticScene(cfg, seed=opts.seed)


def _replay(opts: SceneOptions) -> ReplayScene:
    path = opts.get_str("path", "")
    if not path:
        raise MockError("scene 'replay' needs path=FILE.npy (an EVENT_DTYPE array, times in µs)")
    loop = opts.get_bool("loop", False)
    try:
        events = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise MockError(f"cannot load replay events from {path}: {exc}") from None
    if events.dtype != EVENT_DTYPE:
        raise MockError(f"{path} holds dtype {events.dtype}, not EVENT_DTYPE "
                        f"{EVENT_DTYPE.descr}; save the array from evpr_dataset.events")
    try:
        return ReplayScene(events, sensor_size=opts.sensor_size, loop=loop)
    except EventError as exc:
        raise MockError(f"{path}: {exc}") from None


def register_builtin_scenes() -> None:
    """Register ``bars``, ``noise``, ``blank`` and ``replay`` (idempotent)."""
    register_scene("bars", lambda o: _synthetic(o, moving=True, rate=1e6, pattern="bars"),
                   "vertical bars sweeping right: moving edges, noise, frames, IMU",
                   replace=True)
    register_scene("noise", lambda o: _synthetic(o, moving=False, rate=1e5, pattern="gradient"),
                   "background noise only (rate=events/s), gradient frames, IMU at rest",
                   replace=True)
    register_scene("blank", lambda o: _synthetic(o, moving=False, rate=0.0, pattern="checker"),
                   "no events: frames of a checkerboard and the IMU only", replace=True)
    register_scene("replay", _replay, "replay an EVENT_DTYPE .npy file (path=...)",
                   replace=True)

