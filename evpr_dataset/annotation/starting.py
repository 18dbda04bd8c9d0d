"""How far the first start is: what the page shows while the recordings are indexed.

The first start on a pair of long drives indexes both recordings (minutes).  The server
then listens from the start, and the page, opened at once, shows from :class:`StartState`
what is being indexed and how far it is, instead of a page that does not answer.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from evpr_dataset.annotation.index import OnProgress


class StartState:
    """The indexing tasks of a start, by traverse; read by the server's threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tasks: dict[str, dict[str, Any]] = {}
        self._started = time.monotonic()

    def reporter(self, role: str) -> OnProgress:
        """Return the ``on_progress`` callback of ``role``'s :class:`~.traverse.Traverse`."""

        def report(desc: str, done: float, total: float) -> None:
            with self._lock:
                self._tasks[role] = {"role": role, "what": desc, "done": float(done),
                                     "total": float(total)}

        return report

    def finish(self, role: str) -> None:
        """``role``'s index is ready."""
        with self._lock:
            self._tasks[role] = {"role": role, "what": f"the {role} is ready", "done": 1.0,
                                 "total": 1.0}

    def snapshot(self) -> dict[str, Any]:
        """JSON-ready: each task with its share done (``fraction``, None when unknown)."""
        with self._lock:
            tasks = [dict(t) for t in self._tasks.values()]
        for t in tasks:
            t["fraction"] = min(t["done"] / t["total"], 1.0) if t["total"] > 0 else None
        return {"tasks": tasks, "elapsed_s": round(time.monotonic() - self._started, 1)}
