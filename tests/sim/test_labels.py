"""Every simulated event is labelled with its cause, and the labels go beside a recording."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.demo.labelled import DEFAULT_START_US, write_labelled_recording
from evpr_dataset.labels import LABELS, labels_path, read_labels
from evpr_dataset.recording import RecordingReader
from evpr_dataset.sim import DvsConfig, SensorConfig, SimError, Traverse, TraverseScene

NOISY = DvsConfig(burst_rate_hz=4.0, flicker_pixels=20, flicker_hz=100.0)


@pytest.fixture(scope="module")
def noisy(day: Traverse) -> TraverseScene:
    return TraverseScene(day, SensorConfig(dvs=NOISY))


def test_labels_say_what_made_each_event(noisy: TraverseScene) -> None:
    chunk, labels = noisy.labelled_chunk(2_000_000, 3_500_000)  # standing still, then off
    events = chunk.events
    assert labels.size == events.size and labels.dtype == np.uint8
    w = noisy.sensor_size[0]
    pix = events["y"].astype(np.int64) * w + events["x"]
    hot = labels == LABELS.index("hot_pixel")
    assert np.isin(pix[hot], noisy.flaws.hot_pixels).all() and hot.any()
    flick = labels == LABELS.index("flicker")
    assert np.isin(pix[flick], noisy.flaws.flicker_pixels).all()
    # 100 Hz: an ON and an OFF edge per pixel and cycle, 1.5 s of them.
    assert flick.sum() == pytest.approx(2 * 100 * 1.5 * 20, rel=0.02)
    burst = labels == LABELS.index("burst")
    starts = noisy.burst_us[(noisy.burst_us >= 2_000_000) & (noisy.burst_us < 3_499_000)]
    assert starts.size and burst.sum() == pytest.approx(
        starts.size * int(NOISY.burst_fraction * w * noisy.sensor_size[1]), rel=0.01)
    assert (labels == LABELS.index("background_activity")).any()
    assert (labels == LABELS.index("signal")).any()


def test_labels_leave_the_events_as_they_were(day: Traverse) -> None:
    plain = TraverseScene(day).chunk(0, 1_000_000).events
    chunk, labels = TraverseScene(day).labelled_chunk(0, 1_000_000)
    np.testing.assert_array_equal(chunk.events, plain)
    assert not (labels == LABELS.index("flicker")).any()  # flicker is off by default


def test_labelled_recording(noisy: TraverseScene, tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    counts = write_labelled_recording(noisy, path, seconds=1.0, chunk_us=300_000)
    labels = read_labels(labels_path(path))
    with RecordingReader(path) as rec:
        events = rec.read_events()
    assert labels.size == events.size == sum(counts.values())
    chunk, again = TraverseScene(noisy.traverse, noisy.config).labelled_chunk(0, 1_000_000)
    np.testing.assert_array_equal(labels, again)
    np.testing.assert_array_equal(events["t"], chunk.events["t"] + DEFAULT_START_US)
    assert counts == {k: int((again == i).sum()) for i, k in enumerate(LABELS)}
    with pytest.raises(SimError, match="nothing to record"):
        write_labelled_recording(noisy, tmp_path / "x.mcap", seconds=0.0)


def test_flicker_options_are_checked() -> None:
    with pytest.raises(SimError, match="flicker_hz"):
        replace(NOISY, flicker_hz=0.0)
