from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.events import EVENT_DTYPE
from evpr_dataset.recording import RecordingReader, recording_is_finished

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
    for exposure in ("0", "4194304"):
        code, _, err = run(str(out), "--device", MOCK, "--exposure-us", exposure,
                           "--no-realtime")
        assert code == 2, err
        assert (f"Invalid value for '--exposure-us': {exposure} is not in the range "
                "1<=x<=4194303.") in err
    assert all("Traceback" not in e for e in (err,))
    out.write_bytes(b"")
    code, _, err = run(str(out), "--device", MOCK, "--no-realtime")
    assert code == 1 and "already exists" in err


# A process started in the background (`nohup ... &`, a job of a script) inherits SIGINT
# ignored; record must finish the file on Ctrl-C either way, and leave the handler it
# found in place afterwards.
@pytest.mark.parametrize("inherited", [signal.default_int_handler, signal.SIG_IGN],
                         ids=["default", "ignored"])
def test_ctrl_c_finishes_the_file_and_exits_0(tmp_path: Path, inherited: object) -> None:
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
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM,
                                                     signal.SIGHUP)}
    signal.signal(signal.SIGINT, inherited)  # type: ignore[arg-type]
    try:
        code, stdout, stderr = run(str(out), "--device", "mock://?scene=test_interrupting",
                                   "--no-realtime")
        after = {sig: signal.getsignal(sig) for sig in before}
    finally:
        signal.signal(signal.SIGINT, before[signal.SIGINT])
    assert code == 0, stderr
    assert "(interrupted)" in stdout
    assert "SIGINT: stopping and finishing" in stderr
    assert "stopped by SIGINT after" in stderr and f"{out} is complete" in stderr
    with RecordingReader(out) as r:
        s = r.summary()
        assert s.complete and s.events > 0 and s.duration_s >= 0.25
        assert r.metadata["evpr.capture"]["stop_reason"] == "interrupted"
    # The handlers found before are back.
    assert after == {**before, signal.SIGINT: inherited}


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


def test_a_frame_interval_of_0_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    code, _, err = run(str(out), "--device", MOCK, "--frame-interval-us", "0", "--no-realtime",
                       "--duration", "0.2")
    assert code == 2 and "0 is no interval" in err and "back to back" in err
    assert "--no-aps" in err and not out.exists()
    code, _, err = run(str(out), "--device", MOCK, "--frame-interval-us", "-40000",
                       "--no-realtime", "--duration", "0.2")
    assert code == 2 and "negative" in err and not out.exists()
    code, _, err = run(str(out), "--device", MOCK, "--frame-interval-us", "8388608",
                       "--no-realtime", "--duration", "0.2")
    assert code == 2 and not out.exists()
    assert ("'--frame-interval-us': 8388608 µs is over the camera's longest interval, "
            "8388607 µs") in err


# --- signals, sent to a recording in a process of its own -------------------------------

# A real-time mock: the recording runs until a signal stops it, as a camera's does.
REALTIME_MOCK = "mock://?scene=bars&seed=1&rate=3e5"

# Runs `evpr-dataset ARGS...` with SIGHUP as argv[1] says (a terminal leaves it at its
# default, nohup ignores it).  argv[2] names a step to hold up, once, for a minute (a slow
# camera, a slow disk), so that a second signal surely arrives while it goes on.
CHILD = textwrap.dedent("""
    import signal, sys, time
    sighup, hold, args = sys.argv[1], sys.argv[2], sys.argv[3:]
    signal.signal(signal.SIGHUP, signal.SIG_IGN if sighup == "ignored" else signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)

    def held(cls, name):
        original = getattr(cls, name)
        state = {"held": False}

        def wrapper(self, *a, **kw):
            if not state["held"]:
                state["held"] = True
                print("[test] holding", file=sys.stderr, flush=True)
                time.sleep(60)
            return original(self, *a, **kw)

        setattr(cls, name, wrapper)

    if hold == "camera-stop":
        from evpr_dataset.davis.device import Davis346
        held(Davis346, "stop")
    elif hold == "file-finish":
        from evpr_dataset.recording.mcap_writer import McapFileWriter
        held(McapFileWriter, "finish")
    from evpr_dataset.cli.main import main
    main(args)
""")


