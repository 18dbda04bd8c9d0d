"""The cleaning pipeline: one or two streaming passes over a recording, or one call on an array.

Pass 1 reads every event once and learns the two global statistics of DESIGN §6, each
over the whole input and independently of the other: the per-pixel counts (hot pixels)
and the 500 µs bin counts (bursts).  Pass 2 reads the events again and removes, in this
order, events on hot pixels, events in burst bins, events in the first ``drop_first_us``
after the first event, and then, optionally, what the refractory-period,
background-activity, fast-decay and k-noise filters reject (each filter sees only the
events that survived the stages before it).  An event removed by several stages is
counted for the first.

Pass 1 also keeps the largest bin count of each block of bins (``BurstStats.block_max``),
so pass 2 knows which chunks hold no burst: those are cleaned whole on the reader's
worker threads (:meth:`Cleaner.prepare`), and only the chunks next to a burst are cut on
bin boundaries and cleaned bin by bin on the calling thread.  Both ways give the same
events and the same account.

Pass 1 is needed only to detect hot pixels and bursts
(:func:`~evpr_dataset.cleaning.statistics.needs_pass_one`); without them a recording is
cleaned in one pass, which tallies the input's per-pixel counts as it goes and takes the
first and last event times from the recording's two ends, with the same output and
account as two passes.

Memory is bounded whatever the recording's length: per-pixel counts, a few batches, the
block maxima (at most 1 MiB), a timeline of at most :data:`TIMELINE_POINTS` points and
the lists of what was removed.
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from evpr_dataset.atomic import staged_path
from evpr_dataset.cleaning._common import (
    CleaningError,
    CleaningOutputExistsError,
    check_number,
    check_sensor_size,
)
from evpr_dataset.cleaning.bursts import BurstRemover, Words, bin_counts
from evpr_dataset.cleaning.chain import StageLog, noise_filters, warm_up
from evpr_dataset.cleaning.filters import BackgroundActivityFilter
from evpr_dataset.cleaning.hotpixels import (
    HotPixels,
    check_pixels,
    check_words_inside,
    plane_index_of_words,
    read_hot_pixels,
)
from evpr_dataset.cleaning.options import STAGES, CleanOptions
from evpr_dataset.cleaning.result import CleanResult, Detection
from evpr_dataset.cleaning.scoring import Scorer
from evpr_dataset.cleaning.statistics import (
    DEFAULT_BATCH_US,
    CellTally,
    extent_detection,
    needs_pass_one,
    progress_of,
    scan,
    scan_recording,
)
from evpr_dataset.cleaning.streaming import PreparedChunk, run_ahead
from evpr_dataset.events import (
    EventArray,
    SensorSize,
    join_events,
    validate_events,
)
from evpr_dataset.labels import read_labels
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording.chunk_codec import parse_compression
from evpr_dataset.recording.merge import ChannelCopy
from evpr_dataset.recording.messages import libcaer_data, libcaer_events

METADATA_NAME = "evpr.cleaning"
"""Name of the metadata record a cleaned recording carries."""

_SUBTRACT_BATCH = 1 << 20  # removed events gathered before their cells are counted
TIMELINE_POINTS = 4000
"""Most points of the event-rate timeline kept for the report."""

class Cleaner:
    """Pass 2: remove what pass 1 found, batch by batch, and account for it.

    Most of the work is per batch and needs no state: :meth:`prepare` may run on worker
    threads (several batches at once), and :meth:`push_prepared`, called with the
    prepared batches in time order, does the rest.  A batch none of whose bins can be a
    burst (pass 1's block maxima say so) is cleaned whole by :meth:`prepare`; the others
    are cut on bin boundaries, and the events of a bin that may continue in the next
    batch are held back until that batch or :meth:`finish` completes it.

    With ``tally`` (cleaning without pass 1: ``detection.counts`` are zeros) :meth:`prepare`
    counts each batch's events into it, and the account's input counts are its total.
    """

    def __init__(self, detection: Detection, options: CleanOptions | None = None, *,
                 scorer: Scorer | None = None, tally: CellTally | None = None) -> None:
        self.detection = detection
        self._tally = tally
        self.options = options if options is not None else CleanOptions()
        size = detection.sensor_size
        self._size = size
        planes = detection.hot_pixels.mask(size)
        self._hot_mask = planes.ravel() if len(detection.hot_pixels) else None
        # Without per-polarity hot pixels both planes agree, and the lookup needs no p.
        self._hot_per_plane = not np.array_equal(planes[0], planes[1])
        stats = detection.burst_stats
        self._bursts = BurstRemover(stats) if stats is not None else None
        self._filters = noise_filters(self.options, size)
        self.removed = dict.fromkeys(STAGES, 0)
        self.events_in = 0
        self.events_out = 0
        # Output counts = input counts minus what is removed (fewer events to count).
        # Every event of a hot cell is removed, so hot cells are set to 0 at the end and
        # only the other stages' removals are counted here.
        self._after = detection.counts.ravel().copy()
        self._removed_cells: list[npt.NDArray[np.uint32]] = []
        self._removed_pending = 0
        bin_us = self.options.burst_bin_us
        span_bins = (detection.last_event_us - detection.first_event_us) // bin_us + 1
        self.timeline_bin_us = bin_us * max(1, math.ceil(span_bins / TIMELINE_POINTS))
        n_points = (detection.last_event_us - detection.first_event_us) // self.timeline_bin_us
        # The output's timeline is not counted: every removed event is on its stage's
        # timeline (same bins), so it is the input's minus those (:meth:`result`), and
        # the thread that filters in order makes no pass over the kept events for it.
        self._tl_in = np.zeros(n_points + 1, dtype=np.int64)
        # ``scorer``: labels of the input's events, to score each stage against.
        self._log = StageLog(detection.first_event_us, self.timeline_bin_us, n_points + 1,
                             scorer)
        self._drop_until = detection.first_event_us + int(self.options.drop_first_us)
        self._filtered = bool(self._filters)
        # With noise filters the compiled kernels are loaded anyway, and pass 2's
        # hot-pixel removal takes one of them; scoring needs the per-event mask instead.
        self._compiled_hot = (self._filtered and scorer is None
                              and self._hot_mask is not None)
        # Tallying without pass 1, a chunk that reaches the background-activity filter
        # whole (no hot pixels, no filter before it, not in the first seconds) is counted
        # by the filter's kernel as it decides: one pass over the events fewer.
        first_filter = self._filters[0][1] if self._filters else None
        self._tally_in_ba = (tally is not None and scorer is None and self._hot_mask is None
                             and isinstance(first_filter, BackgroundActivityFilter)
                             and first_filter.engine == "compiled")

    def push(self, events: EventArray) -> list[EventArray]:
        """Clean one batch (batches in time order); return the kept events, in pieces.

        Pieces are returned as they are (joining would copy every batch once more);
        concatenated, the pieces of every call and of :meth:`finish` are the output.
        """
        t = np.ascontiguousarray(events["t"])
        return [libcaer_events(*w) for w in self.push_words(t, libcaer_data(events))]

    def finish(self) -> list[EventArray]:
        """Clean the held-back events; call once after the last batch."""
        return [libcaer_events(*w) for w in self.finish_words()]

    def push_words(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> list[Words]:
        """:meth:`push` for events given as times and ``libcaer`` data words.

        The form a recording stores (``RecordingReader.map_event_chunks``) and its writer
        takes (``write_event_words``): cleaning a recording never builds event arrays
        unless a noise filter needs them.
        """
        return self.push_prepared(self.prepare(t, data))

    def prepare(self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]) -> PreparedChunk:
        """Do the stateless part of cleaning one batch; safe to call on worker threads.

        Raises :class:`CleaningError` for events outside what pass 1 saw.
        """
        t = np.ascontiguousarray(t)
        if t.size == 0:
            return PreparedChunk(t, data)
        det = self.detection
        first, last = int(t[0]), int(t[-1])
        if first < det.first_event_us or last > det.last_event_us:
            raise CleaningError(
                f"pass 2 met events outside [{det.first_event_us}, {det.last_event_us}] µs, "
                "the extent pass 1 saw; the input changed between the passes"
            )
        early = bool(self.options.drop_first_us) and first < self._drop_until
        tallied = False
        if self._tally is not None and (early or not self._tally_in_ba):
            self._tally.add(data)  # (else the filter's kernel counts the chunk)
            tallied = True
        if early:
            return PreparedChunk(t, data)
        if self._bursts is not None:
            bin_us, origin = self.options.burst_bin_us, det.first_event_us
            if self._bursts.stats.may_flag((first - origin) // bin_us, (last - origin) // bin_us):
                return PreparedChunk(t, data)
        if self._compiled_hot:
            return self._prepare_compiled(t, data)
        hot = self._hot(data)
        if hot is None and not tallied:  # the lookup and the tally check pixels
            check_words_inside(data, self._size)
        n_hot = 0 if hot is None else int(np.count_nonzero(hot))
        kept_t, kept_data = t, data
        if hot is not None and n_hot:
            keep = ~hot  # np.compress: boolean indexing's result, faster on these sizes
            kept_t, kept_data = np.compress(keep, t), np.compress(keep, data)
        return PreparedChunk(t, data, (kept_t, kept_data), n_hot, hot if n_hot else None,
                             self._timeline_counts(t))

    def _prepare_compiled(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
    ) -> PreparedChunk:
        """:meth:`prepare`'s hot-pixel removal in one compiled pass (the same events)."""
        from evpr_dataset.cleaning._kernels import drop_hot

        assert self._hot_mask is not None  # set with _compiled_hot
        width, height = self._size
        kept_t, kept_data, hot_t = np.empty_like(t), np.empty_like(data), np.empty_like(t)
        n, n_hot, x_max, y_max = drop_hot(t, np.ascontiguousarray(data), self._hot_mask,
                                          width, height, self._hot_per_plane, kept_t,
                                          kept_data, hot_t)
        check_pixels(int(x_max), int(y_max), self._size)
        return PreparedChunk(t, data, (kept_t[:n], kept_data[:n]), int(n_hot),
                             timeline_in=self._timeline_counts(t),
                             hot_t=hot_t[:n_hot] if n_hot else None)

    def push_prepared(self, chunk: PreparedChunk) -> list[Words]:
        """Clean a batch made ready by :meth:`prepare` (batches in time order)."""
        if chunk.kept is None:
            if self._bursts is None:
                return [self._clean(chunk.t, chunk.data, None)]
            return [self._clean(pt, pd, burst)
                    for pt, pd, burst in self._bursts.push_words(chunk.t, chunk.data)]
        # No bin of this batch is a burst, so neither is the held-back bin where it
        # continues into it: release that bin first, with its flags.
        out = self.finish_words() if self._bursts is not None else []
        start = self.events_in
        self.events_in += chunk.size
        self.removed["hot_pixels"] += chunk.hot_removed
        self._add_timeline(self._tl_in, chunk.timeline_in)
        fate = self._log.fates(chunk.size)
        if chunk.hot is not None:
            self._log.removed("hot_pixels", chunk.t[chunk.hot], fate, chunk.hot)
        elif chunk.hot_t is not None:  # prepared by the compiled pass: no scoring
            self._log.removed("hot_pixels", chunk.hot_t)
        t, data = self._filter(*chunk.kept, fate, tally=self._tally_in_ba)
        self._log.score(start, fate)
        self.events_out += int(t.size)
        out.append((t, data))
        return out

    def finish_words(self) -> list[Words]:
        """:meth:`finish` for events given as times and data words."""
        if self._bursts is None:
            return []
        return [self._clean(pt, pd, burst) for pt, pd, burst in self._bursts.flush_words()]

    def _timeline_counts(
        self, t: npt.NDArray[np.int64]
    ) -> tuple[int, npt.NDArray[np.int64]] | None:
        if t.size == 0:
            return None
        return bin_counts(t, self.detection.first_event_us, self.timeline_bin_us)

    @staticmethod
    def _add_timeline(
        target: npt.NDArray[np.int64], counts: tuple[int, npt.NDArray[np.int64]] | None
    ) -> None:
        if counts is not None:
            b0, n = counts
            target[b0 : b0 + n.size] += n

    def _subtract(self, data: npt.NDArray[np.uint32]) -> None:
        """Take removed events (their data words) off the output's counts.

        Their cells are gathered and counted a few million at a time: one count over the
        whole ``2·H·W`` image per piece would cost more than the cleaning itself.
        """
        if data.size:
            self._removed_cells.append(plane_index_of_words(data, self._size))
            self._removed_pending += int(data.size)
            if self._removed_pending >= _SUBTRACT_BATCH:
                self._settle()

    def _settle(self) -> None:
        """Apply the gathered removals to the output's counts."""
        if self._removed_cells:
            cells = np.concatenate(self._removed_cells)
            self._after -= np.bincount(cells, minlength=self._after.size)
            self._removed_cells, self._removed_pending = [], 0

    def _hot(self, data: npt.NDArray[np.uint32]) -> npt.NDArray[np.bool_] | None:
        """Return which events lie on hot pixels (None when there are none)."""
        if self._hot_mask is None:
            return None
        width, height = self._size
        # np.take, not indexing: the same gather without indexing's generality, and
        # about twice as fast on chunk-sized arrays.
        if self._hot_per_plane:
            hot: npt.NDArray[np.bool_] = np.take(self._hot_mask,
                                                 plane_index_of_words(data, self._size))
        else:  # both planes agree: the pixel alone decides
            pixels = plane_index_of_words(data, self._size, polarity=False)
            hot = np.take(self._hot_mask[: width * height], pixels)
        return hot

    def _filter(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32],
        fate: npt.NDArray[np.uint8] | None = None, *, tally: bool = False,
    ) -> Words:
        """Apply the optional noise filters (stateful: batches in time order).

        ``fate`` (when scoring): the piece's fates so far; the events given are those
        still marked kept, in order, and the filters' removals are marked in it.
        ``tally``: the first filter (background activity) adds the events to the tally.
        """
        if fate is None:
            return self._filter_unscored(t, data, tally=tally)
        idx = None if not self._filters else np.flatnonzero(fate == 0)
        for stage, filt in self._filters:
            if t.size:
                kept = filt.keep_mask_checked(t, data)
                dropped = int(t.size - np.count_nonzero(kept))
                if dropped:
                    self.removed[stage] += dropped
                    self._subtract(data[~kept])
                    gone = ~kept
                    self._log.removed(stage, t[gone], fate, None if idx is None else idx[gone])
                    t, data = t[kept], data[kept]
                    if idx is not None:
                        idx = idx[kept]
        return t, data

    def _filter_unscored(self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32], *,
                         tally: bool = False) -> Words:
        """:meth:`_filter` without scoring: each filter's rejects dropped and counted at once.

        The words were checked by :meth:`prepare` (or :meth:`_clean`), so the filters
        skip their own check.  The output counts and the stage's timeline take the
        rejected events in the same kernel pass that copies out the kept ones.
        """
        if not self._filters:
            return t, data
        from evpr_dataset.cleaning._kernels import drop_rejected

        width, height = self._size
        for stage, filt in self._filters:
            if t.size == 0:
                break
            t, data = np.ascontiguousarray(t), np.ascontiguousarray(data)
            t_out = np.empty_like(t)
            data_out = np.empty_like(data)
            timeline = self._log.timelines[stage]
            origin, bin_us = self._log.origin_us, self._log.bin_us
            # The background-activity filter decides and drops in one compiled pass.
            before = None
            if tally and self._tally is not None:  # the first filter only
                before, tally = self._tally.image(), False
            n = (filt.drop_checked(t, data, self._after, timeline, origin, bin_us, t_out,
                                   data_out, before)
                 if isinstance(filt, BackgroundActivityFilter) else None)
            if n is None:
                kept = filt.keep_mask_checked(t, data)
                n = drop_rejected(t, data, kept, self._after, timeline, origin, bin_us,
                                  width, width * height, t_out, data_out)
            self.removed[stage] += int(t.size - n)
            t, data = t_out[:n], data_out[:n]
        return t, data

    def _clean(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32],
        burst: npt.NDArray[np.bool_] | None,
    ) -> Words:
        """Clean a piece bin by bin (``burst``: its events in burst bins, or None)."""
        if t.size == 0:
            return t, data
        start = self.events_in
        self.events_in += int(t.size)
        self._add_timeline(self._tl_in, self._timeline_counts(t))
        fate = self._log.fates(t.size)
        hot = self._hot(data)
        if hot is None:  # the hot-pixel lookup checks pixels; without it, check here
            check_words_inside(data, self._size)
        removed = hot
        if hot is not None:
            self.removed["hot_pixels"] += int(np.count_nonzero(hot))
            self._log.removed("hot_pixels", t[hot], fate, hot)
        later: npt.NDArray[np.bool_] | None = None  # removed by a later stage, not hot
        if burst is not None:
            later = burst if hot is None else burst & ~hot
            self.removed["bursts"] += int(np.count_nonzero(later))
            self._log.removed("bursts", t[later], fate, later)
        if self.options.drop_first_us and int(t[0]) < self._drop_until:
            early = t < self._drop_until
            if hot is not None:
                early &= ~hot
            if later is not None:
                early &= ~later
            self.removed["first_seconds"] += int(np.count_nonzero(early))
            self._log.removed("first_seconds", t[early], fate, early)
            later = early if later is None else later | early
        if later is not None:
            removed = later if removed is None else removed | later
            self._subtract(data[later])
        if removed is not None and removed.any():
            keep = ~removed
            t, data = t[keep], data[keep]
        t, data = self._filter(t, data, fate)
        self._log.score(start, fate)
        self.events_out += int(t.size)
        return t, data

    def _timeline_out(self) -> npt.NDArray[np.int64]:
        """Return the output's timeline: the input's minus each stage's removals, by bin."""
        out = self._tl_in.copy()
        for removed in self._log.timelines.values():
            out -= removed
        return out

    def result(self, *, copied: dict[str, int] | None = None, source: str | None = None,
               target: str | None = None) -> CleanResult:
        """Return the account of the run (call after :meth:`finish`)."""
        det = self.detection
        width, height = det.sensor_size
        self._settle()
        counts, hot = det.counts, det.hot_pixels
        after = self._after.copy()
        if self._tally is not None:  # _after holds minus what was removed
            counts = self._tally.total()
            after += counts.ravel()
            hot = hot.with_counts(counts) if len(hot) else hot
        if self._hot_mask is not None:
            after[self._hot_mask] = 0
        return CleanResult(
            options=self.options, sensor_size=det.sensor_size, events_in=self.events_in,
            events_out=self.events_out, removed=dict(self.removed),
            first_event_us=det.first_event_us, last_event_us=det.last_event_us,
            hot_pixels=hot, burst_stats=det.burst_stats,
            bursts=self._bursts.bursts if self._bursts is not None else (),
            counts_before=counts, counts_after=after.reshape(2, height, width),
            timeline_bin_us=self.timeline_bin_us, timeline_in=self._tl_in.copy(),
            timeline_out=self._timeline_out(),
            timeline_removed={k: v.copy() for k, v in self._log.timelines.items()},
            scores=None if self._log.scorer is None else self._log.scorer.table(),
            copied=dict(copied or {}), source=source, target=target,
        )


