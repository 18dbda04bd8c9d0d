"""Finishing a recording whose writer was killed: :func:`recover`."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording.merge import ChannelCopy, TimeMerge
from evpr_dataset.recording.reader import RecordingReader
from evpr_dataset.recording.writer import RecordingWriter


@dataclass(frozen=True)
class RecoveryResult:
    """What :func:`recover` kept."""

    events: int
    frames: int
    imu_samples: int
    special_events: int
    stats_records: int
    was_complete: bool
    stop_reason: str
    gps_fixes: int = 0
    camera_infos: int = 0
    signal_samples: int = 0
    nmea_sentences: int = 0


def recover(
    source: str | os.PathLike[str], target: str | os.PathLike[str], *, overwrite: bool = False
) -> RecoveryResult:
    """Rewrite ``source`` (possibly unfinished) as a finished recording at ``target``.

    Everything up to the last complete chunk is kept: events, frames, IMU samples,
    special events, stats, GNSS fixes and NMEA sentences, calibrations, vehicle signals and
    metadata, written in log-time order.  A recording of several cameras keeps every
    camera (:func:`recover_cameras`).  The source is only read, never changed.
    """
    src, dst = Path(source), Path(target)
    if src.resolve() == dst.resolve():
        raise RecordingError("recover writes a new file; give an output path other than the input")
    with RecordingReader(src) as probe:
        several = probe.cameras
    if several:
        return recover_cameras(src, dst, several, overwrite=overwrite)
    with RecordingReader(src) as reader:
        meta = reader.metadata
        rec = meta.get(ch.RECORDING_METADATA, {})
        packet_us = int(rec.get("packet_us", 1000)) or 1000
        with RecordingWriter(
            dst, sensor_size=reader.sensor_size, packet_us=packet_us, overwrite=overwrite,
            warm_messages=False,
        ) as writer:
            for name, record in meta.items():
                if name not in (ch.RECORDING_METADATA, ch.ROSBAG2_METADATA, ch.SUMMARY_METADATA):
                    writer.set_metadata(name, record)
            writer.set_metadata(
                "evpr.recovered_from",
                {
                    "path": str(src),
                    "was_complete": reader.complete,
                    "stop_reason": reader.stop_reason,
                },
            )
            # Channel by channel, each later channel would trail the events by up to the
            # whole recording: merged by time, the copy is in log-time order in the file.
            copy = ChannelCopy(reader, writer)
            for t, data in reader.map_event_chunks(_words):
                copy.write_events(t, data)
            n = copy.finish()
        return RecoveryResult(
            events=copy.events,
            frames=n["frames"],
            imu_samples=n["imu_samples"],
            special_events=n["special_events"],
            stats_records=n["stats_records"],
            was_complete=reader.complete,
            stop_reason=reader.stop_reason,
            gps_fixes=n["gps_fixes"],
            camera_infos=n["camera_infos"],
            signal_samples=n["signal_samples"],
            nmea_sentences=copy.nmea_sentences,
        )


def recover_cameras(src: Path, dst: Path, cameras: list[str], *,
                    overwrite: bool = False) -> RecoveryResult:
    """:func:`recover` for a recording of several cameras: each camera copied to its own.

    The cameras' events are merged chunk by chunk in time order, each chunk written after
    its camera's other messages timed before it, so the copy stays near log-time order in
    the file; the channels of the whole recording (GNSS fixes, NMEA) are copied once.
    """
    from evpr_dataset.recording.multi import MultiCameraWriter

    with ExitStack() as stack:
        readers = [stack.enter_context(RecordingReader(src, camera=c)) for c in cameras]
        first = readers[0]
        index = [int(c.removeprefix("dvs")) for c in cameras]  # keep each camera's number
        rec = MultiCameraWriter(dst, max(index) + 1, sensor_size=first.sensor_size,
                                overwrite=overwrite)
        owner = rec._owner
        for name, record in first.metadata.items():
            if name not in (ch.RECORDING_METADATA, ch.ROSBAG2_METADATA, ch.SUMMARY_METADATA):
                owner.set_metadata(name, record)  # already named per camera
        owner.set_metadata("evpr.recovered_from", {
            "path": str(src), "was_complete": first.complete, "stop_reason": first.stop_reason})
        copies = [ChannelCopy(r, owner.views[k], shared=i == 0)
                  for i, (r, k) in enumerate(zip(readers, index, strict=True))]
        chunks = TimeMerge(_event_chunks(i, r) for i, r in enumerate(readers))
        for i, t, data in chunks.before(None):
            copies[i].write_events(t, data)
        totals = Counter[str]()
        for copy in copies:
            totals.update(copy.finish())
        rec.close()
        return RecoveryResult(
            events=sum(c.events for c in copies), frames=totals["frames"],
            imu_samples=totals["imu_samples"], special_events=totals["special_events"],
            stats_records=totals["stats_records"], was_complete=first.complete,
            stop_reason=first.stop_reason, gps_fixes=totals["gps_fixes"],
            camera_infos=totals["camera_infos"], signal_samples=totals["signal_samples"],
            nmea_sentences=sum(c.nmea_sentences for c in copies))


def _event_chunks(i: int, reader: RecordingReader) -> Iterator[
        tuple[int, tuple[int, npt.NDArray[np.int64], npt.NDArray[np.uint32]]]]:
    """Camera ``i``'s event chunks for :class:`TimeMerge`, keyed by their first time."""
    for t, data in reader.map_event_chunks(_words):
        if t.size:
            yield int(t[0]), (i, t, data)


def _words(
    t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32]]:
    """Return the events of one chunk as stored: times and ``libcaer`` data words."""
    return t, data
