"""Does the ensemble of temporal windows beat the best single window? A study you can run.

    python benchmarks/claim.py [--pairs 4] [--places 300] [--out claim-study]
    python benchmarks/claim.py --quick                  # 2 pairs x 60 places, a few minutes
    python benchmarks/claim.py --members firenet --pairs 1 --firenet-places 40

Fischer & Milford (RA-L 2020) report that the mean of the distance matrices of nine
temporal-window models (N0.1 … N0.8 events per pixel, T44ms … T140ms) beats the best single
window by +34.9 ± 11.3 % P@100R and the windows on average by +43.3 ± 12.9 %, that the
approximate ensemble is 9.5 ± 5.3 % and majority voting 6.0 ± 4.9 % worse than it, and give
+17.8 ± 6.4 % for a model-based ensemble (figures from the project's notes,
``reference/vpr.md`` §1.1, not re-checked against the paper's text).  This script puts the
same questions to the toolkit's own benchmark on simulated traverse pairs and reports
whatever comes out:

1. **Pairs.** ``--pairs`` traverse pairs, each its own seeded route driven twice in two
   different conditions (:func:`pair_specs`; the conditions cycle through
   :data:`PAIR_CONDITIONS`).  Each traverse is simulated (:mod:`evpr_dataset.sim`), written
   as a recording and cleaned with ``clean``'s default rules, as the demo does.  Places are
   ``--spacing-m`` apart along the road (the paper's GPS fixes are kept ≥ ~10 m apart), and
   the ground truth is the simulator's: the time each traverse first reaches each place.
2. **Members.** The paper's nine window sets, each reconstructed by ``--reconstruction``
   (default: ``eval``'s default) and described by ``sad``; ``--members firenet`` uses
   FireNet (``--firenet-weights``) instead, on the first ``--firenet-places`` places.
3. **Methods**, all computed by ``eval``'s own pipeline
   (:func:`evpr_dataset.vpr.evaluate.evaluate` and
   :func:`evpr_dataset.vpr.scoring.evaluate_descriptors`): each window set, the mean
   ensemble, majority voting, the approximate ensemble with each of the nine window sets as
   the query's one window, and a model-based ensemble per window set (one window, several
   reconstructions, min-max normalised mean, ``eval``'s ``model_ensembles``).
4. **Statistics** over pairs: mean ± sample std of each relative gain, two-sided paired
   t-tests of the scores behind it, the best window chosen after the fact (post hoc) and
   held out (chosen on the other pairs: leave-one-pair-out), and the queries that every
   window set gets wrong.

Writes ``OUT/claim.md`` (the table beside the paper's figures, then per pair) and
``OUT/claim.json``; recordings, ground truths and the descriptor cache stay in
``OUT/work`` so that a second run (say with ``--members firenet``) reuses them.  The last
line printed is one JSON object (the summary, without per-query data).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evpr_dataset.cleaning import CleanOptions, clean_recording
from evpr_dataset.errors import EvprError
from evpr_dataset.groundtruth import GroundTruth, write_ground_truth
from evpr_dataset.progress import Progress, track
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.sim import Traverse, TraverseScene, make_route
from evpr_dataset.sim.route import MIN_ROUTE_M
from evpr_dataset.vpr.config import EvalConfig, config_from_document
from evpr_dataset.vpr.evaluate import evaluate
from evpr_dataset.vpr.pipeline import describe_traverse
from evpr_dataset.vpr.reconstruction import (
    make_reconstruction,
    reconstruction_info,
    reconstruction_names,
)
from evpr_dataset.vpr.results import EvalResult, MethodResult, PairResult
from evpr_dataset.vpr.scoring import evaluate_descriptors
from evpr_dataset.vpr.statistics import (
    Summary,
    TTest,
    mean_std,
    paired_t_test,
    query_hits,
    relative_improvement,
)
from evpr_dataset.vpr.statistics import held_out_best as stats_held_out_best
from evpr_dataset.vpr.windows import PAPER_WINDOWS

T0_US = 1_700_000_000_000_000
"""Where each simulated recording starts on the Unix clock (µs): scene time 0."""
PAIR_CONDITIONS: tuple[tuple[str, str], ...] = (
    ("day", "sunset"), ("sunset", "morning"), ("morning", "sunrise"), ("sunrise", "night"),
    ("night", "day"),
)
"""(reference, query) conditions of pairs 1, 2, …, cycled; fixed before any result."""
MARGIN_M = 20.0
"""Road left free of places at each end of a route (the car starts and stops there)."""
FIRENET_S_PER_STEP = 0.1
"""Rough cost of one FireNet window step at 346×260 on 2 quiet cores, voxel grid included
(``benchmarks/reconstruct.py --firenet-only``: 81 ms of network a window, torch on 2
threads; several times that on a loaded machine)."""
SIM_S_PER_WALL_S = 1.5
"""Rough speed of simulate + write + clean, simulated seconds per wall second (demo figures)."""
WINDOWS = tuple(w.name for w in PAPER_WINDOWS)
WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "shared" / "weights" / "firenet"

# The paper's figures (reference/vpr.md §1.1, "from the brief, not re-checked").
PAPER = {
    "mean_over_best": (0.349, 0.113),
    "mean_over_individuals": (0.433, 0.129),
    "approximate_vs_mean": (-0.095, 0.053),
    "majority_vs_mean": (-0.060, 0.049),
    "model_based": (0.178, 0.064),
}


# --- the traverse pairs ----------------------------------------------------------------


@dataclass(frozen=True)
class TraverseSpec:
    """One simulated drive: route, condition and seed."""

    route_m: float
    route_seed: int
    condition: str
    seed: int

    def traverse(self) -> Traverse:
        """Build the traverse (deterministic for its seeds)."""
        return Traverse(make_route(self.route_m, self.route_seed), self.condition, self.seed)


@dataclass(frozen=True)
class PairSpec:
    """A reference and a query drive of one route, and where its places lie."""

    name: str
    reference: TraverseSpec
    query: TraverseSpec
    places: int
    spacing_m: float

    def place_s_m(self) -> npt.NDArray[np.float64]:
        """Arc length of each place along the route (m)."""
        return MARGIN_M + self.spacing_m * np.arange(self.places, dtype=np.float64)


def pair_specs(n_pairs: int, places: int, spacing_m: float, seed: int = 0) -> list[PairSpec]:
    """Return ``n_pairs`` distinct seeded pairs: one route each, two conditions each.

    This is the one place that decides what the pairs are; a simulator helper that makes
    N distinct pairs with their situations can replace its body.
    """
    route_m = max(MIN_ROUTE_M, places * spacing_m + 2 * MARGIN_M)
    out = []
    for k in range(n_pairs):
        ref_c, qry_c = PAIR_CONDITIONS[k % len(PAIR_CONDITIONS)]
        route_seed = seed + 1000 * k
        out.append(PairSpec(
            f"pair{k + 1}_{qry_c}_vs_{ref_c}",
            TraverseSpec(route_m, route_seed, ref_c, route_seed + 1),
            TraverseSpec(route_m, route_seed, qry_c, route_seed + 2),
            places, spacing_m,
        ))
    return out


def write_traverse(spec: TraverseSpec, path: Path, *, progress: bool) -> dict[str, Any]:
    """Simulate ``spec``, write its events and APS frames to a recording, clean it into ``path``."""
    scene = TraverseScene(spec.traverse())
    raw = path.with_suffix(".raw.mcap")
    events = frames = 0
    duration_s = scene.duration_us / 1e6
    with Progress(f"simulating {path.name}", total=round(duration_s, 1), unit="s",
                  enabled=progress) as bar, \
            RecordingWriter(raw, sensor_size=scene.sensor_size, overwrite=True) as rec:
        for chunk in scene.iter_chunks(100_000):
            ev = chunk.events.copy()
            ev["t"] += T0_US
            rec.write_events(ev)
            events += ev.size
            for f in chunk.frames:  # the APS member: the frames the simulated camera took
                rec.write_frame(dataclasses.replace(
                    f, t_us=f.t_us + T0_US, exposure_start_us=f.exposure_start_us + T0_US,
                    exposure_end_us=f.exposure_end_us + T0_US))
                frames += 1
            bar.update_to(round(chunk.end_us / 1e6, 1))
    cleaned = clean_recording(raw, path, CleanOptions(), overwrite=True, progress=progress)
    raw.unlink()
    kept = int(cleaned.summary()["events_out"])
    return {"duration_s": duration_s, "events": events, "events_kept": kept, "frames": frames,
            "event_rate_hz": events / duration_s if duration_s else 0.0}


def _stamp(spec: PairSpec, work: Path) -> tuple[Path, dict[str, Any]]:
    """The pair's stamp file and the identity a reusable stamp must carry."""
    ident = {"pair": dataclasses.asdict(spec), "t0_us": T0_US, "margin_m": MARGIN_M,
             "aps_frames": True}
    return work / f"{spec.name}.json", ident


