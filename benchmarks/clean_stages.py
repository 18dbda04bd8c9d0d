"""Where the CPU time of one `clean_recording` run goes, stage by stage (benchmarks/clean.py).

:func:`install` wraps the functions each stage of a cleaning run calls (reading a chunk,
decompressing it, decoding its packets, pass 1's counting, pass 2's hot-pixel and burst
step, the noise filters' kernels, packing events into packets, MCAP framing,
compressing, the I/O thread) so that every call adds the CPU time of *its own thread*
(``time.thread_time``) to its stage; the time of a wrapped call inside another is taken
off the outer one, so the stages add up without counting anything twice.  Work no
wrapper covers (the Python glue between the stages, the garbage collector, imports) is
what the process's CPU time holds beyond their sum.  A thread of its own also reads
every thread's CPU time from ``/proc`` now and then: the busiest thread is the one a
run's wall time cannot go below on any number of cores.  A wrapper costs about a
microsecond per call and the wrapped functions run per chunk or per packet, so the
run being measured is the ordinary one.

Only the benchmark installs it, in a process of its own; nothing of the package
changes.
"""

from __future__ import annotations

import functools
import glob
import os
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

_lock = threading.Lock()
_cpu: dict[tuple[str, str], float] = defaultdict(float)
_calls: dict[tuple[str, str], int] = defaultdict(int)
_local = threading.local()
_phase = ["start-up"]  # the pass the main thread is in; worker calls take it too
_phase_wall: dict[str, float] = {}
LOAD_STAGE = "numba load (during pass 1)"
_threads: dict[int, tuple[str, float]] = {}  # native id: (thread's group, its CPU s)
_sampling = threading.Event()
_main_before = [0.0]  # the main thread's CPU time before the run (imports): not the run's


def _thread_group(name: str) -> str:
    """The role of a thread by its name: pool threads of one pool count together."""
    for prefix, role in (("ThreadPoolExecutor", "reader workers (decompress, decode, "
                                                "prepare)"),
                         ("mcap-zstd", "writer pool (join + compress)"),
                         ("mcap-io", "writer I/O thread"),
                         ("evpr-clean", "run-ahead thread (clean in order)"),
                         ("evpr-kernels", "numba load thread"),
                         ("MainThread", "main thread (pack, frame, merge)")):
        if name.startswith(prefix):
            return role
    return "other threads"


def _sample_threads() -> None:
    """Keep each thread's CPU time (from /proc) until the run ends: the busiest one bounds it."""
    tick = os.sysconf("SC_CLK_TCK")
    while not _sampling.wait(0.05):
        names = {t.native_id: t.name for t in threading.enumerate()}
        for task in glob.glob("/proc/self/task/*"):
            tid = int(task.rsplit("/", 1)[1])
            try:
                with open(f"{task}/stat", encoding="ascii") as stat:
                    fields = stat.read().rsplit(")", 1)[1].split()
            except OSError:  # the thread ended
                continue
            name = names.get(tid)
            if name == "stage-sampler":
                continue
            group = _thread_group(name) if name else _threads.get(tid, ("other threads",))[0]
            _threads[tid] = (group, (int(fields[11]) + int(fields[12])) / tick)


def _stack() -> list[float]:
    stack = getattr(_local, "stack", None)
    if stack is None:
        stack = _local.stack = []
    return stack


def _wrap(owner: Any, name: str, stage: str, *, absorb: bool = False,
          phase: str | None = None) -> None:
    """Replace ``owner.name`` by a wrapper that adds its thread's CPU time to ``stage``.

    ``absorb``: calls wrapped inside this one count for this stage (a first call that
    loads compiled code).  ``phase``: the stage counts under that phase, whatever the
    main thread's.
    """
    setattr(owner, name, _timed(getattr(owner, name), stage, absorb=absorb, phase=phase))


