"""Writing several channels into one recording in log-time order.

The writer puts messages into the file in log-time order within a reorder window
(:data:`~evpr_dataset.recording.mcap_writer.REORDER_WINDOW_NS`, 0.5 s).  A tool that
writes one whole channel after another (every event, then every frame) leaves each later
channel behind that window: its messages are stored late, out of order in the file.
Tools that copy or convert recordings therefore merge their channels by time:

* :class:`TimeMerge` hands out the items of several time-ordered streams in time order,
  up to a given time, holding only each stream's next item;
* :func:`time_pieces` cuts a long batch (a chunk of events, a signal read in blocks) into
  pieces spanning less than :data:`MERGE_SPAN_US`, so no stream gets ahead of another by
  more than that;
* :class:`ChannelCopy` copies every channel of a recording but the events into a writer,
  written between the pieces of events its caller hands over (``recover``, ``clean``).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterable, Iterator
from functools import partial
from typing import Generic, TypeVar

import numpy as np
import numpy.typing as npt

from evpr_dataset.recording.reader import RecordingReader
from evpr_dataset.recording.writer import RecordingWriter

MERGE_SPAN_US = 100_000
"""Longest span of one piece written at a time (µs): a fifth of the reorder window, so
the streams merged never trail each other by more than the window."""

_T = TypeVar("_T")


def time_pieces(
    t: npt.NDArray[np.int64], span_us: int = MERGE_SPAN_US
) -> Iterator[tuple[int, int]]:
    """Yield ``(lo, hi)`` bounds that cut sorted times ``t`` into consecutive pieces.

    Each piece starts at its first time and holds the times less than ``span_us`` after
    it; together the pieces cover ``t`` exactly once (also when ``t`` is not sorted, when
    only the spans are off).
    """
    n = int(t.size)
    if n and int(t[-1]) - int(t[0]) < span_us:
        yield 0, n
        return
    lo = 0
    while lo < n:
        hi = max(lo + 1, int(np.searchsorted(t, int(t[lo]) + span_us, side="left")))
        yield lo, hi
        lo = hi


class TimeMerge(Generic[_T]):
    """The items of several streams, each in time order, handed out in time order.

    Each stream yields ``(t_us, item)``; items of equal times keep the order of the
    streams.  Streams are read lazily (``heapq.merge``), one item ahead each, so memory
    stays bounded whatever their length.
    """

    def __init__(self, streams: Iterable[Iterable[tuple[int, _T]]]) -> None:
        self._merged = heapq.merge(*streams, key=lambda item: item[0])
        self._head = next(self._merged, None)

    def before(self, t_us: int | None) -> Iterator[_T]:
        """Yield the items timed before ``t_us`` not handed out yet (``None``: all)."""
        while self._head is not None and (t_us is None or self._head[0] < t_us):
            item = self._head[1]
            self._head = next(self._merged, None)
            yield item


_Write = tuple[str, Callable[[], None], int]
"""One piece to copy: its ``counts`` key, the call that writes it, and its size."""


def _split(
    batches: Iterable[npt.NDArray[np.void]], key: str,
    write: Callable[[npt.NDArray[np.void]], None], span_us: int,
) -> Iterator[tuple[int, _Write]]:
    """Cut sorted structured arrays (field ``t``) into pieces for :class:`TimeMerge`."""
    for batch in batches:
        t = np.ascontiguousarray(batch["t"], dtype=np.int64)
        for lo, hi in time_pieces(t, span_us):
            yield int(t[lo]), (key, partial(write, batch[lo:hi]), hi - lo)


class ChannelCopy:
    """Copy a recording into a writer in log-time order, its events handed over in pieces.

    Frames, IMU samples, special events, stats, GNSS fixes, calibrations and vehicle
    signals are read from ``reader`` (each channel's own iterator, so a few chunks each)
    and written unchanged: :meth:`write_events` writes, before each piece of the events it
    is given, the other channels' messages timed before that piece, and :meth:`finish`
    writes what is left.  The events come from the caller (the reader's, or a cleaned
    version of them), in time order.  GNSS fixes, calibrations and vehicle signals, slow
    channels, are read whole when the copy starts.

    ``counts`` says what was copied: ``frames``, ``imu_samples``, ``special_events``,
    ``stats_records``, ``gps_fixes``, ``camera_infos``, ``signal_samples``; ``events``
    how many events were written, ``nmea_sentences`` how many NMEA
    sentences, ``localization_answers`` how many live localisation answers.  ``shared=False`` leaves
    out the channels a recording of several cameras holds once for all of them (GNSS
    fixes, NMEA sentences, localisation answers), for the copies of its cameras but one.
    """

    def __init__(
        self, reader: RecordingReader, writer: RecordingWriter, *, span_us: int = MERGE_SPAN_US,
        shared: bool = True,
    ) -> None:
        self._writer = writer
        self._span_us = span_us
        self.events = 0
        self.counts = dict.fromkeys(
            ("frames", "imu_samples", "special_events", "stats_records", "gps_fixes",
             "camera_infos", "signal_samples"), 0)
        self.nmea_sentences = 0
        self.localization_answers = 0
        w = writer
        streams: list[Iterator[tuple[int, _Write]]] = [
            ((f.t_us, ("frames", partial(w.write_frame, f), 1)) for f in reader.iter_frames()),
            _split(reader.iter_imu(), "imu_samples", w.write_imu, span_us),
            ((int(s["t"][0]), ("special_events", partial(w.write_special, s), s.size))
             for s in reader.iter_special()),
            ((s.interval_end_us, ("stats_records", partial(w.write_stats, s), 1))
             for s in reader.iter_stats()),
            ((t, ("camera_infos", partial(w.write_camera_info, info, t_us=t), 1))
             for t, info in reader.read_camera_info()),
        ]
        if shared:
            streams += [
                _split([reader.read_gps()], "gps_fixes", w.write_gps, span_us),
                ((t, ("nmea_sentences", partial(w.write_nmea, t, s), 1))
                 for t, s in reader.read_nmea()),
                ((a["t_us"], ("localization_answers",
                              partial(w.write_localization, a["t_us"], a), 1))
                 for a in reader.read_localization()),
            ]
        for name in reader.signal_names():
            streams.append(self._signal(reader, name))
        self._rest = TimeMerge(streams)

    def _signal(self, reader: RecordingReader, name: str) -> Iterator[tuple[int, _Write]]:
        signal = reader.read_signal(name)
        for lo, hi in time_pieces(signal.t_us, self._span_us):
            write = partial(self._writer.write_signal, name, signal.t_us[lo:hi],
                            signal.values[lo:hi], unit=signal.unit)
            yield int(signal.t_us[lo]), ("signal_samples", write, hi - lo)

    def write_events(
        self, t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32], *,
        words_checked: bool = False,
    ) -> None:
        """Write events, each piece after the other channels' messages timed before it.

        ``t`` and ``data`` are times and ``libcaer`` words, as
        :meth:`RecordingWriter.write_event_words` takes them (with ``words_checked``).
        """
        for lo, hi in time_pieces(t, self._span_us):
            self._write(self._rest.before(int(t[lo])))
            self._writer.write_event_words(t[lo:hi], data[lo:hi], words_checked=words_checked)
        self.events += int(t.size)

    def finish(self) -> dict[str, int]:
        """Write the messages after the last event; return ``counts``."""
        self._write(self._rest.before(None))
        return dict(self.counts)

    def _write(self, items: Iterable[_Write]) -> None:
        for key, write, n in items:
            write()
            if key == "nmea_sentences":  # not in counts, which reports keep as they were
                self.nmea_sentences += n
            elif key == "localization_answers":
                self.localization_answers += n
            else:
                self.counts[key] += n