def reusable(spec: PairSpec, work: Path) -> dict[str, Any] | None:
    """The pair's stamp when its recordings and ground truth are there for the same spec."""
    stamp, ident = _stamp(spec, work)
    if not stamp.is_file():
        return None
    done = json.loads(stamp.read_text(encoding="utf-8"))
    if done.get("ident") == ident and all(
            (work / done[k]).is_file() for k in ("reference", "query", "gt")):
        return dict(done, reused=True)
    return None


def _write_traverse_job(job: tuple[TraverseSpec, Path]) -> dict[str, Any]:
    """One traverse in a worker process (no progress bars: they would interleave)."""
    return write_traverse(job[0], job[1], progress=False)


def prepare_pairs(specs: Sequence[PairSpec], work: Path, *, jobs: int,
                  progress: bool) -> list[dict[str, Any]]:
    """Make (or reuse) every pair's recordings and ground-truth table in ``work``.

    The traverses are independent, so up to ``jobs`` of them are simulated at once, each
    in a process of its own (the simulator is single-threaded).
    """
    work.mkdir(parents=True, exist_ok=True)
    done = {s.name: reusable(s, work) for s in specs}
    todo = [(tspec, work / f"{s.name}.{role}.mcap", s.name, role)
            for s in specs if done[s.name] is None
            for role, tspec in (("reference", s.reference), ("query", s.query))]
    written: dict[tuple[str, str], dict[str, Any]] = {}
    if todo:
        with ProcessPoolExecutor(max_workers=max(1, min(jobs, len(todo)))) as pool:
            results = pool.map(_write_traverse_job, [(t, path) for t, path, _, _ in todo])
            for (_, _, name, role), recording in zip(todo, track(
                    results, "traverses simulated", total=len(todo), unit="traverses",
                    enabled=progress, announce=True), strict=True):
                written[(name, role)] = recording
    out = []
    for spec in specs:
        reused = done[spec.name]
        if reused is not None:
            out.append(reused)
            continue
        stamp, ident = _stamp(spec, work)
        info: dict[str, Any] = {"ident": ident}
        times = {}
        for role, tspec in (("reference", spec.reference), ("query", spec.query)):
            info[f"{role}_recording"] = written[(spec.name, role)]
            info[role] = f"{spec.name}.{role}.mcap"
            t = tspec.traverse().time_at_s(spec.place_s_m())
            times[role] = T0_US + np.rint(t).astype(np.int64)
        gt = GroundTruth(place=np.arange(spec.places, dtype=np.int64),
                         query_t_us=times["query"], reference_t_us=times["reference"],
                         method="other", params={"source": "simulator truth",
                                                 "spacing_m": spec.spacing_m})
        gt_path = work / f"{spec.name}.gt.csv"
        write_ground_truth(gt, gt_path)
        info["gt"] = gt_path.name
        stamp.write_text(json.dumps(info, indent=1), encoding="utf-8")
        out.append(dict(info, reused=False))
    return out


