"""The ``ros2`` export: a rosbag2 folder, with the report and error every exporter gives.

The folder itself is written by :func:`~evpr_dataset.exporters.ros2bag.export_ros2_bag`.
"""

from __future__ import annotations

import os
from pathlib import Path

from evpr_dataset.errors import EvprError, OutputExistsError
from evpr_dataset.exporters._common import ExporterError, ExportOutputExistsError, ExportReport
from evpr_dataset.exporters.ros2bag import export_ros2_bag
from evpr_dataset.recording import RecordingReader


def export_ros2(
    recording: str | os.PathLike[str], target: str | os.PathLike[str], *,
    overwrite: bool = False,
) -> ExportReport:
    """Write the recording as a rosbag2 folder (``ros2 bag play`` and rosbags open it)."""
    src, dst = Path(recording), Path(target)
    if dst.exists() and not dst.is_dir():
        raise ExporterError(f"{dst} exists and is not a folder; choose another name")
    try:
        with RecordingReader(src) as reader:
            summary = reader.summary()
        export_ros2_bag(src, dst, overwrite=overwrite)
    except ExporterError:
        raise
    except OutputExistsError as exc:  # keep the command line's wording of the fix
        raise ExportOutputExistsError(exc.path, state=exc.state, instead=exc.instead,
                                      cli_instead=exc.cli_instead) from None
    except EvprError as exc:
        raise ExporterError(str(exc)) from None
    return ExportReport(str(src), str(dst), "ros2", events=summary.events,
                        frames=summary.frames, files=2, time_unit="ns",
                        notes=("message stamps are ROS time (s + ns since the Unix epoch)",))
