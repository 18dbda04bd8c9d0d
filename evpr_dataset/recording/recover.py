"""Finishing a recording whose writer was killed: :func:`recover`."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording.merge import ChannelCopy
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


def recover(
    source: str | os.PathLike[str], target: str | os.PathLike[str], *, overwrite: bool = False
) -> RecoveryResult:
    """Rewrite ``source`` (possibly unfinished) as a finished recording at ``target``.

    Everything up to the last complete chunk is kept: events, frames, IMU samples,
    special events, stats, GNSS fixes, calibrations, vehicle signals and metadata, written
    in log-time order.  The source is only read, never changed.
    """
    src, dst = Path(source), Path(target)
    if src.resolve() == dst.resolve():
        raise RecordingError("recover writes a new file; give an output path other than the input")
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
        )


def _words(
    t: npt.NDArray[np.int64], data: npt.NDArray[np.uint32]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32]]:
    """Return the events of one chunk as stored: times and ``libcaer`` data words."""
    return t, data
