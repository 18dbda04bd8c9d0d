"""The latest answer on the live view page: the snapshot's field and ``localize --view``."""

from __future__ import annotations

import contextlib
import functools
import http.client
import json
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

import evpr_dataset.liveview as liveview
import evpr_dataset.mock  # noqa: F401 - registers the mock:// device URLs
from evpr_dataset.cli import localize as localize_cli
from evpr_dataset.cli.main import cli
from evpr_dataset.davis import DeviceConfig, capture, load_preset, open_device
from evpr_dataset.liveview import LiveView, LiveViewServer
from evpr_dataset.localize.answers import Answer, AnswerBus, Match, Tally, live_view
from evpr_dataset.localize.live import LocalizeObserver
from evpr_dataset.recording import RecordingWriter

MOCK = "mock://?scene=bars&seed=1&rate=3e5"


def _answer(place: int, reference_place: int, *, dropped: int = 0,
            latency_ms: float = 120.0) -> Answer:
    col = np.array([3.0, 1.0, 2.5], np.float32)
    return Answer(place=place, t_us=1_000_000 * place, matches=(
        Match("ensemble_mean", reference_place, 1.0, 1.5, col),), members={"T44ms": 1},
        windows={"T44ms": 7}, compute_ms=80.0, latency_ms=latency_ms, truth=None,
        reference_t_us=np.array([0, 1_000_000, 2_000_000], np.int64), dropped=dropped)


def _state(server: LiveViewServer) -> dict[str, Any]:
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=120)
    try:
        conn.request("GET", "/api/state", headers={"Host": f"127.0.0.1:{server.port}",
                                                   "X-Evpr-Token": server.token})
        res = conn.getresponse()
        assert res.status == 200
        state: dict[str, Any] = json.loads(res.read())
        return state
    finally:
        conn.close()


def test_the_snapshot_carries_the_latest_answer_and_the_counts() -> None:
    view = LiveView((346, 260), min_interval_s=0.0)
    assert view.snapshot().state["localization"] is None  # recording only: no panel
    bus, tally = AnswerBus(), Tally(budget_ms=250.0)
    bus.subscribe(live_view(view.show_localization, tally, lambda: 42))
    for a in (_answer(0, 0), _answer(3, 1, dropped=2, latency_ms=math.nan)):
        tally.add(a)  # counted before it is published, as the localiser's receiver does
        bus.publish(a)
    assert bus.errors == 0
    loc = view.snapshot().state["localization"]
    assert loc["place"] == 3 and loc["reference_place"] == 1
    assert loc["reference_t_us"] == 1_000_000 and loc["method"] == "ensemble_mean"
    assert loc["distance"] == 1.0 and loc["margin"] == 1.5
    assert loc["latency_ms"] is None and loc["compute_ms"] == 80.0  # no wall clock: null
    assert loc["answered"] == 2 and loc["dropped"] == 2 and loc["skipped_events"] == 42
    assert loc["budget_ms"] == 250.0
    with LiveViewServer(view) as server:  # the JSON the page polls
        server.start()
        assert _state(server)["localization"] == json.loads(json.dumps(loc))
    view.show_localization(None)
    assert view.snapshot().state["localization"] is None


@pytest.fixture(scope="module")
def mock_reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three seconds of the mock's scene, recorded as fast as it renders."""
    out = tmp_path_factory.mktemp("reference") / "reference.mcap"
    with open_device(MOCK, realtime=False) as cam:
        cam.configure(DeviceConfig(biases=load_preset("libcaer"), aps=False, imu=False))
        with RecordingWriter(out, sensor_size=cam.info.sensor_size) as rec:
            capture(cam, rec, duration_s=3.0)
    return out


def test_cli_device_view_prints_its_url_and_the_page_gets_the_answers(
        mock_reference: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    states: list[dict[str, Any]] = []
    real = liveview.record_view

    @contextlib.contextmanager
    def spy(*args: Any, **kwargs: Any) -> Iterator[Any]:
        with real(*args, **kwargs) as hookup:
            yield hookup
            # The capture has ended, every answer published; the page is still served.
            assert hookup.server is not None
            states.append(_state(hookup.server))

    monkeypatch.setattr(liveview, "record_view", spy)
    # The worker as a thread: the child process is tested elsewhere, and costs seconds.
    monkeypatch.setattr(localize_cli, "LocalizeObserver",
                        functools.partial(LocalizeObserver, process=False))
    cfg = tmp_path / "live.yaml"
    cfg.write_text("windows: [T44ms]\n")
    out = tmp_path / "answers.jsonl"
    res = CliRunner().invoke(cli, [
        "localize", "--reference", str(mock_reference), "--device", MOCK, "--duration",
        "2.5", "--config", str(cfg), "--cache-dir", str(tmp_path / "cache"), "--out",
        str(out), "--view", "--quiet"])
    assert res.exit_code == 0, res.output
    assert re.search(r"^live view: http://127\.0\.0\.1:\d+/\?token=[\w-]{40,}$",
                     res.stderr, re.MULTILINE), res.stderr
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert lines and len(states) == 1
    loc = states[0]["localization"]
    assert loc is not None
    assert {k: loc[k] for k in lines[-1]} == lines[-1]  # the last answer, as printed
    # Every place up to the last answered is on the page, answered or dropped (a busy
    # machine may drop some: how many is not this test's business).
    assert loc["answered"] == len(lines)
    assert loc["answered"] + loc["dropped"] == lines[-1]["place"] + 1
    assert states[0]["status"] is not None  # the capture's figures reach the page too


def test_cli_view_goes_with_a_device(mock_reference: Path) -> None:
    res = CliRunner().invoke(cli, ["localize", "--reference", str(mock_reference),
                                   "--replay", str(mock_reference), "--view"])
    assert res.exit_code == 2 and "--view goes with --device" in res.output