# --- the evaluation --------------------------------------------------------------------


def default_reconstruction() -> str:
    """``eval``'s default reconstruction (read from its configuration, not copied)."""
    return config_from_document({}, check_files=False).model.reconstruction


def window_local(name: str) -> bool:
    """Whether a reconstruction's image depends on its own window (not a shared stream state)."""
    return bool(reconstruction_info(name)["window_independent"])


def buildable_without_options(name: str) -> bool:
    """Whether a reconstruction runs with its defaults alone (no weights to supply)."""
    try:
        make_reconstruction(name, None, sensor_size=(346, 260))
    except EvprError:
        return False
    return True


def model_members(main: Mapping[str, Any], names: Sequence[str]) -> list[dict[str, Any]]:
    """The models of the model-based ensemble: the members' model plus each name with ``sad``."""
    out = [dict(main)]
    out += [{"reconstruction": n, "descriptor": "sad"} for n in names
            if n != main["reconstruction"]]
    return out


def eval_config(pairs: Sequence[tuple[PairSpec, Mapping[str, Any]]], work: Path,
                model: Mapping[str, Any], model_names: Sequence[str],
                places: int | None) -> EvalConfig:
    """The ``eval`` configuration of the study (a document, validated as ``eval`` does)."""
    members = model_members(model, model_names)
    doc: dict[str, Any] = {
        "windows": "paper", **model,
        "ensembles": ["mean", "majority_vote"],
        "approximate": {"query_window": WINDOWS[0]},
        "aps_frames": True,
        "model_ensembles": ([{"name": f"model_based_{w}", "window": w, "models": members}
                             for w in WINDOWS] if len(members) > 1 else []),
        "cache_dir": str(work / "cache"),
        "pairs": [{"name": spec.name, "reference": info["reference"], "query": info["query"],
                   "gt": info["gt"], **({"places": places} if places else {})}
                  for spec, info in pairs],
    }
    return config_from_document(doc, base_dir=work, source="claim study")


