"""Cleaning a recording at the camera's rate: the chunks are cleaned on a thread of their own.

Cleaning a recording is read (decompress, decode), clean, write (encode, compress).
The reader decompresses and decodes on its worker threads and the writer compresses on
its own, so what is left on the calling thread is cleaning the chunks in order (the
noise filters' kernels are sequential) and packing the kept events into messages.
:func:`run_ahead` puts the first on a thread of its own, so the two overlap: the
compiled kernels release the GIL, and on two cores the filter no longer waits for the
writer nor the writer for the filter.  :class:`PreparedChunk` is what the reader's
workers hand that thread: a chunk with its stateless part of cleaning done.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from evpr_dataset.cleaning.bursts import Words

_T = TypeVar("_T")
_R = TypeVar("_R")

@dataclass(frozen=True, eq=False)
class PreparedChunk:
    """A batch made ready for :meth:`Cleaner.push_prepared` by :meth:`Cleaner.prepare`.

    Attributes:
        t, data: the batch's times and data words.
        kept: when no bin of the batch can be a burst and no first seconds are dropped,
            the events left after hot-pixel removal (else None: the batch takes the
            bin-by-bin path on the calling thread).
        hot_removed: events on hot pixels (with ``kept`` only).
        hot: which events lie on hot pixels (with ``kept`` only; None when none do).
        timeline_in: ``(first point, counts)`` of the batch on the timeline (with
            ``kept`` only).
        hot_t: instead of ``hot``, the times of the events on hot pixels (from the
            compiled pass, which makes no mask; None when none are).

    """

    t: npt.NDArray[np.int64]
    data: npt.NDArray[np.uint32]
    kept: Words | None = None
    hot_removed: int = 0
    hot: npt.NDArray[np.bool_] | None = None
    timeline_in: tuple[int, npt.NDArray[np.int64]] | None = None
    hot_t: npt.NDArray[np.int64] | None = None

    @property
    def size(self) -> int:
        """Events in the batch."""
        return int(self.t.size)


RUN_AHEAD = 2
"""Results :func:`run_ahead` holds at most (chunk-sized: memory stays bounded)."""

def run_ahead(items: Iterable[_T], work: Callable[[_T], _R], *,
              depth: int = RUN_AHEAD) -> Generator[_R, None, None]:
    """Yield ``work(item)`` for each item in order, computed on a thread of its own.

    The thread iterates ``items`` itself and stays at most ``depth`` results ahead of
    the caller.  An exception there is raised here, at its place in the sequence; when
    the caller stops early (or fails), the thread stops after the item at hand and
    ``items`` is closed.  ``work`` may keep state: it runs on that one thread, in order.
    """
    results: queue.Queue[tuple[bool, _R | BaseException | None]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(entry: tuple[bool, _R | BaseException | None]) -> bool:
        while not stop.is_set():
            try:
                results.put(entry, timeout=0.1)
            except queue.Full:
                continue
            return True
        return False

    def run() -> None:
        try:
            for item in items:
                if not put((True, work(item))):
                    return
            put((False, None))
        except BaseException as exc:  # handed to the caller, who raises it
            put((False, exc))
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()  # a generator: stop reading ahead

    thread = threading.Thread(target=run, name="evpr-clean", daemon=True)
    thread.start()
    try:
        while True:
            more, value = results.get()
            if not more:
                if isinstance(value, BaseException):
                    raise value
                return
            yield value  # type: ignore[misc]
    finally:
        stop.set()
        thread.join()
