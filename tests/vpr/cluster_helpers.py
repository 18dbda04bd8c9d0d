"""Pieces the cluster tests run on Dask workers (imported there by name, so not a test file).

``gated_count`` is ``event_count`` whose windows wait until a file exists: a test kills a
worker while its describe tasks are certainly running, without depending on timing.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from evpr_dataset.events import EventArray
from evpr_dataset.vpr.reconstruction import (
    EventCount,
    FloatImage,
    reconstruction_names,
    register_reconstruction,
)

WAIT_S = 120.0


@dataclass(frozen=True)
class GatedCountConfig:
    """``event_count``'s options plus ``gate``: a folder whose ``release`` file opens it."""

    clip_count: int = 10
    scale: str = "max"
    gate: str = ""


class GatedCount(EventCount):
    """``event_count`` that first writes ``started-<pid>`` and waits for ``release``."""

    name = "gated_count"
    config_type = GatedCountConfig  # type: ignore[assignment]

    def reconstruct(self, events: EventArray) -> FloatImage:
        gate = Path(self.config.gate)
        if self.config.gate:
            (gate / f"started-{os.getpid()}").touch()
            deadline = time.monotonic() + WAIT_S
            while not (gate / "release").exists() and time.monotonic() < deadline:
                time.sleep(0.02)
        return super().reconstruct(events)


def register_gate() -> None:
    """Register ``gated_count`` in this process (once)."""
    if "gated_count" not in reconstruction_names():
        register_reconstruction(GatedCount)


class RegisterGate(WorkerPlugin):
    """Registers ``gated_count`` on every worker, those started later included."""

    def setup(self, worker: Any) -> None:
        register_gate()


def wait_for_file(path: Path) -> None:
    """Stand-in task: returns once ``path`` exists (Ctrl-C tests cancel it first)."""
    deadline = time.monotonic() + WAIT_S
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
