"""The GPS logger riding along a capture: a pseudo-terminal receiver, faults, health."""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import evpr_dataset.mock  # noqa: F401 - registers mock://
from evpr_dataset.davis import DeviceConfig, capture, open_device
from evpr_dataset.events import EventArray
from evpr_dataset.gps import GPS_METADATA, GpsLogger, GpsState, GpsStatsSink
from evpr_dataset.gps.fake import PtyReceiver, log_lines, synthetic_epochs, with_checksum
from evpr_dataset.groundtruth.nmea import read_nmea_text
from evpr_dataset.recording import RecordingReader, RecordingWriter

pytest.importorskip("serial")

MOCK = "mock://?scene=bars&seed=1&rate=2e4&process=0"


def _until(cond: Callable[[], bool], timeout_s: float = 60.0) -> bool:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(0.02)
    return True


class _Counted:
    """The sink capture writes to, counting the camera's events that pass through."""

    def __init__(self, sink: GpsStatsSink) -> None:
        self._sink = sink
        self.events = 0

    def write_events(self, events: EventArray) -> None:
        self.events += int(events.size)
        self._sink.write_events(events)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sink, name)


def _record(out: Path, gps: GpsLogger, stop: Callable[[int], bool]) -> dict[str, object]:
    """Record the real-time mock with ``gps`` riding along until ``stop(events so far)``.

    60 s at most.  ``stop`` sees how many camera events were written, so a test can wait
    for the camera's first events, which come later on a busy machine.
    """
    deadline = time.monotonic() + 60.0
    with open_device(MOCK, realtime=True) as cam:
        cam.configure(DeviceConfig())
        with RecordingWriter(out) as rec:
            sink = _Counted(gps.sink(rec))
            result = capture(cam, sink, observers=[gps],
                             stop_requested=lambda: stop(sink.events)
                             or time.monotonic() > deadline)
    return result.to_dict()


@pytest.fixture(scope="module")
def log_sentences() -> list[str]:
    from tests.conftest import SHARED

    log = SHARED / "event_data/nmea/gpsd_haicom-305N.log"
    if not log.is_file():
        pytest.skip("../shared/event_data is not present (a plain clone has no ../shared)")
    return log_lines(read_nmea_text(log)[1])


def test_the_shared_log_over_a_pty_goes_into_the_recording(
        tmp_path: Path, log_sentences: list[str]) -> None:
    groups = [log_sentences[i:i + 8] for i in range(0, len(log_sentences), 8)]
    rx = PtyReceiver(groups, interval_s=0.01)
    gps = GpsLogger(f"serial://{rx.path}?baud=4800").start()
    shown: list[np.void] = []
    gps.on_fix = shown.append  # as the live view subscribes
    try:
        # pyserial empties the input buffer as it opens the port: feed only after that.
        assert _until(lambda: gps.state() is not GpsState.DISCONNECTED)
        rx.start()
        out = tmp_path / "drive.mcap"
        result = _record(out, gps, lambda n: n > 0 and gps.received == len(log_sentences))
    finally:
        gps.close()
        rx.close()
    assert result["stop_reason"] == "interrupted" and int(str(result["events"])) > 0
    with RecordingReader(out) as r:
        nmea = r.read_nmea()
        fixes = r.read_gps()
        stats = list(r.iter_stats())
        meta = r.metadata[GPS_METADATA]
        assert r.summary().complete
    assert [s for _t, s in nmea] == log_sentences  # every sentence, raw, in order
    t = np.array([t for t, _s in nmea])
    assert np.all(np.diff(t) >= 0)
    assert len(fixes) == 68 and np.all(fixes["status"] >= 0)
    assert shown and shown[-1] == fixes[-1]  # the newest fix of each poll, the last one last
    assert sum(s.gps_sentences for s in stats) == len(log_sentences)
    assert sum(s.gps_fixes for s in stats) <= 68
    assert (meta["sentences"], meta["fixes"], meta["bad_bytes"], meta["disconnects"]) == (
        len(log_sentences), 68, 0, 0)
    assert meta["clock"]["epochs"] == 74  # an offset 19 years wide: the log is from 2007
    assert meta["clock"]["offset_us"] > 18 * 365 * 86400e6


