"""Where the driver's reader thread waits: the longest gaps between USB reads, and why.

A camera keeps streaming while the host is not reading; what it cannot hold is lost.
The time that counts is from one completed bulk read to the next: the reader thread
needs the interpreter (the GIL) to hand a transfer over and to submit the next one, so
anything that holds the GIL long in another thread of the recorder (decoding, packing
MCAP chunks, a garbage collection, the status line, an observer) shows up here.

:class:`StallTracer` wraps, from outside, what a ``record_mock`` run calls:

* the reads of the transport's bulk stream (each read's call and return on
  ``perf_counter``; with several transfers in flight a read reaps one, and a gap costs
  events only once every queued transfer and the camera's FIFO are full),
* the sink's ``write_*`` methods, the observers' ``on_batch``/``poll``, ``on_status``
  and a live view's ``snapshot`` (made on its server's threads),
* the driver's decoding step (``Davis346._enqueue``),
* every garbage collection (``gc.callbacks``),

plus a probe thread that sleeps 1 ms at a time and notes how late it wakes up: beyond
the switch interval that is time another thread held the GIL in one C call (or the
OS gave the CPU to someone else).  :meth:`StallTracer.report` lists the longest
intervals between two read returns, and the probe's latest wake-ups, with the time each
traced activity overlapped them (the likely cause), plus a histogram.
The wrappers cost two clock reads per call; they change no data.
"""

from __future__ import annotations

import gc
import threading
import time
from array import array
from collections import defaultdict, deque
from collections.abc import Callable
from typing import Any

_clock = time.perf_counter


class _Activities:
    """Intervals ``(start, end, kind)`` of traced work, on ``perf_counter``."""

    def __init__(self, maxlen: int = 2_000_000) -> None:
        self.items: deque[tuple[float, float, str]] = deque(maxlen=maxlen)

    def timed(self, kind: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        items = self.items

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t0 = _clock()
            try:
                return fn(*args, **kwargs)
            finally:
                items.append((t0, _clock(), kind))

        return wrapper


def _overlaps(acts: list[tuple[float, float, str]], lo: float, hi: float,
              top: int = 4) -> dict[str, float]:
    """Milliseconds of each kind of activity within ``[lo, hi]`` (``acts`` sorted)."""
    overlap: dict[str, float] = defaultdict(float)
    for a0, a1, kind in acts:
        if a0 >= hi:
            break
        if a1 > lo:
            overlap[kind] += min(a1, hi) - max(a0, lo)
    causes = sorted(overlap.items(), key=lambda kv: -kv[1])
    return {k: round(v * 1e3, 1) for k, v in causes[:top] if v > 1e-4}


class _TimedProxy:
    """An object whose named methods are timed (the rest passes through)."""

    def __init__(self, target: Any, names: tuple[str, ...], prefix: str,
                 acts: _Activities) -> None:
        self._target = target
        for name in names:
            if hasattr(target, name):
                setattr(self, name, acts.timed(f"{prefix}{name}", getattr(target, name)))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._target, name)


