"""``record --device A --device B``: two mocked cameras on one clock in one recording."""

from __future__ import annotations

import itertools
import json
import re
import threading
import time
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.recording import RecordingReader

_CABLES = itertools.count()


def _url(serial: str, sync: str | None) -> str:
    url = f"mock://?scene=bars&seed=5&rate=2e5&serial={serial}"
    return url + (f"&sync={sync}" if sync else "")


def _record(out: Path, *, cable: bool, extra: tuple[str, ...] = (),
            duration: str = "0.5") -> tuple[int, str, str]:
    name = f"rec{next(_CABLES)}" if cable else None
    result = CliRunner().invoke(cli, [
        "record", str(out), "--device", _url("A", name), "--device", _url("B", name),
        "--duration", duration, "--no-realtime", "--min-free", "0", *extra])
    return result.exit_code, result.stdout, result.stderr


def test_two_cameras_on_a_sync_cable_share_one_clock(tmp_path: Path) -> None:
    out = tmp_path / "two.mcap"
    code, stdout, stderr = _record(out, cable=True)
    assert code == 0, stdout + stderr
    assert "camera B is locked to master A (offset 0 µs)" in stderr
    assert f"{out} dvs0 (A): 0.50 s" in stdout
    # The slave started a little after the master; both stop at the same instant.
    found = re.search(rf"{re.escape(str(out))} dvs1 \(B\): (\d\.\d\d) s", stdout)
    assert found is not None and 0.2 <= float(found.group(1)) <= 0.5
    with RecordingReader(out) as first, RecordingReader(out, camera="dvs1") as second:
        assert first.cameras == ["dvs0", "dvs1"] and first.camera == "dvs0"
        assert {"/dvs0/events", "/dvs1/events", "/evpr/dvs1/stats"} <= set(
            first.summary().channels)
        a, b = first.read_events(), second.read_events()
        assert second.summary().events == b.size and first.count_events() == a.size
        # Side by side on one clock, watching the same scene: the same events at the same
        # µs wherever both recorded (each starts with its first batch after the sync).
        lo = max(a["t"][0], b["t"][0])
        assert a["t"][-1] == b["t"][-1]  # both end at the same instant
        assert np.array_equal(a[a["t"] >= lo], b[b["t"] >= lo])
        assert a[a["t"] >= lo].size > 20_000
        sync = first.metadata["evpr.sync"]
        assert sync["master"] == "A" and sync["slaves"] == ["B"]
        assert sync["offsets_us"] == {"B": 0} and sync["all_locked"]
        assert first.metadata["evpr.dvs1.device"]["device"]["serial"] == "B"
        assert first.metadata["evpr.dvs1.capture"]["stop_reason"] == "duration"


def test_without_the_cable_the_offset_is_reported_not_locked(tmp_path: Path) -> None:
    out = tmp_path / "apart.mcap"
    code, stdout, stderr = _record(out, cable=False, extra=("--json",))
    assert code == 0, stdout + stderr
    assert "camera B is not locked to master A's clock" in stderr
    assert "2 cameras say they are timestamp master" in stderr
    sync = json.loads(stdout)["sync"]
    assert sync["offsets_us"] == {"B": None} and not sync["all_locked"]
    with RecordingReader(out) as r:
        assert r.metadata["evpr.sync"] == sync


def test_a_cable_pulled_during_the_drive_is_reported(tmp_path: Path) -> None:
    from evpr_dataset.mock import sync

    name = f"rec{next(_CABLES)}"
    pulled = threading.Event()

    def pull_midway() -> None:
        # Once the master has streamed 0.2 s of device time, the cable comes off.
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            found = sync._CABLES.get(name)
            master = found.master if found is not None else None
            clock = master.device_clock if master is not None else None
            if (found is not None and clock is not None and clock.scene_origin_us is not None
                    and clock.device_us - clock.scene_origin_us > 200_000):
                found.unplug()
                pulled.set()
                return
            time.sleep(0.001)

    puller = threading.Thread(target=pull_midway, daemon=True)
    puller.start()
    out = tmp_path / "pulled.mcap"
    result = CliRunner().invoke(cli, [
        "record", str(out), "--device", _url("A", name), "--device", _url("B", name),
        "--duration", "0.6", "--no-realtime", "--min-free", "0"])
    puller.join(timeout=60)
    assert pulled.is_set() and result.exit_code == 0, result.output
    assert "camera B lost master A's clock at" in result.stderr
    with RecordingReader(out) as r:
        sync_record = r.metadata["evpr.sync"]
    assert sync_record["offsets_us"] == {"B": 0}  # locked at the start
    assert set(sync_record["lost_lock_us"]) == {"B"} and not sync_record["all_locked"]


