"""GPS through a real gpsd, fed the shared receiver log by gpsfake (Debian's gpsd-clients)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evpr_dataset.gps import GPS_METADATA, GpsLogger
from evpr_dataset.gps.fake import log_lines
from evpr_dataset.groundtruth.nmea import read_nmea_text

GPSFAKE = shutil.which("gpsfake")
pytestmark = [
    # Starting gpsd and playing the log takes some seconds.
    pytest.mark.slow,
    pytest.mark.skipif(
        GPSFAKE is None or shutil.which("gpsd", path=os.environ.get("PATH", "") + ":/usr/sbin")
        is None, reason="gpsfake/gpsd are not installed (Debian: apt-get install gpsd "
                        "gpsd-clients)"),
]


class _Sink:
    """Collects what the logger writes."""

    def __init__(self) -> None:
        self.nmea: list[tuple[int, str]] = []
        self.fixes = 0
        self.metadata: dict[str, Any] = {}

    def write_nmea(self, t_us: int, sentence: str, *, frame_id: str | None = None) -> None:
        self.nmea.append((t_us, sentence))

    def write_gps(self, fixes: np.ndarray[Any, Any], **_: Any) -> None:
        self.fixes += len(fixes)

    def set_metadata(self, name: str, data: Any) -> None:
        self.metadata[name] = data


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def test_sentences_through_gpsd_are_the_receivers(shared_dir: Path, tmp_path: Path) -> None:
    log = shared_dir / "event_data/nmea/gpsd_haicom-305N.log"
    sentences = log_lines(read_nmea_text(log)[1])
    port = _free_port()
    env = {**os.environ, "PATH": os.environ.get("PATH", "") + ":/usr/sbin"}
    # -1: play the log once; -c: 10 ms between sentences; its own session, to end it whole.
    fake = subprocess.Popen([str(GPSFAKE), "-1", "-q", "-c", "0.01", "-P", str(port), str(log)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                            cwd=tmp_path, start_new_session=True)
    gps = GpsLogger(f"gpsd://127.0.0.1:{port}").start()
    sink = _Sink()
    try:
        deadline = time.monotonic() + 60
        while gps.received < 40 and time.monotonic() < deadline:
            gps.poll(sink)  # type: ignore[arg-type]
            time.sleep(0.05)
        gps.finish(sink)  # type: ignore[arg-type]
    finally:
        gps.close()
        os.killpg(fake.pid, signal.SIGTERM)
        fake.wait(timeout=30)
    got = [s for _t, s in sink.nmea]
    assert len(got) >= 40
    # gpsd passes the receiver's sentences on unchanged: a run of the log's, in order.
    assert any(sentences[i:i + len(got)] == got for i in range(len(sentences)))
    meta = sink.metadata[GPS_METADATA]
    assert meta["bad_bytes"] == 0 and meta["sentences"] == len(got)  # gpsd's JSON is not NMEA
    assert sink.fixes == meta["fixes"] > 0