class Recorder:
    """`evpr-dataset record` in a session of its own, with its stderr read as it comes."""

    def __init__(self, out: Path, *, sighup: str = "default", hold: str = "",
                 extra: tuple[str, ...] = ()) -> None:
        self.out = out
        self.proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, sighup, hold or "-", "record", str(out),
             "--device", REALTIME_MOCK, "--progress", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
        self._err = bytearray()
        self._lock = threading.Lock()
        assert self.proc.stderr is not None
        self._reader = threading.Thread(target=self._read, args=(self.proc.stderr,),
                                        daemon=True)
        self._reader.start()

    def _read(self, stream: object) -> None:
        while chunk := os.read(stream.fileno(), 4096):  # type: ignore[attr-defined]
            with self._lock:
                self._err += chunk

    @property
    def stderr(self) -> str:
        with self._lock:
            return self._err.decode(errors="replace")

    def wait_for(self, text: str, *, count: int = 1, timeout_s: float = 120) -> None:
        """Wait until stderr holds ``text`` ``count`` times (the recording goes on)."""
        deadline = time.monotonic() + timeout_s
        while self.stderr.count(text) < count:
            assert self.proc.poll() is None, f"record ended early: {self.stderr}"
            assert time.monotonic() < deadline, f"no {text!r} on stderr: {self.stderr}"
            time.sleep(0.05)

    def wait_for_events_on_disk(self, count: int, *, timeout_s: float = 120) -> None:
        """Wait until the unfinished file holds ``count`` events in finished chunks.

        Status lines come by wall time, but on a loaded machine the recording may be far
        behind it; what a test of an unfinished file needs is data on disk.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            assert self.proc.poll() is None, f"record ended early: {self.stderr}"
            # The file may not exist yet, or end in the middle of a chunk being written.
            with contextlib.suppress(Exception), RecordingReader(self.out) as r:
                if r.count_events() >= count:
                    return
            assert time.monotonic() < deadline, (
                f"fewer than {count} events in {self.out}: {self.stderr}")
            time.sleep(0.2)

    def send(self, sig: int) -> None:
        """Signal the whole process group, as a terminal, `timeout` or systemd do."""
        os.killpg(self.proc.pid, sig)

    def finish(self, timeout_s: float = 120) -> tuple[int, str, str]:
        """Wait for the exit; return the exit code, stdout and stderr."""
        try:
            code = self.proc.wait(timeout=timeout_s)  # stdout is one line: no pipe fills
        except subprocess.TimeoutExpired:
            self.send(signal.SIGKILL)
            raise
        assert self.proc.stdout is not None
        stdout = self.proc.stdout.read().decode()
        self._reader.join(timeout=10)
        return code, stdout, self.stderr


STATUS = " Mev/s "


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP],
                         ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_a_stop_signal_finishes_the_file(tmp_path: Path, sig: int) -> None:
    out = tmp_path / "run.mcap"
    rec = Recorder(out)
    rec.wait_for(STATUS)
    rec.send(sig)
    code, stdout, stderr = rec.finish()
    name = signal.Signals(sig).name
    assert code == 0, stderr
    assert "(interrupted)" in stdout and f"{out}: " in stdout
    assert f"{name}: stopping and finishing {out}" in stderr
    assert f"stopped by {name} after " in stderr and f"{out} is complete" in stderr
    assert "Traceback" not in stderr
    with RecordingReader(out) as r:
        s = r.summary()
        assert s.complete and s.events > 10_000 and s.frames > 0
        assert r.metadata["evpr.capture"]["stop_reason"] == "interrupted"
        assert r.count_events() == s.events


def test_a_hang_up_is_ignored_under_nohup(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    rec = Recorder(out, sighup="ignored")
    rec.wait_for(STATUS)
    rec.send(signal.SIGHUP)
    # It goes on recording: status lines keep coming after the hang-up.
    rec.wait_for(STATUS, count=rec.stderr.count(STATUS) + 2)
    rec.send(signal.SIGINT)
    code, _, stderr = rec.finish()
    assert code == 0, stderr
    assert "stopped by SIGINT" in stderr and "SIGHUP" not in stderr
    with RecordingReader(out) as r:
        assert r.summary().complete


@pytest.mark.parametrize(("hold", "second"), [("camera-stop", signal.SIGINT),
                                              ("file-finish", signal.SIGTERM)])
def test_a_second_interrupt_quits_and_prints_the_recover_command(
    tmp_path: Path, hold: str, second: int,
) -> None:
    out = tmp_path / "run.mcap"
    rec = Recorder(out, hold=hold)
    rec.wait_for(STATUS)
    rec.wait_for_events_on_disk(20_000)
    rec.send(signal.SIGINT)
    rec.wait_for("[test] holding")
    rec.send(second)
    code, stdout, stderr = rec.finish()
    name = signal.Signals(second).name
    assert code == 128 + second, stderr
    assert "SIGINT: stopping and finishing" in stderr
    assert f"{name} again: quit at once, so {out} is unfinished" in stderr
    assert "Traceback" not in stderr and "is complete" not in stderr and stdout == ""
    found = re.search(r"`(evpr-dataset recover [^`]+)`", stderr)
    assert found is not None, stderr
    argv = shlex.split(found.group(1))
    assert argv[:3] == ["evpr-dataset", "recover", str(out)]
    target = Path(argv[3])
    assert target.parent == out.parent and not target.exists()
    with RecordingReader(out) as r:
        assert not r.complete
        kept = r.read_events()
    assert kept.size > 10_000
    result = CliRunner().invoke(cli, argv[1:])
    assert result.exit_code == 0, result.output
    assert "was unfinished" in result.stdout
    with RecordingReader(target) as r:
        assert r.complete
        assert np.array_equal(r.read_events(), kept)


@pytest.mark.slow  # a real-time recording in a subprocess; the set's recovery is in test_split
def test_a_second_interrupt_leaves_a_split_set_that_the_printed_command_recovers(
    tmp_path: Path,
) -> None:
    out = tmp_path / "drive"
    rec = Recorder(out, hold="camera-stop", extra=("--split-duration", "300ms"))
    rec.wait_for(STATUS)
    rec.wait_for_events_on_disk(20_000)
    while len(list(out.glob("drive_*.mcap"))) < 3:  # a finished part or two, one open
        assert rec.proc.poll() is None, rec.stderr
        time.sleep(0.1)
    rec.send(signal.SIGINT)
    rec.wait_for("[test] holding")
    rec.send(signal.SIGINT)
    code, _stdout, stderr = rec.finish()
    assert code == 128 + signal.SIGINT, stderr
    assert f"SIGINT again: quit at once, so {out} is unfinished" in stderr
    found = re.search(r"`(evpr-dataset recover [^`]+)`", stderr)
    assert found is not None, stderr
    argv = shlex.split(found.group(1))
    assert argv[:3] == ["evpr-dataset", "recover", str(out)]
    target = Path(argv[3])
    assert target == tmp_path / "drive.recovered" and not target.exists()
    with RecordingReader(out) as r:
        assert not r.complete
        kept, frames = r.read_events(), [f.t_us for f in r.iter_frames()]
    result = CliRunner().invoke(cli, argv[1:])
    assert result.exit_code == 0, result.output
    assert "was unfinished" in result.stdout and f"wrote the set {target}" in result.stdout
    assert recording_is_finished(target)
    with RecordingReader(target) as r:
        assert r.complete
        assert np.array_equal(r.read_events(), kept)  # event for event
        assert [f.t_us for f in r.iter_frames()] == frames
