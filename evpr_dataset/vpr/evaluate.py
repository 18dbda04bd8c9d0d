"""The benchmark run: descriptors per traverse, then every method and metric per pair.

One run evaluates one or more **traverse pairs** (reference, query, ground-truth table).
Per pair it builds the distance matrix of every window set (rows = reference places,
columns = query places), the ensembles the configuration asks for, and every metric of
:mod:`evpr_dataset.vpr.metrics` for each (:mod:`evpr_dataset.vpr.scoring`); across pairs it
adds mean ± std and paired t-tests (:func:`evpr_dataset.vpr.results.summarise`).

The pieces: the configuration (:mod:`evpr_dataset.vpr.config`), each pair's place times
(:mod:`evpr_dataset.vpr.places`), descriptors computed once per traverse
(:mod:`evpr_dataset.vpr.traverse_descriptors`) and the results
(:mod:`evpr_dataset.vpr.results`).
"""

from __future__ import annotations

import sys
import time

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalConfigError
from evpr_dataset.progress import track
from evpr_dataset.vpr.config import EvalConfig, TraversePair
from evpr_dataset.vpr.distances import FloatMatrix
from evpr_dataset.vpr.places import pair_place_times
from evpr_dataset.vpr.reconstruction import shared_state_warning
from evpr_dataset.vpr.results import EvalResult, PairResult, summarise
from evpr_dataset.vpr.scoring import ModelMembers, StageTimer, evaluate_descriptors
from evpr_dataset.vpr.traverse_descriptors import Describe, TraverseDescriptors, frame_descriptors


def evaluate(
    config: EvalConfig,
    *,
    describe: Describe | None = None,
    progress: bool = True,
) -> EvalResult:
    """Run the benchmark on every pair of ``config`` (see the module docstring).

    ``describe`` defaults to :func:`evpr_dataset.vpr.pipeline.describe_traverse`.

    Raises:
        EvalConfigError: the configuration lists no pair.
        EvalError: a pair's files or descriptors cannot be used (naming the pair's key).

    """
    if not config.pairs:
        raise EvalConfigError(
            "nothing to evaluate: give --reference, --query and --gt, or list `pairs` in the "
            "configuration"
        )
    warning = ensemble_warning(config)
    if warning is not None:
        print(warning, file=sys.stderr)
    if describe is None:
        from evpr_dataset.vpr.pipeline import describe_traverse

        describe = describe_traverse
    timer = StageTimer()
    t_start = time.perf_counter()
    gts = {p.name: pair_place_times(p) for p in config.pairs}
    store = TraverseDescriptors(describe, cache_dir=config.cache_dir, progress=progress)
    key_of = request_descriptors(config, gts, store)
    t0 = time.perf_counter()
    store.run(key_of)
    timer.add("describe", time.perf_counter() - t0)

    results: list[PairResult] = []
    scoring = "scoring: " + ("APS frames, " if config.aps_frames else "") + \
        "distances, ensembles, metrics"
    for p in track(config.pairs, scoring, unit="pairs", enabled=progress, announce=True):
        q_t, r_t = gts[p.name]
        ref, qry, members = pair_descriptors(config, p, gts, store)
        aps = None
        if config.aps_frames:
            t0 = time.perf_counter()
            aps = (frame_descriptors(p.reference, r_t, config.model, f"{p.key}.reference"),
                   frame_descriptors(p.query, q_t, config.model, f"{p.key}.query"))
            timer.add("describe_aps", time.perf_counter() - t0)
        pair_timer = StageTimer()
        results.append(evaluate_descriptors(config, p, ref, qry, model_members=members,
                                            aps=aps, timer=pair_timer))
        for k, v in pair_timer.totals.items():
            timer.add(k, v)
    timer.add("total", time.perf_counter() - t_start)
    return EvalResult(config, tuple(results), summarise(results), dict(timer.totals))


Descriptors = dict[str, FloatMatrix]
"""Window set name -> (n_places, d) descriptors of one traverse."""

PlaceTimes = dict[str, tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]]
"""Pair name -> (query, reference) place times, µs."""


def request_descriptors(config: EvalConfig, gts: PlaceTimes,
                        store: TraverseDescriptors) -> dict[str, str]:
    """Register every traverse × model × window set the pairs need; return path -> pair key.

    The pair key (``<pair>.reference``) is what errors about a recording name.
    """
    key_of: dict[str, str] = {}
    for p in config.pairs:
        q_t, r_t = gts[p.name]
        if config.reference_windows:
            store.request(p.reference, r_t, config.reference_windows, config.model)
        if config.query_windows:
            store.request(p.query, q_t, config.query_windows, config.model)
        for spec in config.model_ensembles:
            for model in spec.models:
                store.request(p.reference, r_t, [spec.window], model)
                store.request(p.query, q_t, [spec.window], model)
        key_of.setdefault(str(p.reference.resolve()), f"{p.key}.reference")
        key_of.setdefault(str(p.query.resolve()), f"{p.key}.query")
    return key_of


def pair_descriptors(config: EvalConfig, p: TraversePair, gts: PlaceTimes,
                     store: TraverseDescriptors) -> tuple[Descriptors, Descriptors, ModelMembers]:
    """One pair's rows: reference and query descriptors by window set, and model members."""
    q_t, r_t = gts[p.name]
    ref = {w: store.get(p.reference, r_t, w, config.model) for w in config.reference_windows}
    qry = {w: store.get(p.query, q_t, w, config.model) for w in config.query_windows}
    members = {
        spec.name: {label: (store.get(p.reference, r_t, spec.window, m),
                            store.get(p.query, q_t, spec.window, m))
                    for label, m in zip(spec.labels, spec.models, strict=True)}
        for spec in config.model_ensembles
    }
    return ref, qry, members


def ensemble_warning(config: EvalConfig) -> str | None:
    """One line on why the window sets of ``config``'s ensembles are not independent, or None.

    Ensembles over window sets (the ensembles, approximate and cross-window ones) need
    members that depend on their own windows; a reconstruction that shares its state
    across window sets gives them one image read out at several times.
    """
    if not (config.ensembles or config.cross_window or config.approximate_window):
        return None
    return shared_state_warning(config.model.reconstruction, len(config.windows))
