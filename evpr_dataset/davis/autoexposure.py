"""APS auto-exposure that rides along a capture, in the manner of libcaer and rpg_dvs_ros.

:class:`AutoExposure` is a :class:`~evpr_dataset.davis.capture.CaptureObserver`: it looks
at every APS frame the capture writes and moves the camera's exposure register towards
a target mean intensity, a bounded step per frame, as libcaer's auto-exposure and the RPG
driver's controller do (reference §6.7, ecosystem §1.5).  The rule, per frame:

1. only a frame exposed with the exposure last set counts: the FPGA takes a new value up
   between frames and the host sees frames late, so frames still exposed with the old
   value are skipped (libcaer does the same);
2. the frame's mean intensity (a share of the ADC's range, on every ``stride``-th pixel)
   is compared with ``target``; inside ``tolerance`` (a ratio) nothing changes;
3. otherwise the exposure is multiplied by ``(target / mean) ** gain``, at most by
   ``max_step`` either way, and kept within ``[min_us, max_us]``.

Light gathered grows with the exposure, so on an unsaturated image one step removes the
share ``gain`` of the error (in log terms) and the next frames approach the target from
one side: with ``gain < 1`` the controller never overshoots, hence never oscillates.  A
saturated or black image shows less than the true error, so the steps are smaller than
needed and still from the same side; ``max_step`` bounds a step when the image says
almost nothing (all black), and is the step an all-white frame gets.  With the
defaults a 4x change of brightness settles within 6 counted frames (the tests show it).

What it did is recorded: each frame's exposure is in the recording already (its exposure
record, ``/dvs/exposure``), and every change of the register, with the frame that caused
it, goes into the ``evpr.autoexposure`` metadata record when the capture ends.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis.capture import RecordingSink
from evpr_dataset.davis.config import EXPOSURE_US_RANGE
from evpr_dataset.davis.device import Davis346
from evpr_dataset.davis.errors import DeviceConfigError
from evpr_dataset.events import EventArray
from evpr_dataset.samples import Frame

AUTOEXPOSURE_METADATA = "evpr.autoexposure"
"""Metadata record with the controller's settings and every exposure change it made."""
MAX_RECORDED_CHANGES = 20_000
"""Changes kept in the metadata (about 13 minutes of a change every frame at 25 fps);
later ones are counted only."""
_ADC_TOP = 1023
_SATURATED = 0.98
"""A frame this bright (mean share of the ADC range) is taken as all white."""
_FRAME_ENCODINGS = ("mono16", "bayer_rggb16")
"""Frames the camera delivers: 10-bit values in the top bits of uint16."""


@dataclass(frozen=True)
class AutoExposureSettings:
    """How :class:`AutoExposure` steers (see the module docstring).

    ``max_us`` None: the camera's frame interval (a longer exposure would slow the frame
    rate), or 100 ms when it has none.
    """

    target: float = 0.5
    tolerance: float = 0.08
    gain: float = 0.7
    max_step: float = 2.0
    min_us: int = 10
    max_us: int | None = None
    stride: int = 4

    def __post_init__(self) -> None:
        lo, hi = EXPOSURE_US_RANGE
        checks = (
            ("target", 0.05 <= self.target <= 0.95, "a share of the ADC range, 0.05..0.95"),
            ("tolerance", 0 < self.tolerance < 1, "a ratio, 0..1 (0.08 = within 8 %)"),
            ("gain", 0 < self.gain <= 1, "0..1 of the error corrected per frame"),
            ("max_step", 1 < self.max_step <= 16, "a factor, 1..16"),
            ("min_us", isinstance(self.min_us, int) and lo <= self.min_us <= hi,
             f"µs, {lo}..{hi}"),
            ("max_us", self.max_us is None or (isinstance(self.max_us, int)
                                               and self.min_us <= self.max_us <= hi),
             f"µs, min_us..{hi}"),
            ("stride", isinstance(self.stride, int) and 1 <= self.stride <= 64, "1..64"),
        )
        for name, ok, what in checks:
            if not ok:
                raise DeviceConfigError(f"auto-exposure {name} = {getattr(self, name)!r} is "
                                        f"out of range; use {what}")


def frame_mean(image: npt.NDArray[np.generic], stride: int = 1) -> float:
    """Mean intensity of a camera frame as a share of the ADC's range (0..1)."""
    sample = np.asarray(image)[::stride, ::stride]
    # A uint16 sum of a full frame overflows: sum in 64 bits, then drop the 6 low bits.
    return float(sample.mean(dtype=np.float64)) / 64.0 / _ADC_TOP


