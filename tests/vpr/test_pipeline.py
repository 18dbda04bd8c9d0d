from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

from evpr_dataset.errors import EvalError
from evpr_dataset.events import EventArray
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.vpr import reconstruction
from evpr_dataset.vpr.pipeline import (
    PAPER_WINDOWS,
    WindowSpec,
    describe_traverse,
    descriptor_names,
    reconstruction_names,
)
from evpr_dataset.vpr.reconstruction import EventCount, EventCountConfig, FloatImage
from tests.conftest import T0_US, random_events

SENSOR = (64, 48)
WINDOWS = [WindowSpec("count", 0.3), WindowSpec("duration", 44)]


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    path = tmp_path / "traverse.mcap"
    with RecordingWriter(path, sensor_size=SENSOR) as rec:
        rec.write_events(random_events(60_000, seed=11, span_us=3_000_000, sensor_size=SENSOR))
    return path


PLACES = T0_US + np.array([2_500_000, 100_000, 1_200_000, 1_200_000, 2_999_000])


def test_the_entry_point_and_its_registries() -> None:
    assert [w.name for w in PAPER_WINDOWS][:1] == ["N0.1"]
    assert "highpass" in reconstruction_names() and "firenet" in reconstruction_names()
    assert descriptor_names() == ["hog", "netvlad", "pixels", "sad"]


def test_describe_traverse_returns_one_matrix_per_window_set(recording: Path,
                                                             tmp_path: Path) -> None:
    out = describe_traverse(recording, PLACES, windows=WINDOWS, cache_dir=tmp_path / "c",
                            progress=False)
    assert list(out) == ["N0.3", "T44ms"]
    for d in out.values():
        assert d.shape == (5, 1920) and d.dtype == np.float32
        np.testing.assert_array_equal(d[2], d[3])  # the same place time twice
        assert not np.array_equal(d[0], d[1])
    # rows follow the order of the place times
    perm = np.array([4, 2, 0, 1, 3])
    shuffled = describe_traverse(recording, PLACES[perm], windows=WINDOWS, progress=False)
    for name, d in out.items():
        np.testing.assert_array_equal(shuffled[name], d[perm])
    # the cache holds the window tables, images and descriptors
    (cache_file,) = (tmp_path / "c").glob("traverse-*.h5")
    with h5py.File(cache_file, "r") as h5:
        assert set(h5["windows"]) == {"N0.3", "T44ms"}
        (method,) = h5["images"]
        assert method.startswith("highpass-")
        (places,) = h5[f"images/{method}/T44ms"]
        group = h5[f"images/{method}/T44ms/{places}"]
        assert group["images"].shape == (5, 48, 64) and group["images"].dtype == np.uint8
        assert group["done"][...].all()


@dataclass(frozen=True)
class FlakyConfig(EventCountConfig):
    fail_after: int = -1


class Flaky(EventCount):
    """An event-count frame that counts its calls and can be interrupted once."""

    name = "flaky_test"
    config_type = FlakyConfig
    calls = 0
    armed = True

    def reconstruct(self, events: EventArray) -> FloatImage:
        cfg: FlakyConfig = self.config
        if Flaky.armed and Flaky.calls == cfg.fail_after:
            Flaky.armed = False
            raise KeyboardInterrupt
        Flaky.calls += 1
        return super().reconstruct(events)


def test_an_interrupted_run_resumes_and_gives_the_same_descriptors(
    recording: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(reconstruction, "_REGISTRY", reconstruction._REGISTRY.copy())
    reconstruction.register_reconstruction(Flaky)
    places = T0_US + np.arange(100_000, 3_000_000, 250_000)  # 12 places
    want = describe_traverse(recording, places, windows=WINDOWS, reconstruction="event_count",
                             progress=False)
    cache = tmp_path / "cache"
    Flaky.calls, Flaky.armed = 0, True
    with pytest.raises(KeyboardInterrupt):
        describe_traverse(recording, places, windows=WINDOWS, reconstruction="flaky_test",
                          reconstruction_config={"fail_after": 17}, cache_dir=cache,
                          progress=False)
    assert Flaky.calls == 17  # all of N0.3's 12 windows, 5 of T44ms's
    Flaky.calls = 0
    got = describe_traverse(recording, places, windows=WINDOWS, reconstruction="flaky_test",
                            reconstruction_config={"fail_after": 17}, cache_dir=cache,
                            progress=False)
    assert Flaky.calls == 7  # only the images not written before the interruption
    for name in want:
        np.testing.assert_array_equal(got[name], want[name])
    Flaky.calls = 0
    again = describe_traverse(recording, places, windows=WINDOWS, reconstruction="flaky_test",
                              reconstruction_config={"fail_after": 17}, cache_dir=cache,
                              progress=False)
    assert Flaky.calls == 0  # everything is cached
    assert all(np.array_equal(again[k], got[k]) for k in got)
    # another config is another cache entry
    describe_traverse(recording, places, windows=WINDOWS, reconstruction="flaky_test",
                      reconstruction_config={"fail_after": 17, "clip_count": 3}, cache_dir=cache,
                      progress=False)
    assert Flaky.calls == 24


def test_every_descriptor_runs_through_the_pipeline(recording: Path) -> None:
    for name, dim in [("hog", 35_721), ("pixels", 64 * 48)]:
        out = describe_traverse(recording, PLACES[:2], windows=WINDOWS[:1],
                                reconstruction="polarity", descriptor=name, progress=False)
        assert out["N0.3"].shape == (2, dim)


def test_bad_input_gets_one_clear_error(recording: Path, tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(EvalError, match="unknown reconstruction 'spade'; valid reconstructions:"):
        describe_traverse(recording, PLACES, windows=WINDOWS, reconstruction="spade")
    with pytest.raises(EvalError, match="unknown descriptor 'orb'; valid descriptors: hog, "):
        describe_traverse(recording, PLACES, windows=WINDOWS, descriptor="orb")
    with pytest.raises(EvalError, match="integer µs since the Unix epoch"):
        describe_traverse(recording, PLACES / 1e6, windows=WINDOWS)
    with pytest.raises(EvalError, match=r"60000 events, fewer than one N25 window of N = 76800"):
        describe_traverse(recording, PLACES, windows=[WindowSpec("count", 25.0)], progress=False)
    with pytest.raises(EvalError, match="shorter than one T5000ms window"):
        describe_traverse(recording, PLACES, windows=[WindowSpec("duration", 5000)],
                          progress=False)
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(EvalError, match="needs PyTorch"):
        describe_traverse(recording, PLACES, windows=WINDOWS, descriptor="netvlad",
                          descriptor_config={"weights": str(recording)})


def test_a_corrupt_cache_file_is_moved_aside(recording: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    first = describe_traverse(recording, PLACES, windows=WINDOWS[:1], cache_dir=cache,
                              progress=False)
    (cache_file,) = cache.glob("*.h5")
    cache_file.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 64)  # a truncated HDF5 file
    with pytest.warns(UserWarning, match="moved it to"):
        again = describe_traverse(recording, PLACES, windows=WINDOWS[:1], cache_dir=cache,
                                  progress=False)
    np.testing.assert_array_equal(again["N0.3"], first["N0.3"])
    assert (cache / (cache_file.name + ".corrupt")).exists()


def test_one_stream_pass_serves_every_window_set(recording: Path) -> None:
    together = describe_traverse(recording, PLACES, windows=WINDOWS, progress=False)
    for spec in WINDOWS:
        alone = describe_traverse(recording, PLACES, windows=[spec], progress=False)
        np.testing.assert_array_equal(alone[spec.name], together[spec.name])
