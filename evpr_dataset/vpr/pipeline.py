"""One traverse to place descriptors, per window set: windows → reconstruction → descriptor.

:func:`describe_traverse` is the entry point the evaluation calls for each traverse.  Its
steps, each cached and resumable when ``cache_dir`` is given (:mod:`evpr_dataset.vpr.cache`):

1. index the windows of every window set in one streaming pass over the recording;
2. align each place time to the window holding the event closest to it;
3. reconstruct an image for each place's window (how much of the stream that reads depends
   on the method: see :mod:`evpr_dataset.vpr.reconstruction`; a window-local method reads
   the place windows of every window set in one pass, a stream filter such as
   ``highpass_stream`` every event up to the last place, once), as uint8;
4. describe those images a batch at a time as they come (the cache keeps them when it is a
   file, so that an interrupted run resumes; in memory only one batch is held).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError
from evpr_dataset.progress import Progress
from evpr_dataset.recording import RecordingReader
from evpr_dataset.vpr._common import stable_hash
from evpr_dataset.vpr.cache import FeatureCache, places_hash
from evpr_dataset.vpr.descriptors import (
    Descriptor,
    descriptor_names,
    make_descriptor,
)
from evpr_dataset.vpr.reconstruction import (
    FloatImage,
    Reconstruction,
    StreamReconstruction,
    WindowReconstruction,
    make_reconstruction,
    reconstruct_windows,
    reconstruction_names,
    stream_images,
    window_images,
)
from evpr_dataset.vpr.windows import (
    PAPER_WINDOWS,
    EventSource,
    WindowSpec,
    WindowTable,
    align_places,
    build_window_tables,
    parse_windows,
)

__all__ = [
    "PAPER_WINDOWS",
    "WindowSpec",
    "describe_source",
    "describe_traverse",
    "descriptor_names",
    "reconstruction_names",
    "to_uint8",
]

_DESCRIBE_BATCH = 32


def to_uint8(image: FloatImage) -> npt.NDArray[np.uint8]:
    """``floor(255·x)`` of an image in [0, 1], as rpg_e2vid's ``IntensityRescaler`` stores it."""
    out: npt.NDArray[np.uint8] = (np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
    return out


def describe_traverse(
    recording: str | os.PathLike[str],
    place_times_us: np.ndarray,
    *,
    windows: Sequence[WindowSpec],
    reconstruction: str = "highpass",
    reconstruction_config: Mapping[str, Any] | None = None,
    descriptor: str = "sad",
    descriptor_config: Mapping[str, Any] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
) -> dict[str, np.ndarray]:
    """Describe the places of one traverse for each window set.

    Args:
        recording: the traverse's ``.mcap`` recording.
        place_times_us: int64 µs since the Unix epoch, one per place (any order).
        windows: the window sets, e.g. :data:`~evpr_dataset.vpr.windows.PAPER_WINDOWS`.
        reconstruction: a name from :func:`reconstruction_names`.
        reconstruction_config: its options (unknown names and bad values are refused).
        descriptor: a name from :func:`descriptor_names`.
        descriptor_config: its options.
        cache_dir: folder of the HDF5 cache (one file per traverse); None keeps nothing.
        progress: show progress (False: none; otherwise a bar on a terminal, a line now
            and then elsewhere: :mod:`evpr_dataset.progress`).

    Returns:
        ``WindowSpec.name -> (n_places, d)`` float32 descriptors, rows in the order of
        ``place_times_us``.

    Raises:
        EvalError: unknown method or option, a recording shorter than a window, a
            recording without events, or a torch-only method without torch.
        RecordingError: the recording cannot be read.

    """
    with RecordingReader(recording) as reader:
        if not reader.has("events"):
            raise EvalError(f"recording {os.fspath(recording)} has no events channel")
        summary = reader.summary()
        fingerprint = {
            "name": Path(recording).name, "bytes": summary.file_bytes,
            "start_us": summary.start_us, "end_us": summary.end_us, "events": summary.events,
        }
        cache_path = None
        if cache_dir is not None:
            stem = Path(recording).stem
            cache_path = Path(cache_dir) / f"{stem}-{stable_hash(fingerprint, 12)}.h5"
        name = Path(recording).name
        reconstruction_config = color_filter_config(reconstruction_config, reader)
        with Progress(f"describing {name}: {len(windows)} window sets at "
                      f"{np.asarray(place_times_us).size} places", enabled=progress,
                      announce=True):
            return describe_source(
                reader, place_times_us, windows=windows, reconstruction=reconstruction,
                reconstruction_config=reconstruction_config, descriptor=descriptor,
                descriptor_config=descriptor_config, cache_path=cache_path,
                fingerprint=fingerprint, progress=progress, total_events=summary.events,
            )


def color_filter_config(config: Mapping[str, Any] | None, reader: RecordingReader
                       ) -> Mapping[str, Any] | None:
    """Fill a colour reconstruction's unset ``color_filter`` from the recording's metadata."""
    if not config or not config.get("color") or config.get("color_filter") is not None:
        return config
    layout = reader.color_filter
    if layout is None:
        return config  # not recorded: the method assumes the DAVIS346 colour's RGBG
    if not layout.is_color:
        raise EvalError(
            f"recording {reader.path} was made with a mono camera (color_filter 'mono'); "
            "colour reconstruction needs a colour DAVIS346: set color: false")
    return {**config, "color_filter": layout.name}


def describe_source(
    source: EventSource,
    place_times_us: np.ndarray,
    *,
    windows: Sequence[WindowSpec],
    reconstruction: str = "highpass",
    reconstruction_config: Mapping[str, Any] | None = None,
    descriptor: str = "sad",
    descriptor_config: Mapping[str, Any] | None = None,
    cache_path: str | os.PathLike[str] | None = None,
    fingerprint: dict[str, Any] | None = None,
    progress: bool = True,
    total_events: int | None = None,
    tables: Mapping[str, WindowTable] | None = None,
) -> dict[str, np.ndarray]:
    """:func:`describe_traverse` over any :class:`~evpr_dataset.vpr.windows.EventSource`.

    ``cache_path`` names the cache file itself (None: in memory); ``fingerprint``
    identifies the stream in it; ``total_events`` (when known) lets the progress of
    indexing the windows show a percentage.  ``tables`` gives window tables indexed
    before (by window set name; a cluster indexes a traverse once for all its tasks);
    the window sets it lacks are indexed here.
    """
    specs = parse_windows(windows)
    places = _check_places(place_times_us)
    sensor = source.sensor_size
    if sensor[0] <= 0 or sensor[1] <= 0:
        raise EvalError(f"the recording's sensor size {sensor} is unknown; it has no events")
    method = make_reconstruction(reconstruction, reconstruction_config, sensor_size=sensor)
    desc = make_descriptor(descriptor, descriptor_config, image_size=sensor)
    with FeatureCache(cache_path, fingerprint or {"source": "memory"}) as cache:
        given = dict(tables or {})
        for spec in specs:
            if spec.name in given:
                cache.store_table(given[spec.name])
        tables = _tables(cache, source, specs, progress, total_events)
        p_hash = places_hash(places)
        sets = [_PlaceSet(cache, tables[spec.name], places, p_hash, method, desc)
                for spec in specs]
        todo = [s for s in sets if not s.descriptors.complete]
        if isinstance(method, StreamReconstruction):
            _stream_images(method, source, todo, progress)
        elif isinstance(method, WindowReconstruction):
            _local_images(method, source, todo, progress)
        else:
            for place_set in todo:
                _window_images(method, source, place_set, progress)
        for place_set in todo:
            place_set.describe_batch()
            _describe(place_set, desc, progress)
        cache.flush()
        return {s.table.spec.name: s.descriptors.read() for s in sets}


def _check_places(place_times_us: Any) -> npt.NDArray[np.int64]:
    a = np.asarray(place_times_us)
    if a.ndim != 1 or (a.size and not np.issubdtype(a.dtype, np.integer)):
        raise EvalError(
            f"place_times_us must be a 1-D array of integer µs since the Unix epoch, got "
            f"dtype {a.dtype} and shape {a.shape}; convert seconds with "
            "np.round(t_s * 1e6).astype(np.int64)"
        )
    return a.astype(np.int64)


def _tables(
    cache: FeatureCache, source: EventSource, specs: Sequence[WindowSpec], progress: bool,
    total_events: int | None,
) -> dict[str, WindowTable]:
    tables: dict[str, WindowTable] = {}
    missing = []
    for spec in specs:
        stored = cache.load_table(spec)
        if stored is None:
            missing.append(spec)
        else:
            tables[spec.name] = stored
    if missing:
        with Progress("indexing windows", total=total_events or None, unit="ev",
                      unit_scale=True, enabled=progress) as bar:
            built = build_window_tables(source, missing, progress=bar)
        for table in built.values():
            cache.store_table(table)
        tables.update(built)
    return tables


class _PlaceSet:
    """The cached images and descriptors of one window set at the places.

    Images are described as they arrive, a batch at a time, so only one batch of them is
    held in memory; they are written to the cache only when it is a file (to resume from),
    since an in-memory cache would only hold every image of the traverse until the end.
    """

    def __init__(
        self, cache: FeatureCache, table: WindowTable, places: npt.NDArray[np.int64],
        p_hash: str, method: Reconstruction, desc: Descriptor,
    ) -> None:
        spec = table.spec
        n = places.size
        width, height = method.sensor_size
        method_key = f"{method.name}-{method.config_hash()}"
        self.table = table
        self.desc = desc
        self.keep_images = cache.path is not None
        self.descriptors = cache.descriptors(
            method_key, spec, p_hash, f"{desc.name}-{desc.config_hash()}", n, desc.dim,
            {"descriptor": desc.cache_key()})
        shape = (height, width) if method.channels == 1 else (height, width, method.channels)
        self.images = cache.images(method_key, spec, p_hash, n, shape,
                                   {"reconstruction": method.cache_key(),
                                    "window_set": spec.name})
        self.window = align_places(table, places)
        self.images.set_column("window", self.window)
        self._described = self.descriptors.done
        self._batch: list[tuple[npt.NDArray[np.int64], npt.NDArray[np.uint8]]] = []

    def pending(self) -> dict[int, list[int]]:
        """Places still without an image, by window."""
        by_window: dict[int, list[int]] = {}
        for i in np.flatnonzero(~self.images.done & ~self._described).tolist():
            by_window.setdefault(int(self.window[i]), []).append(i)
        return by_window

    def store(self, places: list[int], image: FloatImage) -> None:
        """Take one window's image for its places (described with the next batch)."""
        idx = np.asarray(places, dtype=np.int64)
        small = to_uint8(image)
        if self.keep_images:
            self.images.write(idx, np.broadcast_to(small, (idx.size, *small.shape)))
        self._batch.append((idx, small))
        if len(self._batch) >= _DESCRIBE_BATCH:
            self.describe_batch()

    def describe_batch(self) -> None:
        """Describe the images taken since the last batch; one descriptor per window."""
        if not self._batch:
            return
        rows = self.desc.describe(np.stack([image for _, image in self._batch]))
        idx = np.concatenate([places for places, _ in self._batch])
        self.descriptors.write(idx, np.repeat(rows, [p.size for p, _ in self._batch], axis=0))
        self._batch = []


def _window_images(
    method: Reconstruction, source: EventSource, place_set: _PlaceSet, progress: bool
) -> None:
    by_window = place_set.pending()
    if not by_window:
        return
    name = place_set.table.spec.name
    # A recurrent method also counts its warm-up windows: no total to reach.
    with Progress(f"{method.name} {name}", unit="win", enabled=progress) as bar:
        for w, image in reconstruct_windows(method, source, place_set.table, list(by_window),
                                            on_window=bar.update):
            place_set.store(by_window[w], image)


def _local_images(
    method: WindowReconstruction, source: EventSource, sets: list[_PlaceSet], progress: bool
) -> None:
    """One pass over the stream serves the place windows of every window set."""
    targets = [(place_set.table, w, (k, idx))
               for k, place_set in enumerate(sets) for w, idx in place_set.pending().items()]
    if not targets:
        return
    with Progress(f"{method.name} (all window sets)", total=len(targets), unit="win",
                  enabled=progress) as bar:
        for key, image in window_images(method, source, targets):
            k, idx = key
            sets[k].store(idx, image)
            bar.update(1)


def _stream_images(
    method: StreamReconstruction, source: EventSource, sets: list[_PlaceSet], progress: bool
) -> None:
    """One pass over the stream serves every window set of a stream filter."""
    targets = []
    for k, place_set in enumerate(sets):
        table = place_set.table
        for w, idx in place_set.pending().items():
            targets.append((int(table.stop[w]), int(table.t_last_us[w]), (k, idx)))
    if not targets:
        return
    with Progress(f"{method.name} (all window sets)", total=len(targets), unit="img",
                  enabled=progress) as bar:
        for (k, idx), image in stream_images(method, source, targets):
            sets[k].store(idx, image)
            bar.update(1)


def _describe(place_set: _PlaceSet, desc: Descriptor, progress: bool) -> None:
    """Describe the images an earlier, interrupted run stored but did not describe."""
    rows = place_set.descriptors
    pending = np.flatnonzero(~rows.done)
    if not pending.size:
        return
    with Progress(f"{desc.name} {place_set.table.spec.name}", total=int(pending.size),
                  unit="img", enabled=progress) as bar:
        for start in range(0, pending.size, _DESCRIBE_BATCH):
            idx = pending[start:start + _DESCRIBE_BATCH]
            rows.write(idx, desc.describe(place_set.images.read(idx)))
            bar.update(idx.size)
