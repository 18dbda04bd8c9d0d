"""Descriptors of each traverse, computed once for every pair and model that needs them.

A recording that appears in several pairs (as reference or query) is described **once**,
at the union of the place times all its pairs need, and each pair takes its rows from
that.  Descriptors come from :func:`evpr_dataset.vpr.pipeline.describe_traverse` (or a
stand-in with its signature); the APS-frame member's from
:func:`evpr_dataset.vpr.aps_frames.describe_frames`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError, EvprError
from evpr_dataset.vpr.config import ModelSpec
from evpr_dataset.vpr.distances import FloatMatrix
from evpr_dataset.vpr.scoring import check_rows
from evpr_dataset.vpr.windows import WindowSpec

Describe = Callable[..., Mapping[str, npt.NDArray[Any]]]
"""The signature of :func:`evpr_dataset.vpr.pipeline.describe_traverse`."""


@dataclass
class _Need:
    times: list[npt.NDArray[np.int64]] = field(default_factory=list)
    windows: set[str] = field(default_factory=set)


@dataclass(frozen=True)
class DescribeJob:
    """One recording described with one model at the union of its pairs' place times."""

    path: str
    model: ModelSpec
    times: npt.NDArray[np.int64]
    windows: tuple[str, ...]


class TraverseDescriptors:
    """Describes each (recording, model) once, at the union of the place times asked for.

    ``request`` registers what a pair needs; ``run`` calls ``describe`` once per recording
    and model; ``get`` returns the rows of given place times.  This is how descriptors are
    reused across pairs.
    """

    def __init__(self, describe: Describe, *, cache_dir: Path | None, progress: bool) -> None:
        self._describe = describe
        self._cache_dir = cache_dir
        self._progress = progress
        self._needs: dict[tuple[str, str], _Need] = {}
        self._models: dict[str, ModelSpec] = {}
        self._done: dict[tuple[str, str], tuple[npt.NDArray[np.int64],
                                                dict[str, FloatMatrix]]] = {}
        self.calls: list[tuple[Path, tuple[str, ...], int, str]] = []

    def request(self, recording: Path, times: npt.NDArray[np.int64], windows: Iterable[str],
                model: ModelSpec) -> None:
        """Register that ``recording`` must be described at ``times`` for ``windows``."""
        key = (str(recording.resolve()), model.key())
        self._models[model.key()] = model
        need = self._needs.setdefault(key, _Need())
        need.times.append(np.asarray(times, dtype=np.int64))
        need.windows.update(windows)

    def jobs(self) -> list[DescribeJob]:
        """Return what :meth:`run` describes: one job per recording and model, in order."""
        out = []
        for (path, model_key), need in self._needs.items():
            times = np.unique(np.concatenate(need.times))
            out.append(DescribeJob(path, self._models[model_key], times,
                                   tuple(sorted(need.windows))))
        return out

    def put(self, job: DescribeJob, out: Mapping[str, npt.NDArray[Any]]) -> None:
        """Keep the descriptors ``describe`` returned for ``job``.

        Checked: every window set is there, with one row per place.
        """
        got: dict[str, FloatMatrix] = {}
        for w in job.windows:
            if w not in out:
                raise EvalError(f"describing {job.path} returned no window set {w}")
            got[w] = check_rows(out[w], job.times.size, f"{job.path} {w} ({job.model.label})")
        self._done[(job.path, job.model.key())] = (job.times, got)

    def run(self, key_of: Mapping[str, str] | None = None) -> None:
        """Describe every registered recording (once per model); errors name the pair key."""
        for job in self.jobs():
            model = job.model
            specs = [WindowSpec.from_name(w) for w in job.windows]
            self.calls.append((Path(job.path), job.windows, int(job.times.size), model.label))
            try:
                out = self._describe(
                    job.path, job.times, windows=specs, reconstruction=model.reconstruction,
                    reconstruction_config=dict(model.reconstruction_config) or None,
                    descriptor=model.descriptor,
                    descriptor_config=dict(model.descriptor_config) or None,
                    cache_dir=self._cache_dir, progress=self._progress,
                )
            except EvprError as exc:
                where = (key_of or {}).get(job.path, job.path)
                raise EvalError(f"{where}: describing {job.path} with {model.label}: "
                                f"{exc}") from exc
            self.put(job, out)

    def get(self, recording: Path, times: npt.NDArray[np.int64], window: str,
            model: ModelSpec) -> FloatMatrix:
        """Rows of ``window`` descriptors at ``times`` (which must have been requested)."""
        union, got = self._done[(str(recording.resolve()), model.key())]
        idx = np.searchsorted(union, times)
        return got[window][idx]


def frame_descriptors(recording: Path, times: npt.NDArray[np.int64], model: ModelSpec,
                      key: str) -> FloatMatrix:
    """Descriptors of the APS frame nearest each place time (errors name ``key``)."""
    from evpr_dataset.vpr.aps_frames import describe_frames

    try:
        # colour reconstructions are compared with colour frames
        return describe_frames(recording, times, descriptor=model.descriptor,
                               descriptor_config=dict(model.descriptor_config) or None,
                               color=bool(model.reconstruction_config.get("color")))
    except EvprError as exc:
        raise EvalError(f"{key} (aps_frames): {exc}") from exc
