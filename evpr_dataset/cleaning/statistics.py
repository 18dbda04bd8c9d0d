"""Pass 1 of cleaning: the statistics over a whole input, and when cleaning needs none.

Hot-pixel detection and burst removal judge each event against the whole recording
(DESIGN §6), so they need a pass over every event before the cleaning pass
(:func:`scan`, :func:`scan_recording`).  Without them (no hot pixels, or hot pixels read
from a file, and no bursts) nothing the cleaning pass decides depends on such a
statistic: :func:`needs_pass_one` says so, :func:`extent_detection` then takes the
first and last event times from the recording's two ends, and the per-pixel counts of
the input are tallied during the cleaning pass itself (:class:`CellTally`).  Both ways
give the same output and the same account.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from evpr_dataset.cleaning._common import CleaningError, check_sensor_size
from evpr_dataset.cleaning.bursts import BurstScanner, bin_counts
from evpr_dataset.cleaning.hotpixels import (
    HotPixels,
    PixelCounter,
    check_pixels,
    detect_hot_pixels,
    plane_counts_of_words,
)
from evpr_dataset.cleaning.options import CleanOptions
from evpr_dataset.cleaning.result import Detection
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.progress import track
from evpr_dataset.recording import RecordingReader

DEFAULT_BATCH_US = 100_000

_T = TypeVar("_T")


def needs_pass_one(options: CleanOptions) -> bool:
    """Whether cleaning with ``options`` needs statistics over the whole input first.

    Hot-pixel detection and burst removal do; hot pixels read from a file, the first
    seconds and the noise filters do not.
    """
    detect_hot = options.hot_pixels and options.hot_pixels_file is None
    return detect_hot or options.bursts


def extent_detection(reader: RecordingReader, options: CleanOptions,
                     hot_pixels: HotPixels | None, total: int) -> Detection:
    """Return what cleaning without pass 1 starts from: the extent of ``reader``'s events.

    The counts are left at zero (the cleaning pass tallies them); the hot pixels are
    those of the file (their counts filled in at the end), or none.
    """
    size = reader.sensor_size
    extent = reader.event_time_range()
    if extent is None:
        return detection(size, options, PixelCounter(size), None, 0, None, None, hot_pixels)
    width, height = size
    hot = hot_pixels if options.hot_pixels and hot_pixels is not None else HotPixels()
    return Detection(size, total, extent[0], extent[1],
                     np.zeros((2, height, width), dtype=np.int64), hot, None)


class CellTally:
    """Per-(polarity, row, column) event counts, added to from several threads at once.

    Each thread counts into an image of its own (no lock per chunk, no image allocated
    per chunk); :meth:`total` sums them.  The counts are those of
    :func:`~evpr_dataset.cleaning.hotpixels.plane_counts_of_words`.
    """

    def __init__(self, sensor_size: SensorSize) -> None:
        self._size = check_sensor_size(sensor_size)
        self._local = threading.local()
        self._images: list[npt.NDArray[np.int64]] = []
        self._lock = threading.Lock()

    def image(self) -> npt.NDArray[np.int64]:
        """Return the calling thread's flat ``(2, H, W)`` image, for a kernel to count into."""
        image: npt.NDArray[np.int64] | None = getattr(self._local, "image", None)
        if image is None:
            width, height = self._size
            image = np.zeros(2 * width * height, dtype=np.int64)
            self._local.image = image
            with self._lock:
                self._images.append(image)
        return image

    def add(self, data: npt.NDArray[np.uint32]) -> None:
        """Count ``libcaer`` data words; raise :class:`CleaningError` for one off the sensor."""
        from evpr_dataset.cleaning._kernels import count_cells

        width, height = self._size
        x_max, y_max = count_cells(np.ascontiguousarray(data), self.image(), width, height)
        check_pixels(int(x_max), int(y_max), self._size)

    def total(self) -> npt.NDArray[np.int64]:
        """Return the counts so far, ``(2, H, W)`` (call when no thread adds any more)."""
        width, height = self._size
        out = np.zeros(2 * width * height, dtype=np.int64)
        with self._lock:
            for image in self._images:
                out += image
        return out.reshape(2, height, width)


