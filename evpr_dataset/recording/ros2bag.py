"""Export to the rosbag2 directory layout: ``<name>/<name>_0.mcap`` + ``metadata.yaml``."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import yaml

from evpr_dataset.errors import RecordingError, RecordingExistsError
from evpr_dataset.recording.reader import RecordingReader
from evpr_dataset.recording.writer import rosbag2_info


def export_ros2_bag(
    recording: str | os.PathLike[str],
    directory: str | os.PathLike[str],
    *,
    overwrite: bool = False,
) -> Path:
    """Write ``recording`` as a rosbag2 bag directory that ``ros2 bag play`` opens.

    The MCAP file is copied unchanged (it already is a rosbag2 MCAP file) and
    ``metadata.yaml`` is written from its summary.  Returns the directory.
    """
    src = Path(recording)
    out = Path(directory)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise RecordingExistsError(out, state="exists and is not empty",
                                   instead="choose another folder")
    with RecordingReader(src) as reader:
        if not reader.complete:
            raise RecordingError(
                f"{src} is unfinished; run `evpr-dataset recover {src} FIXED.mcap` first"
            )
        summary = reader.summary()
        counts = {
            topic: (str(info["type"]), int(info["messages"]))
            for topic, info in summary.channels.items()
        }
        start_ns = (summary.start_us or 0) * 1000
        end_ns = (summary.end_us or 0) * 1000
    out.mkdir(parents=True, exist_ok=True)
    name = f"{out.name}_0.mcap"
    tmp = out / (name + ".part")
    shutil.copyfile(src, tmp)
    os.replace(tmp, out / name)
    info = rosbag2_info(
        file_name=name,
        starting_ns=start_ns,
        duration_ns=end_ns - start_ns,
        counts=counts,
        message_count=sum(n for _t, n in counts.values()),
    )
    (out / "metadata.yaml").write_text(yaml.safe_dump(info, sort_keys=False), encoding="utf-8")
    return out
