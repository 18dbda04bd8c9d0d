"""The benchmark's results: per method, per traverse pair, and across pairs.

:class:`EvalResult` is what :func:`evpr_dataset.vpr.evaluate.evaluate` returns: the
configuration, one :class:`PairResult` per traverse pair (a :class:`MethodResult` per
window set, ensemble or model) and the cross-pair summary (:func:`summarise`); the report
(:mod:`evpr_dataset.vpr.report`) writes them out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from evpr_dataset.vpr.config import EvalConfig, TraversePair
from evpr_dataset.vpr.distances import FloatMatrix
from evpr_dataset.vpr.metrics import IntArray, MatrixMetrics
from evpr_dataset.vpr.statistics import PairImprovement, Summary, TTest, mean_std, paired_t_test


@dataclass(frozen=True)
class MethodResult:
    """One evaluated distance matrix: a single window set, an ensemble or a model.

    ``kind`` is one of ``window``, ``ensemble`` (a rule over the window sets),
    ``weighted_alpha``, ``approximate``, ``cross_window``, ``aps_frames``, ``model_member``
    and ``model_ensemble``.
    """

    name: str
    kind: str
    members: tuple[str, ...]
    metrics: MatrixMetrics
    distances: FloatMatrix
    rule: str | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    improvement: PairImprovement | None = None
    vs_mean_ensemble: float | None = None

    @property
    def score(self) -> float:
        """The headline number: P@100R in the 2020 convention."""
        return self.metrics.p100r_2020


@dataclass(frozen=True)
class PairResult:
    """All methods of one traverse pair."""

    pair: TraversePair
    n_places: int
    methods: tuple[MethodResult, ...]
    timings_s: Mapping[str, float]
    gt: IntArray
    """Ground-truth reference row per query (``-1``: none); the diagonal for place tables."""

    def method(self, name: str) -> MethodResult:
        """Return the method called ``name``."""
        for m in self.methods:
            if m.name == name:
                return m
        raise KeyError(name)

    @property
    def names(self) -> list[str]:
        """Method names in order."""
        return [m.name for m in self.methods]


@dataclass(frozen=True)
class MethodSummary:
    """One method across pairs: its score and improvements as mean ± std, and t-tests."""

    name: str
    kind: str
    score: Summary
    over_mean: Summary | None
    over_best: Summary | None
    vs_mean_ensemble: Summary | None
    t_test_vs_best_individual: TTest | None
    t_test_vs_mean_ensemble: TTest | None


@dataclass(frozen=True)
class EvalResult:
    """A finished run: the configuration, each pair's results and the cross-pair summary."""

    config: EvalConfig
    pairs: tuple[PairResult, ...]
    summary: tuple[MethodSummary, ...]
    timings_s: Mapping[str, float]


def summarise(pairs: Sequence[PairResult]) -> tuple[MethodSummary, ...]:
    """Per method present in every pair: mean ± std of score and gains, and paired t-tests.

    The t-tests pair the method's P@100R with, per pair, the best individual window's and
    the mean ensemble's.
    """
    if not pairs:
        return ()
    common = [n for n in pairs[0].names if all(n in p.names for p in pairs)]
    out: list[MethodSummary] = []
    for name in common:
        per = [p.method(name) for p in pairs]
        scores = [m.score for m in per]
        score = mean_std(scores)
        assert score is not None
        imps = [m.improvement for m in per]
        over_mean = over_best = None
        t_best = None
        if all(i is not None for i in imps):
            over_mean = mean_std([i.over_mean for i in imps if i is not None])
            over_best = mean_std([i.over_best for i in imps if i is not None])
            t_best = paired_t_test(scores, [i.best_individual for i in imps if i is not None])
        vs_mean = None
        t_mean = None
        if all("ensemble_mean" in p.names for p in pairs) and name != "ensemble_mean":
            vs_mean = mean_std([m.vs_mean_ensemble for m in per])
            t_mean = paired_t_test(scores, [p.method("ensemble_mean").score for p in pairs])
        out.append(MethodSummary(name, per[0].kind, score, over_mean, over_best, vs_mean,
                                 t_best, t_mean))
    return tuple(out)


def finite_or_none(x: float | None) -> float | None:
    """``x`` if it is a finite number, else ``None`` (JSON has no NaN)."""
    return x if x is not None and math.isfinite(x) else None
