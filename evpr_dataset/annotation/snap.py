"""Snapping a predicted reference time to the frame that looks most like the query's.

A prediction from the pairs (:mod:`.predict`) is seconds off on a long drive: the two drives
crawl, queue and cruise differently between landmarks.  The annotator then finds the place
by eye, comparing the reference's frames with the query's; this does the same comparison
first, over the reference frames within the prediction's uncertainty, so G lands on (or
next to) the frame the annotator would pick.

The comparison is meant to survive a day drive against a sunset drive: each frame is
shrunk, its slow brightness gradient removed (what the light changes) and scaled to unit
energy (what the exposure and the gain change), so the score is the correlation of the
scene's edges.
A weak Gaussian prior around the prediction breaks near-ties toward it, and the snap is
used only when the best frame stands out from the window and no other peak of the window
comes close to it (else the prediction is kept).
"""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from evpr_dataset.annotation.traverse import Traverse, frame_to_uint8

SIZE = (96, 72)
"""Each frame is compared at this size (width, height): details of a street, not noise."""

MAX_WINDOW_US = 8_000_000
"""At most this far either side of the prediction is searched (a few hundred frames)."""

MIN_WINDOW_US = 5_000_000
"""At least this far either side: the uncertainty between two pairs far apart says little of
the stretch between them (a queue, a crawl), and the look-alike search is cheap."""
MIN_CONTRAST = 0.15
"""The best score must beat the window's median by this much (correlation units)."""

CACHED_FRAMES = 2_000
"""Descriptors kept per traverse (27 kB each): the frames around the last few predictions."""

DIP = 0.05
MARGIN = 0.05
"""Another peak (past a dip of :data:`DIP`) within this of the best: ambiguous, no snap."""

_PRIOR = 0.002
"""Score lost per squared uncertainty of distance from the prediction (a tie-breaker)."""


@dataclass(frozen=True)
class Snap:
    """Where the prediction was snapped to: the frame's time, its score and the window's."""

    t_us: int
    score: float
    median: float
    frames: int


def descriptor(img: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """Return the comparison form of one frame: small, flattened, lit evenly, unit energy."""
    grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    small = cv2.resize(grey, SIZE, interpolation=cv2.INTER_AREA).astype(np.float32)
    # Not on a log scale: that would lift the noise of dark (sunset) frames to the level
    # of the scene's edges.
    flat = small - cv2.GaussianBlur(small, (0, 0), 8.0)
    flat -= float(flat.mean())
    norm = float(np.linalg.norm(flat))
    out: npt.NDArray[np.float32] = (flat / norm if norm > 0 else flat).ravel()
    return out


class _Cache:
    """Descriptors by frame time, oldest dropped first; shared by the server's threads."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: OrderedDict[int, npt.NDArray[np.float32]] = OrderedDict()


_CACHES: weakref.WeakKeyDictionary[Traverse, _Cache] = weakref.WeakKeyDictionary()
_CACHES_LOCK = threading.Lock()


def _cache_of(traverse: Traverse) -> _Cache:
    with _CACHES_LOCK:
        cache = _CACHES.get(traverse)
        if cache is None:
            cache = _CACHES[traverse] = _Cache()
        return cache


def frames_between(traverse: Traverse, start_us: int, end_us: int
                   ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
    """Return the times and descriptors of the frames of ``traverse`` in ``[start_us, end_us]``.

    Descriptors already made are reused, so moving the query a frame on (a new
    prediction a frame on) reads only the few reference frames new to the window.
    """
    ft = traverse.frame_times
    lo, hi = int(np.searchsorted(ft, start_us)), int(np.searchsorted(ft, end_us, side="right"))
    times = np.asarray(ft[lo:hi], dtype=np.int64)
    if times.size == 0:
        return times, np.empty((0, SIZE[0] * SIZE[1]), np.float32)
    cache = _cache_of(traverse)
    with cache.lock:
        have = {int(t): cache.items[int(t)] for t in times if int(t) in cache.items}
    missing = [int(t) for t in times if int(t) not in have]
    if missing:
        # One read over the span of the missing frames (they are usually one run at an end).
        for frame in traverse.frames_between(missing[0], missing[-1]):
            if int(frame.t_us) not in have:
                have[int(frame.t_us)] = descriptor(frame_to_uint8(frame))
    with cache.lock:
        for t, d in have.items():
            cache.items[t] = d
            cache.items.move_to_end(t)
        while len(cache.items) > CACHED_FRAMES:
            cache.items.popitem(last=False)
    keep = np.array([int(t) in have for t in times], dtype=bool)
    times = times[keep]
    if times.size == 0:
        return times, np.empty((0, SIZE[0] * SIZE[1]), np.float32)
    return times, np.stack([have[int(t)] for t in times])


def snap(query: Traverse, reference: Traverse, query_t_us: int, predicted_t_us: int,
         uncertainty_us: int) -> Snap | None:
    """Find the reference frame most like the query's at ``query_t_us``, near the prediction.

    Searched within three uncertainties of ``predicted_t_us`` (at least
    :data:`MIN_WINDOW_US`, at most :data:`MAX_WINDOW_US`).  None when either traverse has
    no frames there, or when no frame stands out (:data:`MIN_CONTRAST`).
    """
    if not (query.has_frames and reference.has_frames):
        return None
    qi = query.frame_index_at(query_t_us)
    qt = int(query.frame_times[qi])
    _times, q_desc = frames_between(query, qt, qt)
    if q_desc.shape[0] == 0:
        return None
    half = int(min(max(3 * uncertainty_us, MIN_WINDOW_US), MAX_WINDOW_US))
    times, descs = frames_between(reference, predicted_t_us - half, predicted_t_us + half)
    if times.size < 3:
        return None
    score = descs @ q_desc[0]
    sigma = max(float(uncertainty_us), half / 3.0)
    ranked = score - _PRIOR * ((times - predicted_t_us) / sigma) ** 2
    best = int(np.argmax(ranked))
    median = float(np.median(score))
    if float(score[best]) - median < MIN_CONTRAST or _rival(score, best) > score[best] - MARGIN:
        return None
    return Snap(int(times[best]), float(score[best]), median, int(times.size))


def _rival(score: npt.NDArray[np.float32], best: int) -> float:
    """Return the best score of another peak (past a dip of :data:`DIP` from the best).

    A street of repeating fronts (or the stripes of a test scene) looks alike a period
    apart; then the window has two peaks and the snap could take the wrong one.
    """
    out = -np.inf
    for side in (score[best:], score[: best + 1][::-1]):
        dips = np.minimum.accumulate(side)
        other = side[side - dips > DIP]
        if other.size:
            out = max(out, float(other.max()))
    return float(out)