def _timed(original: Callable[..., Any], stage: str, *, absorb: bool = False,
           phase: str | None = None) -> Callable[..., Any]:
    """``original``, adding its thread's CPU time to ``stage`` (see :func:`_wrap`)."""

    @functools.wraps(original)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if getattr(_local, "absorbing", False):
            return original(*args, **kwargs)
        stack = _stack()
        if absorb:
            _local.absorbing = True
        stack.append(0.0)
        start = time.thread_time()
        try:
            return original(*args, **kwargs)
        finally:
            spent = time.thread_time() - start
            inner = stack.pop()
            if absorb:
                _local.absorbing = False
            if stack:
                stack[-1] += spent
            key = (phase or _phase[0], stage)
            with _lock:
                _cpu[key] += spent - inner
                _calls[key] += 1

    return wrapper


class _Threading:
    """Stands in for ``chain``'s ``threading`` module: times the kernel-loading thread."""

    def __getattr__(self, name: str) -> Any:
        return getattr(threading, name)

    @staticmethod
    def Thread(*, target: Callable[..., Any] | None = None,  # noqa: N802
               name: str | None = None, **kwargs: Any) -> threading.Thread:
        if name == "evpr-kernels" and target is not None:
            target = _timed(target, LOAD_STAGE, absorb=True,
                            phase="pass 1")
        return threading.Thread(target=target, name=name, **kwargs)


def _phased(owner: Any, name: str, phase: str, after: str) -> None:
    """Make ``owner.name`` set the phase while it runs (and ``after`` once it returns)."""
    original: Callable[..., Any] = getattr(owner, name)

    @functools.wraps(original)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        _phase[0] = phase
        start = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            _phase_wall[phase] = time.perf_counter() - start
            _phase[0] = after

    setattr(owner, name, wrapper)