def scan(
    batches: Iterable[EventArray], sensor_size: SensorSize, options: CleanOptions | None = None,
    *, hot_pixels: HotPixels | None = None,
) -> Detection:
    """Pass 1: learn per-pixel counts, hot pixels and bin statistics from time-ordered batches.

    ``hot_pixels`` (e.g. from :func:`read_hot_pixels`) replaces hot-pixel detection.
    """
    opts = options if options is not None else CleanOptions()
    size = check_sensor_size(sensor_size)
    counter = PixelCounter(size)
    bursts = BurstScanner(size, opts.burst_rule) if opts.bursts else None
    n = 0
    first: int | None = None
    last: int | None = None
    for batch in batches:
        if batch.size == 0:
            continue
        t_first = int(batch["t"][0])
        if last is not None and t_first < last:
            raise CleaningError(
                f"events are out of time order: a batch starts at t={t_first} µs after "
                f"t={last} µs; sort the events by t"
            )
        counter.add(batch)
        if bursts is not None:
            bursts.add(batch)
        n += int(batch.size)
        first = t_first if first is None else first
        last = int(batch["t"][-1])
    return detection(size, opts, counter, bursts, n, first, last, hot_pixels)


def detection(
    size: SensorSize, opts: CleanOptions, counter: PixelCounter, bursts: BurstScanner | None,
    n: int, first: int | None, last: int | None, hot_pixels: HotPixels | None,
) -> Detection:
    """Finish pass 1: decide the hot pixels and the bin statistics."""
    if first is None or last is None:
        raise CleaningError(
            "the input holds no events, so there is nothing to clean and no statistics to "
            "learn; check that the right recording was given"
        )
    counts = counter.counts
    if not opts.hot_pixels:
        hot = HotPixels()
    elif hot_pixels is not None:
        hot = hot_pixels.with_counts(counts)
    else:
        hot = detect_hot_pixels(counts if opts.hot_per_polarity else counts.sum(axis=0),
                                k=opts.hot_k, top_n=opts.hot_top_n)
    return Detection(size, n, first, last, counts, hot,
                     None if bursts is None else bursts.finish())


def progress_of(
    items: Iterable[_T], total: int, desc: str, enabled: bool | None,
    size: Callable[[_T], int],
) -> Iterator[_T]:
    """Yield the items, counting their ``size`` (events) as progress."""
    return track(items, desc, total=total, unit="ev", unit_scale=True, enabled=enabled,
                 size=size)


def scan_recording(
    reader: RecordingReader, opts: CleanOptions, hot_pixels: HotPixels | None,
    total: int, progress: bool | None, batch_us: int = DEFAULT_BATCH_US,
) -> Detection:
    """Pass 1 over a recording.

    Counting needs only each event's pixel, polarity and time, so the reader's worker
    threads count the stored words chunk by chunk and no event array is built; the
    active-pixel burst rule needs the events themselves and takes the general path.
    """
    size = reader.sensor_size
    pass_1 = f"pass 1/2 over {reader.path.name} (statistics)"
    if opts.bursts and opts.burst_rule.active_fraction is not None:
        batches = reader.iter_events(batch_us=batch_us)
        return scan(progress_of(batches, total, pass_1, progress, len), size, opts,
                    hot_pixels=hot_pixels)
    counter = PixelCounter(size)
    bin_us = opts.burst_bin_us
    origin: int | None = None
    if opts.bursts:
        # Bins start at the first event; knowing it up front lets the workers count them.
        firsts = reader.map_event_chunks(lambda t, _data: int(t[0]))
        try:
            origin = next(firsts, None)
        finally:
            firsts.close()  # stop reading ahead
    bursts = (None if origin is None
              else BurstScanner(size, opts.burst_rule, origin_us=origin))

    def count(
        t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> tuple[int, int, int, npt.NDArray[np.int64], tuple[int, npt.NDArray[np.int64]] | None]:
        bins = None if origin is None else bin_counts(t, origin, bin_us)
        return int(t[0]), int(t[-1]), int(t.size), plane_counts_of_words(data, size), bins

    n = 0
    first: int | None = None
    last: int | None = None
    chunks = reader.map_event_chunks(count)
    for t_first, t_last, size_n, counts, bins in progress_of(chunks, total, pass_1,
                                                           progress, lambda c: c[2]):
        counter.add_counts(counts)
        if bursts is not None and bins is not None:
            bursts.add_bin_counts(*bins)
        n += size_n
        first = t_first if first is None else first
        last = t_last
    return detection(size, opts, counter, bursts, n, first, last, hot_pixels)