def _hot_from_file(options: CleanOptions, sensor_size: SensorSize) -> HotPixels | None:
    if options.hot_pixels and options.hot_pixels_file is not None:
        return read_hot_pixels(options.hot_pixels_file, sensor_size)
    return None


def clean_events(
    events: EventArray, sensor_size: SensorSize, options: CleanOptions | None = None, *,
    labels: npt.NDArray[np.uint8] | None = None,
) -> tuple[EventArray, CleanResult]:
    """Clean an in-memory event array with the same rules as :func:`clean_recording`.

    Returns the kept events (in their order) and the account of what was removed;
    with ``labels`` (one code of :data:`evpr_dataset.labels.LABELS` per event) the
    account holds the scores of each stage (``result.scores``).
    """
    opts = options if options is not None else CleanOptions()
    size = check_sensor_size(sensor_size)
    validate_events(events, size)
    if labels is not None and len(labels) != events.size:
        raise CleaningError(f"{len(labels):,} labels for {events.size:,} events; give one "
                            "label per event")
    det = scan([events], size, opts, hot_pixels=_hot_from_file(opts, size))
    cleaner = Cleaner(det, opts, scorer=None if labels is None else Scorer(labels))
    out = join_events(cleaner.push(events) + cleaner.finish())
    return out, cleaner.result()


