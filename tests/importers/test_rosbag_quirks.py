"""The bag import's quirk options: unsynchronised event stamps, early and odd frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.importers import ImporterError, import_bag
from evpr_dataset.recording import RecordingReader
from tests.conftest import random_events
from tests.importers.helpers import T0_US, event_array, image_msg, imu_msg, ros1_store, sample_imu


def _quirky_bag(path: Path) -> None:
    """Events stamped near ROS time 0 first, then normal ones; three frames, two odd."""
    from rosbags.rosbag1 import Writer

    store = ros1_store()
    early = random_events(30, seed=1, t0_us=2_000_000, span_us=10_000)
    normal = random_events(500, seed=2, t0_us=T0_US, span_us=50_000)
    img = np.zeros((260, 346, 3), dtype=np.uint8)
    with Writer(path) as bag:
        ev = bag.add_connection("/dvs/events", "dvs_msgs/msg/EventArray", typestore=store)
        im = bag.add_connection("/dvs/image_raw", "sensor_msgs/msg/Image", typestore=store)
        imu = bag.add_connection("/dvs/imu", "sensor_msgs/msg/Imu", typestore=store)
        t = T0_US * 1000
        for k, sample in enumerate(np.concatenate([sample_imu(2, t0_us=4_000_000),
                                                   sample_imu(3)])):
            bag.write(imu, t + 500 + k, bytes(store.serialize_ros1(imu_msg(store, sample),
                                                                   imu.msgtype)))
        bag.write(ev, t, bytes(store.serialize_ros1(event_array(store, early), ev.msgtype)))
        for k, (stamp, frame) in enumerate(((3_000_000, img), (T0_US + 10_000, img[:-1]),
                                            (T0_US + 20_000, img))):
            msg = image_msg(store, stamp, frame, "bgr8")
            bag.write(im, t + 1000 + k, bytes(store.serialize_ros1(msg, im.msgtype)))
        bag.write(ev, t + 60_000_000,
                  bytes(store.serialize_ros1(event_array(store, normal), ev.msgtype)))


@pytest.mark.parametrize("fast_path", [True, False])
def test_quirks_are_kept_by_default_and_dropped_on_request(tmp_path: Path,
                                                           fast_path: bool) -> None:
    bag = tmp_path / "q.bag"
    _quirky_bag(bag)
    kept = import_bag(bag, tmp_path / "kept.mcap", fast_path=fast_path)
    assert (kept.events, kept.frames, kept.imu_samples, kept.dropped) == (530, 3, 5, {})
    report = import_bag(bag, tmp_path / "dropped.mcap", fast_path=fast_path,
                        min_event_time_us=20_000_000, frame_quirks="drop")
    assert (report.events, report.imu_samples) == (500, 3)
    assert report.dropped == {"events_before_min_time": 30, "imu_before_min_time": 2,
                              "frames_early_stamp": 1, "frames_other_shape": 1}
    with RecordingReader(tmp_path / "dropped.mcap") as rec:
        assert rec.read_events()["t"].min() >= T0_US
        assert rec.read_imu()["t"].min() >= T0_US
        frames = list(rec.iter_frames())
        assert rec.metadata["import"]["dropped"] == report.dropped
    assert [(f.t_us, f.image.shape, f.encoding) for f in frames] == [
        (T0_US + 20_000, (260, 346, 3), "bgr8")]


def test_an_unknown_frame_policy_is_refused(tmp_path: Path) -> None:
    bag = tmp_path / "q.bag"
    _quirky_bag(bag)
    with pytest.raises(ImporterError, match="frame_quirks"):
        import_bag(bag, tmp_path / "x.mcap", frame_quirks="pad")
