"""The benchmark on a Dask cluster (``eval --scheduler``): the same report, many workers.

:func:`evaluate_on_cluster` runs what :func:`evpr_dataset.vpr.evaluate.evaluate` runs,
as tasks of a ``dask.distributed`` cluster (:mod:`evpr_dataset.vpr.cluster_tasks`):

1. per traverse and model, an *inspect* task (the recording's summary, the model's cache
   keys), then one *index* task per traverse (the windows of every window set it needs,
   one pass over the recording);
2. *describe* tasks, one per traverse × window set × chunk of places for a recurrent
   network (FireNet, E2VID: a chunk is cut at a multiple of the describe and warm-up
   batches, in distinct windows, so each task steps and describes the batches the
   in-process run does), and one per traverse × chunk of places, every window set
   together, for a window-local method (one pass over the chunk's stretch of recording
   reads the windows of every set, as in-process; for these classical methods reading is
   most of the cost).  Each traverse is described once, at the union of the place times
   of every pair it is in.  A stream filter (``highpass_stream``) or a network stepped
   from the stream start reads from the stream's start, so it is not cut into chunks:
   one task per traverse (stream) or per window set;
3. per pair, a *score* task: its distance matrices, ensembles and metrics.

Tasks are deterministic functions of their arguments, so the report's numbers are those
of the in-process run, bit for bit, and a task re-run after its worker died gives the
same rows.  With a cache folder the client writes each task's rows as they arrive into
one HDF5 file per traverse and window set (:class:`~evpr_dataset.vpr.cache.FeatureCache`
layout: ``<stem>-<fingerprint>-<window set>.h5``), so a run stopped half-way resumes
with the chunks it lacks.  This module and dask are imported only for ``--scheduler``.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalConfigError, EvalError, EvprError
from evpr_dataset.progress import Progress
from evpr_dataset.runtime import MMAP_THRESHOLD, TRIM_THRESHOLD
from evpr_dataset.vpr._common import stable_hash
from evpr_dataset.vpr.cache import FeatureCache, Rows, places_hash
from evpr_dataset.vpr.cluster_tasks import (
    SEND,
    Inspected,
    RecordingRef,
    describe_task,
    frames_task,
    index_task,
    inspect_task,
    score_task,
)
from evpr_dataset.vpr.config import EvalConfig
from evpr_dataset.vpr.evaluate import (
    PlaceTimes,
    ensemble_warning,
    pair_descriptors,
    request_descriptors,
)
from evpr_dataset.vpr.places import pair_place_times
from evpr_dataset.vpr.results import EvalResult, PairResult, summarise
from evpr_dataset.vpr.scoring import StageTimer
from evpr_dataset.vpr.traverse_descriptors import DescribeJob, TraverseDescriptors
from evpr_dataset.vpr.windows import WindowSpec, WindowTable, align_places

CHUNK_WINDOWS = 64
"""Most distinct place windows (or places) per describe task, rounded to the describe
batch: a few seconds of work for a classical method, and ~9 × 6 × 10 FireNet tasks on
the Brisbane protocol, enough to keep 64 workers busy."""


WORKER_ENV = {"MALLOC_TRIM_THRESHOLD_": str(TRIM_THRESHOLD),
              "MALLOC_MMAP_THRESHOLD_": str(MMAP_THRESHOLD),
              "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "NUMBA_NUM_THREADS": "1"}
"""The environment local workers start with (before their interpreter does).