def _join(thread: threading.Thread | None) -> None:
    if thread is not None:
        thread.join()


def _after_join(thread: threading.Thread | None,
                work: Callable[[PreparedChunk], list[Words]]
                ) -> Callable[[PreparedChunk], list[Words]]:
    """``work``, joining ``thread`` (the kernels' loading) before its first call."""
    if thread is None:
        return work
    pending = [thread]

    def joined(chunk: PreparedChunk) -> list[Words]:
        if pending:
            pending.pop().join()
        return work(chunk)

    return joined


def _check_compression(compression: str) -> None:
    """Refuse an unknown output compression before any work is done."""
    try:
        parse_compression(compression)
    except ValueError as exc:
        raise CleaningError(f"{exc} (--compression)") from None


def _detect(reader: RecordingReader, opts: CleanOptions, total: int, progress: bool | None,
            batch_us: int, *, one_pass: bool) -> tuple[Detection, threading.Thread | None]:
    """Run pass 1 (or, with ``one_pass``, read the events' extent); check the first seconds.

    Either way the check comes before anything is written.  Returns the detection and,
    with ``one_pass``, the thread still loading the kernels (else None): join it before
    the first chunk is filtered.
    """
    size = reader.sensor_size
    # The kernels load while pass 1 runs.  Without pass 1 (reading the recording's ends
    # takes milliseconds) they load while the first chunks are read and prepared: a
    # wait here would keep the second core idle for the whole load (about half a
    # second, numba's import included).
    warming = warm_up(opts, size, count_cells=one_pass)
    if one_pass:
        det = extent_detection(reader, opts, _hot_from_file(opts, size), total)
    else:
        det = scan_recording(reader, opts, _hot_from_file(opts, size), total, progress,
                             batch_us)
        _join(warming)
        warming = None
    span_us = det.last_event_us - det.first_event_us
    if opts.drop_first_us > span_us:
        raise CleaningError(
            f"dropping the first {opts.drop_first_us / 1e6:g} s (--drop-first-s) would "
            f"remove every event: those of {reader.path} span {span_us / 1e6:.6f} s; give a "
            "shorter time (nothing was written)"
        )
    return det, warming


