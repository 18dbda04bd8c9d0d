"""Split recordings: a set of parts that reads back exactly as one file would."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.errors import RecordingError
from evpr_dataset.recording import RecordingReader, RecordingWriter, recording_is_finished
from evpr_dataset.recording.recording_set import RecordingSet
from evpr_dataset.recording.split import (
    SplitRecordingWriter,
    parse_duration_us,
    parse_size,
)
from evpr_dataset.samples import Frame
from tests.conftest import T0_US, random_events

MOCK = "mock://?scene=bars&seed=3&rate=3e5"


def _record(out: Path, *extra: str) -> None:
    result = CliRunner().invoke(cli, ["record", str(out), "--device", MOCK, "--duration", "0.6",
                                      "--no-realtime", "--min-free", "0", *extra])
    assert result.exit_code == 0, result.output


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The same mocked camera (same seed) recorded into one file and into a split set."""
    root = tmp_path_factory.mktemp("split")
    whole, split = root / "whole.mcap", root / "drive.mcap"
    _record(whole)
    _record(split, "--split-duration", "200ms")
    return whole, root / "drive"  # the set's folder drops the .mcap suffix


def _content(path: Path) -> dict[str, Any]:
    """Everything a reader gives, with times relative to the camera's clock anchor."""
    with RecordingReader(path) as r:
        t0 = r.metadata["evpr.device"]["clock"]["device_zero_unix_us"]
        events = r.read_events()
        events["t"] -= t0
        imu = r.read_imu()
        imu["t"] -= t0
        special = r.read_special()
        special["t"] -= t0
        device = r.metadata["evpr.device"]
        capture = r.metadata["evpr.capture"]
        return {
            "events": events,
            "batches": [(int(b["t"][0]) - t0, b.size) for b in r.iter_events(batch_us=50_000)],
            "window": r.events_between(t0 + 150_000, t0 + 450_000).size,
            "frames": [(f.t_us - t0, f.exposure_start_us - t0, f.exposure_end_us - t0, f.index,
                        f.encoding, f.image.tobytes()) for f in r.iter_frames()],
            "imu": imu.tobytes(),
            "special": special.tobytes(),
            "stats": [(s.interval_start_us - t0, s.interval_end_us - t0, s.events, s.frames,
                       s.imu_samples) for s in r.iter_stats()],
            "device": {k: v for k, v in device.items() if k != "clock"},
            "capture": {k: capture[k] for k in ("events", "frames", "imu_samples",
                                                "special_events", "stop_reason", "duration_s")},
            "count": r.count_events(),
            "complete": r.complete,
            "type": type(r),
        }


def test_a_split_set_reads_back_event_for_event_as_the_unsplit_file(
        pair: tuple[Path, Path]) -> None:
    whole, split = pair
    a, b = _content(whole), _content(split)
    assert a["type"] is RecordingReader and b["type"] is RecordingSet
    assert a["events"].size > 150_000
    assert np.array_equal(a["events"], b["events"])  # nothing lost or doubled at a split
    for key in ("batches", "window", "frames", "imu", "special", "stats", "device", "capture",
                "count", "complete"):
        assert a[key] == b[key], key
    assert len(a["frames"]) == 15 and a["complete"]