class RecordingDescribe:
    """``describe_traverse``, keeping what it returns so that more methods can be scored."""

    def __init__(self) -> None:
        self.out: dict[tuple[str, str], tuple[npt.NDArray[np.int64],
                                              dict[str, npt.NDArray[Any]]]] = {}

    def __call__(self, recording: str | Path, place_times_us: npt.NDArray[np.int64],
                 **kw: Any) -> dict[str, npt.NDArray[Any]]:
        """Describe as ``eval`` does; remember the rows by recording and model."""
        got = describe_traverse(recording, place_times_us, **kw)
        key = (str(Path(recording).resolve()),
               json.dumps([kw.get("reconstruction"), kw.get("reconstruction_config"),
                           kw.get("descriptor"), kw.get("descriptor_config")],
                          sort_keys=True, default=str))
        self.out[key] = (np.asarray(place_times_us, dtype=np.int64), dict(got))
        return got

    def rows(self, recording: Path, times: npt.NDArray[np.int64],
             config: EvalConfig) -> dict[str, npt.NDArray[Any]]:
        """The members' descriptors of ``recording`` at ``times``, per window set."""
        m = config.model
        key = (str(recording.resolve()),
               json.dumps([m.reconstruction, dict(m.reconstruction_config) or None,
                           m.descriptor, dict(m.descriptor_config) or None],
                          sort_keys=True, default=str))
        union, got = self.out[key]
        idx = np.searchsorted(union, times)
        return {w: v[idx] for w, v in got.items()}


def approximate_results(config: EvalConfig, result: EvalResult,
                        describe: RecordingDescribe) -> dict[str, list[MethodResult]]:
    """Per pair: the approximate ensemble with each window set as the query's one window.

    ``eval`` scores one approximate window per run; the others are scored here by the same
    function (:func:`evaluate_descriptors`) on the descriptors ``eval`` computed.
    """
    from evpr_dataset.vpr.places import pair_place_times

    out: dict[str, list[MethodResult]] = {}
    for pair in result.pairs:
        q_t, r_t = pair_place_times(pair.pair)
        ref = describe.rows(pair.pair.reference, r_t, config)
        qry = describe.rows(pair.pair.query, q_t, config)
        found = []
        for w in WINDOWS:
            name = f"approximate_{w}"
            if name in pair.names:
                found.append(pair.method(name))
                continue
            cfg = dataclasses.replace(config, approximate_window=w, individual_windows=False,
                                      ensembles=("mean",), model_ensembles=(),
                                      aps_frames=False)
            extra = evaluate_descriptors(cfg, pair.pair, ref, qry, gt=pair.gt)
            found.append(extra.method(name))
        out[pair.pair.name] = found
    return out


# --- statistics ------------------------------------------------------------------------