_RESERVED = (ch.RECORDING_METADATA, ch.ROSBAG2_METADATA, ch.SUMMARY_METADATA)


def clean_recording(
    source: str | os.PathLike[str], target: str | os.PathLike[str],
    options: CleanOptions | None = None, *, report_dir: str | os.PathLike[str] | None = None,
    overwrite: bool = False, batch_us: int = DEFAULT_BATCH_US, progress: bool | None = None,
    labels: str | os.PathLike[str] | None = None, compression: str = "zstd",
) -> CleanResult:
    """Clean a recording into a new one, in one or two streaming passes.

    Events are filtered as described in the module docstring; every other channel
    (frames, IMU samples, special events, stats, GNSS fixes, calibrations, vehicle
    signals) and the metadata records are copied unchanged, merged with the events by
    log time (:class:`~evpr_dataset.recording.merge.ChannelCopy`).  The output
    carries a :data:`METADATA_NAME` record with the summary (options, counts per
    stage, hot pixels with counts, bursts with times; the record of an earlier cleaning
    is kept inside it as ``previous``).  The output appears only when complete: it is
    written beside ``target`` in a hidden folder and moved into place at the end.

    Args:
        source: the recording to clean (only read).
        target: the cleaned recording to create.
        options: what to remove (defaults: hot pixels and bursts by DESIGN §6).
        report_dir: also write the report there (see :func:`write_report`).
        overwrite: replace ``target`` if it exists.
        batch_us: length of the batches read, µs (bounds memory).
        progress: show progress (False: none; otherwise a bar on a terminal, a line now
            and then elsewhere: :mod:`evpr_dataset.progress`).
        labels: the labels file of ``source`` (``REC.labels.npy``, see
            :mod:`evpr_dataset.labels`): score every stage against it
            (``result.scores``).
        compression: the output's chunk compression as :class:`RecordingWriter` takes it
            (``"zstd"``, ``"zstd:LEVEL"``, ``"lz4"``, ``"none"``); the events are the same.

    """
    opts = options if options is not None else CleanOptions()
    _check_compression(compression)
    check_number("batch_us", batch_us, unit="µs", minimum=1, strict=False, integer=True)
    src, dst = Path(source), Path(target)
    if dst.exists() and src.exists() and os.path.samefile(src, dst):
        raise CleaningError(
            f"{dst} is the input; clean into a new file (the input is never changed)"
        )
    if dst.exists() and not overwrite:
        raise CleaningOutputExistsError(dst)
    if not dst.parent.is_dir():
        raise CleaningError(f"cannot write {dst}: folder {dst.parent} does not exist")
    with RecordingReader(src) as reader:
        if not reader.has("events"):
            raise CleaningError(
                f"{src} holds no events: it has no event channel ({ch.EVENTS.topic}); "
                "cleaning removes events, so there is nothing to clean"
            )
        total = reader.count_events()
        if total == 0:
            raise CleaningError(
                f"{src} holds no events; there is nothing to clean and no statistics to learn"
            )
        size = reader.sensor_size
        one_pass = not needs_pass_one(opts)
        det, warming = _detect(reader, opts, total, progress, batch_us, one_pass=one_pass)
        scorer = None if labels is None else Scorer(read_labels(labels, total))
        cleaner = Cleaner(det, opts, scorer=scorer,
                          tally=CellTally(size) if one_pass else None)
        meta = reader.metadata
        with staged_path(dst, error=CleaningError) as tmp:
            writer = RecordingWriter(tmp, sensor_size=size, packet_us=reader.packet_us or 1000,
                                     overwrite=True, warm_messages=False,
                                     compression=compression)
            with writer:
                for name, record in meta.items():
                    if name not in _RESERVED:
                        writer.set_metadata(name, record)
                # Events travel as the stored times and data words: chunk-sized pieces
                # decoded on the reader's workers, filtered, and packed again.
                # The reader's workers prepare each chunk (most are cleaned whole there);
                # this thread finishes them in order and packs what is kept.  The reader
                # checked each chunk's order and words, and pass 2 only drops events,
                # so the writer need not check them again.  The other channels are
                # copied between the pieces, so the output is in log-time order.
                # The chunks are cleaned in order on a thread of their own
                # (streaming.run_ahead), overlapping with this thread's writing.
                copy = ChannelCopy(reader, writer)
                chunks = reader.map_event_chunks(cleaner.prepare)
                what = "one pass" if one_pass else "pass 2/2"
                cleaned = run_ahead(progress_of(chunks, total,
                                                f"{what} over {src.name} (writing)",
                                                progress, lambda c: c.size),
                                    _after_join(warming, cleaner.push_prepared))
                for pieces in cleaned:
                    for kept_t, kept_data in pieces:
                        copy.write_events(kept_t, kept_data, words_checked=True)
                for kept_t, kept_data in cleaner.finish_words():
                    copy.write_events(kept_t, kept_data, words_checked=True)
                if cleaner.events_out == 0:
                    # A recording without events is of no use to any later step.
                    stages = ", ".join(f"{stage.replace('_', ' ')} {n:,}"
                                       for stage, n in cleaner.removed.items() if n)
                    raise CleaningError(
                        f"the options remove every one of the {cleaner.events_in:,} events of "
                        f"{src} ({stages}); loosen them (nothing was written)"
                    )
                copied = copy.finish()
                result = cleaner.result(copied=copied, source=str(src), target=str(dst))
                record = result.summary()
                if METADATA_NAME in meta:
                    record["previous"] = meta[METADATA_NAME]
                writer.set_metadata(METADATA_NAME, record)
    if report_dir is not None:
        from evpr_dataset.cleaning.report import write_report

        write_report(result, report_dir)
    return result