glibc keeps freed buffers, as ``tune_for_streaming`` asks in-process: Dask's nanny starts
workers with a 64 KiB trim threshold, so every freed decode buffer went back to the
kernel and was faulted in again (a highpass describe task took ~10x the page faults and
~1.3x the CPU of the same work in-process).  One thread per numeric library: a worker
runs one task at a time and there is a worker per core.  glibc reads its variables when
the process starts, so they go into Dask's ``pre-spawn-environ``; a Nanny's ``env``
is applied inside the worker, too late.  Workers started by ``dask worker`` get the
thresholds from their tasks (:func:`~evpr_dataset.vpr.cluster_tasks.tune_worker`); start
them with these variables for the thread counts (docs/scale.md)."""


@dataclass(frozen=True)
class ClusterOptions:
    """Which cluster runs the benchmark and how its workers reach the recordings.

    Attributes:
        scheduler: ``local:N`` (a ``LocalCluster`` of N worker processes on this
            machine) or a scheduler address (``tcp://host:8786``); None with
            ``scheduler_file``.
        scheduler_file: the JSON file a scheduler wrote (``dask scheduler
            --scheduler-file``, dask-jobqueue, dask-mpi).
        worker_data: where workers find recordings (:class:`RecordingRef`): None (the
            client's paths), a folder or URL holding them by file name, or ``send``.
        timeout_s: how long to try to reach the scheduler.
        chunk_windows: distinct place windows per describe task.

    """

    scheduler: str | None = None
    scheduler_file: Path | None = None
    worker_data: str | None = None
    timeout_s: float = 20.0
    chunk_windows: int = CHUNK_WINDOWS

    def where(self) -> str:
        """Name the scheduler, in words for messages."""
        if self.scheduler_file is not None:
            return f"the scheduler of {self.scheduler_file}"
        return f"the Dask scheduler at {self.scheduler}"


def require_distributed() -> None:
    """Raise a clear error when dask.distributed is not installed."""
    if find_spec("distributed") is None:
        raise EvalError("--scheduler needs dask.distributed: pip install "
                        "'evpr-dataset[cluster]' (on the client and every worker)")


@contextmanager
def connect(options: ClusterOptions) -> Iterator[Any]:
    """Yield a ``distributed.Client`` of the cluster ``options`` names (closed after).

    Raises:
        EvalError: no scheduler answers at the address (named) within the timeout.

    """
    require_distributed()
    from distributed import Client

    cluster = None
    spec = options.scheduler
    try:
        if spec is not None and spec.startswith("local:"):
            n = _local_workers(spec)
            # one thread per worker: the describe tasks are CPU-bound numpy and the GIL
            # would serialise threads; workers are processes, as on a real cluster
            cluster = _local_cluster(n)
            client = Client(cluster, timeout=options.timeout_s)
        elif options.scheduler_file is not None:
            client = Client(scheduler_file=str(options.scheduler_file),
                            timeout=options.timeout_s)
        else:
            client = Client(spec, timeout=options.timeout_s)
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise EvalError(f"cannot reach {options.where()}: {exc}; start it (`dask scheduler`) "
                        "or check the address") from exc
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _local_cluster(n: int) -> Any:
    """Start a ``LocalCluster`` of ``n`` one-thread worker processes with WORKER_ENV."""
    import dask
    from distributed import LocalCluster

    # The nanny takes these from Dask's config, where this process's environment wins
    # over it, and sets them in this environment before it spawns a worker; an earlier
    # cluster's nanny (Dask's defaults) may have set them here already: set ours for the
    # start, then put back what was there (a restarted worker gets the nanny's copy)
    pre = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **WORKER_ENV}
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ": pre}):
            return LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True,
                dashboard_address=":0" if find_spec("bokeh") else None,
                silence_logs=logging.CRITICAL)  # errors reach the client
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _local_workers(spec: str) -> int:
    try:
        n = int(spec.removeprefix("local:"))
    except ValueError:
        n = 0
    if n < 1:
        raise EvalConfigError(f"--scheduler {spec}: give local:N with N >= 1 worker processes")
    return n


def evaluate_on_cluster(config: EvalConfig, options: ClusterOptions, *,
                        progress: bool = True) -> EvalResult:
    """:func:`~evpr_dataset.vpr.evaluate.evaluate` on a Dask cluster (module docstring).

    Raises:
        EvalConfigError: the configuration lists no pair.
        EvalError: the scheduler cannot be reached; a worker cannot find or read a
            recording (naming the worker and the path); a task failed.

    """
    if not config.pairs:
        raise EvalConfigError("nothing to evaluate: give --reference, --query and --gt, or "
                              "list `pairs` in the configuration")
    warning = ensemble_warning(config)
    if warning is not None:
        print(warning, file=sys.stderr)
    with connect(options) as client:
        if progress:
            _announce(client, options)
        return evaluate_with_client(client, config, options, progress=progress)


def evaluate_with_client(client: Any, config: EvalConfig, options: ClusterOptions, *,
                         progress: bool = True) -> EvalResult:
    """:func:`evaluate_on_cluster` through a ``distributed.Client`` the caller holds.

    ``options`` supplies ``worker_data`` and ``chunk_windows`` (its scheduler is not used).
    """
    return _Run(client, config, options, progress).evaluate()


def _announce(client: Any, options: ClusterOptions) -> None:
    info = client.scheduler_info()
    # the scheduler lists a dashboard port even where it serves none (no bokeh there)
    serving = "dashboard" in info.get("services", {}) and \
        bool(client.run_on_scheduler(_has_bokeh))
    board = client.dashboard_link if serving else \
        "none (pip install bokeh on the scheduler for one)"
    print(f"cluster: {len(info.get('workers', {}))} workers at {info.get('address')}; "
          f"dashboard {board}", file=sys.stderr)


def _has_bokeh() -> bool:
    return find_spec("bokeh") is not None


class _Run:
    """One benchmark run on one client."""

    def __init__(self, client: Any, config: EvalConfig, options: ClusterOptions,
                 progress: bool) -> None:
        self.client = client
        self.config = config
        self.options = options
        self.progress = progress
        self.payloads: dict[str, Any] = {}

    def evaluate(self) -> EvalResult:
        config = self.config
        timer = StageTimer()
        t_start = time.perf_counter()
        # workers that read recordings from elsewhere: the client may hold none of them
        held = self.options.worker_data is None
        gts = {p.name: pair_place_times(p, check_recordings=held) for p in config.pairs}
        store = TraverseDescriptors(_no_describe, cache_dir=config.cache_dir,
                                    progress=False)
        key_of = request_descriptors(config, gts, store)
        t0 = time.perf_counter()
        self.describe(store, key_of)
        timer.add("describe", time.perf_counter() - t0)
        results = self.score(store, gts, timer)
        timer.add("total", time.perf_counter() - t_start)
        return EvalResult(config, tuple(results), summarise(results), dict(timer.totals))

    # --- where the data is -----------------------------------------------------------

    def ref(self, path: str) -> tuple[RecordingRef, Any]:
        """Return the recording as workers find it, and its sent bytes (a future) or None."""
        where = self.options.worker_data
        ref = RecordingRef(path, where)
        if where != SEND:
            return ref, None
        if path not in self.payloads:
            try:
                data = Path(path).read_bytes()
            except OSError as exc:
                raise EvalError(f"cannot read {path} to send it to the workers: {exc}") from exc
            self.payloads[path] = self.client.scatter(data, broadcast=True, hash=False)
        return ref, self.payloads[path]

    # --- describe --------------------------------------------------------------------

    def describe(self, store: TraverseDescriptors, key_of: Mapping[str, str]) -> None:
        """Run every job of ``store`` as tasks and keep the rows in it."""
        jobs = store.jobs()

        def where(job: DescribeJob) -> str:
            return f"{key_of.get(job.path, job.path)}: describing {job.path} with " \
                   f"{job.model.label}"

        inspected = self.wait({i: self.submit(inspect_task, *self.ref(j.path), j.model)
                               for i, j in enumerate(jobs)},
                              "cluster: inspecting", lambda i: where(jobs[i]))
        tables = self.tables(jobs, inspected, key_of)
        caches: dict[tuple[str, str], FeatureCache] = {}
        try:
            rows = {(i, w): self.rows(caches, job, inspected[i], tables[job.path][w])
                    for i, job in enumerate(jobs) for w in job.windows}
            futures: dict[Any, Any] = {}
            places: dict[Any, npt.NDArray[np.int64]] = {}
            for i, job in enumerate(jobs):
                futures.update(self.describe_tasks(i, job, inspected[i], tables[job.path],
                                                   rows, places))

            def write(key: Any, out: Mapping[str, npt.NDArray[np.float32]]) -> None:
                for w, values in out.items():
                    rows[(key[0], w)].write(places[key], values)
                for cache in caches.values():
                    cache.flush()  # a stopped run resumes from what arrived

            self.wait(futures, "cluster: describing", lambda k: where(jobs[k[0]]),
                      on_result=write)
            for i, job in enumerate(jobs):
                store.put(job, {w: rows[(i, w)].read() for w in job.windows})
        finally:
            for cache in caches.values():
                cache.close()

    def tables(self, jobs: list[DescribeJob], inspected: Mapping[int, Inspected],
               key_of: Mapping[str, str]) -> dict[str, dict[str, WindowTable]]:
        """Return every traverse's window tables: from the cache, else one index task each."""
        windows: dict[str, set[str]] = {}
        fingerprints: dict[str, dict[str, Any]] = {}
        for i, job in enumerate(jobs):
            windows.setdefault(job.path, set()).update(job.windows)
            fingerprints[job.path] = inspected[i].fingerprint
        out: dict[str, dict[str, WindowTable]] = {p: {} for p in windows}
        todo: dict[str, list[str]] = {}
        for path, names in windows.items():
            for w in sorted(names):
                stored = None
                if self.config.cache_dir is not None:
                    with FeatureCache(self.cache_path(path, fingerprints[path], w),
                                      fingerprints[path]) as cache:
                        stored = cache.load_table(WindowSpec.from_name(w))
                if stored is None:
                    todo.setdefault(path, []).append(w)
                else:
                    out[path][w] = stored
        got = self.wait({p: self.submit(index_task, *self.ref(p), ws) for p, ws in todo.items()},
                        "cluster: indexing windows",
                        lambda p: f"{key_of.get(p, p)}: indexing {p}")
        for path, built in got.items():
            for w, table in built.items():
                out[path][w] = table
                if self.config.cache_dir is not None:
                    with FeatureCache(self.cache_path(path, fingerprints[path], w),
                                      fingerprints[path]) as cache:
                        cache.store_table(table)
        return out

    def cache_path(self, path: str, fingerprint: dict[str, Any], window: str) -> Path:
        """``<cache_dir>/<stem>-<fingerprint>-<window set>.h5``."""
        assert self.config.cache_dir is not None
        return self.config.cache_dir / \
            f"{Path(path).stem}-{stable_hash(fingerprint, 12)}-{window}.h5"

    def rows(self, caches: dict[tuple[str, str], FeatureCache], job: DescribeJob,
             facts: Inspected, table: WindowTable) -> Rows:
        """Open the descriptor rows of one job's window set (cache file, or memory)."""
        w = table.spec.name
        key = (job.path, w)
        if key not in caches:
            path = None if self.config.cache_dir is None else \
                self.cache_path(job.path, facts.fingerprint, w)
            caches[key] = FeatureCache(path, facts.fingerprint)
        return caches[key].descriptors(
            facts.method_key, table.spec, places_hash(job.times), facts.descriptor_key,
            int(job.times.size), facts.dim, {"model": job.model.to_dict()})

    def describe_tasks(self, i: int, job: DescribeJob, facts: Inspected,
                       tables: Mapping[str, WindowTable],
                       rows: Mapping[tuple[int, str], Rows],
                       places: dict[Any, npt.NDArray[np.int64]]) -> dict[Any, Any]:
        """Submit the describe tasks of one job's pending places; key -> future.

        ``places`` gets each task's place indices (rows of ``job.times``).
        """
        ref, payload = self.ref(job.path)
        config = facts.reconstruction_config
        out: dict[Any, Any] = {}
        if facts.kind in ("stream", "window"):
            # A stream filter serves every window set in one pass from the stream start;
            # a window-local method reads the place windows of every set in one pass over
            # the chunk's stretch of recording, as the in-process run does (for classical
            # methods reading costs more than reconstructing: one task per set would read
            # the stretch once per set)
            pending = np.zeros(job.times.size, dtype=bool)
            for w in job.windows:
                pending |= ~rows[(i, w)].done
            mine = {w: tables[w] for w in job.windows}
            if facts.kind == "stream":
                groups = [np.flatnonzero(pending)] if pending.any() else []
            else:
                group = np.arange(job.times.size) // self.per_task(facts, job.times.size)
                groups = [idx for g in np.unique(group[pending])
                          if (idx := np.flatnonzero(pending & (group == g))).size]
            for n, idx in enumerate(groups):
                places[(i, "*", n)] = idx
                out[(i, "*", n)] = self.submit(describe_task, ref, payload, job.model, config,
                                               mine, job.times[idx])
            return out
        for w in job.windows:  # a recurrent network: its windows cost more than reading
            todo = ~rows[(i, w)].done
            if not todo.any():
                continue
            for n, idx in enumerate(self.chunks(tables[w], job.times, todo, facts)):
                places[(i, w, n)] = idx
                out[(i, w, n)] = self.submit(describe_task, ref, payload, job.model,
                                             config, {w: tables[w]}, job.times[idx])
        return out

    def per_task(self, facts: Inspected, n: int) -> int:
        """Places (or distinct windows) per describe task, of ``n``: a multiple of the batch.

        At most ``chunk_windows`` (rounded to the batch), and the chunks about equal, so
        that no worker is left with a long last task while the others wait.
        """
        q = facts.quantum
        most = max(1, self.options.chunk_windows // q) * q
        chunks = max(1, -(-n // most))
        return max(1, -(-n // (chunks * q))) * q

    def chunks(self, table: WindowTable, times: npt.NDArray[np.int64],
               todo: npt.NDArray[np.bool_], facts: Inspected) -> list[npt.NDArray[np.int64]]:
        """Place indices of ``todo`` in chunks, cut between whole describe batches."""
        if facts.kind == "sequential":  # stepped from the stream start: one task
            return [np.flatnonzero(todo)]
        window = align_places(table, times)
        distinct = np.unique(window)
        group = np.searchsorted(distinct, window) // self.per_task(facts, distinct.size)
        return [idx for g in np.unique(group[todo])
                if (idx := np.flatnonzero(todo & (group == g))).size]

    # --- score -----------------------------------------------------------------------

    def score(self, store: TraverseDescriptors, gts: PlaceTimes,
              timer: StageTimer) -> list[PairResult]:
        """One score task per pair (and APS-frame tasks when asked for)."""
        config = self.config
        t0 = time.perf_counter()
        futures = {}
        for n, p in enumerate(config.pairs):
            q_t, r_t = gts[p.name]
            ref, qry, members = pair_descriptors(config, p, gts, store)
            aps = None
            if config.aps_frames:
                aps = (self.submit(frames_task, *self.ref(str(p.reference)), r_t, config.model,
                                   f"{p.key}.reference"),
                       self.submit(frames_task, *self.ref(str(p.query)), q_t, config.model,
                                   f"{p.key}.query"))
            data = self.client.scatter([ref, qry, members], hash=False)
            futures[n] = self.submit(score_task, config, p, *data, aps)
        got = self.wait(futures, "cluster: scoring", lambda n: config.pairs[n].key)
        timer.add("scoring", time.perf_counter() - t0)
        results = []
        for n in range(len(config.pairs)):
            result, stages = got[n]
            results.append(result)
            for k, v in stages.items():
                timer.add(k, v)
        return results

    # --- tasks -----------------------------------------------------------------------

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Submit one task (not pure: keys are unique, so a re-run never reuses a stale one)."""
        return self.client.submit(fn, *args, pure=False)

    def wait(self, futures: Mapping[Any, Any], label: str, where: Callable[[Any], str],
             on_result: Callable[[Any, Any], None] | None = None) -> dict[Any, Any]:
        """Results by key as they complete, with progress; Ctrl-C or an error cancels all.

        Errors name ``where(key)`` (the pair and recording) and the worker's own message.
        """
        from distributed import as_completed
        from distributed.client import FutureCancelledError
        from distributed.scheduler import KilledWorker

        if not futures:
            return {}
        key_of = {f.key: k for k, f in futures.items()}
        results: dict[Any, Any] = {}
        try:
            with Progress(label, total=len(futures), unit="task", enabled=self.progress) as bar:
                for future in as_completed(list(futures.values())):
                    key = key_of[future.key]
                    try:
                        value = future.result()
                    except EvprError as exc:
                        raise EvalError(f"{where(key)}: {exc}") from exc
                    except KilledWorker as exc:
                        raise EvalError(f"{where(key)}: the workers running it died again "
                                        f"and again ({exc}); see their logs") from exc
                    except FutureCancelledError as exc:
                        raise EvalError(f"{where(key)}: the cluster cancelled the task "
                                        f"({exc})") from exc
                    if on_result is not None:
                        on_result(key, value)
                    else:
                        results[key] = value
                    bar.update(1)
        except BaseException:
            # Ctrl-C, an error: the cluster's tasks are cancelled, not left running
            with suppress(Exception):
                self.client.cancel(list(futures.values()), force=True)
            raise
        return results


def _no_describe(*args: Any, **kwargs: Any) -> Mapping[str, npt.NDArray[Any]]:
    raise AssertionError("the cluster run describes through its tasks")
