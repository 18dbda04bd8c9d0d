"""The live view's observer: what the capture hands it, what a snapshot shows."""

from __future__ import annotations

import http.client
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from evpr_dataset.davis import DeviceConfig, capture, load_preset
from evpr_dataset.davis.capture import CaptureStatus
from evpr_dataset.events import make_events
from evpr_dataset.liveview import MAX_EVENTS_PER_BATCH, LiveView, LiveViewServer
from evpr_dataset.liveview.view import CODE_STEP
from evpr_dataset.pictures import BACKGROUND_RGB, OFF_RGB, ON_RGB, POLARITY_RGB
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import GPS_DTYPE, Frame
from tests.davis.mockutil import device

SENSOR = (346, 260)
NO_IMU = np.zeros(0, dtype=[("t", "<i8")])


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def decode(png: bytes) -> npt.NDArray[np.uint8]:
    """The picture in RGB: a grey code picture coloured as the page does, or a frame."""
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None
    if img.ndim == 2:
        assert set(np.unique(img)) <= {0, CODE_STEP, 2 * CODE_STEP}
        out: npt.NDArray[np.uint8] = POLARITY_RGB[(img // CODE_STEP).astype(np.intp)]
        return out
    return np.ascontiguousarray(img[..., ::-1], dtype=np.uint8)


def status(elapsed: float, rate: float, *, dropped: int = 0, lag_us: int = 0) -> CaptureStatus:
    return CaptureStatus(elapsed_s=elapsed, events=int(rate * elapsed), frames=0,
                         imu_samples=0, event_rate_hz=rate, frame_rate_hz=0.0,
                         imu_rate_hz=0.0, dropped_transfers=dropped, dropped_bytes=0,
                         dropped_events=dropped * 100, garbled_words=0, queue_depth=1,
                         queue_capacity=256, queue_lag_us=lag_us)


def test_snapshot_draws_the_events_since_the_last_one_and_the_last_frame() -> None:
    clock = Clock()
    view = LiveView(SENSOR, clock=clock)
    ev = make_events([10, 20, 30], [5, 100, 345], [7, 50, 259], [1, 0, 1])
    frame_img = np.full((260, 346), 200 << 8, np.uint16)
    frames = (Frame(15, frame_img, 15, 4015, "mono16", 3),)
    view.on_batch(None, ev, frames, NO_IMU)  # type: ignore[arg-type]
    snap = view.snapshot()
    img = decode(snap.events_png)
    assert img.shape == (260, 346, 3)
    assert tuple(img[7, 5]) == ON_RGB and tuple(img[50, 100]) == OFF_RGB
    assert tuple(img[259, 345]) == ON_RGB
    marked = np.zeros((260, 346), bool)
    marked[[7, 50, 259], [5, 100, 345]] = True
    assert (img[~marked] == BACKGROUND_RGB).all()
    assert snap.state["t_us"] == 30 and snap.state["events_seen"] == 3
    assert snap.state["frame"] == {"index": 3, "t_us": 15, "exposure_us": 4000}
    index, png = view.frame_png() or (None, b"")
    assert index == 3 and (decode(png) == 200).all()
    # At most one snapshot per interval: the same one comes back until it has passed.
    assert view.snapshot() is snap
    clock.t += 0.05
    assert view.snapshot(fresh=False) is snap  # the picture of the figures last sent
    later = view.snapshot()
    assert later.number == snap.number + 1
    assert (decode(later.events_png) == BACKGROUND_RGB).all()  # nothing new since


def test_one_batch_costs_at_most_its_most_recent_events() -> None:
    view = LiveView(SENSOR)
    n = MAX_EVENTS_PER_BATCH + 10
    x = np.zeros(n, np.int64)
    x[:10] = 1  # the 10 oldest events, left out
    ev = make_events(np.arange(n), x, np.zeros(n, np.int64), np.ones(n, np.int64))
    view.on_batch(None, ev, (), NO_IMU)  # type: ignore[arg-type]
    img = decode(view.snapshot().events_png)
    assert tuple(img[0, 0]) == ON_RGB and tuple(img[0, 1]) == BACKGROUND_RGB
    assert view.snapshot().state["events_seen"] == n


def test_a_broken_batch_is_counted_not_raised() -> None:
    view = LiveView((10, 10))
    view.on_batch(None, make_events([1], [50], [50], [1]), (), NO_IMU)  # type: ignore[arg-type]
    assert view.errors == 1
    assert view.snapshot().state["view_errors"] == 1


def test_last_minute_figures_from_the_capture_status(tmp_path: Path) -> None:
    clock = Clock()
    out = tmp_path / "rec.mcap"
    out.write_bytes(b"x" * 1234)
    view = LiveView(SENSOR, out, clock=clock)
    for i in range(200):  # 0.5 s apart: 100 s, the first 40 s fall out of the minute
        clock.t = i * 0.5
        view.on_status(status(i * 0.5, 1e6 + i, dropped=i // 50, lag_us=9000 if i == 10 else i))
    clock.t += 1.0
    st = view.snapshot().state
    m = st["minute"]
    assert len(m["event_rate_hz"]) == 121  # statuses of the last 60 s, both ends included
    assert m["max_event_rate_hz"] == 1e6 + 199
    assert m["dropped_transfers"] == 3 - 1  # the counter went 1 -> 3 during the minute
    assert m["dropped_events"] == 200
    assert m["max_queue_lag_ms"] == 0.199  # the 9 ms lag is older than a minute
    assert st["status"]["event_rate_hz"] == 1e6 + 199
    assert st["disk"]["file_bytes"] == 1234 and st["disk"]["free_bytes"] > 0
    assert st["gps"] is None


def test_a_gps_fix_is_shown() -> None:
    view = LiveView(SENSOR)
    fix = np.zeros(1, GPS_DTYPE)[0]
    fix["t"], fix["latitude_deg"], fix["longitude_deg"] = 1_700_000_000_000_000, -27.47, 153.02
    fix["altitude_m"], fix["status"] = np.nan, 0
    view.show_gps(fix)
    assert view.snapshot().state["gps"] == {
        "t_us": 1_700_000_000_000_000, "latitude_deg": -27.47, "longitude_deg": 153.02,
        "altitude_m": None, "status": 0}


def get(server: LiveViewServer, path: str, headers: dict[str, str]) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=120)
    try:
        conn.request("GET" if not path.startswith("POST ") else "POST",
                     path.removeprefix("POST "), headers=headers)
        res = conn.getresponse()
        return res.status, res.read()
    finally:
        conn.close()


def test_the_server_keeps_the_annotation_pages_security_model() -> None:
    view = LiveView(SENSOR)
    with LiveViewServer(view) as server:
        server.start()
        host = {"Host": f"127.0.0.1:{server.port}"}
        token = {**host, "X-Evpr-Token": server.token}
        assert get(server, "/", host)[0] == 403
        assert get(server, f"/?token={server.token}", host)[0] == 200
        assert get(server, "/static/live.js", host)[0] == 200
        assert get(server, "/api/state", host)[0] == 403
        assert get(server, "/api/state", {"Host": f"evil.example:{server.port}",
                                          "X-Evpr-Token": server.token})[0] == 421
        code, body = get(server, "/api/state", token)
        assert code == 200 and json.loads(body)["snapshot"] == 1
        assert get(server, "/api/events.png", token)[0] == 200
        assert get(server, "/api/frame.png", token)[0] == 404  # no frame yet
        assert get(server, "POST /api/state", token)[0] == 405
        assert get(server, "/static/../server.py", host)[0] == 404


def test_a_capture_with_the_view_records_everything(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    view = LiveView(SENSOR, out)
    seen: list[dict[str, Any]] = []
    statuses: list[CaptureStatus] = []
    with device() as cam:
        cam.configure(DeviceConfig(biases=load_preset("ddd17")))
        with RecordingWriter(out) as rec:
            def on_status(s: CaptureStatus) -> None:
                view.on_status(s)
                statuses.append(s)
                seen.append(view.snapshot().state)

            result = capture(cam, rec, duration_s=0.5, observers=[view], on_status=on_status,
                             status_interval_s=0.05)
    assert seen and seen[-1]["status"]["events"] <= result.events
    # Each status carries the largest queue lag since the one before.
    lags = [s.queue_lag_us for s in statuses]
    assert max(lags) > 0 and max(lags) <= result.max_lag_us
    assert seen[-1]["minute"]["max_queue_lag_ms"] == max(lags) / 1000
    st = view.snapshot().state
    assert st["finished"] and st["events_seen"] == result.events and view.errors == 0
    with RecordingReader(out) as r:
        assert r.summary().events == result.events


@pytest.mark.parametrize("fix", [{"t": 5, "latitude_deg": 1.5, "longitude_deg": 2.5}])
def test_a_fix_given_as_a_mapping(fix: dict[str, float]) -> None:
    view = LiveView(SENSOR)
    view.show_gps(fix)
    assert view.snapshot().state["gps"] == {"t_us": 5, "latitude_deg": 1.5,
                                            "longitude_deg": 2.5, "altitude_m": None,
                                            "status": 0}
