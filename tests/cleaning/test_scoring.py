"""Scoring cleaning against labels: the counts, the scores, the labels file, the command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from click.testing import CliRunner

from evpr_dataset.cleaning import (
    BackgroundActivityFilter,
    CleanOptions,
    KNoiseFilter,
    clean_events,
    clean_recording,
    find_bursts,
    find_hot_pixels,
    hot_pixel_mask,
    write_report,
)
from evpr_dataset.cleaning.scoring import FATES, format_scores, score_table
from evpr_dataset.cli import cli
from evpr_dataset.labels import LABELS, LabelError, LabelWriter, labels_path, read_labels
from evpr_dataset.recording import RecordingWriter
from tests.cleaning.planted import SENSOR, planted


def _labels(data_hot: npt.NDArray[np.bool_], data_burst: npt.NDArray[np.bool_],
            seed: int = 0) -> npt.NDArray[np.uint8]:
    """Planted hot and burst events as such; the rest signal or background at random."""
    rng = np.random.default_rng(seed)
    labels = rng.choice(np.array([0, 1], np.uint8), data_hot.size, p=[0.7, 0.3])
    labels[data_burst] = LABELS.index("burst")
    labels[data_hot] = LABELS.index("hot_pixel")
    return labels.astype(np.uint8)


OPTS = CleanOptions(ba_duration_us=3000, knoise_us=4000)


def test_scores_equal_an_independent_count() -> None:
    data = planted(n_background=60_000)
    labels = _labels(data.at_hot, data.in_burst)
    _out, result = clean_events(data.events, SENSOR, OPTS, labels=labels)
    # Each stage by hand, in the chain's order, each on what the earlier ones kept.
    ev = data.events
    fate = np.zeros(ev.size, dtype=np.int64)
    hot = hot_pixel_mask(ev, find_hot_pixels(ev, SENSOR), SENSOR)
    fate[hot] = FATES.index("hot_pixels")
    burst = find_bursts(ev, SENSOR)[2] & (fate == 0)
    fate[burst] = FATES.index("bursts")
    for stage, filt in (("background_activity", BackgroundActivityFilter(SENSOR, 3000)),
                        ("knoise", KNoiseFilter(SENSOR, 4000))):
        idx = np.flatnonzero(fate == 0)
        gone = ~filt.keep_mask(ev[idx])
        fate[idx[gone]] = FATES.index(stage)
    counts = np.zeros((len(LABELS), len(FATES)), dtype=np.int64)
    np.add.at(counts, (labels.astype(np.int64), fate), 1)
    assert result.scores == score_table(counts)
    assert all(result.scores["stages"][s]["removed"] == result.removed[s]
               for s in result.scores["stages"])
    chain = result.scores["chain"]
    hot_score = chain["kinds"]["hot_pixel"]
    assert hot_score["recall"] == 1.0 and chain["kinds"]["burst"]["recall"] > 0.99
    n_signal = int((labels == 0).sum())
    assert chain["signal_lost"] == chain["signal_removed"] / n_signal > 0


def test_score_formulas() -> None:
    counts = np.zeros((len(LABELS), len(FATES)), dtype=np.int64)
    counts[0, 0], counts[0, FATES.index("background_activity")] = 90, 10  # signal
    counts[1, 0], counts[1, FATES.index("background_activity")] = 10, 30  # background
    row = score_table(counts)["stages"]["background_activity"]
    assert row["signal_lost"] == pytest.approx(0.1)
    ba = row["kinds"]["background_activity"]
    assert (ba["precision"], ba["recall"]) == (pytest.approx(0.75), pytest.approx(0.75))
    assert ba["f1"] == pytest.approx(0.75)
    assert row["kinds"]["flicker"] == {"removed": 0, "precision": 0.0, "recall": None,
                                       "f1": None}
    assert "refractory" not in score_table(counts)["stages"]  # removed nothing
    text = format_scores(score_table(counts))
    assert text[0] == "labelled events: signal 100, background activity 40"
    assert text[-1].startswith("whole chain")


def _write(path: Path, events: np.ndarray, parts: int = 7) -> Path:
    with RecordingWriter(path, sensor_size=SENSOR) as rec:
        for part in np.array_split(events, parts):
            rec.write_events(part)
    return path


def test_streaming_scores_equal_in_memory_and_reach_the_command(tmp_path: Path) -> None:
    data = planted(n_background=60_000)
    labels = _labels(data.at_hot, data.in_burst, seed=1)
    src = _write(tmp_path / "drive.mcap", data.events)
    with LabelWriter(labels_path(src)) as lab:
        for part in np.array_split(labels, 5):
            lab.write(part)
    assert labels_path(src) == tmp_path / "drive.labels.npy"
    np.testing.assert_array_equal(np.load(labels_path(src)), labels)
    _out, expected = clean_events(data.events, SENSOR, OPTS, labels=labels)
    got = clean_recording(src, tmp_path / "a.mcap", OPTS, labels=labels_path(src),
                          batch_us=50_000, progress=False)
    assert got.scores == expected.scores and got.removed == expected.removed
    assert got.scores is not None
    paths = write_report(got, tmp_path / "rep")
    assert paths["scores"].read_text().splitlines() == format_scores(got.scores)
    assert json.loads(paths["summary"].read_text())["scores"] == json.loads(
        json.dumps(got.scores))
    result = CliRunner().invoke(cli, ["clean", str(src), str(tmp_path / "b.mcap"), "--ba-us",
                                      "3000", "--knoise-us", "4000", "--score",
                                      str(labels_path(src))])
    assert result.exit_code == 0, result.stderr
    lines = result.stdout.splitlines()
    at = lines.index(f"scores against {labels_path(src)} (precision / recall / F1, %):")
    assert lines[at + 1:] == [f"  {line}" for line in format_scores(got.scores)]


def test_bad_labels_files(tmp_path: Path) -> None:
    data = planted(n_background=2000, hot_events=10, burst_events=10)
    src = _write(tmp_path / "in.mcap", data.events, parts=1)
    short = tmp_path / "short.labels.npy"
    np.save(short, np.zeros(data.events.size - 1, np.uint8))
    wide = tmp_path / "wide.labels.npy"
    np.save(wide, np.zeros(data.events.size, np.int32))
    bad = tmp_path / "bad.labels.npy"
    np.save(bad, np.full(data.events.size, 9, np.uint8))
    junk = tmp_path / "junk.labels.npy"
    junk.write_bytes(b"not numpy")
    for path, needle in ((short, "but the recording holds"), (wide, "not a 1-D uint8"),
                         (bad, "label code 9"), (junk, "is not a labels file"),
                         (tmp_path / "none.npy", "does not exist")):
        with pytest.raises(LabelError, match=needle):
            read_labels(path, data.events.size)
        result = CliRunner().invoke(cli, ["clean", str(src), str(tmp_path / "o.mcap"),
                                          "--score", str(path)])
        assert result.exit_code == 1, (path, result.stdout)
        assert len(result.stderr.strip().splitlines()) == 1 and str(path) in result.stderr
        assert not (tmp_path / "o.mcap").exists()
    with pytest.raises(ValueError, match="labels for"):
        clean_events(data.events, SENSOR, labels=np.zeros(3, np.uint8))


def test_label_writer_leaves_nothing_on_error(tmp_path: Path) -> None:
    target = tmp_path / "x.labels.npy"
    with pytest.raises(RuntimeError), LabelWriter(target) as lab:
        lab.write([1, 2])
        raise RuntimeError
    assert list(tmp_path.iterdir()) == []
    with LabelWriter(target) as lab:
        lab.write([1, 2])
    with pytest.raises(LabelError, match="exists"):
        LabelWriter(target)
