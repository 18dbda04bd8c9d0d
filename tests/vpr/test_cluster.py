"""The benchmark on a Dask cluster: the same report as in-process, faults, data placement."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import pytest

pytest.importorskip("distributed")

from distributed import Client, LocalCluster

from benchmarks.synthetic_traverses import write_traverse_pair
from evpr_dataset.errors import EvalError
from evpr_dataset.vpr.cluster import ClusterOptions, _Run, evaluate_on_cluster
from evpr_dataset.vpr.config import EvalConfig, load_config
from evpr_dataset.vpr.evaluate import evaluate
from evpr_dataset.vpr.report import build_report
from evpr_dataset.vpr.results import EvalResult
from tests.vpr import cluster_helpers

ROOT = Path(__file__).resolve().parents[2]


def numbers(result: EvalResult) -> str:
    """The report without its timings, as JSON text (floats written exactly), hashed."""
    doc = build_report(result)
    doc.pop("timings_s")
    doc["config"].pop("cache_dir")
    doc["config"].pop("pairs")  # where the files are: the folder test moves them
    for p in doc["pairs"]:
        for k in ("timings_s", "reference", "query", "gt"):
            p.pop(k, None)
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


@dataclasses.dataclass
class Pair:
    folder: Path
    config: EvalConfig
    expected: str


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Pair:
    folder = tmp_path_factory.mktemp("cluster-pair")
    # 40 places: more than one describe batch (32 windows), so chunks are cut
    f = write_traverse_pair(folder, n_places=40, rate_hz=8_000.0)
    cfg = load_config(None, extra_pairs=[(f.reference, f.query, f.gt)])
    cfg = dataclasses.replace(cfg, windows=("N0.1", "T44ms", "T120ms"),
                              ensembles=("mean", "median"), tolerance_places=1,
                              approximate_window="T44ms")
    return Pair(folder, cfg, numbers(evaluate(cfg, progress=False)))


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None, host="127.0.0.1") as c:
        yield str(c.scheduler_address)


def on(address: str, **kw: Any) -> ClusterOptions:
    return ClusterOptions(scheduler=address, chunk_windows=32, **kw)


@pytest.mark.slow
def test_local_cluster_gives_the_in_process_report(pair: Pair, cluster: str) -> None:
    result = evaluate_on_cluster(pair.config, on(cluster), progress=False)
    assert numbers(result) == pair.expected
    assert result.timings_s["describe"] > 0


@pytest.mark.slow
def test_cache_per_traverse_and_window_set_resumes(pair: Pair, cluster: str,
                                                    tmp_path: Path) -> None:
    cfg = dataclasses.replace(pair.config, cache_dir=tmp_path / "cache")
    assert numbers(evaluate_on_cluster(cfg, on(cluster), progress=False)) == pair.expected
    files = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert len(files) == 6  # 2 traverses × 3 window sets
    assert {f.rsplit("-", 1)[-1] for f in files} == {"N0.1.h5", "T44ms.h5", "T120ms.h5"}
    # an interrupted run: half the rows of one file never arrived (and are wrong)
    with h5py.File(tmp_path / "cache" / files[0], "a") as h5:
        def unmark(name: str, obj: Any) -> None:
            if name.endswith("/done"):
                done = obj[...]
                done[::2] = False
                obj[...] = done
                obj.parent["data"][0::2] = 0.0
        h5.visititems(unmark)
    assert numbers(evaluate_on_cluster(cfg, on(cluster), progress=False)) == pair.expected


@pytest.mark.slow
def test_recordings_sent_by_the_client(pair: Pair, cluster: str) -> None:
    result = evaluate_on_cluster(pair.config, on(cluster, worker_data="send"), progress=False)
    assert numbers(result) == pair.expected


@pytest.mark.slow
def test_recordings_in_a_worker_folder_or_url(pair: Pair, cluster: str,
                                              tmp_path: Path) -> None:
    p = pair.config.pairs[0]
    there = tmp_path / "worker-data"
    there.mkdir()
    # the client's own paths do not exist: only the workers' copies are read
    gone = tmp_path / "client"
    gone.mkdir()
    for src in (p.reference, p.query):
        shutil.copy(src, there / src.name)
    moved = dataclasses.replace(p, reference=gone / p.reference.name,
                                query=gone / p.query.name)
    cfg = dataclasses.replace(pair.config, pairs=(moved,))
    for where in (str(there), there.as_uri()):
        result = evaluate_on_cluster(cfg, on(cluster, worker_data=where), progress=False)
        assert numbers(result) == pair.expected


@pytest.mark.slow
def test_a_missing_recording_names_the_worker_and_the_path(pair: Pair, cluster: str,
                                                           tmp_path: Path) -> None:
    with pytest.raises(EvalError) as err:
        evaluate_on_cluster(pair.config, on(cluster, worker_data=str(tmp_path / "none")),
                            progress=False)
    text = str(err.value)
    assert "worker tcp://127.0.0.1:" in text
    p = pair.config.pairs[0]
    assert any(str(tmp_path / "none" / f.name) in text for f in (p.reference, p.query))
    assert "\n" not in text


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_an_unreachable_scheduler_is_one_error_naming_it(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"
    cfg = load_config(None, extra_pairs=[(tmp_path / "r.mcap", tmp_path / "q.mcap",
                                          tmp_path / "gt.csv")], check_files=False)
    with pytest.raises(EvalError, match=f"cannot reach the Dask scheduler at {address}"):
        evaluate_on_cluster(cfg, ClusterOptions(scheduler=address, timeout_s=1.0),
                            progress=False)


def test_cluster_usage_errors(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from evpr_dataset.cli.main import cli

    f = write_traverse_pair(tmp_path, n_places=4)
    args = ["eval", "--reference", str(f.reference), "--query", str(f.query), "--gt",
            str(f.gt), "--out", str(tmp_path / "out")]
    res = CliRunner().invoke(cli, [*args, "--worker-data", "send"])
    assert res.exit_code == 2 and "--worker-data goes with --scheduler" in res.output
    res = CliRunner().invoke(cli, [*args, "--scheduler", "local:0"])
    assert res.exit_code != 0 and "local:N with N >= 1" in res.output
    res = CliRunner().invoke(cli, [*args, "--scheduler", "local:1", "--scheduler-file",
                                   str(tmp_path / "s.json")])
    assert res.exit_code == 2 and "not both" in res.output


@pytest.mark.slow
def test_interrupting_the_wait_cancels_the_cluster_tasks(pair: Pair, cluster: str,
                                                         tmp_path: Path) -> None:
    with Client(cluster) as client:
        run = _Run(client, pair.config, on(cluster), progress=False)
        never = client.submit(cluster_helpers.wait_for_file, tmp_path / "never", pure=False)
        quick = client.submit(int, 1, pure=False)

        def interrupt(key: Any, value: Any) -> None:
            raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            run.wait({"never": never, "quick": quick}, "test", str, on_result=interrupt)
        assert never.status == "cancelled"


def test_in_process_eval_imports_no_dask(tmp_path: Path) -> None:
    f = write_traverse_pair(tmp_path, n_places=6)
    p = load_config(None, extra_pairs=[(f.reference, f.query, f.gt)]).pairs[0]
    code = ("import sys\n"
            "from evpr_dataset.cli.main import main\n"
            "try:\n"
            f"    main(['eval', '--reference', {str(p.reference)!r}, '--query', "
            f"{str(p.query)!r}, '--gt', {str(p.gt)!r}, '--out', {str(tmp_path / 'o')!r}, "
            "'--no-plots', '--quiet'])\n"
            "except SystemExit as e:\n"
            "    assert not e.code, e.code\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('dask', 'distributed')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert out.strip().splitlines()[-1] == "[]"


@pytest.mark.slow
def test_eval_cli_on_a_scheduler(pair: Pair, cluster: str, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from evpr_dataset.cli.main import cli

    p = pair.config.pairs[0]
    args = ["eval", "--reference", str(p.reference), "--query", str(p.query), "--gt",
            str(p.gt), "--out", str(tmp_path / "out"), "--no-plots"]
    res = CliRunner().invoke(cli, [*args, "--scheduler", cluster])
    assert res.exit_code == 0, res.output
    assert "cluster: 2 workers at " + cluster in res.output
    assert "dashboard none (pip install bokeh" in res.output  # bokeh is not a test dependency
    assert "report:" in res.output
    res = CliRunner().invoke(cli, [*args, "--scheduler", f"tcp://127.0.0.1:{_free_port()}",
                                   "--scheduler-timeout", "1"])
    assert res.exit_code == 1
    assert res.output.startswith("error: cannot reach the Dask scheduler at tcp://127.0.0.1:")
    assert res.output.count("\n") == 1 and "Traceback" not in res.output


@pytest.mark.slow
def test_firenet_chunks_per_window_set_give_the_in_process_report(
        pair: Pair, cluster: str, shared_dir: Path) -> None:
    weights = shared_dir / "weights" / "firenet" / "firenet_1000_state_dict.npz"
    if not weights.is_file():
        pytest.skip(f"{weights} is not here")
    from evpr_dataset.vpr.config import ModelSpec

    cfg = dataclasses.replace(
        pair.config, approximate_window=None,
        model=ModelSpec("firenet", {"weights": str(weights), "warmup_windows": 2}))
    expected = numbers(evaluate(cfg, progress=False))
    assert numbers(evaluate_on_cluster(cfg, on(cluster), progress=False)) == expected


GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


def test_tasks_set_the_malloc_thresholds_in_a_worker_started_by_dask(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from evpr_dataset import runtime
    from evpr_dataset.vpr import cluster_tasks

    if not GLIBC:
        pytest.skip("glibc's allocator settings: Linux with glibc only")
    calls: list[tuple[int, int]] = []

    def mallopt(param: int, value: int) -> int:
        calls.append((param, value))
        return 1

    monkeypatch.setattr(runtime, "_mallopt", lambda: mallopt)
    monkeypatch.setattr(runtime, "_tuned", False)
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", cluster_tasks.DASK_TRIM_THRESHOLD)
    assert cluster_tasks.tune_worker() is False  # not in a worker: this process is left be
    assert calls == []
    monkeypatch.setattr(cluster_tasks, "_in_worker", lambda: True)
    assert cluster_tasks.tune_worker() is True  # Dask's 64 KiB default is overridden
    assert calls == [(-3, runtime.MMAP_THRESHOLD), (-1, runtime.TRIM_THRESHOLD)]
    calls.clear()
    monkeypatch.setattr(runtime, "_tuned", False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")  # the user's own value wins
    assert cluster_tasks.tune_worker() is False
    assert calls == []


def _tuned() -> bool:
    from evpr_dataset import runtime

    return runtime._tuned


def _start_environ() -> dict[str, str]:
    """The environment this process started with (what glibc read), not os.environ now."""
    raw = Path("/proc/self/environ").read_bytes().split(b"\0")
    return dict(e.decode().split("=", 1) for e in raw if b"=" in e)


@pytest.mark.slow
def test_workers_keep_freed_buffers_and_run_one_numeric_thread(pair: Pair,
                                                                cluster: str) -> None:
    from evpr_dataset.runtime import MMAP_THRESHOLD, TRIM_THRESHOLD
    from evpr_dataset.vpr.cluster import connect
    from evpr_dataset.vpr.cluster_tasks import RecordingRef, inspect_task

    if not GLIBC:
        pytest.skip("glibc's allocator settings: Linux with glibc only")
    # local:N workers start with the thresholds and one thread per numeric library
    with connect(ClusterOptions(scheduler="local:1")) as client:
        env = next(iter(client.run(_start_environ).values()))
    assert env["MALLOC_TRIM_THRESHOLD_"] == str(TRIM_THRESHOLD)
    assert env["MALLOC_MMAP_THRESHOLD_"] == str(MMAP_THRESHOLD)
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                 "NUMBA_NUM_THREADS"):
        assert env[name] == "1"
    # workers started with Dask's defaults are tuned by their first task
    with Client(cluster) as client:
        ref = RecordingRef(str(pair.config.pairs[0].reference))
        client.submit(inspect_task, ref, None, pair.config.model, pure=False).result()
        assert True in client.run(_tuned).values()
