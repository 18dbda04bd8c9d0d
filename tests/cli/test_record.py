from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.events import EVENT_DTYPE
from evpr_dataset.recording import RecordingReader

MOCK = "mock://?scene=bars&seed=1&rate=3e5"


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, ["record", *args])
    return result.exit_code, result.stdout, result.stderr


def test_record_a_mock_camera(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    code, stdout, _ = run(str(out), "--device", MOCK, "--duration", "1.2", "--no-realtime",
                          "--biases", "ddd17", "--exposure-us", "2000",
                          "--frame-interval-us", "50000")
    assert code == 0, stdout
    assert f"{out}: 1.20 s" in stdout and "(duration)" in stdout
    with RecordingReader(out) as r:
        s = r.summary()
        assert s.complete and s.events > 300_000
        assert s.frames == 24 and s.imu_samples == 1200
        assert s.duration_s <= 1.2
        frames = list(r.iter_frames())
        assert frames[0].exposure_us == 2000
        assert frames[1].t_us - frames[0].t_us == 50_000
        assert len(list(r.iter_stats())) == 2
        meta = r.metadata["evpr.device"]
        assert meta["config"]["bias_preset"] == "ddd17"
        assert meta["config"]["frame_interval_us"] == 50_000
        assert meta["url"] == MOCK
        assert meta["device"]["serial"] == "00000001"


def test_record_without_aps_and_imu_as_json(tmp_path: Path) -> None:
    out = tmp_path / "dvs.mcap"
    code, stdout, _ = run(str(out), "--device", MOCK, "--duration", "0.3", "--no-realtime",
                          "--no-aps", "--no-imu", "--json")
    assert code == 0
    data = json.loads(stdout)
    assert data["stop_reason"] == "duration" and data["frames"] == 0
    assert data["imu_samples"] == 0 and data["events"] > 50_000
    assert data["path"] == str(out) and data["file_mb"] > 0


def test_same_seed_same_recording(tmp_path: Path) -> None:
    def events(name: str) -> np.ndarray:
        out = tmp_path / name
        assert run(str(out), "--device", MOCK, "--duration", "0.4", "--no-realtime")[0] == 0
        with RecordingReader(out) as r:
            ev = r.read_events()
            t0 = r.metadata["evpr.device"]["clock"]["device_zero_unix_us"]
        ev["t"] -= t0  # the anchor is the host's clock: only device time repeats
        return ev

    a, b = events("a.mcap"), events("b.mcap")
    assert a.dtype == EVENT_DTYPE and a.size > 100_000
    assert np.array_equal(a, b)


def test_unplug_exits_1_with_the_file_finished(tmp_path: Path) -> None:
    out = tmp_path / "pulled.mcap"
    code, stdout, stderr = run(str(out), "--device", MOCK + "&disconnect_after=20",
                               "--no-realtime")
    assert code == 1
    assert "(disconnected)" in stdout
    assert stderr.startswith("error: the camera was disconnected")
    assert f"complete in {out}" in stderr and "Traceback" not in stderr
    with RecordingReader(out) as r:
        assert r.summary().complete and r.summary().events > 0


def test_errors_are_one_line(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    code, _, err = run(str(out), "--device", MOCK, "--biases", "sunny", "--no-realtime")
    assert code == 1 and err.startswith("error: unknown bias preset 'sunny'")
    assert not out.exists()
    code, _, err = run(str(out), "--device", "mock://?scene=nope", "--no-realtime")
    assert code == 1 and "unknown mock scene 'nope'" in err
    code, _, err = run(str(out), "--device", "ftp://cam", "--no-realtime")
    assert code == 1 and "unknown device URL scheme 'ftp'" in err
    code, _, err = run(str(out), "--device", MOCK + "&firmware=10", "--no-realtime")
    assert code == 1 and "newer than firmware 6" in err
    code, _, err = run(str(out), "--device", MOCK + "&access_denied=1", "--no-realtime")
    assert code == 1 and "setup-udev" in err
    code, _, err = run(str(out), "--device", MOCK, "--exposure-us", "0", "--no-realtime")
    assert code == 1 and "exposure_us = 0" in err
    assert all("Traceback" not in e for e in (err,))
    out.write_bytes(b"")
    code, _, err = run(str(out), "--device", MOCK, "--no-realtime")
    assert code == 1 and "already exists" in err


def test_ctrl_c_finishes_the_file_and_exits_0(tmp_path: Path) -> None:
    import os
    import signal

    from evpr_dataset.mock import SceneOptions, SyntheticScene, register_scene
    from evpr_dataset.samples import SensorChunk

    class Interrupting(SyntheticScene):
        """Presses Ctrl-C once, a third of a second into the recording."""

        sent = False

        def chunk(self, start_us: int, end_us: int) -> SensorChunk:
            if start_us >= 300_000 and not Interrupting.sent:
                Interrupting.sent = True
                os.kill(os.getpid(), signal.SIGINT)
            return super().chunk(start_us, end_us)

    def factory(opts: SceneOptions) -> SyntheticScene:
        return Interrupting(seed=opts.seed)

    register_scene("test_interrupting", factory, replace=True)
    out = tmp_path / "stopped.mcap"
    code, stdout, stderr = run(str(out), "--device", "mock://?scene=test_interrupting",
                               "--no-realtime")
    assert code == 0, stderr
    assert "(interrupted)" in stdout
    with RecordingReader(out) as r:
        s = r.summary()
        assert s.complete and s.events > 0 and s.duration_s >= 0.25
        assert r.metadata["evpr.capture"]["stop_reason"] == "interrupted"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_finite_scene_ends_the_recording_by_itself(tmp_path: Path) -> None:
    out = tmp_path / "finite.mcap"
    code, stdout, stderr = run(str(out), "--device", MOCK + "&duration_s=0.35",
                               "--no-realtime", "--json")
    assert code == 0, stderr
    data = json.loads(stdout)
    assert data["stop_reason"] == "ended" and data["error"] is None
    assert data["duration_s"] == 0.35
    assert "the camera's stream ended after" in stderr and "the scene is over" in stderr
    with RecordingReader(out) as r:
        assert r.summary().complete
        ev = r.read_events()
        t0 = r.metadata["evpr.device"]["clock"]["device_zero_unix_us"]
        assert r.metadata["evpr.capture"]["stop_reason"] == "ended"
    assert ev.size > 80_000
    assert int(ev["t"][-1]) - t0 < 350_000 <= int(ev["t"][-1]) - t0 + 1000
