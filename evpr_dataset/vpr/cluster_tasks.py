"""What a Dask worker runs for ``eval --scheduler``: plain functions of picklable arguments.

Each task opens the recording itself (:class:`RecordingRef` says where a worker finds it),
so only small things travel: place times, window tables, descriptors.  Every task is a
pure function of its arguments (no clock, no random state), which is what makes a task
that is run again on another worker, after its first worker died, give the same rows.

This module imports no dask: workers import it by name when they unpickle a task, and the
functions run as well in-process (the tests call them directly).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import socket
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError, EvprError
from evpr_dataset.recording import RecordingReader
from evpr_dataset.runtime import tune_for_streaming
from evpr_dataset.vpr._common import stable_hash
from evpr_dataset.vpr.config import EvalConfig, ModelSpec, TraversePair
from evpr_dataset.vpr.descriptors import make_descriptor
from evpr_dataset.vpr.pipeline import _DESCRIBE_BATCH, color_filter_config, describe_source
from evpr_dataset.vpr.reconstruction import (
    RecurrentReconstruction,
    StreamReconstruction,
    make_reconstruction,
)
from evpr_dataset.vpr.results import PairResult
from evpr_dataset.vpr.scoring import ModelMembers, StageTimer, evaluate_descriptors
from evpr_dataset.vpr.windows import WindowSpec, WindowTable, build_window_tables

SEND = "send"
"""``--worker-data send``: the client ships each recording's bytes to the workers."""

DASK_TRIM_THRESHOLD = "65536"
"""The ``MALLOC_TRIM_THRESHOLD_`` Dask's nanny starts its workers with (its default)."""


def tune_worker() -> bool:
    """Keep freed buffers in this process, as the in-process run does; return whether set.

    Each task calls it (once per process does the work).  Dask starts workers with
    glibc's trim threshold at 64 KiB, so every freed decode buffer went back to the kernel
    and was faulted in again: the same describe work took ~1.3x its in-process CPU time,
    the extra in the kernel.  glibc's settings can change at run time (``mallopt``), so a
    worker the user started (``dask worker``) is tuned by its first task.  A value of the
    user's own (any other than Dask's default, or an mmap threshold) wins.  Outside a
    worker (a task function called in-process) it does nothing.
    """
    if not _in_worker():
        return False
    trim = os.environ.get("MALLOC_TRIM_THRESHOLD_")
    mine = (trim is not None and trim != DASK_TRIM_THRESHOLD) or \
        "MALLOC_MMAP_THRESHOLD_" in os.environ
    return tune_for_streaming(force=not mine)


def worker_name() -> str:
    """Return the address of the Dask worker running this code, else the host's name."""
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return socket.gethostname()


def _in_worker() -> bool:
    """Tell whether this code runs in a Dask worker (dask is imported by then, not by us)."""
    if "distributed" not in sys.modules:
        return False
    try:
        sys.modules["distributed"].get_worker()
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class RecordingRef:
    """Where a worker finds one recording.

    Attributes:
        path: the recording's path on the client.
        where: None — the same path on every worker (one machine, or a shared
            filesystem mounted at the same place); a folder or an fsspec URL
            (``s3://bucket/runs``, ``file:///data``) — the recording is
            ``<where>/<file name>`` there; :data:`SEND` — the client sends the bytes
            (``payload``), for small runs.

    """

    path: str
    where: str | None = None

    @property
    def name(self) -> str:
        """The recording's file name."""
        return Path(self.path).name

    def located(self) -> str:
        """Return the path or URL a worker reads (before any copy)."""
        if self.where is None or self.where == SEND:
            return self.path
        return self.where.rstrip("/") + "/" + self.name

    def local_path(self, payload: bytes | None = None) -> Path:
        """Return the recording as a local file on this worker (copied there from a URL).

        Raises:
            EvalError: the recording is not where it should be, naming the worker and
                the path.

        """
        where = self.located()
        if self.where == SEND:
            if payload is None:
                raise EvalError(f"worker {worker_name()}: no bytes were sent for {self.path}")
            return _spill(payload, self.name)
        if "://" in where and not where.startswith("file://"):
            return _fetch(where)
        path = Path(where.removeprefix("file://"))
        if not path.is_file():
            raise EvalError(
                f"worker {worker_name()}: recording {path} not found there; copy it to that "
                "path, name a shared folder or URL with --worker-data, or --worker-data send "
                "for a small run")
        return path


def _scratch() -> Path:
    """Return a folder on this worker for recordings it was sent or fetched."""
    try:
        from distributed import get_worker

        base = Path(get_worker().local_directory)
    except (ImportError, ValueError):
        base = Path(tempfile.gettempdir())
    out = base / "evpr-recordings"
    out.mkdir(parents=True, exist_ok=True)
    return out


def _spill(payload: bytes, name: str) -> Path:
    """Write sent bytes once per worker (named by their hash: tasks of a run share it)."""
    digest = hashlib.sha256(payload).hexdigest()[:16]
    path = _scratch() / f"{digest}-{name}"
    if not path.is_file():
        tmp = path.with_suffix(f".part{os.getpid()}")
        tmp.write_bytes(payload)
        os.replace(tmp, path)
    return path


