"""The ``fischer2020`` preset's own report: the run beside the paper, and where each step came from.

``eval --preset fischer2020`` writes ``eval``'s usual report and, beside it,
``reproduction.json`` and ``reproduction.md``: the preset's settings, its notes (which
offset table, whether NetVLAD or the SAD fallback was used, colour mode), the preparation
steps with their sources (from ``prepare_report.json``), and :func:`paper_table`.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evpr_dataset.atomic import atomic_write_text
from evpr_dataset.datasets.fischer2020 import PresetRun, paper_table, paper_table_rows
from evpr_dataset.vpr.results import EvalResult


@dataclass(frozen=True)
class Reproduction:
    """The files written and the table printed."""

    json: Path
    markdown: Path
    table: list[list[str]]
    notes: tuple[str, ...]


def _markdown(run: PresetRun, rows: list[list[str]], prepared: Any) -> str:
    lines = [f"# {run.settings['preset']}: the run beside the paper", ""]
    lines += ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    lines += ["", "## Notes", ""] + [f"- {n}" for n in run.notes]
    if prepared:
        lines += ["", "## Preparation (each step and its source)", ""]
        for name, t in prepared.get("traverses", {}).items():
            steps = t.get("steps", [])
            lines.append(f"- **{name}**: " + "; ".join(
                f"{s.get('step', '?')} ({s.get('source', 'source not recorded')})"
                for s in steps))
    lines += ["", "Pairs (reference, query): " + ", ".join(
        f"{r}/{q}" for r, q in run.settings["pairs"]), ""]
    return "\n".join(lines)


def write_reproduction(run: PresetRun, result: EvalResult, out_dir: str | Path) -> Reproduction:
    """Write ``reproduction.json`` and ``reproduction.md`` into ``out_dir``.

    The notes printed are the returned ones (``Reproduction.notes``): the run's, plus a
    warning for pairs too short for a match to miss.
    """
    out = Path(out_dir)
    notes = list(run.notes)
    tol = result.config.tolerance_places
    few = [p.pair.name for p in result.pairs if p.n_places <= 2 * tol + 1]
    if few:
        # Every match lies within the tolerance when a pair has this few places.
        notes.append(f"{', '.join(few)}: {2 * tol + 1} places or fewer with a tolerance of "
                     f"{tol} places, so no match can miss; these figures test the pipeline, "
                     "not the method")
    run = dataclasses.replace(run, notes=tuple(notes))
    table = paper_table(result)
    rows = paper_table_rows(table)
    prepared = None if run.prepared is None else run.prepared.to_dict()
    doc = {"settings": dict(run.settings), "notes": list(run.notes), "beside_the_paper": table,
           "preparation": prepared}
    json_path = out / "reproduction.json"
    md_path = out / "reproduction.md"
    atomic_write_text(json_path, json.dumps(doc, indent=1, default=str) + "\n")
    atomic_write_text(md_path, _markdown(run, rows, prepared))
    return Reproduction(json=json_path, markdown=md_path, table=rows, notes=run.notes)