def test_each_camera_of_two_has_its_own_colour_filter(tmp_path: Path) -> None:
    out = tmp_path / "colour.mcap"
    result = CliRunner().invoke(cli, [
        "record", str(out), "--device", _url("A", "colour") + "&color=1",
        "--device", _url("B", "colour"), "--duration", "0.3", "--no-realtime",
        "--min-free", "0"])
    assert result.exit_code == 0, result.output
    with RecordingReader(out) as first, RecordingReader(out, camera="dvs1") as second:
        assert "evpr.device" not in first.metadata  # only evpr.dvs0.*, evpr.dvs1.*
        assert first.color_filter is not None and first.color_filter.name == "RGBG"
        assert second.color_filter is not None and second.color_filter.name == "mono"


def test_two_cameras_into_a_split_set_each_part_holding_both(tmp_path: Path) -> None:
    out = tmp_path / "pair.mcap"
    # The cameras' data begins once the slave is locked, a share of the second that
    # depends on how the machine schedules their start: 1 s in parts of 100 ms leaves
    # several parts however late that is.
    code, stdout, stderr = _record(out, cable=True, duration="1.0",
                                   extra=("--split-duration", "100ms", "--json"))
    assert code == 0, stdout + stderr
    folder = tmp_path / "pair"  # a set's folder drops the .mcap suffix
    assert not out.exists() and (folder / "metadata.yaml").is_file()
    report = json.loads(stdout)
    assert report["path"] == str(folder)
    parts = sorted(folder.glob("pair_*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    assert len(parts) >= 3
    times = []
    for camera in ("dvs0", "dvs1"):
        with RecordingReader(folder, camera=camera) as r:
            times += [r.read_events()["t"], r.read_imu()["t"],
                      np.array([f.t_us for f in r.iter_frames()], dtype=np.int64)]
    first, last = (f(np.concatenate(times)) for f in (np.min, np.max))
    # One part per 100 ms cell of the grid from the first message written to the last
    # (the earliest time may come a batch after the first message, hence one more).
    cells = (int(last) - int(first)) // 100_000 + 1
    assert cells - 1 <= len(parts) <= cells + 1
    both = 0
    for part in parts:  # each opens alone, with the rig's metadata
        with RecordingReader(part) as r:
            assert r.cameras and set(r.cameras) <= {"dvs0", "dvs1"}
            assert r.metadata["evpr.sync"]["master"] == "A"
            if "dvs1" in r.cameras:
                assert r.metadata["evpr.dvs1.device"]["device"]["serial"] == "B"
            both += r.cameras == ["dvs0", "dvs1"]
    # A camera whose batches run behind the other's writes into the open part, so a part
    # may hold one camera only; most hold both.
    assert both >= 2
    for i, camera in enumerate(("dvs0", "dvs1")):
        with RecordingReader(folder, camera=camera) as r:
            assert r.complete and r.camera == camera and r.cameras == ["dvs0", "dvs1"]
            captured = report["cameras"][i]
            events = r.read_events()
            assert events.size == captured["events"] == r.summary().events
            assert np.all(np.diff(events["t"]) >= 0)  # in time order across the parts
            frames = list(r.iter_frames())
            assert len(frames) == captured["frames"]
            assert [f.index for f in frames] == list(range(len(frames)))
    with RecordingReader(folder) as r:
        assert r.camera == "dvs0"