def _fetch(url: str) -> Path:
    """Copy a recording from an fsspec URL to this worker once (MCAP readers seek)."""
    try:
        import fsspec
    except ImportError as exc:  # fsspec comes with dask; a bare worker may lack it
        raise EvalError(f"worker {worker_name()}: reading {url} needs fsspec "
                        "(pip install fsspec and the filesystem's package, e.g. s3fs)") from exc
    path = _scratch() / f"{stable_hash(url, 16)}-{url.rsplit('/', 1)[-1]}"
    if path.is_file():
        return path
    tmp = path.with_suffix(f".part{os.getpid()}")
    try:
        with fsspec.open(url, "rb") as src, open(tmp, "wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 22)
    except (OSError, ValueError) as exc:
        tmp.unlink(missing_ok=True)
        raise EvalError(f"worker {worker_name()}: cannot read recording {url}: {exc}") from exc
    os.replace(tmp, path)
    return path


@dataclass(frozen=True)
class Inspected:
    """What the client needs to plan one traverse × model before any heavy task.

    Attributes:
        fingerprint: identifies the recording (as the in-process cache does).
        reconstruction_config: the model's, with the recording's colour filter filled in.
        method_key: ``<method>-<config hash>`` (the cache's image key).
        descriptor_key: ``<descriptor>-<config hash>``.
        dim: descriptor length.
        kind: ``"window"`` (each place window alone), ``"recurrent"`` (K warm-up windows
            per place), ``"sequential"`` (a network stepped from the stream start) or
            ``"stream"`` (a filter over the whole stream, every window set at once).
        quantum: chunks of places are cut at multiples of this many distinct windows, so
            that each task describes the same batches as the in-process run.

    """

    fingerprint: dict[str, Any]
    reconstruction_config: dict[str, Any]
    method_key: str
    descriptor_key: str
    dim: int
    kind: str
    quantum: int


def inspect_task(ref: RecordingRef, payload: bytes | None, model: ModelSpec) -> Inspected:
    """Read a recording's summary and build the model once: the facts to plan tasks by."""
    tune_worker()
    path = ref.local_path(payload)
    with RecordingReader(path) as reader:
        if not reader.has("events"):
            raise EvalError(f"recording {ref.path} has no events channel")
        summary = reader.summary()
        fingerprint = {"name": ref.name, "bytes": summary.file_bytes,
                       "start_us": summary.start_us, "end_us": summary.end_us,
                       "events": summary.events}
        config = dict(color_filter_config(dict(model.reconstruction_config) or None, reader)
                      or {})
        sensor = reader.sensor_size
    method = make_reconstruction(model.reconstruction, config or None, sensor_size=sensor)
    desc = make_descriptor(model.descriptor, dict(model.descriptor_config) or None,
                           image_size=sensor)
    quantum = _DESCRIBE_BATCH
    if isinstance(method, StreamReconstruction):
        kind = "stream"
    elif isinstance(method, RecurrentReconstruction):
        kind = "sequential" if method.warmup_windows is None else "recurrent"
        quantum = int(np.lcm(quantum, max(1, method.warmup_batch_size)))
    else:
        kind = "window"
    return Inspected(fingerprint, config, f"{method.name}-{method.config_hash()}",
                     f"{desc.name}-{desc.config_hash()}", int(desc.dim), kind, quantum)


def index_task(ref: RecordingRef, payload: bytes | None,
               windows: Sequence[str]) -> dict[str, WindowTable]:
    """Index the windows of ``windows`` in one pass over the recording."""
    tune_worker()
    specs = [WindowSpec.from_name(w) for w in windows]
    with RecordingReader(ref.local_path(payload)) as reader:
        return build_window_tables(reader, specs)


def describe_task(
    ref: RecordingRef, payload: bytes | None, model: ModelSpec,
    reconstruction_config: Mapping[str, Any], tables: Mapping[str, WindowTable],
    times: npt.NDArray[np.int64],
) -> dict[str, npt.NDArray[np.float32]]:
    """Descriptors of ``times`` for each window set of ``tables`` (one chunk of places).

    The images are those of :func:`~evpr_dataset.vpr.pipeline.describe_source` given the
    same tables, so a chunk's rows are the in-process run's rows of those places.
    """
    tune_worker()
    path = ref.local_path(payload)
    specs = [t.spec for t in tables.values()]
    try:
        with RecordingReader(path) as reader:
            out = describe_source(
                reader, times, windows=specs, reconstruction=model.reconstruction,
                reconstruction_config=dict(reconstruction_config) or None,
                descriptor=model.descriptor,
                descriptor_config=dict(model.descriptor_config) or None,
                progress=False, tables=tables)
    except EvprError as exc:
        raise EvalError(f"worker {worker_name()}: describing {ref.path}: {exc}") from exc
    return {k: np.asarray(v, dtype=np.float32) for k, v in out.items()}


def frames_task(ref: RecordingRef, payload: bytes | None, times: npt.NDArray[np.int64],
                model: ModelSpec, key: str) -> npt.NDArray[Any]:
    """Descriptors of the APS frames nearest ``times`` (the ``aps_frames`` member)."""
    tune_worker()
    from evpr_dataset.vpr.traverse_descriptors import frame_descriptors

    return frame_descriptors(ref.local_path(payload), times, model, key)


def score_task(
    config: EvalConfig, pair: TraversePair, reference: Mapping[str, npt.NDArray[Any]],
    query: Mapping[str, npt.NDArray[Any]], members: ModelMembers,
    aps: tuple[npt.NDArray[Any], npt.NDArray[Any]] | None,
) -> tuple[PairResult, dict[str, float]]:
    """One pair's distance matrices, ensembles and metrics, with the seconds of each stage."""
    tune_worker()
    timer = StageTimer()
    result = evaluate_descriptors(config, pair, reference, query, model_members=members,
                                  aps=aps, timer=timer)
    return result, dict(timer.totals)
