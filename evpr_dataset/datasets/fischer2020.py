"""The ``fischer2020`` preset: Fischer & Milford's (RA-L 2020) protocol on prepared data.

``evpr-dataset eval --preset fischer2020 --data DIR`` evaluates the traverses that
``dataset prepare`` wrote under ``DIR/prepared`` (preparing any that are missing first),
with the paper's settings:

* **pairs**: the catalog's reference traverse against each of its query traverses, plus,
  when both are there, the public notebook's pair (reference sunset2, query sunset1:
  the only pair with a published, checked figure, 0.886 vs 0.827);
* **places**: the GPS ground truth of ``dataset prepare`` (one place per kept GPS fix,
  fixes ≥ 1e-4° apart; place ``i`` of the query ↔ its matched reference fix);
* **members**: the nine window sets (N ∈ {0.1, 0.3, 0.6, 0.8}·W·H, τ ∈ {44, 66, 88, 120,
  140} ms), FireNet in colour mode with rpg_e2vid's voxel arithmetic and auto-HDR off
  (``--color`` forces it off in rpg_e2vid);
* **descriptor**: NetVLAD when weights are given (cosine distances), else SAD, and the
  report says that the figures are then not comparable with the paper's;
* **ensembles**: the mean rule (the only one in the public code) and majority voting, and
  the mean with the APS-frame matrix added (the notebook's ``ensemble_init_kind='frames'``);
* **metric**: P@100R within 5 places (the notebook's printed figure, ``|Δ| ≤ 5``).

:func:`paper_table` puts the run's figures beside the paper's (``PAPER_FIGURES``; from the
project's reference notes, the aggregate ones not re-checked against the paper's text).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evpr_dataset.datasets.brisbane_prepare import (
    PrepareReport,
    ground_truth_path,
    pair_ground_truth,
    prepare_dataset,
    prepared_dir,
)
from evpr_dataset.datasets.catalog import Catalog, CatalogError, load_catalog
from evpr_dataset.errors import EvalConfigError
from evpr_dataset.vpr.config import EvalConfig, config_from_document
from evpr_dataset.vpr.netvlad import resolve_netvlad
from evpr_dataset.vpr.results import EvalResult

PRESET = "fischer2020"
NOTEBOOK_PAIR = ("sunset2", "sunset1")
"""(reference, query) of the public notebook's stored outputs."""
TOLERANCE_PLACES = 5

PAPER_FIGURES: dict[str, tuple[float, float | None, str]] = {
    "mean_over_best": (0.349, 0.113, "paper (RA-L 2020), mean ± sd over pairs; not re-checked"),
    "mean_over_individuals": (0.433, 0.129, "paper (RA-L 2020); not re-checked"),
    "best_individual": (0.513, None, "paper (RA-L 2020), mean P@100R of the best window; "
                        "not re-checked"),
    "majority_vs_mean": (-0.060, 0.049, "paper (RA-L 2020); not re-checked"),
    "notebook_ensemble": (0.886, None, "public notebook, sunset1 query vs sunset2 reference, "
                          "GPS ground truth, FireNet + NetVLAD; checked"),
    "notebook_best_window": (0.827, None, "public notebook, best single window (T120ms); "
                             "checked"),
}
"""Published figures: name -> (value, sd or None, source)."""


@dataclass(frozen=True)
class PresetRun:
    """What the preset evaluates: the ``eval`` configuration and the notes for its report."""

    config: EvalConfig
    notes: tuple[str, ...]
    prepared: PrepareReport | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)


def _pairs(catalog: Catalog, queries: Sequence[str] | None) -> list[tuple[str, str]]:
    chosen = list(catalog.queries) if queries is None else list(queries)
    for q in chosen:
        catalog.traverse(q)
        if q == catalog.reference:
            raise CatalogError(f"{q!r} is the reference traverse; choose queries among "
                               f"{', '.join(t for t in catalog.traverses if t != q)}")
    pairs = [(catalog.reference, q) for q in chosen]
    ref, qry = NOTEBOOK_PAIR
    if ref in catalog.traverses and qry in catalog.traverses and (ref, qry) not in pairs \
            and (queries is None or qry in queries or ref in queries):
        pairs.append(NOTEBOOK_PAIR)
    return pairs


