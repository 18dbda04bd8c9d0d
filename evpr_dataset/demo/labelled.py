"""Write a simulated traverse straight to a recording, with the label of every event.

The demo's traverses are recorded through the mocked camera and the real driver (as
``record`` does); scoring noise filters needs the truth of each event instead, which
only the simulator has.  :func:`write_labelled_recording` writes the scene's events
(and IMU samples) to an MCAP recording and their labels to the sidecar
``REC.labels.npy`` (:mod:`evpr_dataset.labels`), chunk by chunk, so memory stays
bounded whatever the length.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from evpr_dataset.labels import LABELS, LabelWriter, labels_path
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.sim import SimError, TraverseScene

DEFAULT_START_US = 1_700_000_000_000_000
"""Where the recording's clock starts (µs since the Unix epoch, as a camera's)."""


def write_labelled_recording(
    scene: TraverseScene, path: str | os.PathLike[str], *, seconds: float | None = None,
    start_us: int = DEFAULT_START_US, chunk_us: int = 100_000, imu: bool = True,
    overwrite: bool = False,
) -> dict[str, int]:
    """Write ``scene`` (its first ``seconds``, or all) to ``path`` and its labels beside it.

    Event times are the scene's plus ``start_us``.  Returns the number of events per
    label.  Frames are not written (scoring and the event-based VPR need none).
    """
    end = scene.duration_us if seconds is None else min(scene.duration_us,
                                                        round(seconds * 1e6))
    if end <= 0:
        raise SimError(f"nothing to record: {seconds} s of a {scene.duration_us / 1e6} s scene")
    counts = np.zeros(len(LABELS), dtype=np.int64)
    target = Path(path)
    with RecordingWriter(target, sensor_size=scene.sensor_size, overwrite=overwrite) as rec, \
            LabelWriter(labels_path(target), overwrite=overwrite) as lab:
        t = 0
        while t < end:
            stop = min(t + chunk_us, end)
            chunk, labels = scene.labelled_chunk(t, stop)
            if chunk.events.size:
                events = chunk.events.copy()
                events["t"] += start_us
                rec.write_events(events)
                lab.write(labels)
                counts += np.bincount(labels, minlength=len(LABELS))
            if imu and chunk.imu.size:
                samples = chunk.imu.copy()
                samples["t"] += start_us
                rec.write_imu(samples)
            t = stop
    return dict(zip(LABELS, counts.tolist(), strict=True))
