"""The paired comparison of cleaning chains in benchmarks/denoise.py."""

from __future__ import annotations

import numpy as np

from benchmarks.denoise import paired_difference


def test_the_same_hits_differ_by_nothing() -> None:
    hits = np.random.default_rng(0).random(165) < 0.6
    d = paired_difference(hits, hits.copy())
    assert d["difference"] == d["ci_low"] == d["ci_high"] == 0.0
    assert d["only_this"] == d["only_other"] == 0 and d["mcnemar_p"] == 1.0
    assert d["queries"] == 165


def test_discordant_queries_decide_the_test() -> None:
    rng = np.random.default_rng(1)
    base = rng.random(200) < 0.5
    better = base.copy()
    better[np.flatnonzero(~base)[:30]] = True  # 30 queries right only with it
    d = paired_difference(better, base)
    assert d["only_this"] == 30 and d["only_other"] == 0
    assert abs(d["difference"] - 30 / 200) < 1e-12
    assert 0 < d["ci_low"] <= d["difference"] <= d["ci_high"]
    assert d["mcnemar_p"] < 1e-6  # 30 of 30 discordant one way: 2 * 0.5**30
    # A split of the discordant queries 16 to 14 is no evidence either way.
    mixed = base.copy()
    mixed[np.flatnonzero(~base)[:16]] = True
    mixed[np.flatnonzero(base)[:14]] = False
    m = paired_difference(mixed, base)
    assert (m["only_this"], m["only_other"]) == (16, 14)
    assert m["mcnemar_p"] > 0.5 and m["ci_low"] < 0 < m["ci_high"]
