"""The DAVIS346 event model: log-intensity change detection with the sensor's flaws.

Per pixel, the simulator keeps the log intensity at which the pixel last fired (its
reference).  Between two rendered images the log intensity is taken to change linearly;
each time it moves one contrast threshold away from the reference an event is due, at
the time the line crosses that level (ESIM-style).  The flaws of a real sensor:

* **per-pixel thresholds**: ON and OFF thresholds drawn once per camera,
  ``threshold * (1 + threshold_sigma * N(0, 1))``;
* **dark current**: intensity is ``log(radiance + dark_radiance)``, so dark pixels
  respond less (night traverses are quieter and noisier);
* **photoreceptor bandwidth**: the log signal is low-pass filtered with the condition's
  ``photoreceptor_hz`` (slow in low light);
* **refractory period**: after an event a pixel stays blind for ``refractory_us``; the
  threshold crossings it misses are lost, the reference still moves with them (the pixel
  is held in reset while blind);
* **background activity**: spurious events at ``ba_rate_hz`` per pixel (a fixed
  per-pixel rate spread, 70 % ON, as leak events are), which do not move the reference;
* **hot pixels**: a few pixels that fire at hundreds of Hz;
* **bursts**: now and then a large share of the array fires within a few hundred µs;
* **flicker** (off by default): a lamp in view, a square patch of pixels that fires ON
  and OFF at twice the mains frequency.

Every event carries a label saying which of these made it (``evpr_dataset.labels.LABELS``;
:meth:`DvsState.step_labelled`), so that noise filters can be scored against the truth.

All of it is vectorised over the pixels that cross a threshold in a step; nothing loops
over events in Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from evpr_dataset.labels import BACKGROUND_ACTIVITY, BURST, FLICKER, HOT_PIXEL, LABELS, SIGNAL
from evpr_dataset.sim._errors import SimError

F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]


_LABEL_BITS = 3  # room for the label codes of evpr_dataset.labels in a sort key

CALIBRATED_DAY_MEV_S: tuple[float, float] = (0.6, 1.6)
"""The event rate (Mev/s, median of 100 ms bins) a DAVIS346 gives driving in daylight at
5–12 m/s, which the default :class:`DvsConfig` reproduces on a day traverse; see the
calibration in :mod:`evpr_dataset.sim`."""


@dataclass(frozen=True)
class DvsConfig:
    """Parameters of the simulated DVS pixel array.

    Thresholds are in natural-log units; ``refractory_us`` in µs; ``dark_radiance`` in
    the renderer's radiance units (a white surface in daylight is 1); ``ba_scale``
    multiplies the condition's background-activity rate; ``hot_pixels`` pixels fire at
    rates drawn from ``hot_rate_hz``; bursts arrive at ``burst_rate_hz`` on average, each
    making ``burst_fraction`` of the pixels fire once within ``burst_us``;
    ``flicker_pixels`` pixels (a square patch, placed by the camera seed; 0: none) fire
    an ON event at the start of each cycle of ``flicker_hz`` and an OFF event half a
    cycle later, each within ``flicker_jitter_us``.
    """

    threshold_on: float = 0.15
    threshold_off: float = 0.15
    threshold_sigma: float = 0.05
    refractory_us: int = 300
    dark_radiance: float = 0.004
    ba_scale: float = 1.0
    hot_pixels: int = 6
    hot_rate_hz: tuple[float, float] = (200.0, 1000.0)
    burst_rate_hz: float = 0.05
    burst_fraction: float = 0.15
    burst_us: int = 300
    flicker_pixels: int = 0
    flicker_hz: float = 100.0
    flicker_jitter_us: int = 200

    def __post_init__(self) -> None:
        for name in ("threshold_on", "threshold_off", "dark_radiance"):
            if not getattr(self, name) > 0:
                raise SimError(f"DVS {name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.threshold_sigma < 0.5:
            raise SimError(
                f"DVS threshold_sigma is a relative spread and must lie in [0, 0.5), got "
                f"{self.threshold_sigma}"
            )
        for name in ("refractory_us", "hot_pixels", "ba_scale", "burst_rate_hz",
                     "flicker_pixels", "flicker_jitter_us"):
            if getattr(self, name) < 0:
                raise SimError(f"DVS {name} must be >= 0, got {getattr(self, name)}")
        lo, hi = self.hot_rate_hz
        if not 0 < lo <= hi:
            raise SimError(f"DVS hot_rate_hz must be a range 0 < low <= high Hz, got {(lo, hi)}")
        if not self.flicker_hz > 0:
            raise SimError(f"DVS flicker_hz must be > 0 Hz, got {self.flicker_hz}")
        if not 0 < self.burst_fraction <= 1 or self.burst_us <= 0:
            raise SimError(
                f"DVS bursts need 0 < burst_fraction <= 1 and burst_us > 0, got "
                f"{self.burst_fraction} and {self.burst_us} µs"
            )


@dataclass(frozen=True)
class SensorFlaws:
    """What a camera gets once, from its camera seed: thresholds and bad pixels.

    ``hot_pixels`` are flat pixel indices (``y * width + x``) with their rates in Hz;
    ``flicker_pixels`` likewise (empty without flicker).
    """

    threshold_on: F32
    threshold_off: F32
    ba_weight: npt.NDArray[np.float64]
    hot_pixels: I64
    hot_rate_hz: npt.NDArray[np.float64]
    flicker_pixels: I64 = field(default_factory=lambda: np.zeros(0, np.int64))


def _flicker_patch(config: DvsConfig, n_pixels: int, width: int | None,
                   rng: np.random.Generator) -> I64:
    """Place a square patch of ``config.flicker_pixels`` pixels (row-major indices)."""
    n = min(config.flicker_pixels, n_pixels)
    if n == 0:
        return np.zeros(0, np.int64)
    w = width or n_pixels
    h = n_pixels // w
    side = min(math.ceil(math.sqrt(n)), w)
    x0 = int(rng.integers(0, w - side + 1))
    y0 = int(rng.integers(0, max(h - math.ceil(n / side), 0) + 1))
    k = np.arange(n)
    return np.sort((y0 + k // side) * w + x0 + k % side).astype(np.int64)


def make_flaws(config: DvsConfig, n_pixels: int, camera_seed: int,
               width: int | None = None) -> SensorFlaws:
    """Draw a camera's per-pixel thresholds, noise weights, hot pixels (and flicker patch).

    ``width`` places the flicker patch (the sensor's width; without it, one row).
    """
    rng = np.random.default_rng([int(camera_seed), 0x445653])
    on = config.threshold_on * (1 + config.threshold_sigma * rng.standard_normal(n_pixels))
    off = config.threshold_off * (1 + config.threshold_sigma * rng.standard_normal(n_pixels))
    floor_on, floor_off = 0.3 * config.threshold_on, 0.3 * config.threshold_off
    ba = rng.lognormal(0.0, 0.5, n_pixels)
    hot = rng.choice(n_pixels, size=min(config.hot_pixels, n_pixels), replace=False)
    rates = rng.uniform(*config.hot_rate_hz, size=hot.size)
    # Drawn last, and only with flicker on: the other flaws of a seed stay as they were.
    flicker = _flicker_patch(config, n_pixels, width, rng)
    return SensorFlaws(
        threshold_on=np.maximum(on, floor_on).astype(np.float32),
        threshold_off=np.maximum(off, floor_off).astype(np.float32),
        ba_weight=np.cumsum(ba / ba.sum()),
        hot_pixels=np.sort(hot).astype(np.int64),
        hot_rate_hz=rates,
        flicker_pixels=flicker,
    )


class DvsState:
    """The pixel array's memory between steps (see the module docstring)."""

    def __init__(self, config: DvsConfig, flaws: SensorFlaws, log_image: F32,
                 rng: np.random.Generator, *, ba_rate_hz: float, photoreceptor_hz: float,
                 start_us: int = 0) -> None:
        self.cfg = config
        self.flaws = flaws
        self.rng = rng
        lg = np.ascontiguousarray(log_image, dtype=np.float32).ravel()
        self.n = lg.size
        # Start with references scattered inside the dead band, as a real array after reset.
        spread = rng.uniform(-0.5, 0.5, self.n).astype(np.float32)
        self.ref = lg + spread * np.minimum(flaws.threshold_on, flaws.threshold_off)
        self.level = lg.copy()
        self.last_us = np.full(self.n, np.iinfo(np.int64).min // 2, dtype=np.int64)
        self.t_us = int(start_us)
        self.ba_rate_hz = ba_rate_hz * config.ba_scale
        self.pr_hz = photoreceptor_hz
        self.thr_min = float(min(flaws.threshold_on.min(), flaws.threshold_off.min()))
        self._pix_bits = max(int(self.n - 1).bit_length(), 1)
        self._buf_a = np.empty(self.n, np.float32)
        self._buf_b = np.empty(self.n, np.float32)
        self._buf_c = np.empty(self.n, np.float32)

    def step(self, log_image: F32, t1_us: int,
             bursts: list[tuple[int, npt.NDArray[np.int64]]] | None = None
             ) -> tuple[I64, I64, npt.NDArray[np.uint8]]:
        """Advance to ``t1_us`` where the scene's log intensity is ``log_image``.

        Returns the events of ``[t, t1_us)`` as ``(t_us, pixel index, polarity)``,
        sorted by time (then pixel).  ``bursts`` lists ``(start_us, pixels)`` of bursts
        starting in this step.
        """
        t, pix, pol, _labels = self.step_labelled(log_image, t1_us, bursts)
        return t, pix, pol

    def step_labelled(self, log_image: F32, t1_us: int,
                      bursts: list[tuple[int, npt.NDArray[np.int64]]] | None = None
                      ) -> tuple[I64, I64, npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
        """:meth:`step`, with each event's label (an index into :data:`LABELS`)."""
        t0 = self.t_us
        dur = t1_us - t0
        if dur <= 0:
            raise SimError(f"DVS steps must move forward in time: {t0} µs to {t1_us} µs")
        target = np.ascontiguousarray(log_image, dtype=np.float32).reshape(-1)
        # Photoreceptor: first-order low-pass with the condition's bandwidth.
        alpha = np.float32(1.0 - math.exp(-2.0 * math.pi * self.pr_hz * dur * 1e-6))
        change = self._buf_a
        np.subtract(target, self.level, out=change)
        change *= alpha
        diff = self._buf_b
        np.subtract(self.level, self.ref, out=diff)
        diff += change
        np.abs(diff, out=self._buf_c)
        cand = np.flatnonzero(self._buf_c >= self.thr_min)
        keys: list[I64] = []
        if cand.size:
            d = diff[cand]
            on = d > 0
            thr = np.where(on, self.flaws.threshold_on[cand], -self.flaws.threshold_off[cand])
            k = (d / thr).astype(np.int64)
            hit = np.flatnonzero(k)
            if hit.size:
                cand, on, thr, k = cand[hit], on[hit], thr[hit], k[hit]
                ref = self.ref[cand]
                slope = change[cand]
                slope = np.where(slope == 0, thr * np.float32(1e-6), slope)
                # When (µs after t0) the first level is crossed, and how far apart the next
                # ones are.  Times stay relative to the step until they are integers: float32
                # holds whole µs only up to 2**24 (16.8 s), so an absolute time in it would
                # be rounded by up to a few µs, even to before the step began (out of order
                # with the previous step's events).  The gap is float64 so that a tiny slope
                # gives a huge gap, not an infinite one (0 * inf would be NaN).
                first = np.minimum(np.maximum((ref + thr - self.level[cand]) / slope, 0.0),
                                   1.0) * dur
                gap = np.maximum(thr.astype(np.float64) / slope * dur, 1e-3)
                self.ref[cand] = ref + k * thr
                rf = self.cfg.refractory_us
                # Refractory period: the first crossing it allows, and every m-th after it.
                ready = (self.last_us[cand] + (rf - t0)) - first
                j0 = np.minimum(np.ceil(np.maximum(ready, 0.0) / gap), k).astype(np.int64)
                m = np.maximum(np.ceil(rf / gap), 1.0).astype(np.int64) if rf else 1
                n_emit = np.where(j0 < k, 1 + (k - 1 - j0) // m, 0)
                total = int(n_emit.sum())
                if total == cand.size:
                    # Every pixel fires once: its first allowed crossing (the common case).
                    te = (first + j0 * gap).astype(np.int64)
                    fired = cand
                    pol = on
                    self.last_us[cand] = te + t0
                elif total:
                    owner = np.repeat(np.arange(cand.size), n_emit)
                    ends = np.cumsum(n_emit)
                    q = np.arange(total) - (ends - n_emit)[owner]
                    mq = m[owner] if isinstance(m, np.ndarray) else m
                    te = (first[owner] + (j0[owner] + q * mq) * gap[owner]).astype(np.int64)
                    fired = cand[owner]
                    pol = on[owner]
                    emitted = n_emit > 0
                    self.last_us[cand[emitted]] = te[ends[emitted] - 1] + t0
                if total:
                    np.minimum(te, dur - 1, out=te)
                    keys.append(self._key(te, fired, pol, SIGNAL))
        self.level += change
        self._noise(t0, dur, keys)
        for start, pix in bursts or ():
            tb = np.clip(start + self.rng.integers(0, self.cfg.burst_us, pix.size), t0, t1_us - 1)
            keys.append(self._key(tb - t0, pix, self.rng.integers(0, 2, pix.size), BURST))
        self._flicker(t0, dur, keys)
        self.t_us = t1_us
        if not keys:
            return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.uint8),
                    np.zeros(0, np.uint8))
        key = np.sort(np.concatenate(keys) if len(keys) > 1 else keys[0])
        labels = (key & ((1 << _LABEL_BITS) - 1)).astype(np.uint8)
        key >>= _LABEL_BITS
        sh = self._pix_bits + 1
        return ((key >> sh) + t0, (key >> 1) & ((1 << self._pix_bits) - 1),
                (key & 1).astype(np.uint8), labels)

    def _key(self, dt: npt.ArrayLike, pix: npt.ArrayLike, pol: npt.ArrayLike,
             label: int) -> I64:
        """Pack (time in the step, pixel, polarity, label) into one sortable int64.

        The label takes the lowest bits, so it orders only events that agree in time,
        pixel and polarity: the events come out in the order they did without labels.
        """
        out = np.asarray(dt, dtype=np.int64) << (self._pix_bits + 1 + _LABEL_BITS)
        out |= np.asarray(pix, dtype=np.int64) << (1 + _LABEL_BITS)
        out |= np.asarray(pol, dtype=np.int64) << _LABEL_BITS
        out |= label
        return out

    def _flicker(self, t0: int, dur: int, keys: list[I64]) -> None:
        """ON at each cycle's start and OFF half a cycle later, on the flicker patch."""
        pix = self.flaws.flicker_pixels
        if pix.size == 0:
            return
        period = 1e6 / self.cfg.flicker_hz
        jitter = max(self.cfg.flicker_jitter_us, 1)
        for pol, phase in ((1, 0.0), (0, 0.5)):
            # Edges at (k + phase)·period; those whose jittered time falls in the step.
            first = math.ceil((t0 - jitter) / period - phase)
            last = math.floor((t0 + dur) / period - phase)
            for k in range(first, last + 1):
                edge = (k + phase) * period
                te = np.floor(edge + self.rng.integers(0, jitter, pix.size)).astype(np.int64)
                sel = (te >= t0) & (te < t0 + dur)
                if sel.any():
                    keys.append(self._key(te[sel] - t0, pix[sel], np.full(int(sel.sum()), pol),
                                          FLICKER))

    def _noise(self, t0: int, dur: int, keys: list[I64]) -> None:
        rng = self.rng
        n_ba = int(rng.poisson(self.ba_rate_hz * self.n * dur * 1e-6))
        if n_ba:
            pix = np.minimum(np.searchsorted(self.flaws.ba_weight, rng.random(n_ba)), self.n - 1)
            keys.append(self._key(rng.integers(0, dur, n_ba), pix, rng.random(n_ba) < 0.7,
                                  BACKGROUND_ACTIVITY))
        hot = self.flaws.hot_pixels
        if hot.size:
            counts = rng.poisson(self.flaws.hot_rate_hz * dur * 1e-6)
            total = int(counts.sum())
            if total:
                keys.append(self._key(rng.integers(0, dur, total), np.repeat(hot, counts),
                                      rng.random(total) < 0.5, HOT_PIXEL))


assert len(LABELS) <= 1 << _LABEL_BITS