class _Decompressor:
    """Stands in for the reader's zstd context, timing each decompression."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def decompress(self, *args: Any, **kwargs: Any) -> Any:
        return self._inner.decompress(*args, **kwargs)


def install() -> None:
    """Wrap the stages of a cleaning run (call once, before cleaning)."""
    from evpr_dataset.cleaning import _kernels, chain, filters, pipeline, statistics
    from evpr_dataset.recording import mcap_io, mcap_writer, merge, reader, writer
    from evpr_dataset.recording import messages as msgs

    if hasattr(pipeline, "scan_recording"):
        _phased(pipeline, "scan_recording", "pass 1", "pass 2")
        # Cleaning in one pass: the events' extent is read instead of pass 1.
        _phased(pipeline, "extent_detection", "extent (no pass 1)", "one pass")
        _wrap(statistics, "plane_counts_of_words", "pixel counts")
        _wrap(statistics.CellTally, "add", "pixel counts (tally in the one pass)")
    else:  # a checkout before the one pass
        _phased(pipeline, "_scan_recording", "pass 1", "pass 2")
        _wrap(pipeline, "plane_counts_of_words", "pixel counts")
    mcap_io._DCTX = _Decompressor(mcap_io._DCTX)  # type: ignore[assignment]
    _wrap(mcap_io._DCTX, "decompress", "decompress (zstd)")
    _wrap(reader, "decompress_chunk", "read chunk (pread, checks)")
    _wrap(reader.RecordingReader, "_chunk_columns", "decode packets")
    _wrap(pipeline, "bin_counts", "bin counts (bursts, timeline)")
    _wrap(pipeline.Cleaner, "prepare", "hot pixels and bursts")
    _wrap(pipeline.Cleaner, "push_prepared", "cleaner bookkeeping")
    _wrap(pipeline.Cleaner, "_clean", "bin-by-bin path (burst chunks)")
    setattr(chain, "threading", _Threading())  # noqa: B010 - chain's own name for it
    for cls in (filters.BackgroundActivityFilter, filters.RefractoryFilter):
        _wrap(cls, "keep_mask_checked", f"{cls.__name__} kernel")
    _wrap(_kernels, "drop_rejected", "drop rejected (kernel)")
    if hasattr(filters.BackgroundActivityFilter, "drop_checked"):  # a checkout before it
        _wrap(filters.BackgroundActivityFilter, "drop_checked",
              "BackgroundActivityFilter decide + drop")
    _wrap(merge.ChannelCopy, "write_events", "merge with other channels")
    _wrap(writer.RecordingWriter, "_append", "packetise (packet cuts)")
    _wrap(msgs, "libcaer_words", "encode words")
    _wrap(writer.RecordingWriter, "_emit", "packet heads")
    _wrap(mcap_writer.McapFileWriter, "add_message", "MCAP framing, reorder window")
    _wrap(mcap_writer.McapFileWriter, "_write_chunk", "chunk index records")
    _wrap(mcap_writer, "_compress", "join + compress (zstd)")  # its name for chunk_codec.compress
    _wrap(mcap_writer._FileWriterThread, "_run", "write (I/O thread)")
    if os.path.isdir("/proc/self/task"):
        _main_before[0] = time.thread_time()
        threading.Thread(target=_sample_threads, name="stage-sampler", daemon=True).start()


def breakdown(events: int, cpu_s: float, wall_s: float) -> dict[str, Any]:
    """The stages' CPU seconds (and per 100 M events), with the process's totals."""
    with _lock:
        rows: list[dict[str, Any]] = [
            {"phase": phase, "stage": stage, "cpu_s": s, "calls": _calls[(phase, stage)],
             "cpu_s_per_100m": s * 1e8 / events}
            for (phase, stage), s in sorted(_cpu.items(), key=lambda kv: -kv[1])]
    covered = sum(r["cpu_s"] for r in rows)
    _sampling.set()
    per_thread: dict[str, float] = defaultdict(float)
    for group, cpu in list(_threads.values()):
        per_thread[group] += cpu
    main = "main thread (pack, frame, merge)"
    if main in per_thread:
        per_thread[main] = max(0.0, per_thread[main] - _main_before[0])
    return {
        "threads_cpu_s": dict(sorted(per_thread.items(), key=lambda kv: -kv[1])),
        "events": events, "cpu_s": cpu_s, "wall_s": wall_s,
        "cpu_s_per_100m": cpu_s * 1e8 / events,
        "cores_busy": cpu_s / wall_s if wall_s else 0.0,
        "stages": rows, "not_in_a_stage_s": cpu_s - covered,
        "phase_wall_s": dict(_phase_wall),
    }


def print_breakdown(b: dict[str, Any]) -> None:
    """Print :func:`breakdown`'s table."""
    per = 1e8 / b["events"]
    print(f"    stage breakdown of one clean ({b.get('mode', 'ba')}) run on {b['events']:,} events "
          f"(CPU s of the threads that ran each stage; per 100 M events):")
    for phase in ("start-up", "pass 1", "pass 2", "extent (no pass 1)", "one pass"):
        rows = [r for r in b["stages"] if r["phase"] == phase]
        wall = b["phase_wall_s"].get(phase)
        if not rows and wall is None:
            continue
        head = f"      {phase}" + (f" (wall {wall:.2f} s)" if wall is not None else "")
        print(head)
        for r in rows:
            # Loading numba is paid once a run, whatever its length: no rate per 100 M.
            per_100m = ("  once a run" if r["stage"] == LOAD_STAGE
                        else f"{r['cpu_s_per_100m']:6.2f} s/100M")
            print(f"        {r['stage']:<38} {r['cpu_s']:7.2f} s  {per_100m}  "
                  f"({r['calls']:,} calls)")
    print(f"      {'not in a stage (glue, GC, imports)':<40} {b['not_in_a_stage_s']:7.2f} s  "
          f"{b['not_in_a_stage_s'] * per:6.2f} s/100M")
    print(f"      {'total CPU':<40} {b['cpu_s']:7.2f} s  {b['cpu_s_per_100m']:6.2f} s/100M;  "
          f"wall {b['wall_s']:.2f} s, cores busy on average {b['cores_busy']:.2f} of "
          f"{os.cpu_count()}", flush=True)
    print("      (numba load: importing numba and loading the kernels from its cache, once "
          "a run, on a thread of its own during pass 1)", flush=True)
    threads = b.get("threads_cpu_s") or {}
    if threads:
        print("      CPU s per thread (from /proc; a pool's threads together; share of the "
              "wall time each kept one core busy):")
        for group, cpu in threads.items():
            print(f"        {group:<46} {cpu:7.2f} s  {cpu / b['wall_s']:5.2f} of the wall")
