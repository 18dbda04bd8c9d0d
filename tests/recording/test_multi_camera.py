"""Recordings of several cameras, one file or a split set: each camera read on its own."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording import RecordingReader
from evpr_dataset.recording.multi import MultiCameraWriter
from evpr_dataset.recording.multi_split import SplitMultiCameraWriter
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


def test_a_set_of_two_cameras_reads_a_camera_that_started_in_a_later_part(
        tmp_path: Path) -> None:
    events = random_events(20_000, span_us=1_000_000)
    late = events[events["t"] >= events["t"][0] + 500_000]
    folder = tmp_path / "rig"
    with SplitMultiCameraWriter(folder, 2, split_us=200_000) as rec:
        rec.camera(1).set_metadata("evpr.device", {"serial": "B"})
        rec.set_metadata("evpr.sync", {"master": "A"})
        for batch in np.array_split(events, 20):
            rec.camera(0).write_events(batch)
            mine = late[(late["t"] >= batch["t"][0]) & (late["t"] <= batch["t"][-1])]
            rec.camera(1).write_events(mine)  # the slave starts half-way
    assert len(rec.parts) >= 4 and len(set(rec.parts)) == len(rec.parts)  # each part once
    with RecordingReader(rec.parts[0]) as first_part:
        assert first_part.cameras == ["dvs0"]
    with RecordingReader(rec.parts[-1]) as last_part:  # every part carries every record
        assert last_part.metadata["evpr.dvs1.device"] == {"serial": "B"}
        assert last_part.metadata["evpr.sync"] == {"master": "A"}
    with RecordingReader(folder) as a, RecordingReader(folder, camera="dvs1") as b:
        assert a.cameras == ["dvs0", "dvs1"] and a.camera == "dvs0"
        assert np.array_equal(a.read_events(), events)
        assert np.array_equal(b.read_events(), late)
    with pytest.raises(RecordingError, match="has no camera 'dvs2'"):
        RecordingReader(folder, camera="dvs2")


def test_recover_keeps_every_camera_and_the_rigs_gps(tmp_path: Path) -> None:
    from evpr_dataset.recording import recover


    path = tmp_path / "two.mcap"
    a = random_events(30_000, span_us=2_000_000)
    b = random_events(20_000, span_us=2_000_000)
    image = np.zeros((260, 346), dtype=np.uint16)
    rec = MultiCameraWriter(path, 2)
    rec.camera(0).set_metadata("evpr.device", {"serial": "A"})
    rec.camera(1).set_metadata("evpr.device", {"serial": "B"})
    for k, (pa, pb) in enumerate(zip(np.array_split(a, 20), np.array_split(b, 20),
                                     strict=True)):
        t = int(pa["t"][0])
        rec.camera(0).write_events(pa)
        rec.camera(1).write_events(pb)
        rec.camera(1).write_frame(Frame(t, image + k, t, t, "mono16", 0))
        rec.write_nmea(t, f"$GPTXT,{k}*00")
    rec.close()
    # Its unfinished copy, as a killed writer leaves it: complete chunks, no summary.
    data = path.read_bytes()
    with RecordingReader(path) as whole:
        assert whole.complete
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(data[: len(data) - 4096])
    out = tmp_path / "fixed.mcap"
    result = recover(killed, out)
    assert not result.was_complete
    with RecordingReader(killed) as k0, RecordingReader(killed, camera="dvs1") as k1, \
            RecordingReader(out) as r0, RecordingReader(out, camera="dvs1") as r1:
        assert r0.complete and r0.cameras == ["dvs0", "dvs1"]
        assert np.array_equal(r0.read_events(), k0.read_events())
        assert np.array_equal(r1.read_events(), k1.read_events())
        assert r1.read_events().size > 0
        assert [f.image[0, 0] for f in r1.iter_frames()] == [
            f.image[0, 0] for f in k1.iter_frames()]
        assert r0.read_nmea() == k0.read_nmea() and len(r0.read_nmea()) > 0
        assert r0.summary().channels["/gps/nmea"]["messages"] == len(k0.read_nmea())
        assert r0.metadata["evpr.dvs1.device"] == {"serial": "B"}
        assert result.events == k0.read_events().size + k1.read_events().size