def test_garbage_and_an_unplugged_receiver_leave_the_camera_recording(tmp_path: Path) -> None:
    garbage = bytes(range(0x80, 0xC0)) + b"\r\n"
    epochs = synthetic_epochs(hz=20)
    chunks = [garbage if k % 5 == 4 else next(epochs) for k in range(40)]
    rx = PtyReceiver(chunks, interval_s=0.01)
    gps = GpsLogger(f"serial://{rx.path}").start()
    try:
        assert _until(lambda: gps.state() is not GpsState.DISCONNECTED)
        rx.start()
        assert _until(rx.done.is_set)
        # Everything sent has arrived once the last of it did: then pull the cable.
        assert _until(lambda: gps.received == 2 * 32)
        statuses: list[str] = []

        def stop(events: int) -> bool:
            if events and gps.received == 64 and not statuses:
                rx.unplug()
                statuses.append("unplugged")
            return gps.state() is GpsState.DISCONNECTED and bool(statuses)

        out = tmp_path / "drive.mcap"
        result = _record(out, gps, stop)
        text = gps.status_text()
    finally:
        gps.close()
        rx.close()
    assert result["stop_reason"] == "interrupted" and int(str(result["events"])) > 0
    assert text.startswith("GPS unplugged")
    with RecordingReader(out) as r:
        stats = list(r.iter_stats())
        meta = r.metadata[GPS_METADATA]
        assert r.summary().complete and len(r.read_nmea()) == 64 and len(r.read_gps()) == 32
    assert meta["bad_bytes"] == 8 * len(garbage) == sum(s.gps_bad_bytes for s in stats)
    assert meta["disconnects"] == 1 and meta["last_error"]
    assert stats[-1].gps_state == GpsState.DISCONNECTED


class _Source:
    """A receiver whose bytes the test hands over, on a clock the test sets."""

    def __init__(self) -> None:
        self.pending: list[bytes] = []
        self.fail_open = False

    def open(self) -> None:
        if self.fail_open:
            raise FileNotFoundError(2, "No such file or directory: '/dev/ttyUSB0'")

    def read(self) -> bytes:
        time.sleep(0.005)
        return self.pending.pop(0) if self.pending else b""

    def close(self) -> None:
        pass


def test_no_fix_for_minutes_and_a_wrong_baud_rate_are_reported() -> None:
    now = [1_750_000_000_000_000]
    source = _Source()
    gps = GpsLogger("serial:///dev/ttyUSB0", source=source, clock_us=lambda: now[0]).start()
    try:
        void = with_checksum("GPGGA,120000.00,2712.6404,S,15303.1201,E,0,00,,,M,,M,,")
        for _ in range(3):
            source.pending.append(f"{void}\r\n".encode())
        assert _until(lambda: gps.received == 3)
        now[0] += 5 * 60 * 1_000_000  # five minutes of void fixes
        source.pending.append(f"{void}\r\n".encode())
        assert _until(lambda: gps.received == 4)
        fields = gps.stats_fields()
        assert fields["gps_state"] == GpsState.NO_FIX and fields["gps_no_fix_s"] == 300
        assert fields["gps_sentences"] == 4 and fields["gps_fixes"] == 0
        assert gps.status_text() == "GPS no fix 300 s"
        # A wrong baud rate: bytes keep coming, no sentence among them.
        rng = np.random.default_rng(0)
        source.pending.append(rng.integers(128, 256, 2000, dtype=np.uint8).tobytes())
        assert _until(lambda: gps.stats_fields()["gps_bad_bytes"] > 0 or False, 60)
        now[0] += 3_000_000
        assert gps.state() is GpsState.SILENT
        assert "garbage (wrong baud rate?)" in gps.status_text()
        assert gps.stats_fields()["gps_sentences"] == 0  # counts are per stats interval
    finally:
        gps.close()


def test_a_receiver_that_is_not_plugged_in_is_retried_and_counted_once() -> None:
    source = _Source()
    source.fail_open = True
    gps = GpsLogger("serial:///dev/ttyUSB0", source=source).start()
    try:
        assert _until(lambda: gps.state() is GpsState.DISCONNECTED)
        time.sleep(0.1)
        assert gps.stats_fields()["gps_disconnects"] == 1
        assert "No such file" in gps.status_text()
        source.fail_open = False
        now = dt.datetime.now(dt.UTC)
        source.pending.extend(f"{s}\r\n".encode() for s in next(synthetic_epochs(start=now)))
        assert _until(lambda: gps.received == 2, 60)
        assert gps.state() is GpsState.FIX and gps.status_text() == "GPS fix 8 sats HDOP 0.9"
    finally:
        gps.close()
