"""A scheduler and workers started as separate processes (``dask scheduler``/``dask worker``).

The same report as in-process, and a worker killed while its describe tasks run does not
change it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("distributed")

from distributed import Client

from benchmarks.synthetic_traverses import write_traverse_pair
from evpr_dataset.vpr.cluster import ClusterOptions, evaluate_on_cluster
from evpr_dataset.vpr.config import ModelSpec, load_config
from evpr_dataset.vpr.evaluate import evaluate
from tests.vpr.cluster_helpers import RegisterGate, register_gate
from tests.vpr.test_cluster import numbers

ROOT = Path(__file__).resolve().parents[2]
DASK = Path(sys.executable).with_name("dask")
WAIT_S = 120.0

pytestmark = pytest.mark.slow


def _wait_for(cond: Any, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def scheduler_file(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    folder = tmp_path_factory.mktemp("dask")
    sfile = folder / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # workers import tests.vpr.cluster_helpers
    procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sfile)],
                              cwd=folder, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    try:
        _wait_for(sfile.exists, "the scheduler file")
        for _ in range(2):
            procs.append(subprocess.Popen(
                [str(DASK), "worker", "--scheduler-file", str(sfile), "--nthreads", "1",
                 "--host", "127.0.0.1", "--no-dashboard", "--local-directory", str(folder)],
                cwd=folder, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(scheduler_file=str(sfile), timeout=WAIT_S) as client:
            client.wait_for_workers(2, timeout=WAIT_S)
            client.register_plugin(RegisterGate())
        yield sfile
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def test_separate_processes_and_a_killed_worker(scheduler_file: Path, tmp_path: Path) -> None:
    register_gate()
    f = write_traverse_pair(tmp_path, n_places=12, rate_hz=8_000.0)
    gate = tmp_path / "gate"
    gate.mkdir()
    cfg = load_config(None, extra_pairs=[(f.reference, f.query, f.gt)])
    cfg = dataclasses.replace(cfg, windows=("N0.1", "T44ms", "T120ms"), ensembles=("mean",),
                              tolerance_places=1,
                              model=ModelSpec("gated_count", {"gate": str(gate)}))
    options = ClusterOptions(scheduler_file=scheduler_file, timeout_s=WAIT_S)
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["result"] = evaluate_on_cluster(cfg, options, progress=False)
        except BaseException as exc:
            out["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    # a describe task is running (and waiting on the gate): kill its worker process
    _wait_for(lambda: any(gate.glob("started-*")), "a describe task to start")
    victim = int(next(gate.glob("started-*")).name.split("-")[1])
    os.kill(victim, signal.SIGKILL)
    (gate / "release").touch()
    thread.join(WAIT_S * 2)
    assert not thread.is_alive()
    assert "error" not in out, out.get("error")
    expected = numbers(evaluate(cfg, progress=False))  # the gate is open now
    assert numbers(out["result"]) == expected
    with Client(scheduler_file=str(scheduler_file), timeout=WAIT_S) as client:
        # the nanny restarted the killed worker: two workers again, none the victim
        client.wait_for_workers(2, timeout=WAIT_S)
        pids = client.run(os.getpid)
    assert victim not in pids.values()
    assert json.loads(scheduler_file.read_text())["address"].startswith("tcp://127.0.0.1:")