def correct(method: MethodResult, gt: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
    """Per query with ground truth: whether the method's best match is right (P@100R's rule)."""
    return query_hits(method.metrics.best_match, gt, method.metrics.tolerance)


def held_out_best(scores: Mapping[str, Mapping[str, float]]) -> dict[str, str | None]:
    """Per pair, the window set with the best mean score on the *other* pairs (None alone).

    :func:`evpr_dataset.vpr.statistics.held_out_best` by pair and window name (ties go to
    the first window).
    """
    pairs = list(scores)
    chosen = stats_held_out_best([[scores[p][w] for w in WINDOWS] for p in pairs])
    if chosen is None:
        return dict.fromkeys(pairs)
    return {p: WINDOWS[int(i)] for p, i in zip(pairs, chosen[0], strict=True)}


def _summary(values: Sequence[float | None]) -> dict[str, Any] | None:
    s: Summary | None = mean_std(values)
    return None if s is None else s.to_dict()


def _test(a: Sequence[float], b: Sequence[float]) -> dict[str, Any] | None:
    t: TTest | None = paired_t_test(a, b)
    return None if t is None else t.to_dict()


def _row(label: str, paper: tuple[float, float] | None, baseline: str,
         gains: Sequence[float | None], a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    return {"label": label, "baseline": baseline,
            "paper": None if paper is None else {"mean": paper[0], "std": paper[1]},
            "ours": _summary(gains), "per_pair": list(gains), "t_test": _test(a, b)}


def _ci(method: MethodResult) -> dict[str, Any] | None:
    """The method's bootstrap interval of P@100R, where the result model carries one."""
    ci = getattr(method, "p100r_ci", None)
    to_dict = getattr(ci, "to_dict", None)
    return None if to_dict is None else dict(to_dict())


def pair_figures(pair: PairResult, approx: Sequence[MethodResult],
                 held_out: str | None) -> dict[str, Any]:
    """Every per-pair number of the study, read off the pipeline's result objects."""
    windows = {w: pair.method(w).score for w in WINDOWS}
    ens = pair.method("ensemble_mean")
    assert ens.improvement is not None  # the pipeline fills it for every ensemble
    hits = np.stack([correct(pair.method(w), pair.gt) for w in WINDOWS])  # queries with gt
    all_miss = int((~hits.any(axis=0)).sum())
    model_based = [m for m in pair.methods if m.kind == "model_ensemble"]
    aps = pair.method("aps_frames").score if "aps_frames" in pair.names else None
    with_aps = (pair.method("ensemble_mean_with_aps").score
                if "ensemble_mean_with_aps" in pair.names else None)
    # The best member once the APS frames are a member too, chosen after the fact.
    best_with_aps = None if aps is None else max(aps, ens.improvement.best_individual)
    return {
        "pair": pair.pair.name, "places": pair.n_places, "windows": windows,
        "ensemble_mean": ens.score,
        "ensemble_mean_ci": _ci(ens),
        "windows_ci": {w: _ci(pair.method(w)) for w in WINDOWS},
        "best_window_post_hoc": ens.improvement.best_individual_name,
        "best_individual": ens.improvement.best_individual,
        "mean_individual": ens.improvement.mean_individual,
        "over_best": ens.improvement.over_best, "over_mean": ens.improvement.over_mean,
        "held_out_window": held_out,
        "held_out_score": None if held_out is None else windows[held_out],
        "over_held_out": (None if held_out is None
                          else relative_improvement(ens.score, windows[held_out])),
        "majority_vote": pair.method("ensemble_majority_vote").score,
        "majority_vs_mean": pair.method("ensemble_majority_vote").vs_mean_ensemble,
        "approximate": {m.params["query_window"]: m.score for m in approx},
        "approximate_vs_mean": {m.params["query_window"]: m.vs_mean_ensemble for m in approx},
        "model_based": {m.params["window"]: m.score for m in model_based},
        "model_based_over_best_member": {
            m.params["window"]: None if m.improvement is None else m.improvement.over_best
            for m in model_based},
        "model_based_over_members": {
            m.params["window"]: None if m.improvement is None else m.improvement.over_mean
            for m in model_based},
        "model_based_best_member": {
            m.params["window"]: None if m.improvement is None else m.improvement.best_individual
            for m in model_based},
        "model_based_members_mean": {
            m.params["window"]: None if m.improvement is None else m.improvement.mean_individual
            for m in model_based},
        "model_based_vs_mean": {m.params["window"]: m.vs_mean_ensemble for m in model_based},
        "aps_frames": aps,
        "ensemble_mean_with_aps": with_aps,
        "best_member_with_aps": best_with_aps,
        "with_aps_over_best_member": (None if with_aps is None or best_with_aps is None
                                      else relative_improvement(with_aps, best_with_aps)),
        "with_aps_over_held_out": (None if with_aps is None or held_out is None
                                   else relative_improvement(with_aps, windows[held_out])),
        "with_aps_vs_mean": (None if with_aps is None
                             else relative_improvement(with_aps, ens.score)),
        "queries": int(hits.shape[1]),
        "all_windows_miss": all_miss,
        "all_windows_right": int(hits.all(axis=0).sum()),
        "ensemble_right_where_all_miss": int(
            (~hits.any(axis=0) & correct(ens, pair.gt)).sum()),
    }


def _mean_of(values: Mapping[str, float | None]) -> float | None:
    v = [x for x in values.values() if x is not None]
    return float(np.mean(v)) if v else None


def study_table(per_pair: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows beside the paper's figures: gains as mean ± std over pairs, paired t-tests."""
    ens = [p["ensemble_mean"] for p in per_pair]
    rows = [
        _row("mean ensemble vs best window (post hoc)", PAPER["mean_over_best"],
             "best window of the same pair", [p["over_best"] for p in per_pair],
             ens, [p["best_individual"] for p in per_pair]),
    ]
    held = [p for p in per_pair if p["held_out_window"] is not None]
    rows.append(_row("mean ensemble vs best window (held out)", None,
                     "window best on the other pairs", [p["over_held_out"] for p in held],
                     [p["ensemble_mean"] for p in held], [p["held_out_score"] for p in held]))
    rows.append(_row("mean ensemble vs the windows' mean", PAPER["mean_over_individuals"],
                     "mean of the nine windows", [p["over_mean"] for p in per_pair],
                     ens, [p["mean_individual"] for p in per_pair]))
    rows.append(_row("approximate ensemble vs mean ensemble", PAPER["approximate_vs_mean"],
                     "mean ensemble (approximate: mean over the nine query windows)",
                     [_mean_of(p["approximate_vs_mean"]) for p in per_pair],
                     [float(np.mean(list(p["approximate"].values()))) for p in per_pair], ens))
    rows.append(_row("majority voting vs mean ensemble", PAPER["majority_vs_mean"],
                     "mean ensemble", [p["majority_vs_mean"] for p in per_pair],
                     [p["majority_vote"] for p in per_pair], ens))
    if all(p.get("ensemble_mean_with_aps") is not None for p in per_pair):
        aps_ens = [p["ensemble_mean_with_aps"] for p in per_pair]
        rows.append(_row("mean ensemble + APS frames vs best member (post hoc)", None,
                         "best of the nine windows and the APS frames, same pair",
                         [p["with_aps_over_best_member"] for p in per_pair],
                         aps_ens, [p["best_member_with_aps"] for p in per_pair]))
        rows.append(_row("mean ensemble + APS frames vs best window (held out)", None,
                         "window best on the other pairs",
                         [p["with_aps_over_held_out"] for p in held],
                         [p["ensemble_mean_with_aps"] for p in held],
                         [p["held_out_score"] for p in held]))
        rows.append(_row("mean ensemble + APS frames vs mean ensemble", None,
                         "mean ensemble of the nine windows",
                         [p["with_aps_vs_mean"] for p in per_pair], aps_ens, ens))
    if all(p["model_based"] for p in per_pair):
        mb = [_mean_of(p["model_based"]) or 0.0 for p in per_pair]
        rows.append(_row(
            "model-based ensemble vs its members' mean", PAPER["model_based"],
            "mean of its models at the same window (mean over the nine windows); the "
            "paper's baseline is not verified",
            [_mean_of(p["model_based_over_members"]) for p in per_pair],
            mb, [_mean_of(p["model_based_members_mean"]) or 0.0 for p in per_pair]))
        rows.append(_row(
            "model-based ensemble vs its best member", None,
            "best of its models at the same window (mean over the nine windows)",
            [_mean_of(p["model_based_over_best_member"]) for p in per_pair],
            mb, [_mean_of(p["model_based_best_member"]) or 0.0 for p in per_pair]))
        rows.append(_row(
            "model-based ensemble vs mean ensemble", None, "mean ensemble",
            [_mean_of(p["model_based_vs_mean"]) for p in per_pair], mb, ens))
    return rows


# --- the report ------------------------------------------------------------------------


def _pct(s: Mapping[str, Any] | None) -> str:
    if s is None:
        return "—"
    return f"{100 * s['mean']:+.1f} ± {100 * s['std']:.1f} %"


def _p(t: Mapping[str, Any] | None) -> str:
    if t is None or t.get("p_value") is None:
        return "—"
    return f"{t['p_value']:.3g}"


def _f(x: float | None, digits: int = 3) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _ci_text(ci: Mapping[str, Any] | None) -> str:
    return "" if ci is None else f" [{ci['low']:.3f}–{ci['high']:.3f}]"


def markdown(report: Mapping[str, Any]) -> str:
    """The study's report: the table beside the paper's figures, then each pair."""
    s = report["settings"]
    lines = [
        "# Does the ensemble of temporal windows help? (claim study)", "",
        f"Command: `{report['command']}`", "",
        f"{len(report['pairs'])} simulated traverse pairs × {s['places']} places "
        f"({s['spacing_m']:g} m apart; tolerance {s['tolerance_places']} places), the paper's "
        f"nine window sets, members `{s['reconstruction']}` + `{s['descriptor']}` "
        f"(window-local: {'yes' if s['window_local'] else 'NO: the members share one stream state'}"
        f"); P@100R in the 2020 convention. Gains are relative, (method − baseline)/baseline, "
        "per pair; mean ± sample std over pairs; p: two-sided paired t-test of the two "
        "scores over pairs.", "",
        "| comparison | paper | ours (mean ± sd over pairs) | n | p | baseline |",
        "|---|---|---|---|---|---|",
    ]
    for r in report["table"]:
        n = r["ours"]["n"] if r["ours"] else 0
        lines.append(f"| {r['label']} | {_pct(r['paper'])} | {_pct(r['ours'])} | {n} | "
                     f"{_p(r['t_test'])} | {r['baseline']} |")
    sm = report["summary"]
    lines += [
        "",
        f"Mean P@100R over pairs: mean ensemble {_f(sm['ensemble_mean']['mean'])}, best window "
        f"(post hoc) {_f(sm['best_individual']['mean'])}, windows' mean "
        f"{_f(sm['mean_individual']['mean'])} (paper: best individual 0.513 on Brisbane)."
        f" Queries every window set misses: {sm['all_windows_miss']} of {sm['queries']} "
        f"({100 * sm['all_windows_miss'] / max(sm['queries'], 1):.1f} %); the mean ensemble "
        f"gets {sm['ensemble_right_where_all_miss']} of those right.",
        "",
        "The paper's figures are from the project's notes (reference/vpr.md §1.1: from the "
        "brief, not re-checked against the paper); which baseline its model-based figure is "
        "relative to is not verified. The approximate ensemble here is averaged over the nine "
        "choices of the query's window; the model-based ensemble over the nine windows.",
        "",
        f"Wall time {report['wall_s']:.0f} s, peak RSS {report['peak_rss_mb']:.0f} MB "
        f"(stages: " + ", ".join(f"{k} {v:.0f} s" for k, v in report["stages_s"].items())
        + ").", "",
        "## Per pair", "",
        "| pair | places | " + " | ".join(WINDOWS) + " | mean ens. | majority | APS frames"
        " | mean ens. + APS | best (post hoc) | held out | all miss |",
        "|---|---|" + "---|" * len(WINDOWS) + "---|---|---|---|---|---|---|",
    ]
    for p in report["pairs"]:
        lines.append(
            f"| {p['pair']} | {p['places']} | "
            + " | ".join(_f(p["windows"][w]) for w in WINDOWS)
            + f" | {_f(p['ensemble_mean'])}{_ci_text(p['ensemble_mean_ci'])} | "
            f"{_f(p['majority_vote'])} | {_f(p.get('aps_frames'))} | "
            f"{_f(p.get('ensemble_mean_with_aps'))} | "
            f"{p['best_window_post_hoc']} | {p['held_out_window'] or '—'} | "
            f"{p['all_windows_miss']}/{p['queries']} |")
    lines += ["", "Approximate ensemble (query window → P@100R) and model-based ensemble "
              "(window → P@100R):", ""]
    for p in report["pairs"]:
        ap = ", ".join(f"{w} {_f(v)}" for w, v in p["approximate"].items())
        mb = ", ".join(f"{w} {_f(v)}" for w, v in p["model_based"].items()) or "—"
        lines.append(f"- {p['pair']}: approximate {ap}; model-based {mb}")
    return "\n".join(lines) + "\n"


def _peak_rss_mb() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, kids) / 1024.0


# --- the command -----------------------------------------------------------------------


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--pairs", type=int, default=4, help="traverse pairs (default 4)")
    ap.add_argument("--places", type=int, default=300, help="places per pair (default 300)")
    ap.add_argument("--spacing-m", type=float, default=10.0,
                    help="distance between places along the road, m (default 10)")
    ap.add_argument("--quick", action="store_true", help="2 pairs x 60 places")
    ap.add_argument("--seed", type=int, default=0, help="route seed of the first pair")
    ap.add_argument("--members", choices=("classical", "firenet"), default="classical")
    ap.add_argument("--reconstruction", default=None,
                    help="classical members' reconstruction (default: eval's default)")
    ap.add_argument("--descriptor", default="sad")
    ap.add_argument("--model-reconstructions", default=None,
                    help="comma-separated reconstructions of the model-based ensemble, each "
                    "with sad (default: every registered window-local one that needs no weights; "
                    "'none' for no model-based ensemble)")
    ap.add_argument("--firenet-weights", type=Path,
                    default=WEIGHTS_DIR / "firenet_1000_legacy_evreal.pth")
    ap.add_argument("--firenet-places", type=int, default=40,
                    help="with --members firenet: the first N places of each pair")
    ap.add_argument("--out", type=Path, default=Path("claim-study"))
    ap.add_argument("--jobs", type=int, default=len(os.sched_getaffinity(0)),
                    help="traverses simulated at once, one process each (default: the CPUs "
                    "this process may use)")
    ap.add_argument("--quiet", action="store_true", help="no progress")
    args = ap.parse_args(argv)
    if args.quick:
        args.pairs, args.places = 2, 60
    for name in ("pairs", "places", "firenet_places", "jobs"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be at least 1")
    if not (math.isfinite(args.spacing_m) and args.spacing_m > 0):
        ap.error("--spacing-m must be a positive number of metres")
    known = reconstruction_names()
    if args.reconstruction is not None and args.reconstruction not in known:
        ap.error(f"--reconstruction {args.reconstruction!r}: use one of {', '.join(known)}")
    if args.model_reconstructions not in (None, "none"):
        bad = [n for n in args.model_reconstructions.split(",") if n not in known]
        if bad:
            ap.error(f"--model-reconstructions: unknown {bad}; use some of {', '.join(known)}")
    return args


def member_model(args: argparse.Namespace) -> dict[str, Any]:
    """The members' model as configuration keys (reconstruction, its options, descriptor)."""
    if args.members == "firenet":
        return {"reconstruction": "firenet",
                "reconstruction_config": {"weights": str(args.firenet_weights)},
                "descriptor": args.descriptor}
    return {"reconstruction": args.reconstruction or default_reconstruction(),
            "descriptor": args.descriptor}


def projected_cost(args: argparse.Namespace, specs: Sequence[PairSpec]) -> dict[str, Any]:
    """What the run will cost, roughly, before it starts (simulation, and FireNet steps)."""
    driving = sum(s.reference.traverse().duration_us + s.query.traverse().duration_us
                  for s in specs) / 1e6
    out: dict[str, Any] = {"traverses": 2 * len(specs), "driving_s": driving,
                           "simulate_s_approx": driving / SIM_S_PER_WALL_S}
    if args.members == "firenet":
        method = make_reconstruction("firenet", {"weights": str(args.firenet_weights)},
                                     sensor_size=(346, 260))
        k = getattr(method, "warmup_windows", None)
        places = min(args.firenet_places, args.places)
        # K = None runs every window of the stream: more than this lower bound.
        steps = 2 * len(specs) * places * len(WINDOWS) * ((k or 0) + 1)
        out.update(firenet_places=places, warmup_windows=k, firenet_steps=steps,
                   firenet_s_approx=steps * FIRENET_S_PER_STEP)
    return out


def run_study(args: argparse.Namespace) -> dict[str, Any]:
    """Build the pairs, run the benchmark on them and compute the study's figures."""
    t_start = time.perf_counter()
    progress = not args.quiet
    work = args.out / "work"
    specs = pair_specs(args.pairs, args.places, args.spacing_m, args.seed)
    model = member_model(args)
    cost = projected_cost(args, specs)
    line = (f"claim study: {len(specs)} pairs x {args.places} places, {cost['traverses']} "
            f"traverses, {cost['driving_s']:.0f} s of driving to simulate (~"
            f"{cost['simulate_s_approx'] / 60:.0f} min unless reused)")
    if "firenet_steps" in cost:
        line += (f"; FireNet on {cost['firenet_places']} places: {cost['firenet_steps']:,} "
                 f"window steps (K = {cost['warmup_windows']}), ~"
                 f"{cost['firenet_s_approx'] / 3600:.1f} h at ~{FIRENET_S_PER_STEP} s a step")
    print(line, file=sys.stderr, flush=True)
    if not window_local(model["reconstruction"]):
        print(f"warning: {model['reconstruction']} shares one state over the whole stream, so "
              "the nine members are one image read at nine times, not independent models "
              "(the report says so)", file=sys.stderr, flush=True)

    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    prepared = list(zip(specs, prepare_pairs(specs, work, jobs=args.jobs, progress=progress),
                        strict=True))
    stages["simulate"] = time.perf_counter() - t0

    if args.model_reconstructions == "none":
        names: list[str] = []
    elif args.model_reconstructions:
        names = args.model_reconstructions.split(",")
    else:
        names = [n for n in reconstruction_names()
                 if buildable_without_options(n) and window_local(n)]
    config = eval_config(prepared, work, model, names,
                         args.firenet_places if args.members == "firenet" else None)
    describe = RecordingDescribe()
    t0 = time.perf_counter()
    result = evaluate(config, describe=describe, progress=progress)
    stages["evaluate"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    approx = approximate_results(config, result, describe)
    stages["approximate"] = time.perf_counter() - t0

    scores = {p.pair.name: {w: p.method(w).score for w in WINDOWS} for p in result.pairs}
    held = held_out_best(scores)
    per_pair = [pair_figures(p, approx[p.pair.name], held[p.pair.name]) for p in result.pairs]
    summary: dict[str, Any] = {
        key: _summary([p[key] for p in per_pair])
        for key in ("ensemble_mean", "best_individual", "mean_individual", "majority_vote")
    }
    for key in ("queries", "all_windows_miss", "all_windows_right",
                "ensemble_right_where_all_miss"):
        summary[key] = int(sum(p[key] for p in per_pair))
    report: dict[str, Any] = {
        "benchmark": "claim",
        "command": "python benchmarks/claim.py " + " ".join(sys.argv[1:]),
        "settings": {
            "pairs": len(specs), "places": per_pair[0]["places"] if per_pair else 0,
            "spacing_m": args.spacing_m, "members": args.members,
            "reconstruction": model["reconstruction"], "descriptor": model["descriptor"],
            "window_local": window_local(model["reconstruction"]),
            "model_based_models": [m["reconstruction"] for m in model_members(model, names)]
            if len(model_members(model, names)) > 1 else [],
            "tolerance_places": config.tolerance_places, "seed": args.seed,
            "conditions": [[s.reference.condition, s.query.condition] for s in specs],
        },
        "projected": cost,
        "prepared": [{"pair": s.name, "reused": info["reused"],
                      **{role: info.get(f"{role}_recording") for role in ("reference", "query")}}
                     for s, info in prepared],
        "table": study_table(per_pair),
        "summary": summary,
        "pairs": per_pair,
        "stages_s": stages,
        "wall_s": time.perf_counter() - t_start,
        "peak_rss_mb": _peak_rss_mb(),
    }
    report["_result"] = result
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study, write ``OUT/claim.md`` and ``OUT/claim.json``, print the summary."""
    args = parse_args(argv)
    try:
        report = run_study(args)
    except EvprError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    report.pop("_result")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "claim.md").write_text(markdown(report), encoding="utf-8")
    (args.out / "claim.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    for r in report["table"]:
        print(f"{r['label']:45s} paper {_pct(r['paper']):>18s}   ours {_pct(r['ours']):>18s}"
              f"   p {_p(r['t_test'])}", flush=True)
    print(json.dumps({k: report[k] for k in ("benchmark", "settings", "table", "summary",
                                             "stages_s", "wall_s", "peak_rss_mb")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