class StallTracer:
    """Trace a capture's reads and the work around them (see the module docstring)."""

    def __init__(self) -> None:
        self.calls = array("d")
        self.returns = array("d")
        self.sizes = array("q")
        self.acts = _Activities()
        self._gc_t0: dict[int, float] = {}
        self._gc_installed = False
        self.late: list[tuple[float, float]] = []
        self._probe_stop = threading.Event()
        self._probe: threading.Thread | None = None

    def start_probe(self, min_late_s: float = 0.002) -> None:
        """Start the GIL probe thread (see the module docstring)."""
        late, stop = self.late, self._probe_stop

        def run() -> None:
            while not stop.is_set():
                t0 = _clock()
                time.sleep(0.001)
                dt = _clock() - t0 - 0.001
                if dt > min_late_s:
                    late.append((t0 + 0.001, dt))

        self._probe = threading.Thread(target=run, name="gil-probe", daemon=True)
        self._probe.start()

    def stop_probe(self) -> None:
        """Stop the probe thread."""
        self._probe_stop.set()
        if self._probe is not None:
            self._probe.join()

    # -- wrapping ----------------------------------------------------------------------

    def wrap_device(self, cam: Any) -> None:
        """Time the reader's bulk reads and the decoder's steps of an opened camera."""
        transport = cam.transport
        open_stream = transport.open_stream
        calls, returns, sizes = self.calls, self.returns, self.sizes

        def timed_stream(size: int, transfers: int) -> Any:
            stream = open_stream(size, transfers)
            read = stream.read

            def timed_read(timeout_ms: int) -> bytes:
                calls.append(_clock())
                data: bytes = read(timeout_ms)
                returns.append(_clock())
                sizes.append(len(data))
                return data

            stream.read = timed_read
            return stream

        transport.open_stream = timed_stream
        if hasattr(cam, "_enqueue"):
            cam._enqueue = self.acts.timed("decode", cam._enqueue)

    def wrap_sink(self, sink: Any) -> Any:
        """The sink with its writes timed."""
        return _TimedProxy(sink, ("write_events", "write_frame", "write_imu",
                                  "write_special", "write_stats", "set_metadata"),
                           "sink.", self.acts)

    def wrap_observer(self, observer: Any) -> Any:
        """An observer with its calls timed (a live view's snapshots too: its server's
        threads make them)."""
        name = type(observer).__name__
        if callable(getattr(observer, "snapshot", None)):
            observer.snapshot = self.acts.timed(f"{name}.snapshot", observer.snapshot)
        return _TimedProxy(observer, ("on_batch", "poll", "finish"), f"{name}.", self.acts)

    def wrap_status(self, fn: Callable[..., Any] | None) -> Callable[..., Any] | None:
        """``on_status``, timed."""
        return None if fn is None else self.acts.timed("on_status", fn)

    def start_gc(self) -> None:
        """Time every garbage collection from now (until :meth:`stop_gc`)."""
        if not self._gc_installed:
            gc.callbacks.append(self._on_gc)
            self._gc_installed = True

    def stop_gc(self) -> None:
        """Stop timing garbage collections."""
        if self._gc_installed:
            gc.callbacks.remove(self._on_gc)
            self._gc_installed = False

    def _on_gc(self, phase: str, info: dict[str, Any]) -> None:
        gen = int(info.get("generation", -1))
        if phase == "start":
            self._gc_t0[gen] = _clock()
        elif gen in self._gc_t0:
            self.acts.items.append((self._gc_t0.pop(gen), _clock(), f"gc{gen}"))

    # -- the figures ---------------------------------------------------------------------

    def report(self, top: int = 8, *, skip_s: float = 1.0) -> dict[str, Any]:
        """The longest intervals between two read returns, with what overlapped them.

        ``skip_s``: seconds after the first read that are left out (start-up: the mock's
        loop renders, the first files open).  ``gap_ms`` is the part of an interval with no
        read call under way (the reader handing over and looping); ``read_ms`` the call.
        """
        n = len(self.returns)
        if n < 2:
            return {"reads": n}
        ret = list(self.returns)
        call = list(self.calls)
        start = ret[0] + skip_s
        intervals = [(ret[i] - ret[i - 1], i) for i in range(1, n) if ret[i - 1] >= start]
        if not intervals:
            return {"reads": n}
        intervals.sort(reverse=True)
        hist = {"over_5ms": 0, "over_10ms": 0, "over_20ms": 0, "over_50ms": 0}
        for dt, _ in intervals:
            for key, lim in (("over_5ms", 5e-3), ("over_10ms", 10e-3), ("over_20ms", 20e-3),
                             ("over_50ms", 50e-3)):
                if dt > lim:
                    hist[key] += 1
        gaps = sorted((call[i] - ret[i - 1] for _, i in intervals), reverse=True)
        acts = sorted(self.acts.items)
        longest = []
        for dt, i in intervals[:top]:
            lo, hi = ret[i - 1], ret[i]
            longest.append({
                "at_s": round(lo - ret[0], 2), "interval_ms": round(dt * 1e3, 1),
                "gap_ms": round((call[i] - lo) * 1e3, 1),
                "read_ms": round((hi - call[i]) * 1e3, 1), "bytes": int(self.sizes[i]),
                "overlapping_ms": _overlaps(acts, lo, hi),
            })
        totals: dict[str, list[float]] = defaultdict(lambda: [0, 0.0, 0.0])
        for a0, a1, kind in acts:
            if a0 >= start:
                t = totals[kind]
                t[0] += 1
                t[1] += a1 - a0
                t[2] = max(t[2], a1 - a0)
        late = sorted((x for x in self.late if x[0] >= start), key=lambda x: -x[1])
        probe = [{"at_s": round(t - ret[0], 2), "late_ms": round(dt * 1e3, 1),
                  "overlapping_ms": _overlaps(acts, t, t + dt)} for t, dt in late[:top]]
        return {
            "reads": n, "intervals_counted": len(intervals), **hist,
            "probe_late_over_2ms": len(late), "probe_longest": probe,
            "max_gap_ms": round(gaps[0] * 1e3, 1),
            "longest": longest,
            "activities": {k: {"n": int(v[0]), "total_s": round(v[1], 2),
                               "max_ms": round(v[2] * 1e3, 1)}
                           for k, v in sorted(totals.items(), key=lambda kv: -kv[1][1])},
        }


def format_report(rep: dict[str, Any]) -> str:
    """A few lines for a person: the histogram and the longest intervals with causes."""
    if "longest" not in rep:
        return f"read stalls: {rep.get('reads', 0)} reads, too few to tell"
    lines = [f"read stalls: {rep['intervals_counted']} intervals between reads; "
             f">5 ms {rep['over_5ms']}, >10 ms {rep['over_10ms']}, >20 ms {rep['over_20ms']}, "
             f">50 ms {rep['over_50ms']}; longest gap with no read under way "
             f"{rep['max_gap_ms']} ms"]
    for s in rep["longest"]:
        causes = ", ".join(f"{k} {v} ms" for k, v in s["overlapping_ms"].items()) or "none traced"
        lines.append(f"  at {s['at_s']} s: {s['interval_ms']} ms (gap {s['gap_ms']} + read "
                     f"{s['read_ms']} ms, {s['bytes']} B); overlapping: {causes}")
    lines.append(f"  GIL probe (1 ms sleeps): {rep['probe_late_over_2ms']} woke over 2 ms late")
    for s in rep["probe_longest"][:4]:
        causes = ", ".join(f"{k} {v} ms" for k, v in s["overlapping_ms"].items()) or "none traced"
        lines.append(f"    at {s['at_s']} s: {s['late_ms']} ms late; overlapping: {causes}")
    worst = ", ".join(f"{k} max {v['max_ms']} ms ({v['n']}x, {v['total_s']} s)"
                      for k, v in list(rep["activities"].items())[:8])
    lines.append(f"  traced work: {worst}")
    return "\n".join(lines)
