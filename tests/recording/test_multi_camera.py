"""A recording of several cameras: each camera is found by any channel of its own."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evpr_dataset.recording import RecordingReader
from evpr_dataset.recording.multi import MultiCameraWriter
from evpr_dataset.samples import Frame
from tests.conftest import random_events


def test_a_camera_that_sent_no_events_is_still_a_camera(tmp_path: Path) -> None:
    path = tmp_path / "two.mcap"
    events = random_events(1_000, span_us=100_000)
    image = np.zeros((260, 346), dtype=np.uint16)
    t = int(events["t"][0])
    with MultiCameraWriter(path, 2) as rec:
        rec.camera(0).write_frame(Frame(t, image, t, t, "mono16", 0))  # covered: frames only
        rec.camera(1).write_events(events)
    with RecordingReader(path) as first, RecordingReader(path, camera="dvs1") as second:
        assert first.cameras == ["dvs0", "dvs1"] and first.camera == "dvs0"
        assert first.read_events().size == 0 and len(list(first.iter_frames())) == 1
        assert np.array_equal(second.read_events(), events)