def fischer2020_run(
    data_dir: str | os.PathLike[str], *,
    firenet_weights: str | os.PathLike[str] | None,
    netvlad: str | os.PathLike[str] | None = None,
    catalog: str | os.PathLike[str] | Catalog = "brisbane-event-vpr",
    queries: Sequence[str] | None = None,
    offset_table: str | None = None,
    places: int | None = None,
    color: bool = True,
    warmup_windows: int | None = None,
    prepare: bool = True,
    progress: bool = False,
) -> PresetRun:
    """Build the preset's run on ``data_dir`` (preparing missing traverses when ``prepare``).

    Raises :class:`~evpr_dataset.errors.EvalConfigError` without FireNet weights (the
    paper's reconstruction; they are user-supplied) and the catalog's and preparation's
    errors for missing or unusable data.
    """
    if firenet_weights is None:
        raise EvalConfigError(
            f"the {PRESET} preset reconstructs with FireNet: give --firenet-weights PATH "
            "(rpg_e2vid's firenet_1000.pth.tar or an .npz/.pth of the same network)")
    cat = catalog if isinstance(catalog, Catalog) else load_catalog(catalog)
    data = Path(data_dir)
    pairs = _pairs(cat, queries)
    needed = sorted({t for pair in pairs for t in pair}, key=list(cat.traverses).index)
    report = None
    if prepare:
        report = prepare_dataset(data, cat, traverses=needed, offset_table=offset_table,
                                 progress=progress)
    table = cat.offset_table(offset_table)
    notes = [f"data: {prepared_dir(data)} ({cat.title}; offsets {table}: "
             f"{cat.offset_tables[table]})"]
    gt_paths = {}
    for ref, qry in pairs:
        path = ground_truth_path(data, ref, qry)
        if not path.is_file():
            if (ref, qry) != NOTEBOOK_PAIR:
                raise EvalConfigError(f"{path} is missing: run `evpr-dataset dataset prepare "
                                      f"{cat.name} {data}` first")
            pair_ground_truth(data, cat, ref, qry, offset_table=offset_table)
        gt_paths[(ref, qry)] = path
    choice = resolve_netvlad(None if netvlad is None else os.fspath(netvlad))
    notes.append(choice.note)
    recon_cfg: dict[str, Any] = {"weights": str(firenet_weights), "voxel_arithmetic": "rpg_e2vid",
                                 "auto_hdr": False}
    if warmup_windows is not None:
        recon_cfg["warmup_windows"] = warmup_windows
    if color:
        recon_cfg["color"] = True
        notes.append("FireNet in colour mode: one full-resolution grey pass and one pass per "
                     f"colour sub-grid ({cat.color_filter or 'RGBG'} layout), merged as rpg_e2vid "
                     "does")
    pdir = prepared_dir(data)
    doc: dict[str, Any] = {
        "windows": "paper",
        "reconstruction": "firenet", "reconstruction_config": recon_cfg,
        "descriptor": choice.descriptor, "descriptor_config": dict(choice.config),
        "ensembles": ["mean", "majority_vote"],
        "aps_frames": True,
        "tolerance_places": TOLERANCE_PLACES,
        "cache_dir": str(pdir / "cache"),
        "pairs": [{"name": f"{qry}_vs_{ref}", "reference": str(pdir / f"{ref}.mcap"),
                   "query": str(pdir / f"{qry}.mcap"), "gt": str(gt_paths[(ref, qry)]),
                   **({"places": places} if places else {})} for ref, qry in pairs],
    }
    if choice.descriptor == "netvlad":
        doc["metric"] = "cosine"
    config = config_from_document(doc, base_dir=data, source=f"the {PRESET} preset")
    settings = {"preset": PRESET, "catalog": cat.name, "pairs": [list(p) for p in pairs],
                "offset_table": cat.offset_table(offset_table), "descriptor": choice.descriptor,
                "netvlad_format": choice.format, "color": color, "places": places,
                "warmup_windows": warmup_windows}
    return PresetRun(config=config, notes=tuple(notes), prepared=report, settings=settings)


def _mean_sd(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    arr = np.asarray(values, dtype=np.float64)
    return float(arr.mean()), (float(arr.std(ddof=1)) if arr.size > 1 else None)


def paper_table(result: EvalResult) -> list[dict[str, Any]]:
    """Rows of the run's figures beside the paper's (see :data:`PAPER_FIGURES`)."""
    over_best, over_mean, best, majority = [], [], [], []
    notebook: dict[str, float] = {}
    for p in result.pairs:
        ens = p.method("ensemble_mean")
        if ens.improvement is None:
            continue
        over_best.append(ens.improvement.over_best)
        over_mean.append(ens.improvement.over_mean)
        best.append(ens.improvement.best_individual)
        if "ensemble_majority_vote" in p.names:
            vs = p.method("ensemble_majority_vote").vs_mean_ensemble
            if vs is not None:
                majority.append(vs)
        if p.pair.name == f"{NOTEBOOK_PAIR[1]}_vs_{NOTEBOOK_PAIR[0]}":
            notebook = {"notebook_ensemble": ens.score,
                        "notebook_best_window": ens.improvement.best_individual}
    rows = []
    for key, label, values in (
            ("mean_over_best", "mean ensemble vs best window (post hoc)", over_best),
            ("mean_over_individuals", "mean ensemble vs the windows' mean", over_mean),
            ("best_individual", "best window's P@100R", best),
            ("majority_vs_mean", "majority voting vs mean ensemble", majority)):
        mean, sd = _mean_sd([float(v) for v in values if v is not None])
        paper, paper_sd, source = PAPER_FIGURES[key]
        rows.append({"key": key, "label": label, "ours": mean, "ours_sd": sd, "n": len(values),
                     "paper": paper, "paper_sd": paper_sd, "source": source})
    for key, label in (("notebook_ensemble", "notebook pair: mean ensemble P@100R"),
                       ("notebook_best_window", "notebook pair: best window P@100R")):
        paper, paper_sd, source = PAPER_FIGURES[key]
        rows.append({"key": key, "label": label, "ours": notebook.get(key), "ours_sd": None,
                     "n": 1 if key in notebook else 0, "paper": paper, "paper_sd": paper_sd,
                     "source": source})
    return rows


def _fmt(value: float | None, sd: float | None, relative: bool) -> str:
    if value is None:
        return "—"
    if relative:
        return f"{100 * value:+.1f}" + ("" if sd is None else f" ± {100 * sd:.1f}") + " %"
    return f"{value:.3f}" + ("" if sd is None else f" ± {sd:.3f}")


def paper_table_rows(rows: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    """``paper_table`` as text cells: comparison, ours, n, paper, source."""
    out = [["comparison", "ours", "n", "paper", "source of the paper's figure"]]
    for r in rows:
        relative = r["key"] in ("mean_over_best", "mean_over_individuals", "majority_vs_mean")
        out.append([r["label"], _fmt(r["ours"], r["ours_sd"], relative), str(r["n"]),
                    _fmt(r["paper"], r["paper_sd"], relative), r["source"]])
    return out