class AutoExposure:
    """Steer the APS exposure towards a target mean intensity during :func:`capture`.

    Use: ``capture(cam, rec, observers=[AutoExposure(cam)])``.  Errors (a camera that
    refuses the write) are counted and end the steering, never the recording.
    """

    def __init__(self, device: Davis346, settings: AutoExposureSettings | None = None) -> None:
        self.settings = settings or AutoExposureSettings()
        self.device = device
        config = device.config
        interval = config.frame_interval_us if config is not None else 0
        self.max_us = self.settings.max_us or (interval if interval > 0 else 100_000)
        self.max_us = max(self.max_us, self.settings.min_us)
        self.exposure_us: int | None = config.exposure_us if config is not None else None
        self.initial_exposure_us = self.exposure_us
        self.changes: list[dict[str, Any]] = []
        self.changes_total = 0
        self.frames_seen = 0
        self.frames_used = 0
        self.errors = 0
        self.first_error: str | None = None
        self._waiting_for: int | None = None

    def on_batch(self, device: Davis346, events: EventArray, frames: tuple[Frame, ...],
                 imu: npt.NDArray[np.void]) -> None:
        """Look at each new frame; set a new exposure where it is off target."""
        if self.first_error is not None:
            return
        for frame in frames:
            try:
                self._frame(device, frame)
            except Exception as exc:  # the recording goes on without steering
                self.errors += 1
                self.first_error = f"{type(exc).__name__}: {exc}"
                return

    def poll(self, sink: RecordingSink) -> None:
        """Nothing to write while recording (the changes go into the metadata at the end)."""

    def finish(self, sink: RecordingSink) -> None:
        """Write the ``evpr.autoexposure`` metadata record."""
        sink.set_metadata(AUTOEXPOSURE_METADATA, self.summary())

    def summary(self) -> dict[str, Any]:
        """Return the settings, what the controller saw and each change it made (JSON-ready)."""
        return {"settings": {**asdict(self.settings), "max_us": self.max_us},
                "initial_exposure_us": self.initial_exposure_us,
                "final_exposure_us": self.exposure_us, "frames_seen": self.frames_seen,
                "frames_used": self.frames_used, "changes_total": self.changes_total,
                "changes": list(self.changes),
                "changes_not_listed": self.changes_total - len(self.changes),
                "errors": self.errors, "first_error": self.first_error}

    def _frame(self, device: Davis346, frame: Frame) -> None:
        self.frames_seen += 1
        if frame.encoding not in _FRAME_ENCODINGS:
            return
        if self.exposure_us is None:
            self.exposure_us = frame.exposure_us
        wanted = self._waiting_for
        if wanted is not None:
            # Exposure markers are µs timestamps: allow for their rounding.
            if abs(frame.exposure_us - wanted) > max(2, wanted // 100):
                return  # exposed before the new value was taken up
            self._waiting_for = None
        self.frames_used += 1
        mean = frame_mean(frame.image, self.settings.stride)
        new = self.next_exposure(self.exposure_us, mean)
        if new == self.exposure_us:
            return
        actual = device.set_exposure(new)
        self.changes_total += 1
        if len(self.changes) < MAX_RECORDED_CHANGES:
            self.changes.append({"frame_index": frame.index, "frame_t_us": frame.t_us,
                                 "mean": round(mean, 4), "from_us": self.exposure_us,
                                 "to_us": actual})
        self.exposure_us = actual
        self._waiting_for = actual

    def next_exposure(self, exposure_us: int, mean: float) -> int:
        """Return the exposure to set after a frame of ``mean`` intensity at ``exposure_us``."""
        s = self.settings
        limit = math.log(s.max_step)
        if mean >= _SATURATED:
            # All white says only "too bright", not by how much: the largest step down.
            return int(min(self.max_us, max(s.min_us, round(exposure_us / s.max_step))))
        level = max(mean, 0.5 / _ADC_TOP)  # a black frame: as dark as the ADC can tell
        error = math.log(s.target / level)
        if abs(error) <= math.log1p(s.tolerance):
            return exposure_us
        step = min(limit, max(-limit, s.gain * error))
        new = round(exposure_us * math.exp(step))
        return int(min(self.max_us, max(s.min_us, new)))