def test_each_part_is_a_complete_recording_and_the_folder_a_rosbag2_bag(
        pair: tuple[Path, Path]) -> None:
    from rosbags.highlevel import AnyReader

    _whole, split = pair
    info = yaml.safe_load((split / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    names = info["relative_file_paths"]
    # 0.6 s in parts of 200 ms (a fourth only when the last frame or IMU samples fall past
    # 600 ms of the first message)
    assert names == [f"drive_{i}.mcap" for i in range(len(names))] and 3 <= len(names) <= 4
    assert sorted(p.name for p in split.iterdir()) == sorted([*names, "metadata.yaml"])
    events = 0
    for name in names:
        part = split / name
        assert recording_is_finished(part)
        with RecordingReader(part) as r:  # alone, with the camera's metadata
            assert r.complete and "evpr.device" in r.metadata
            events += r.count_events()
    with RecordingReader(split) as r:
        assert events == r.count_events() and r.summary().events == events
    assert recording_is_finished(split)
    with AnyReader([split]) as bag:
        assert bag.message_count == info["message_count"]
        assert sum(1 for _ in bag.messages()) == info["message_count"]


def test_commands_take_the_set_as_one_recording(pair: tuple[Path, Path], tmp_path: Path) -> None:
    whole, split = pair
    runner = CliRunner()

    def info(path: Path) -> dict[str, Any]:
        result = runner.invoke(cli, ["info", "--json", str(path)])
        assert result.exit_code == 0, result.output
        return dict(json.loads(result.stdout))

    a, b = info(whole), info(split)
    for key in ("events", "frames", "imu_samples", "special_events", "stats_records",
                "duration_s", "sensor_size"):
        assert a[key] == b[key], key
    assert b["file_bytes"] == sum(p.stat().st_size for p in split.glob("*.mcap"))
    cleaned = tmp_path / "clean.mcap"
    result = runner.invoke(cli, ["clean", str(split), str(cleaned)])
    assert result.exit_code == 0, result.output
    with RecordingReader(cleaned) as r:
        assert 0 < r.count_events() <= a["events"] and r.summary().frames == a["frames"]
    landmarks = tmp_path / "lm.csv"
    result = runner.invoke(cli, ["gt", "template", str(split), "-o", str(landmarks), "--hash"])
    assert result.exit_code == 0, result.output


def test_a_missing_part_is_one_clear_error(pair: tuple[Path, Path], tmp_path: Path) -> None:
    _whole, split = pair
    broken = tmp_path / "drive"
    shutil.copytree(split, broken)
    (broken / "drive_1.mcap").unlink()
    with pytest.raises(RecordingError, match=r"drive_1\.mcap, a part .*metadata\.yaml lists"):
        RecordingReader(broken)
    result = CliRunner().invoke(cli, ["info", str(broken)])
    assert result.exit_code == 1
    assert "drive_1.mcap" in result.stderr and "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RecordingError, match="no recording in it"):
        RecordingReader(empty)


def _crash(split: Path, crashed: Path, tmp_path: Path, *,
           empty_tail: bool = False) -> tuple[str, np.ndarray]:
    """Copy ``split`` as a writer killed in its last part with events leaves it.

    metadata.yaml lists the parts before it only, and that part has complete chunks but no
    summary.  A last part holding no events (the last frame or IMU samples past 600 ms) is
    dropped from the copy as if the writer had died before it.
    ``empty_tail``: killed as it opened one more part (a header, no complete chunk).
    Returns the cut part's name and the events the whole part had.
    """
    shutil.copytree(split, crashed)
    meta = yaml.safe_load((crashed / "metadata.yaml").read_text())
    names = meta["rosbag2_bagfile_information"]["relative_file_paths"]
    counts = []
    for name in names:
        with RecordingReader(split / name) as r:
            counts.append(r.count_events())
    cut = max(i for i, n in enumerate(counts) if n)
    assert cut >= 2, f"0.6 s of events in parts of 200 ms, yet the counts are {counts}"
    for name in names[cut + 1:]:
        (crashed / name).unlink()
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = names[:cut]
    (crashed / "metadata.yaml").write_text(yaml.safe_dump(meta))
    with RecordingReader(split / names[cut]) as r:
        last = r.read_events()
    # The part as its writer left it: complete chunks on disk, no summary; the events of the
    # still-open packet cell are lost, as a killed writer loses them.
    writer = RecordingWriter(tmp_path / "open.mcap", chunk_bytes=16 * 1024, warm_messages=False)
    writer.write_events(last)
    writer.flush()
    (crashed / names[cut]).write_bytes((tmp_path / "open.mcap").read_bytes())
    writer.close()
    if empty_tail:
        header = (crashed / names[cut]).read_bytes()[:600]
        (crashed / f"{crashed.name}_{cut + 1}.mcap").write_bytes(header)
    return names[cut], last


def test_a_part_the_writer_did_not_finish_is_read_and_the_set_is_unfinished(
        pair: tuple[Path, Path], tmp_path: Path) -> None:
    _whole, split = pair
    crashed = tmp_path / "drive"
    cut_name, cut = _crash(split, crashed, tmp_path)
    assert not recording_is_finished(crashed)
    with RecordingReader(crashed) as r, RecordingReader(split) as full:
        assert not r.complete and cut_name in r.stop_reason
        got = r.read_events()
        # Parts after the cut one hold no events (see _crash).
        assert full.count_events() > got.size > full.count_events() - cut.size
        assert np.array_equal(got, full.read_events()[: got.size])


def test_split_by_size_keeps_frame_numbers_and_every_event(tmp_path: Path) -> None:
    # Batches 0.5 s apart: the writer's reorder window (0.5 s) holds one at a time.
    events = random_events(400_000, span_us=40_000_000)
    image = np.zeros((260, 346), dtype=np.uint16)
    out = tmp_path / "sized"
    with SplitRecordingWriter(out, split_bytes=400_000, chunk_bytes=64 * 1024,
                              warm_messages=False) as rec:
        rec.set_metadata("evpr.device", {"serial": "1"})
        for k, batch in enumerate(np.array_split(events, 80)):
            rec.write_events(batch)
            rec.write_frame(Frame(int(batch["t"][-1]), image + k, int(batch["t"][-1]),
                                  int(batch["t"][-1]), "mono16", 0))
    assert len(rec.parts) > 3 and len(set(rec.parts)) == len(rec.parts)  # each part once
    for part in rec.parts:
        # A part ends at the first write after it reached the size on disk: over it by
        # what the writer still held (a batch in the reorder window, chunks in flight).
        assert part.stat().st_size < 400_000 + 512 * 1024
    with RecordingReader(out) as r:
        assert np.array_equal(r.read_events(), events)
        frames = list(r.iter_frames())
        assert [f.index for f in frames] == list(range(80))
        assert [int(f.image[0, 0]) for f in frames] == list(range(80))
        assert r.metadata["evpr.device"] == {"serial": "1"}
    for part in rec.parts[1:]:
        with RecordingReader(part) as r:
            assert r.metadata["evpr.device"] == {"serial": "1"}


def test_an_existing_set_is_refused_or_replaced(tmp_path: Path) -> None:
    out = tmp_path / "set"
    with SplitRecordingWriter(out, split_us=400_000, warm_messages=False) as rec:
        rec.write_events(random_events(1000, seed=1))
    assert len(rec.parts) == 3
    with pytest.raises(RecordingError, match="already exists"):
        SplitRecordingWriter(out, split_us=1000)
    with SplitRecordingWriter(out, split_us=10**9, overwrite=True, warm_messages=False) as rec:
        rec.write_events(random_events(10, seed=2, t0_us=T0_US))
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "set_0.mcap"]
    (out / "notes.txt").write_text("mine")
    with pytest.raises(RecordingError, match=r"notes\.txt"):
        SplitRecordingWriter(out, split_us=1000, overwrite=True)


def test_sizes_and_durations_parse() -> None:
    assert parse_size("4GiB") == 4 * 1024**3
    assert parse_size("500MB") == 500_000_000
    assert parse_size("2M") == 2_000_000
    assert parse_size("1048576") == 1 << 20
    assert parse_duration_us("10m") == 600_000_000
    assert parse_duration_us("1.5h") == 5_400_000_000
    assert parse_duration_us("300ms") == 300_000
    assert parse_duration_us("90") == 90_000_000
    for bad in ("4 parsecs", "", "-1GB"):
        with pytest.raises(ValueError, match="not a size"):
            parse_size(bad)
    result = CliRunner().invoke(cli, ["record", "x", "--split-size", "lots"])
    assert result.exit_code == 2 and "not a size" in result.output


@pytest.mark.parametrize("empty_tail", [False, True], ids=["cut", "cut+empty"])
def test_recover_finishes_a_killed_set_event_for_event(
        pair: tuple[Path, Path], tmp_path: Path, empty_tail: bool) -> None:
    _whole, split = pair
    crashed = tmp_path / "drive"
    _crash(split, crashed, tmp_path, empty_tail=empty_tail)
    with RecordingReader(crashed) as r:
        assert not r.complete
        kept = r.read_events()
        frames = [(f.t_us, f.image.tobytes()) for f in r.iter_frames()]
        imu = r.read_imu()
        meta = r.metadata
    with RecordingReader(split) as full:
        assert 0 < kept.size < full.count_events()
    target = tmp_path / "drive.recovered"
    result = CliRunner().invoke(cli, ["recover", str(crashed), str(target)])
    assert result.exit_code == 0, result.output
    assert "was unfinished" in result.stdout and f"{kept.size:,} events" in result.stdout
    assert ("left out" in result.stderr) == empty_tail
    assert recording_is_finished(target)
    names = sorted(p.name for p in target.glob("*.mcap"))
    listed = yaml.safe_load((target / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["relative_file_paths"]
    assert sorted(listed) == names and listed[0] == "drive.recovered_0.mcap"
    # The finished parts are copied as they are; only the cut one is rewritten.
    assert (target / listed[0]).read_bytes() == (crashed / "drive_0.mcap").read_bytes()
    with RecordingReader(target) as r:
        assert r.complete
        assert np.array_equal(r.read_events(), kept)
        assert [(f.t_us, f.image.tobytes()) for f in r.iter_frames()] == frames
        assert np.array_equal(r.read_imu(), imu)
        assert r.metadata["evpr.device"] == meta["evpr.device"]
    again = CliRunner().invoke(cli, ["recover", str(crashed), str(target)])
    assert again.exit_code == 1 and "--overwrite" in again.stderr


def test_export_takes_a_set_as_the_unsplit_file(pair: tuple[Path, Path], tmp_path: Path) -> None:
    whole, split = pair
    texts = []
    for source, name in ((whole, "whole.txt"), (split, "split.txt")):
        result = CliRunner().invoke(cli, ["export", "e2vid", str(source), str(tmp_path / name),
                                          "--time-origin", "first"])
        assert result.exit_code == 0, result.output
        texts.append((tmp_path / name).read_text())
    assert texts[0] == texts[1] and texts[0].count("\n") > 10_000


def _split_set(out: Path, events: np.ndarray, batches: int, **limits: Any) -> list[np.ndarray]:
    """Write ``events`` in ``batches`` writes with a frame after each; each part's events."""
    image = np.zeros((260, 346), dtype=np.uint16)
    with SplitRecordingWriter(out, warm_messages=False, **limits) as rec:
        for batch in np.array_split(events, batches):
            rec.write_events(batch)
            t = int(batch["t"][-1])
            rec.write_frame(Frame(t, image, t, t, "mono16", 0))
    parts = []
    for part in rec.parts:
        with RecordingReader(part) as r:
            parts.append(r.read_events())
    return parts


def test_parts_by_time_do_not_depend_on_how_the_data_was_batched(tmp_path: Path) -> None:
    # A recorder behind its camera writes bigger batches: the parts come out the same.
    events = random_events(30_000, span_us=1_000_000, seed=4)
    one = _split_set(tmp_path / "one", events, 1, split_us=200_000)
    many = _split_set(tmp_path / "many", events, 37, split_us=200_000)
    assert len(one) == len(many) == 5
    for a, b in zip(one, many, strict=True):
        assert np.array_equal(a, b)
    start = int(events["t"][0])
    for k, part in enumerate(one):  # each part is one cell of the grid from the first event
        assert part.size and start + k * 200_000 <= part["t"].min()
        assert part["t"].max() < start + (k + 1) * 200_000
    assert np.array_equal(np.concatenate(one), events)


def test_a_gap_in_the_data_leaves_no_empty_part(tmp_path: Path) -> None:
    early = random_events(1000, span_us=100_000, seed=5)
    late = random_events(1000, span_us=100_000, seed=6, t0_us=T0_US + 10_000_000)
    parts = _split_set(tmp_path / "gap", np.concatenate([early, late]), 2, split_us=1_000_000)
    assert [p.size for p in parts] == [1000, 1000]


def test_parts_by_size_end_even_below_one_message(tmp_path: Path) -> None:
    # A part is over a 1-byte limit once anything of it is on disk, yet each part takes its
    # first write: the writing goes on, part by part, and loses nothing.
    events = random_events(30_000, span_us=6_000_000, seed=7)
    parts = _split_set(tmp_path / "tiny", events, 6, split_bytes=1, chunk_bytes=4096)
    assert len(parts) >= 6
    assert np.array_equal(np.concatenate(parts), events)
