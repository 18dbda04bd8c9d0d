"""The disk guard: a recording stops, finished and readable, before its disk is full."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

import evpr_dataset.mock  # noqa: F401 - registers mock:// URLs
from evpr_dataset.cli.main import cli
from evpr_dataset.cli.record_output import DISK_GUARD_EXIT
from evpr_dataset.davis import DeviceConfig, capture, open_device
from evpr_dataset.errors import RecordingError
from evpr_dataset.recording import RecordingReader, recording_is_finished
from evpr_dataset.recording.disk_guard import DiskGuard
from evpr_dataset.recording.recording_set import RecordingSet
from evpr_dataset.recording.split import SplitRecordingWriter

MOCK = "mock://?scene=bars&seed=2&rate=3e5"
MIB = 1024**2


def test_the_guard_trips_under_the_margin_and_stays_tripped(tmp_path: Path) -> None:
    free = iter([50 * MIB, 20 * MIB, 9 * MIB, 60 * MIB])
    guard = DiskGuard(tmp_path / "rec.mcap", 10 * MIB, free=lambda _p: next(free))
    assert [guard.requested() for _ in range(3)] == [False, False, True]
    assert guard.requested() and guard.tripped  # more space later changes nothing
    assert guard.free_at_stop == 9 * MIB
    assert "9.0 MiB free, margin 10.0 MiB" in guard.message()
    off = DiskGuard(tmp_path, 0, free=lambda _p: 0)
    off.check_start()
    assert not off.requested()


def test_the_guard_refuses_to_start_without_the_margin(tmp_path: Path) -> None:
    seen: list[Path] = []

    def free(path: Path) -> int:
        seen.append(path)
        return MIB

    guard = DiskGuard(tmp_path / "not" / "yet" / "rec.mcap", 2 * MIB, free=free)
    with pytest.raises(RecordingError, match=r"only 1\.0 MiB free .*lower --min-free"):
        guard.check_start()
    assert seen == [tmp_path]  # the nearest folder that exists


def test_a_split_capture_stops_finished_before_the_disk_is_full(tmp_path: Path) -> None:
    disk = 4 * MIB  # a disk this size, holding nothing but the recording

    def used() -> int:
        return sum(p.stat().st_size for p in tmp_path.rglob("*") if p.is_file())

    out = tmp_path / "set"
    guard = DiskGuard(out, 2 * MIB, free=lambda _p: disk - used())
    with open_device(MOCK, realtime=False) as cam:
        # No frames: the margin must hold what the writer still buffers at the stop (its
        # 0.5 s reorder window), and events alone keep that well under 2 MiB here.
        cam.configure(DeviceConfig(aps=False))
        with SplitRecordingWriter(out, split_bytes=MIB // 2, warm_messages=False) as rec:
            result = capture(cam, rec, duration_s=60, stop_requested=guard.requested)
    assert guard.tripped and result.stop_reason == "interrupted"
    assert used() < disk
    assert recording_is_finished(out)
    with RecordingReader(out) as r:
        assert r.complete and r.count_events() == result.events > 0
        assert r.metadata["evpr.capture"]["stop_reason"] == "interrupted"
        assert isinstance(r, RecordingSet) and len(r.parts) > 1  # it did split


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """An 8 MiB tmpfs (skipped where mounting is not permitted)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if shutil.which("mount") is None or os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root and mount(8)")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mnt)],
                          capture_output=True, text=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, check=False)


def test_record_on_a_small_disk_stops_finished_and_exits_3(small_disk: Path) -> None:
    out = small_disk / "drive.mcap"
    result = CliRunner().invoke(cli, ["record", str(out), "--device", MOCK, "--no-realtime",
                                      "--duration", "120", "--min-free", "3MiB",
                                      "--no-aps"])
    assert result.exit_code == DISK_GUARD_EXIT == 3, result.output
    assert "nearly full" in result.stderr and f"{out} is complete" in result.stderr
    assert "Traceback" not in result.output
    assert shutil.disk_usage(small_disk).free > MIB
    assert recording_is_finished(out)
    with RecordingReader(out) as r:
        assert r.complete and r.count_events() > 100_000
    # Less than the margin free: refused before the camera starts, one line, exit 1.
    again = CliRunner().invoke(cli, ["record", str(small_disk / "more.mcap"), "--device", MOCK,
                                     "--duration", "1", "--min-free", "7MiB"])
    assert again.exit_code == 1 and "lower --min-free" in again.stderr
    assert not (small_disk / "more.mcap").exists()
