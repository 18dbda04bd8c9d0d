"""Scoring cleaning against labelled noise: precision, recall and F1 per noise kind.

The cleaner tells, for every event, its fate: kept, or the stage that removed it
(:data:`FATES`).  With the labels of a simulated recording (:mod:`evpr_dataset.labels`)
a :class:`Scorer` counts events by (label, fate); :func:`score_table` turns the counts
into the scores, for each stage and for the whole chain:

* for a noise kind K (background activity, hot pixel, burst, flicker): **recall** is the
  share of K's events that the stage removed; **precision** is the share of K among
  what the stage removed of K and of the signal, ``removed_K / (removed_K +
  removed_signal)`` — K against the signal, other noise kinds left out, so that each
  kind's score says how cleanly that kind is told from the scene; F1 is their harmonic
  mean;
* for all noise together (``noise``): recall over every noise event, precision over
  everything the stage removed;
* **signal lost**: the share of the signal events that the stage removed.

A stage sees only what the stages before it kept, so its recall counts what was left
for it: the chain's row is the sum of the stages'.  Shares with nothing to divide by
are ``None``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.cleaning.options import STAGES
from evpr_dataset.labels import LABELS, NOISE_KINDS, SIGNAL

FATES: tuple[str, ...] = ("kept", *STAGES)
"""An event's fate by code: 0 kept, else 1 + the index of the stage that removed it."""
KEPT = 0
FATE = {stage: k + 1 for k, stage in enumerate(STAGES)}
"""Fate code of each stage."""


class Scorer:
    """Count events by (label, fate) as the cleaner reports them, piece by piece."""

    def __init__(self, labels: npt.NDArray[np.uint8]) -> None:
        self.labels = labels
        self.counts = np.zeros((len(LABELS), len(FATES)), dtype=np.int64)

    def add(self, start: int, fate: npt.NDArray[np.uint8]) -> None:
        """Count the events ``start .. start + len(fate)`` of the input with their fates."""
        if fate.size == 0:
            return
        label = np.asarray(self.labels[start : start + fate.size], dtype=np.int64)
        if label.size != fate.size:
            raise ValueError(f"the labels end at event {self.labels.size:,}, before event "
                             f"{start + fate.size:,} of the input")
        cell = label * len(FATES) + fate
        self.counts += np.bincount(cell, minlength=self.counts.size).reshape(self.counts.shape)

    def table(self) -> dict[str, Any]:
        """Return the scores so far (:func:`score_table`)."""
        return score_table(self.counts)


def _share(num: int, den: int) -> float | None:
    return num / den if den else None


def _f1(precision: float | None, recall: float | None) -> float | None:
    if precision is None or recall is None:
        return None
    return 2 * precision * recall / (precision + recall) if precision + recall else 0.0


def _row(removed: npt.NDArray[np.int64], totals: npt.NDArray[np.int64]) -> dict[str, Any]:
    """Scores of one stage (or the chain) from its removed counts per label."""
    sig = int(removed[SIGNAL])
    kinds: dict[str, Any] = {}
    for code, kind in enumerate(LABELS):
        if code == SIGNAL:
            continue
        r = int(removed[code])
        precision, recall = _share(r, r + sig), _share(r, int(totals[code]))
        kinds[kind] = {"removed": r, "precision": precision, "recall": recall,
                       "f1": _f1(precision, recall)}
    noise = int(removed.sum()) - sig
    precision = _share(noise, int(removed.sum()))
    recall = _share(noise, int(totals.sum() - totals[SIGNAL]))
    return {
        "removed": int(removed.sum()), "signal_removed": sig,
        "signal_lost": _share(sig, int(totals[SIGNAL])),
        "noise": {"removed": noise, "precision": precision, "recall": recall,
                  "f1": _f1(precision, recall)},
        "kinds": kinds,
    }


def score_table(counts: npt.NDArray[np.int64]) -> dict[str, Any]:
    """Turn ``(label, fate)`` counts into the JSON-ready scores (see the module docstring)."""
    totals = counts.sum(axis=1)
    stages = {stage: _row(counts[:, FATE[stage]], totals) for stage in STAGES
              if counts[:, FATE[stage]].any()}
    return {
        "events": {kind: int(totals[code]) for code, kind in enumerate(LABELS)},
        "stages": stages,
        "chain": _row(counts[:, 1:].sum(axis=1), totals),
    }


def _pct(value: float | None) -> str:
    return "   -  " if value is None else f"{100 * value:6.2f}"


def format_scores(scores: dict[str, Any]) -> list[str]:
    """Format the scores as a text table: one row per stage and one for the chain."""
    events = scores["events"]
    kinds = [k for k in NOISE_KINDS if events.get(k)]
    head = f"{'stage':<20} {'removed':>10} {'signal lost %':>13}  {'noise P/R/F1 %':>22}"
    for kind in kinds:
        head += f"  {kind.replace('_', ' ') + ' P/R/F1 %':>24}"
    total = ", ".join(f"{k.replace('_', ' ')} {n:,}" for k, n in events.items() if n)
    lines = [f"labelled events: {total}", head]
    rows = [*scores["stages"].items(), ("whole chain", scores["chain"])]
    for name, row in rows:
        noise = row["noise"]
        line = (f"{name.replace('_', ' '):<20} {row['removed']:>10,} "
                f"{_pct(row['signal_lost']):>13}  "
                f"{_pct(noise['precision'])} {_pct(noise['recall'])} {_pct(noise['f1'])}")
        for kind in kinds:
            k = row["kinds"][kind]
            line += f"    {_pct(k['precision'])} {_pct(k['recall'])} {_pct(k['f1'])}"
        lines.append(line)
    return lines
