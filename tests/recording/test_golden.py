"""Recordings are byte-for-byte what the format has always produced for the same input.

The hashes below are of files written from the inputs of :func:`write_golden`; a change
that alters a single byte of a recording (a field's padding, a record's layout, the order
of the summary) fails here.  Chunks are stored uncompressed so that the hashes depend on
our code alone, not on the zstd library's version.  The exported rosbag2 copy and the
recovered copy are hashed too: they go through the reader, so every message read back must
be what was written.
"""

from __future__ import annotations

import datetime as dt
import functools
import hashlib
import importlib
from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.exporters import export_ros2_bag
from evpr_dataset.recording import RecordingWriter, recover
from evpr_dataset.recording import writer as writer_module
from evpr_dataset.samples import GPS_DTYPE, CameraInfo, Frame, RecordingStats
from tests.recording.helpers import METADATA, START_US, sample_events, sample_imu, sample_special

CREATED = dt.datetime(2024, 5, 1, 12, 0, tzinfo=dt.UTC)


def write_golden(path: Path, frame_id: str) -> None:
    """Write a recording with every kind of data the writer takes."""
    rng = np.random.default_rng(11)
    events = sample_events(6_000)
    with RecordingWriter(
        path, chunk_bytes=8 << 10, compression="none", frame_id=frame_id,
        max_packet_events=500, created_utc=CREATED,
    ) as rec:
        for name, record in METADATA.items():
            rec.set_metadata(name, record)
        for part in np.array_split(events, 5):
            rec.write_events(part)
        for i, (encoding, shape, dtype) in enumerate([
            ("mono16", (26, 34), np.uint16), ("mono8", (13, 17), np.uint8),
            ("rgb8", (5, 7, 3), np.uint8), ("bayer_rggb16", (6, 8), np.uint16),
        ]):
            t = START_US + 900 * i
            image = rng.integers(0, 250, shape).astype(dtype)
            rec.write_frame(Frame(t, image, t - 700, t - 100 + i, encoding, 0))
        rec.write_frame(rng.integers(0, 1 << 16, (4, 5)).astype(np.uint16), t_us=START_US + 9_500)
        rec.write_imu(sample_imu(40))
        rec.write_special(sample_special())
        for i in range(3):
            rec.write_stats(RecordingStats(
                START_US + i * 1000, START_US + (i + 1) * 1000, events=10 + i, frames=i,
                imu_samples=5 * i, usb_transfers=7, usb_bytes=1 << 33, dropped_words=i,
                garbled_words=1, incomplete_frames=0, queue_depth=i, queue_capacity=64))
        fixes = np.zeros(3, dtype=GPS_DTYPE)
        fixes["t"] = START_US + np.array([100, 1_100, 2_100])
        fixes["latitude_deg"] = [-27.47, -27.4701, np.nan]
        fixes["longitude_deg"] = [153.02, 153.0202, np.nan]
        fixes["altitude_m"] = [31.5, np.nan, np.nan]
        fixes["status"] = [0, 1, -1]
        fixes["service"] = [1, 3, 0]
        rec.write_gps(fixes)
        rec.write_camera_info(CameraInfo(
            width=346, height=260, distortion_model="plumb_bob",
            d=(-0.31, 0.12, 0.001, -0.0005, 0.0), k=(250.0, 0, 173, 0, 250.0, 130, 0, 0, 1),
            r=(1.0, 0, 0, 0, 1, 0, 0, 0, 1), p=tuple(float(v) for v in range(12)),
            binning_x=1, binning_y=2, roi=(3, 4, 200, 300, True),
        ), t_us=START_US + 50)
        rec.write_signal("vehicle_speed", START_US + np.arange(0, 8_000, 1_000),
                         np.linspace(0, 40, 8), unit="km/h")
        rec.write_signal("steering_angle", [START_US + 10, START_US + 20], [-3.5, 2.0],
                         unit="deg")
        rec.flush()
        late = sample_imu(3)
        late["t"] -= 2_000  # older than what the flush wrote: stored late, in a chunk of its own
        rec.write_imu(late)


GOLDEN = {
    # frame_id: SHA-256 of the recording, of its rosbag2 export's .mcap, of its recovered copy.
    # The recovered copy's hash changed once, on purpose: recover now merges its channels by
    # time (no late messages) and copies the non-event messages as stored, frame_id included.
    # All three changed once, on purpose: RecordingStats gained the GPS fields at its end.
    "cam": (
        "40a249c13734730aea8f5a032e488775d9961a60bc69cf471935276a0ee2397a",
        "e439250c6df54021debb46f666df964f4808cd807d4bfd6be4025684ff0960db",
        "e982725aa284d715592d255a397f38cfa7ecaf1bb1045ad5b77e515a616b23a9",
    ),
    "davis346": (
        "acf1ea8eae48fcbeb6cfb2da622f29bee128472ae6720df0ecc5f1eb5e1284e0",
        "01a28765dd04dd9c5c8b4894403e0fe2a29b12af6acbda9c60ab2104e625cdcb",
        "06b801fcc969cd60ba7f721e63bde63025f7be8778503d66cc3673d2aaffcfad",
    ),
}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def golden_hashes(tmp: Path, frame_id: str) -> tuple[str, str, str]:
    """Write the golden recording in ``tmp`` (the working directory), export and recover it."""
    write_golden(tmp / "golden.mcap", frame_id)
    bag = export_ros2_bag(Path("golden.mcap"), tmp / "bag")
    recover(Path("golden.mcap"), tmp / "recovered.mcap")
    return _sha(tmp / "golden.mcap"), _sha(bag / "bag_0.mcap"), _sha(tmp / "recovered.mcap")


@pytest.mark.parametrize("frame_id", sorted(GOLDEN))
def test_recordings_are_byte_identical_to_the_golden_ones(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, frame_id: str
) -> None:
    # The writer's version is part of the file; the recovered copy's time comes from here.
    monkeypatch.setattr(writer_module, "__version__", "0.1.0")
    # recover() writes zstd chunks; uncompressed ones keep the hash free of zstd's version.
    recover_module = importlib.import_module("evpr_dataset.recording.recover")
    monkeypatch.setattr(recover_module, "RecordingWriter",
                        functools.partial(RecordingWriter, compression="none"))
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1714564800")
    monkeypatch.chdir(tmp_path)
    assert golden_hashes(tmp_path, frame_id) == GOLDEN[frame_id]
