"""Export to the rosbag2 directory layout: ``<name>/<name>_0.mcap`` + ``metadata.yaml``."""

from __future__ import annotations

import os
from pathlib import Path

from evpr_dataset.atomic import atomic_write_text, staged_path, write_problem
from evpr_dataset.errors import RecordingError, RecordingExistsError
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording.mcap_writer import copy_with_metadata
from evpr_dataset.recording.reader import RecordingReader
from evpr_dataset.recording.writer import (
    rosbag2_info,
    rosbag2_metadata_record,
    rosbag2_metadata_yaml,
)


def export_ros2_bag(
    recording: str | os.PathLike[str],
    directory: str | os.PathLike[str],
    *,
    overwrite: bool = False,
) -> Path:
    """Write ``recording`` as a rosbag2 bag directory that ``ros2 bag play`` opens.

    The MCAP file is copied with its chunks unchanged (it already is a rosbag2 MCAP
    file); its ``rosbag2`` metadata record is rewritten to name the copy
    (``<name>_0.mcap``), as rosbag2 itself would, and ``metadata.yaml`` is written from
    the same information.  Returns the directory.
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
        # rosbag2's times are the messages' log times (its Statistics record's range).
        start_ns = (summary.start_us or 0) * 1000
        end_ns = (summary.last_message_us or 0) * 1000
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(write_problem(out, exc)) from exc
    name = f"{out.name}_0.mcap"
    info = rosbag2_info(
        file_name=name,
        starting_ns=start_ns,
        duration_ns=end_ns - start_ns,
        counts=counts,
        message_count=sum(n for _t, n in counts.values()),
    )
    with staged_path(out / name, error=RecordingError) as tmp:
        try:
            with open(src, "rb") as fin, open(tmp, "wb") as fout:
                copy_with_metadata(
                    fin, fout, ch.ROSBAG2_METADATA, rosbag2_metadata_record(info), str(src)
                )
        except OSError as exc:
            raise RecordingError(write_problem(out / name, exc)) from exc
    # Written last: rosbag2 opens a folder by its metadata.yaml, so the bag is whole once
    # that file is there.
    atomic_write_text(out / "metadata.yaml", rosbag2_metadata_yaml(info), error=RecordingError)
    return out
