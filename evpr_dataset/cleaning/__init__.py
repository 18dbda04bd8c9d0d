"""Cleaning: hot pixels, bursts and optional noise filters, streaming over recordings.

Two documented rules (DESIGN §6), each learned over the whole input:

* **hot pixels** — per-pixel event counts; a pixel is hot when its count is strictly
  greater than mean + 5·std of the pixels that fired (or the top N; optionally per
  polarity); written and read as ``hot_pixels.txt``;
* **bursts** — 500 µs bins; a bin is a burst when its count is strictly greater than
  mean + 5·std of all bins, or when more than a given fraction of the pixels fired in it.

Optional: drop the first microseconds and four noise filters — refractory period,
background activity, and dv-processing's fast-decay and k-noise filters (their
semantics are in their docstrings; they run as compiled kernels).

Recordings are cleaned in two streaming passes by :func:`clean_recording` (memory bounded
whatever the length); the same rules run on arrays through :func:`clean_events` and the
per-rule functions.
"""

import os
from pathlib import Path

from evpr_dataset.cleaning._common import CleaningError, CleaningOutputExistsError
from evpr_dataset.cleaning.bursts import (
    Burst,
    BurstRemover,
    BurstRule,
    BurstScanner,
    BurstStats,
    find_bursts,
    remove_bursts,
    scan_bursts,
)
from evpr_dataset.cleaning.denoisers import (
    FastDecayFilter,
    KNoiseFilter,
    fast_decay_filter,
    knoise_filter,
)
from evpr_dataset.cleaning.filters import (
    BackgroundActivityFilter,
    RefractoryFilter,
    background_activity_filter,
    refractory_filter,
)
from evpr_dataset.cleaning.hotpixels import (
    HotPixels,
    PixelCounter,
    PlaneStats,
    detect_hot_pixels,
    find_hot_pixels,
    hot_pixel_mask,
    pixel_counts,
    read_hot_pixels,
    remove_hot_pixels,
    write_hot_pixels,
)
from evpr_dataset.cleaning.options import STAGES, CleanOptions
from evpr_dataset.cleaning.pipeline import (
    METADATA_NAME,
    Cleaner,
    clean_events,
    clean_recording,
)
from evpr_dataset.cleaning.result import CleanResult, Detection
from evpr_dataset.cleaning.statistics import scan

__all__ = [
    "METADATA_NAME",
    "STAGES",
    "BackgroundActivityFilter",
    "Burst",
    "BurstRemover",
    "BurstRule",
    "BurstScanner",
    "BurstStats",
    "CleanOptions",
    "CleanResult",
    "Cleaner",
    "CleaningError",
    "CleaningOutputExistsError",
    "Detection",
    "FastDecayFilter",
    "HotPixels",
    "KNoiseFilter",
    "PixelCounter",
    "PlaneStats",
    "RefractoryFilter",
    "background_activity_filter",
    "clean_events",
    "clean_recording",
    "detect_hot_pixels",
    "fast_decay_filter",
    "find_bursts",
    "find_hot_pixels",
    "hot_pixel_mask",
    "knoise_filter",
    "pixel_counts",
    "read_hot_pixels",
    "refractory_filter",
    "remove_bursts",
    "remove_hot_pixels",
    "scan",
    "scan_bursts",
    "write_hot_pixels",
    "write_report",
]



def write_report(result: CleanResult, directory: str | os.PathLike[str]) -> dict[str, Path]:
    """Write the report of a cleaning run (see :func:`evpr_dataset.cleaning.report.write_report`).

    The report module pulls in matplotlib, so it is imported only when a report is asked for.
    """
    from evpr_dataset.cleaning.report import write_report as _write_report

    return _write_report(result, directory)
