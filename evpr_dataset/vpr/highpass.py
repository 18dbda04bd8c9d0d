"""Scheerlinck's high-pass filter: per window (``highpass``) and over the whole stream.

``highpass`` (:class:`WindowHighPass`) runs the filter over one window's events from a
zero state, so it keeps the window contract of :mod:`evpr_dataset.vpr.reconstruction`;
``highpass_stream`` (:class:`HighPassFilter`) runs it over the whole stream, never reset,
as Scheerlinck et al. (ACCV 2018, ``pure_event_reconstruction``) do, and breaks it
(``window_independent = False``).  Both are registered in
:mod:`evpr_dataset.vpr.reconstruction`, which loads this module when either is asked for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.vpr.reconstruction import (
    FloatImage,
    StreamReconstruction,
    WindowReconstruction,
    pixel_index,
)


@dataclass(frozen=True)
class HighPassConfig:
    """Options of ``highpass`` (Scheerlinck et al., ACCV 2018, ``pure_event_reconstruction``).

    Defaults are those of ``cfg/pure_event_reconstruction.cfg`` in
    ``cedric-scheerlinck/dvs_image_reconstruction``.

    Attributes:
        cutoff_hz: f_c, the global high-pass cut-off (α = 2π·f_c), Hz.
        per_event_decay: β, the extra decay applied at each event of a pixel.
        contrast_on: c_ON, log-intensity step of an ON event.
        contrast_off: c_OFF, log-intensity step of an OFF event (negative).
        skip_border: ignore events with x = 0 or y = 0, as the reference does.
        display_low: the display's lower bound is at most this (before the 0.05 margin).
        display_high: the display's upper bound is at least this (before the margin).

    """

    cutoff_hz: float = 0.06
    per_event_decay: float = 0.06
    contrast_on: float = 0.1
    contrast_off: float = -0.1
    skip_border: bool = True
    display_low: float = 0.3
    display_high: float = 0.7

    def __post_init__(self) -> None:
        if self.cutoff_hz < 0 or self.per_event_decay < 0:
            raise EvalError(
                f"highpass cutoff_hz {self.cutoff_hz} Hz and per_event_decay "
                f"{self.per_event_decay} must not be negative"
            )
        if not self.contrast_on > 0 or not self.contrast_off < 0:
            raise EvalError(
                f"highpass contrasts must be contrast_on > 0 and contrast_off < 0, got "
                f"{self.contrast_on} and {self.contrast_off}"
            )
        if not self.display_low < self.display_high:
            raise EvalError("highpass display_low must be below display_high")


class HighPassFilter(StreamReconstruction):
    """Per-pixel high-pass filter of the whole event stream (``highpass_stream``).

    The filter as the reference runs it: one state over the stream, never reset.  Every
    window set reads the same filter, so it breaks the window contract (see the module
    docstring); :class:`WindowHighPass` (``highpass``) runs it per window instead.

    Per event at pixel x: ``L(x) ← exp(−α·Δt_x − β)·L(x) + c_p`` with Δt_x the time since
    the pixel's last event; read out with the global decay ``L·exp(−α·(t − t_x))`` and
    displayed as ``I = exp(L + ln 1.5) − 1`` between robust bounds (0.5 % of pixels dropped
    at each end, the lower bound at most ``display_low``, the upper at least
    ``display_high``, each widened by 0.05).  The reference low-passes those bounds over
    time; here they are computed per image so an image does not depend on earlier
    read-outs.

    The recursion is evaluated in closed form per batch: for a pixel with events
    ``i = 1..n`` after its state ``L_0`` at ``t_0``,
    ``L_n = L_0·exp(−α(t_n − t_0) − nβ) + Σ c_i·exp(−α(t_n − t_i) − (n − i)β)``,
    every exponent ≤ 0, so there is no per-event loop and no overflow.
    """

    name = "highpass_stream"
    config_type = HighPassConfig

    def __init__(self, config: HighPassConfig, sensor_size: SensorSize) -> None:
        super().__init__(config, sensor_size)
        self.alpha_per_us = 2 * math.pi * config.cutoff_hz * 1e-6
        self.reset()

    def reset(self) -> None:
        """Zero the log-intensity state."""
        width, height = self.sensor_size
        self.log_intensity = np.zeros(width * height, dtype=np.float64)
        self.t_pixel_us = np.zeros(width * height, dtype=np.int64)
        self.t_last_us: int | None = None

    def feed(self, events: EventArray) -> None:
        """Apply the filter to ``events``."""
        if not events.size:
            return
        cfg: HighPassConfig = self.config
        idx = pixel_index(events, self.sensor_size[0])
        order = _stable_argsort(idx)
        if cfg.skip_border:
            # Dropping border events after sorting keeps the order stable and gathers each
            # field once, instead of copying whole event records through a mask.
            order = order.take(np.flatnonzero(((events["x"] > 0) & (events["y"] > 0))[order]))
        t = events["t"]
        self.feed_sorted(idx[order], t[order],
                         np.where(events["p"][order] > 0, cfg.contrast_on, cfg.contrast_off),
                         t_first_us=int(t[0]), t_last_us=int(t[-1]))

    def feed_sorted(self, idx_s: npt.NDArray[np.int64], t_s: npt.NDArray[np.int64],
                    c_s: npt.NDArray[np.float64], *, t_first_us: int, t_last_us: int
                    ) -> None:
        """Apply the filter to events given sorted by pixel, stably (what :meth:`feed` does).

        ``idx_s``, ``t_s`` and ``c_s`` are the pixel index, time and contrast step of the
        events to apply (the border's dropped) in a stable order by pixel; ``t_first_us``
        and ``t_last_us`` the times of the first and last event of the stretch they come
        from, border included.  A stable order stays one on a subset, so overlapping
        windows share one sort (:meth:`WindowHighPass.reconstruct_spans`).
        """
        cfg: HighPassConfig = self.config
        if self.t_last_us is None:
            self.t_pixel_us[:] = t_first_us
        self.t_last_us = t_last_us
        if not idx_s.size:
            return
        starts = np.flatnonzero(np.r_[True, idx_s[1:] != idx_s[:-1]])
        counts = np.diff(np.r_[starts, idx_s.size])
        group = np.repeat(np.arange(starts.size), counts)
        ends = starts + counts - 1
        t_end = t_s[ends]
        a, b = self.alpha_per_us, cfg.per_event_decay
        # terms = c·exp(−α·(t_end − t) − β·(n − i)), evaluated in place: the same
        # operations on the same operands (so the same bits) without five temporaries.
        rank_from_end = ends[group]
        rank_from_end -= np.arange(idx_s.size)  # n - i
        dt = t_end[group]
        dt -= t_s
        terms = dt.astype(np.float64)
        terms *= -a
        decay = rank_from_end.astype(np.float64)
        decay *= b
        terms -= decay
        np.exp(terms, out=terms)
        terms *= c_s
        pix = idx_s[starts]
        old = self.log_intensity[pix] * np.exp(
            -a * (t_end - self.t_pixel_us[pix]).astype(np.float64) - b * counts
        )
        self.log_intensity[pix] = old + np.bincount(group, weights=terms, minlength=pix.size)
        self.t_pixel_us[pix] = t_end

    def image(self, t_us: int) -> FloatImage:
        """Return the displayed image at ``t_us``."""
        width, height = self.sensor_size
        touched = np.flatnonzero(self.log_intensity)
        if 4 * touched.size >= 3 * self.log_intensity.size:
            return self._display(self._intensity(t_us, None)).reshape(height, width)
        # A window's filter touches few pixels: every other one shows exp(0 + ln 1.5) − 1,
        # so the per-pixel work runs on the touched ones plus one untouched stand-in, and
        # the bounds come from order statistics that count the rest (the same numbers as
        # on the full image).
        rest = int(np.argmin(self.log_intensity != 0))
        sel = np.append(touched, rest)
        intensity = self._intensity(t_us, sel)
        shown = self._display(intensity, rest_count=self.log_intensity.size - touched.size)
        img = np.full(self.log_intensity.size, shown[-1], dtype=np.float32)
        img[touched] = shown[:-1]
        return img.reshape(height, width)

    def _intensity(
        self, t_us: int, sel: npt.NDArray[np.intp] | None
    ) -> npt.NDArray[np.float64]:
        """``exp(L·exp(−α(t − t_x)) + ln 1.5) − 1`` of every pixel, or of pixels ``sel``."""
        log_intensity = self.log_intensity if sel is None else self.log_intensity[sel]
        t_pixel = self.t_pixel_us if sel is None else self.t_pixel_us[sel]
        dt = np.maximum(t_us - t_pixel, 0).astype(np.float64)
        log_i = log_intensity * np.exp(-self.alpha_per_us * dt)
        out: npt.NDArray[np.float64] = np.exp(log_i + math.log(1.5)) - 1.0
        return out

    def _display(
        self, intensity: npt.NDArray[np.float64], rest_count: int = 0
    ) -> npt.NDArray[np.float32]:
        """Scale to the display bounds; ``rest_count`` more pixels equal ``intensity[-1]``."""
        cfg: HighPassConfig = self.config
        if rest_count:
            lo, hi = _quantiles_with_rest(intensity[:-1], intensity[-1:], rest_count,
                                          (0.005, 0.995))
        else:
            lo, hi = np.quantile(intensity, [0.005, 0.995])
        lo = min(float(lo), cfg.display_low) - 0.05
        hi = max(float(hi), cfg.display_high) + 0.05
        img = np.clip((intensity - lo) / (hi - lo), 0.0, 1.0)
        return img.astype(np.float32)


def _stable_argsort(idx: npt.NDArray[np.int64]) -> npt.NDArray[np.intp]:
    """``np.argsort(idx, kind="stable")`` of pixel indices below 2³², in two radix passes.

    A stable order is unique, so this is the same permutation; numpy radix-sorts 16-bit
    keys in linear time, where 64-bit keys go through a merge sort.
    """
    if idx.size and int(idx.max()) >= 1 << 32:
        return np.argsort(idx, kind="stable")
    low = np.argsort((idx & 0xFFFF).astype(np.uint16), kind="stable")
    high = np.argsort((idx[low] >> 16).astype(np.uint16), kind="stable")
    out: npt.NDArray[np.intp] = low[high]
    return out


def _quantiles_with_rest(
    values: npt.NDArray[np.float64], rest: npt.NDArray[np.float64], rest_count: int,
    qs: tuple[float, ...],
) -> list[float]:
    """``np.quantile`` (linear) of ``values`` joined with ``rest_count`` copies of ``rest[0]``.

    The order statistics are picked from ``values`` alone; numpy then interpolates
    between each pair exactly as it does on the full array (the fraction ``(n − 1)·q``
    minus its floor is the same, and the interpolation is numpy's own).
    """
    c = float(rest[0])
    below = values[values < c]
    above = values[values > c]
    equal = rest_count + int(values.size - below.size - above.size)
    n = values.size + rest_count

    plan = []
    for q in qs:
        virtual = np.float64(n - 1) * np.float64(q)
        prev = int(np.floor(virtual))
        plan.append((prev, min(prev + 1, n - 1), float(virtual - np.floor(virtual))))
    ks = sorted({k for prev, nxt, _ in plan for k in (prev, nxt)})
    # One partition per side for all the order statistics asked of it.
    low_ks = [k for k in ks if k < below.size]
    high_ks = [k - below.size - equal for k in ks if k >= below.size + equal]
    low = np.partition(below, low_ks) if low_ks else below
    high = np.partition(above, high_ks) if high_ks else above

    def kth(k: int) -> float:
        if k < below.size:
            return float(low[k])
        if k < below.size + equal:
            return c
        return float(high[k - below.size - equal])

    return [float(np.quantile(np.array([kth(prev), kth(nxt)], dtype=np.float64), gamma))
            for prev, nxt, gamma in plan]


class WindowHighPass(WindowReconstruction):
    """The high-pass filter of :class:`HighPassFilter` run over one window's events only.

    Each window starts from the zero log-intensity state (mid-grey: ``exp(ln 1.5) − 1 =
    0.5``) and is read out at its last event, so its image depends on its own events
    alone, as the window contract asks.  Within a window of tens of ms the global decay
    (``cutoff_hz`` 0.06 Hz) barely acts; the per-event decay β bounds how much a pixel's
    burst of events can add up.
    """

    name = "highpass"
    config_type = HighPassConfig
    version = 2  # 1 was the stream filter, now ``highpass_stream``

    def __init__(self, config: HighPassConfig, sensor_size: SensorSize) -> None:
        super().__init__(config, sensor_size)
        self._filter = HighPassFilter(config, sensor_size)

    def reconstruct(self, events: EventArray) -> FloatImage:
        """High-pass image of ``events`` from a zero state, at the last event's time."""
        self._filter.reset()
        self._filter.feed(events)
        t_us = int(events["t"][-1]) if events.size else 0
        return self._filter.image(t_us)

    def reconstruct_spans(self, events: EventArray, spans: Sequence[tuple[int, int]]
                          ) -> list[FloatImage]:
        """Images of the windows ``events[lo:hi]``, their events sorted by pixel once.

        The sort of a window's events by pixel is most of the filter's cost that does
        not depend on the window; the stable sort of the whole stretch, cut to a window,
        is that window's own stable sort, so every image equals :meth:`reconstruct`'s.
        """
        if len(spans) < 2:
            return [self.reconstruct(events[lo:hi]) for lo, hi in spans]
        filt = self._filter
        cfg: HighPassConfig = self.config
        t = events["t"]
        idx = pixel_index(events, self.sensor_size[0])
        order = _stable_argsort(idx)
        if cfg.skip_border:
            order = order.take(np.flatnonzero(((events["x"] > 0) & (events["y"] > 0))[order]))
        # The stretch's fields in pixel order, once: each window then takes its events
        # in order instead of reading them scattered over the stretch.
        idx_u, t_u = idx[order], t[order]
        c_u = np.where(events["p"][order] > 0, cfg.contrast_on, cfg.contrast_off)
        # Each event's piece of the stretch between window bounds, as one byte: a window
        # is a run of pieces, picked by comparing bytes instead of event indices.
        bounds = np.unique(np.array([0, events.size, *(b for sp in spans for b in sp)]))
        piece: npt.NDArray[Any] = np.repeat(
            np.arange(bounds.size - 1, dtype=np.uint8 if bounds.size <= 256 else np.int64),
            np.diff(bounds))[order]
        images = []
        for lo, hi in spans:
            if hi <= lo:
                images.append(self.reconstruct(events[lo:hi]))
                continue
            first, stop = int(np.searchsorted(bounds, lo)), int(np.searchsorted(bounds, hi))
            # Indices, then three in-order takes: a boolean pick per array costs several
            # times more (its branches follow the mask's pattern).
            keep = np.flatnonzero((piece >= first) & (piece < stop))
            filt.reset()
            filt.feed_sorted(idx_u.take(keep), t_u.take(keep), c_u.take(keep),
                             t_first_us=int(t[lo]), t_last_us=int(t[hi - 1]))
            images.append(filt.image(int(t[hi - 1])))
        return images
