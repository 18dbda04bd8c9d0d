"""The benchmark run: configuration, descriptors per traverse, methods, metrics, statistics.

One run evaluates one or more **traverse pairs** (reference, query, ground-truth table).
Per pair it builds the distance matrix of every window set (rows = reference places,
columns = query places), the ensembles the configuration asks for, and every metric of
:mod:`evpr_dataset.vpr.metrics` for each; across pairs it adds mean ± std and paired
t-tests (:mod:`evpr_dataset.vpr.statistics`).

Places: row ``i`` of the ground-truth table is reference place ``i`` (at
``reference_t_us[i]``) and query place ``i`` (at ``query_t_us[i]``), so the ground truth is
the diagonal and the tolerance counts rows of the table (1 s each at 1 Hz).

Descriptors come from :func:`evpr_dataset.vpr.pipeline.describe_traverse`.  A recording
that appears in several pairs (as reference or query) is described **once**, at the union
of the place times all its pairs need, and each pair takes its rows from that.

The configuration (YAML or JSON) is validated against ``schemas/eval_config.schema.json``
and then checked for meaning (known methods, window names, weights); every error names
the offending key, e.g. ``pairs[1].gt`` or ``ensembles[2]``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import numpy.typing as npt
import yaml

from evpr_dataset.errors import EvalError, EvprError, yaml_problem
from evpr_dataset.progress import track
from evpr_dataset.vpr import ensembles as ens
from evpr_dataset.vpr.distances import FloatMatrix, distance_matrix, metric_for_descriptor
from evpr_dataset.vpr.metrics import (
    DEFAULT_MAX_TOLERANCE,
    DEFAULT_N_THRESHOLDS,
    DEFAULT_RECALL_KS,
    DEFAULT_TOLERANCE,
    IntArray,
    MatrixMetrics,
    diagonal_ground_truth,
    evaluate_matrix,
)
from evpr_dataset.vpr.statistics import (
    PairImprovement,
    Summary,
    TTest,
    mean_std,
    pair_improvement,
    paired_t_test,
    relative_improvement,
)

CONFIG_SCHEMA = "eval_config.schema.json"

PAPER = "paper"
DEFAULT_ENSEMBLES: tuple[str, ...] = (
    "mean", "product", "median", "min", "max", "trimmed_mean", "majority_vote", "weighted_alpha",
)

Describe = Callable[..., Mapping[str, npt.NDArray[Any]]]
"""The signature of :func:`evpr_dataset.vpr.pipeline.describe_traverse`."""


# --- configuration ------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelSpec:
    """A reconstruction + descriptor combination (one "model" of a model-based ensemble)."""

    reconstruction: str = "highpass"
    reconstruction_config: Mapping[str, Any] = field(default_factory=dict)
    descriptor: str = "sad"
    descriptor_config: Mapping[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """``"reconstruction/descriptor"``, e.g. ``"highpass/sad"``."""
        return f"{self.reconstruction}/{self.descriptor}"

    def key(self) -> str:
        """Return a canonical string identifying the model and its options (cache key)."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True, default=str)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dict."""
        return {
            "reconstruction": self.reconstruction,
            "reconstruction_config": dict(self.reconstruction_config),
            "descriptor": self.descriptor,
            "descriptor_config": dict(self.descriptor_config),
        }


@dataclass(frozen=True)
class ModelEnsembleSpec:
    """One window set described by several models, combined by ``rule``."""

    name: str
    window: str
    models: tuple[ModelSpec, ...]
    rule: str = "mean"
    normalisation: str = "minmax"

    @property
    def labels(self) -> tuple[str, ...]:
        """One unique label per model: ``reconstruction/descriptor`` (``#k`` on repeats)."""
        base = [m.label for m in self.models]
        return tuple(b if base.count(b) == 1 else f"{b}#{i + 1}" for i, b in enumerate(base))


@dataclass(frozen=True)
class TraversePair:
    """A reference and a query recording with their ground-truth table."""

    name: str
    reference: Path
    query: Path
    gt: Path
    places: int | None = None
    key: str = "pairs[0]"  # where the pair came from, for error messages


@dataclass(frozen=True)
class EvalConfig:
    """A validated evaluation configuration (see ``schemas/eval_config.schema.json``)."""

    windows: tuple[str, ...]
    model: ModelSpec = field(default_factory=ModelSpec)
    metric: str = "auto"
    tolerance_places: int = DEFAULT_TOLERANCE
    max_tolerance_places: int = DEFAULT_MAX_TOLERANCE
    recall_at_k: tuple[int, ...] = DEFAULT_RECALL_KS
    pr_thresholds: int | None = DEFAULT_N_THRESHOLDS
    individual_windows: bool = True
    ensembles: tuple[str, ...] = DEFAULT_ENSEMBLES
    normalisation: str = "none"
    trim_proportion: float = ens.DEFAULT_TRIM_PROPORTION
    weights: Mapping[str, float] | None = None
    alphas: tuple[float, ...] = ens.PAPER_ALPHAS
    approximate_window: str | None = None
    approximate_rule: str = "mean"
    cross_window: bool = False
    cross_window_rule: str = "mean"
    model_ensembles: tuple[ModelEnsembleSpec, ...] = ()
    aps_frames: bool = False
    cache_dir: Path | None = None
    pairs: tuple[TraversePair, ...] = ()

    def metric_for(self, model: ModelSpec) -> str:
        """Return the distance metric used for ``model``'s descriptors."""
        return metric_for_descriptor(model.descriptor) if self.metric == "auto" else self.metric

    @property
    def reference_windows(self) -> tuple[str, ...]:
        """Reference window sets needed: all, unless only model ensembles or APS frames run."""
        if (self.individual_windows or self.ensembles or self.cross_window
                or self.approximate_window):
            return self.windows
        return ()

    @property
    def query_windows(self) -> tuple[str, ...]:
        """Query window sets needed: all, or only the approximate one if nothing else needs them."""
        if self.individual_windows or self.ensembles or self.cross_window:
            return self.windows
        return (self.approximate_window,) if self.approximate_window else ()

    def to_dict(self) -> dict[str, Any]:
        """Return the effective configuration, JSON-ready (paths as strings)."""
        return {
            "windows": list(self.windows),
            **self.model.to_dict(),
            "metric": self.metric,
            "tolerance_places": self.tolerance_places,
            "max_tolerance_places": self.max_tolerance_places,
            "recall_at_k": list(self.recall_at_k),
            "pr_thresholds": "exact" if self.pr_thresholds is None else self.pr_thresholds,
            "individual_windows": self.individual_windows,
            "ensembles": list(self.ensembles),
            "normalisation": self.normalisation,
            "trim_proportion": self.trim_proportion,
            "weights": None if self.weights is None else dict(self.weights),
            "alphas": list(self.alphas),
            "approximate": (None if self.approximate_window is None else
                            {"query_window": self.approximate_window,
                             "rule": self.approximate_rule}),
            "cross_window": {"rule": self.cross_window_rule} if self.cross_window else False,
            "model_ensembles": [
                {"name": m.name, "window": m.window, "rule": m.rule,
                 "normalisation": m.normalisation, "models": [x.to_dict() for x in m.models]}
                for m in self.model_ensembles
            ],
            "aps_frames": self.aps_frames,
            "cache_dir": None if self.cache_dir is None else str(self.cache_dir),
            "pairs": [
                {"name": p.name, "reference": str(p.reference), "query": str(p.query),
                 "gt": str(p.gt), **({"places": p.places} if p.places else {})}
                for p in self.pairs
            ],
        }


def _key(path: Iterable[str | int]) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _schema_message(error: jsonschema.ValidationError) -> tuple[str, str]:
    path = list(error.absolute_path)
    v = error.validator
    schema: Mapping[str, Any] = error.schema if isinstance(error.schema, Mapping) else {}
    value: Any = error.validator_value
    if v == "required":
        missing = error.message.split("'")[1] if "'" in error.message else "?"
        return _key([*path, missing]), "is required but missing"
    if v == "additionalProperties":
        allowed = sorted(schema.get("properties", {}))
        extra = sorted(set(error.instance) - set(allowed)) if isinstance(error.instance, dict) \
            else []
        where = _key([*path, extra[0]]) if extra else _key(path)
        return where, f"unknown key; valid keys here: {', '.join(allowed)}"
    if v == "enum":
        return _key(path), (f"{error.instance!r} is not a known method; use one of "
                            f"{', '.join(map(str, value))}")
    if v == "pattern":
        desc = schema.get("description", "")
        return _key(path), f"{error.instance!r} is not valid. {desc}".strip()
    if v == "minItems":
        return _key(path), (f"must list at least {value} item(s), "
                            f"got {len(error.instance) if isinstance(error.instance, list) else 0}")
    if v in ("anyOf", "oneOf"):
        desc = schema.get("description", "")
        return _key(path), f"{error.instance!r} is not valid. {desc}".strip()
    return _key(path), error.message


def _config_error(source: str, key: str, message: str) -> EvalError:
    return EvalError(f"eval config {source}: {key}: {message}")


def _load_schema() -> dict[str, Any]:
    text = resources.files("evpr_dataset.schemas").joinpath(CONFIG_SCHEMA).read_text("utf-8")
    schema: dict[str, Any] = json.loads(text)
    return schema


def validate_config_document(document: Any, source: str = "<config>") -> None:
    """Check a configuration document against the JSON schema; the error names the key."""
    schema = _load_schema()
    validator = jsonschema.Draft202012Validator(schema)
    error = jsonschema.exceptions.best_match(validator.iter_errors(document))
    if error is not None:
        key, message = _schema_message(error)
        raise _config_error(source, key, message)


def _names_of(module: str, func: str) -> list[str] | None:
    """Return the names a registry module lists (None where the module is absent)."""
    import importlib

    try:
        mod = importlib.import_module(f"evpr_dataset.vpr.{module}")
    except ImportError:
        return None
    names: list[str] = list(getattr(mod, func)())
    return names


def _check_model(model: ModelSpec, where: str, source: str) -> None:
    for attr, module, func in (("reconstruction", "reconstruction", "reconstruction_names"),
                               ("descriptor", "descriptors", "descriptor_names")):
        known = _names_of(module, func)
        value = getattr(model, attr)
        if known is not None and value not in known:
            raise _config_error(
                source, f"{where}{attr}" if where else attr,
                f"{value!r} is not a known method; use one of {', '.join(known)}",
            )


def _window_name(name: str, key: str, source: str) -> str:
    from evpr_dataset.vpr.windows import WindowSpec

    try:
        return WindowSpec.from_name(name).name
    except EvprError as exc:
        raise _config_error(source, key, str(exc)) from exc


def _model(doc: Mapping[str, Any], base: ModelSpec | None = None) -> ModelSpec:
    base = base or ModelSpec()
    return ModelSpec(
        reconstruction=doc.get("reconstruction", base.reconstruction),
        reconstruction_config=dict(doc.get("reconstruction_config",
                                           base.reconstruction_config)),
        descriptor=doc.get("descriptor", base.descriptor),
        descriptor_config=dict(doc.get("descriptor_config", base.descriptor_config)),
    )


def config_from_document(
    document: Mapping[str, Any] | None,
    *,
    base_dir: str | Path = ".",
    source: str = "<config>",
    extra_pairs: Sequence[tuple[str | Path, str | Path, str | Path]] = (),
    check_files: bool = True,
) -> EvalConfig:
    """Validate a configuration document and build the :class:`EvalConfig`.

    Args:
        document: the parsed YAML/JSON mapping (``None`` or ``{}`` for all defaults).
        base_dir: folder that relative paths in the document are resolved against.
        source: the document's name in error messages.
        extra_pairs: ``(reference, query, gt)`` pairs added before the document's pairs
            (the CLI's ``--reference/--query/--gt``).
        check_files: whether recordings and ground-truth files must exist.

    Raises:
        EvalError: naming the key that is wrong.

    """
    doc: dict[str, Any] = dict(document or {})
    validate_config_document(doc, source)
    base = Path(base_dir)

    def resolve(p: str | Path) -> Path:
        path = Path(p).expanduser()
        return path if path.is_absolute() else base / path

    from evpr_dataset.vpr.windows import PAPER_WINDOWS

    raw_windows = doc.get("windows", PAPER)
    if raw_windows == PAPER:
        windows = tuple(w.name for w in PAPER_WINDOWS)
    else:
        windows = tuple(_window_name(w, f"windows[{i}]", source)
                        for i, w in enumerate(raw_windows))
        dupes = sorted({w for w in windows if windows.count(w) > 1})
        if dupes:
            raise _config_error(source, "windows", f"window sets {dupes} are listed twice")
    model = _model(doc)
    _check_model(model, "", source)

    ensembles = tuple(doc.get("ensembles", DEFAULT_ENSEMBLES))
    weights = doc.get("weights")
    if "weighted" in ensembles:
        if weights is None:
            raise _config_error(source, "weights",
                                "the 'weighted' ensemble needs a weight per window set")
        unknown = sorted(set(weights) - set(windows))
        missing = [w for w in windows if w not in weights]
        if unknown or missing:
            raise _config_error(
                source, f"weights.{(unknown or missing)[0]}",
                f"weights must name exactly the window sets {list(windows)}"
                + (f"; unknown: {unknown}" if unknown else "")
                + (f"; missing: {missing}" if missing else ""),
            )
        if sum(weights.values()) <= 0:
            raise _config_error(source, "weights", "the weights must not all be zero")
    elif weights is not None:
        raise _config_error(source, "weights",
                            "weights are given but `ensembles` does not list 'weighted'")

    approx = doc.get("approximate")
    approx_window = None
    approx_rule = "mean"
    if approx is not None:
        approx_window = _window_name(approx["query_window"], "approximate.query_window", source)
        if approx_window not in windows:
            raise _config_error(
                source, "approximate.query_window",
                f"{approx_window} is not one of the window sets {list(windows)}",
            )
        approx_rule = approx.get("rule", "mean")

    cross = doc.get("cross_window", False)
    cross_rule = "mean"
    if isinstance(cross, dict):
        cross_rule = cross.get("rule", "mean")
        cross = True

    model_ens: list[ModelEnsembleSpec] = []
    for i, m in enumerate(doc.get("model_ensembles", [])):
        window = _window_name(m["window"], f"model_ensembles[{i}].window", source)
        models = tuple(_model(x, model) for x in m["models"])
        for j, x in enumerate(models):
            _check_model(x, f"model_ensembles[{i}].models[{j}].", source)
        if len({x.key() for x in models}) != len(models):
            raise _config_error(source, f"model_ensembles[{i}].models",
                                "two models are identical; list each model once")
        name = m.get("name") or f"model_ensemble_{window}"
        if not m.get("name") and any(e.name == name for e in model_ens):
            name = f"{name}_{i + 1}"
        model_ens.append(ModelEnsembleSpec(name, window, models, m.get("rule", "mean"),
                                           m.get("normalisation", "minmax")))
    names = [m.name for m in model_ens]
    if len(set(names)) != len(names):
        raise _config_error(source, "model_ensembles", f"names {names} are not unique")

    tol = int(doc.get("tolerance_places", DEFAULT_TOLERANCE))
    max_tol = int(doc.get("max_tolerance_places", max(DEFAULT_MAX_TOLERANCE, tol)))
    if max_tol < tol:
        raise _config_error(source, "max_tolerance_places",
                            f"{max_tol} is below tolerance_places {tol}")
    thresholds = doc.get("pr_thresholds", DEFAULT_N_THRESHOLDS)

    pairs: list[TraversePair] = []
    given = [(r, q, g, None, f"--reference/--query/--gt #{k + 1}", None)
             for k, (r, q, g) in enumerate(extra_pairs)]
    given += [(p["reference"], p["query"], p["gt"], p.get("name"), f"pairs[{i}]",
               p.get("places")) for i, p in enumerate(doc.get("pairs", []))]
    for ref, qry, gt, name, key, places in given:
        paths = {"reference": resolve(ref), "query": resolve(qry), "gt": resolve(gt)}
        if check_files:
            for what, path in paths.items():
                if not path.is_file():
                    raise _config_error(source, f"{key}.{what}",
                                        f"file {path} does not exist or is not a file")
        label = name or f"{paths['query'].stem}_vs_{paths['reference'].stem}"
        pairs.append(TraversePair(label, paths["reference"], paths["query"], paths["gt"],
                                  places, key))
    labels = [p.name for p in pairs]
    for i, p in enumerate(pairs):
        if labels.count(p.name) > 1:
            pairs[i] = dataclasses.replace(p, name=f"{p.name}_{i + 1}")

    config = EvalConfig(
        windows=windows,
        model=model,
        metric=doc.get("metric", "auto"),
        tolerance_places=tol,
        max_tolerance_places=max_tol,
        recall_at_k=tuple(doc.get("recall_at_k", DEFAULT_RECALL_KS)),
        pr_thresholds=None if thresholds == "exact" else int(thresholds),
        individual_windows=bool(doc.get("individual_windows", True)),
        ensembles=ensembles,
        normalisation=doc.get("normalisation", "none"),
        trim_proportion=float(doc.get("trim_proportion", ens.DEFAULT_TRIM_PROPORTION)),
        weights=None if weights is None else {k: float(v) for k, v in weights.items()},
        alphas=tuple(float(a) for a in doc.get("alphas", ens.PAPER_ALPHAS)),
        approximate_window=approx_window,
        approximate_rule=approx_rule,
        cross_window=bool(cross),
        cross_window_rule=cross_rule,
        model_ensembles=tuple(model_ens),
        aps_frames=bool(doc.get("aps_frames", False)),
        cache_dir=None if doc.get("cache_dir") is None else resolve(doc["cache_dir"]),
        pairs=tuple(pairs),
    )
    if not (config.individual_windows or config.ensembles or config.approximate_window
            or config.cross_window or config.model_ensembles or config.aps_frames):
        raise _config_error(source, "ensembles",
                            "the configuration evaluates nothing: enable individual_windows, "
                            "an ensemble, approximate, cross_window, model_ensembles or "
                            "aps_frames")
    return config


def load_config(
    path: str | Path | None,
    *,
    extra_pairs: Sequence[tuple[str | Path, str | Path, str | Path]] = (),
    check_files: bool = True,
) -> EvalConfig:
    """Read a YAML/JSON configuration file (``None``: defaults) and validate it."""
    if path is None:
        return config_from_document({}, extra_pairs=extra_pairs, check_files=check_files)
    p = Path(path)
    if not p.is_file():
        raise EvalError(f"eval config {p} does not exist or is not a file")
    try:
        text = p.read_text(encoding="utf-8")
        # .json is read as JSON (YAML would accept some broken JSON, and name the wrong
        # format in its errors); anything else as YAML.
        document = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
    except json.JSONDecodeError as exc:
        raise EvalError(f"eval config {p}: not valid JSON at line {exc.lineno}, column "
                        f"{exc.colno}: {exc.msg}") from exc
    except yaml.YAMLError as exc:
        raise EvalError(f"eval config {p}: not valid YAML at {yaml_problem(exc)}") from exc
    except UnicodeDecodeError as exc:
        raise EvalError(f"eval config {p}: not UTF-8 text (byte {exc.start})") from exc
    if document is not None and not isinstance(document, dict):
        raise EvalError(
            f"eval config {p}: the top level must be a mapping of keys, got "
            f"{type(document).__name__}"
        )
    return config_from_document(document, base_dir=p.parent, source=str(p),
                                extra_pairs=extra_pairs, check_files=check_files)


# --- results ------------------------------------------------------------------------------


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


# --- per pair -----------------------------------------------------------------------------


@dataclass
class _Timer:
    totals: dict[str, float] = field(default_factory=dict)

    def add(self, stage: str, seconds: float) -> None:
        self.totals[stage] = self.totals.get(stage, 0.0) + seconds


def _metrics(config: EvalConfig, d: FloatMatrix, gt: IntArray) -> MatrixMetrics:
    return evaluate_matrix(d, gt, tolerance=config.tolerance_places,
                           max_tolerance=config.max_tolerance_places, ks=config.recall_at_k,
                           n_thresholds=config.pr_thresholds)


def _check_rows(arr: npt.NDArray[Any], n: int, what: str) -> FloatMatrix:
    a = np.asarray(arr, dtype=np.float32)
    if a.ndim != 2 or a.shape[0] != n:
        raise EvalError(
            f"{what}: {a.shape[0] if a.ndim else 0} descriptor rows for {n} places "
            f"(shape {a.shape}); the place counts must match"
        )
    return a


def evaluate_descriptors(
    config: EvalConfig,
    pair: TraversePair,
    reference: Mapping[str, npt.NDArray[Any]],
    query: Mapping[str, npt.NDArray[Any]],
    *,
    gt: IntArray | None = None,
    model_members: Mapping[str, Mapping[str, tuple[npt.NDArray[Any], npt.NDArray[Any]]]]
    | None = None,
    aps: tuple[npt.NDArray[Any], npt.NDArray[Any]] | None = None,
    timer: _Timer | None = None,
) -> PairResult:
    """Evaluate one pair from descriptors (window name → ``(n_places, d)`` arrays).

    ``query`` needs only :attr:`EvalConfig.query_windows`.  ``gt`` defaults to the diagonal
    (place ``i`` ↔ place ``i``).  ``model_members`` maps a model ensemble's name to
    ``label → (reference, query)`` descriptors; ``aps`` holds the APS-frame descriptors.
    """
    timer = timer or _Timer()
    firsts = [*reference.values(), *[r for m in (model_members or {}).values()
                                     for r, _ in m.values()], *([aps[0]] if aps else [])]
    if not firsts:
        raise EvalError(f"{pair.name}: no reference descriptors at all")
    n_ref = int(np.shape(firsts[0])[0])
    lasts = [*query.values(), *[q for m in (model_members or {}).values()
                                for _, q in m.values()], *([aps[1]] if aps else [])]
    n_query = int(np.shape(lasts[0])[0]) if lasts else n_ref
    ref = {w: _check_rows(reference[w], n_ref, f"{pair.name} reference {w}")
           for w in config.reference_windows if w in reference}
    missing = [w for w in config.reference_windows if w not in ref]
    if missing:
        raise EvalError(f"{pair.name}: no reference descriptors for window sets {missing}")
    qry = {w: _check_rows(query[w], n_query, f"{pair.name} query {w}")
           for w in config.query_windows if w in query}
    missing = [w for w in config.query_windows if w not in qry]
    if missing:
        raise EvalError(f"{pair.name}: no query descriptors for window sets {missing}")
    gt_index = diagonal_ground_truth(n_query) if gt is None else np.asarray(gt, np.int64)
    metric = config.metric_for(config.model)
    methods: list[MethodResult] = []

    def add(name: str, kind: str, members: Sequence[str], d: FloatMatrix, **kw: Any) -> None:
        t0 = time.perf_counter()
        m = _metrics(config, d, gt_index)
        timer.add("metrics", time.perf_counter() - t0)
        methods.append(MethodResult(name, kind, tuple(members), m, d, **kw))

    # individual window sets
    matrices: dict[str, FloatMatrix] = {}
    if config.individual_windows or config.ensembles or config.cross_window:
        t0 = time.perf_counter()
        matrices = {w: distance_matrix(ref[w], qry[w], metric) for w in config.windows}
        timer.add("distances", time.perf_counter() - t0)
    if config.individual_windows:
        for w, d in matrices.items():
            add(w, "window", [w], d)
    individual_scores: dict[str, float] = {}
    if matrices:
        individual_scores = {
            w: next(m.score for m in methods if m.name == w) if config.individual_windows
            else _metrics(config, d, gt_index).p100r_2020
            for w, d in matrices.items()
        }

    # ensembles over the window sets
    windows = list(config.windows)
    for rule in config.ensembles:
        t0 = time.perf_counter()
        if rule == "weighted_alpha":
            # Every window set scoring 0 leaves nothing to weigh by: equal weights then.
            scores = (individual_scores if any(v > 0 for v in individual_scores.values())
                      else dict.fromkeys(individual_scores, 1.0))
            grid = ens.weighted_alpha_grid(matrices, scores, config.alphas)
            timer.add("ensembles", time.perf_counter() - t0)
            for alpha, d in grid.items():
                w_alpha = ens.performance_weights(scores, alpha)
                add(f"weighted_alpha_{alpha:g}", "weighted_alpha", windows, d, rule="weighted",
                    params={"alpha": alpha, "weights": w_alpha,
                            "equal_weights_fallback": scores is not individual_scores})
            continue
        d = ens.combine(matrices, rule,
                        weights=config.weights if rule == "weighted" else None,
                        trim_proportion=config.trim_proportion,
                        normalisation=config.normalisation)
        timer.add("ensembles", time.perf_counter() - t0)
        params: dict[str, Any] = {"normalisation": config.normalisation}
        if rule == "weighted" and config.weights is not None:
            params["weights"] = dict(config.weights)
        if rule == "trimmed_mean":
            params["trim_proportion"] = config.trim_proportion
        add(f"ensemble_{rule}", "ensemble", windows, d, rule=rule, params=params)

    if config.approximate_window is not None:
        w = config.approximate_window
        t0 = time.perf_counter()
        d = ens.approximate_ensemble(ref, qry[w], metric, rule=config.approximate_rule)
        timer.add("ensembles", time.perf_counter() - t0)
        add(f"approximate_{w}", "approximate", windows, d, rule=config.approximate_rule,
            params={"query_window": w})

    if config.cross_window:
        t0 = time.perf_counter()
        d = ens.cross_window_ensemble(ref, qry, metric, rule=config.cross_window_rule)
        timer.add("ensembles", time.perf_counter() - t0)
        add(f"cross_window_{config.cross_window_rule}", "cross_window", windows, d,
            rule=config.cross_window_rule, params={"pairs": len(windows) ** 2})

    if aps is not None:
        t0 = time.perf_counter()
        aps_ref = _check_rows(aps[0], n_ref, f"{pair.name} reference APS frames")
        aps_qry = _check_rows(aps[1], n_query, f"{pair.name} query APS frames")
        d_aps = distance_matrix(aps_ref, aps_qry, metric)
        timer.add("distances", time.perf_counter() - t0)
        add("aps_frames", "aps_frames", ["aps_frames"], d_aps)
        if matrices:
            t0 = time.perf_counter()
            d = ens.combine({**matrices, "aps_frames": d_aps}, "mean",
                            normalisation=config.normalisation)
            timer.add("ensembles", time.perf_counter() - t0)
            add("ensemble_mean_with_aps", "ensemble", [*windows, "aps_frames"], d, rule="mean",
                params={"normalisation": config.normalisation})

    model_scores: dict[str, dict[str, float]] = {}
    for spec in config.model_ensembles:
        members = (model_members or {}).get(spec.name)
        if members is None:
            raise EvalError(f"{pair.name}: no descriptors for model ensemble {spec.name!r}")
        mats: dict[str, FloatMatrix] = {}
        for label, model in zip(spec.labels, spec.models, strict=True):
            if label not in members:
                raise EvalError(f"{pair.name}: no descriptors for model {label!r} of "
                                f"{spec.name!r}")
            r, q = members[label]
            t0 = time.perf_counter()
            mats[label] = distance_matrix(
                _check_rows(r, n_ref, f"{pair.name} reference {label}@{spec.window}"),
                _check_rows(q, n_query, f"{pair.name} query {label}@{spec.window}"),
                config.metric_for(model))
            timer.add("distances", time.perf_counter() - t0)
        member_scores: dict[str, float] = {}
        for label, d in mats.items():
            add(f"{spec.name}/{label}", "model_member", [label], d,
                params={"window": spec.window, "ensemble": spec.name})
            member_scores[label] = methods[-1].score
        t0 = time.perf_counter()
        d = ens.model_ensemble(mats, spec.rule, normalisation=spec.normalisation)
        timer.add("ensembles", time.perf_counter() - t0)
        add(spec.name, "model_ensemble", list(mats), d, rule=spec.rule,
            params={"window": spec.window, "normalisation": spec.normalisation})
        model_scores[spec.name] = member_scores

    # relative improvements (P@100R, 2020 convention)
    mean_ens = next((m for m in methods if m.name == "ensemble_mean"), None)
    final: list[MethodResult] = []
    for m in methods:
        imp = None
        if m.kind == "model_ensemble":
            imp = pair_improvement(m.score, model_scores[m.name])
        elif m.kind not in ("window", "model_member") and individual_scores:
            imp = pair_improvement(m.score, individual_scores)
        vs_mean = None
        if mean_ens is not None and m is not mean_ens and m.kind not in ("model_member",):
            vs_mean = relative_improvement(m.score, mean_ens.score)
        final.append(dataclasses.replace(m, improvement=imp, vs_mean_ensemble=vs_mean))
    return PairResult(pair, n_query, tuple(final), dict(timer.totals), gt_index)


# --- summary across pairs -----------------------------------------------------------------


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


# --- running on recordings ----------------------------------------------------------------


@dataclass
class _Need:
    times: list[npt.NDArray[np.int64]] = field(default_factory=list)
    windows: set[str] = field(default_factory=set)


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

    def run(self, key_of: Mapping[str, str] | None = None) -> None:
        """Describe every registered recording (once per model); errors name the pair key."""
        from evpr_dataset.vpr.windows import WindowSpec

        for (path, model_key), need in self._needs.items():
            model = self._models[model_key]
            times = np.unique(np.concatenate(need.times))
            windows = sorted(need.windows)
            specs = [WindowSpec.from_name(w) for w in windows]
            self.calls.append((Path(path), tuple(windows), int(times.size), model.label))
            try:
                out = self._describe(
                    path, times, windows=specs, reconstruction=model.reconstruction,
                    reconstruction_config=dict(model.reconstruction_config) or None,
                    descriptor=model.descriptor,
                    descriptor_config=dict(model.descriptor_config) or None,
                    cache_dir=self._cache_dir, progress=self._progress,
                )
            except EvprError as exc:
                where = (key_of or {}).get(path, path)
                raise EvalError(f"{where}: describing {path} with {model.label}: {exc}") from exc
            got: dict[str, FloatMatrix] = {}
            for w in windows:
                if w not in out:
                    raise EvalError(f"describing {path} returned no window set {w}")
                got[w] = _check_rows(out[w], times.size, f"{path} {w} ({model.label})")
            self._done[(path, model_key)] = (times, got)

    def get(self, recording: Path, times: npt.NDArray[np.int64], window: str,
            model: ModelSpec) -> FloatMatrix:
        """Rows of ``window`` descriptors at ``times`` (which must have been requested)."""
        union, got = self._done[(str(recording.resolve()), model.key())]
        idx = np.searchsorted(union, times)
        return got[window][idx]


def _recording_span(path: Path, key: str) -> tuple[int, int] | None:
    from evpr_dataset.recording import RecordingReader

    try:
        with RecordingReader(path) as reader:
            summary = reader.summary()
    except EvprError as exc:
        raise EvalError(f"{key}: {exc}") from exc
    if summary.start_us is None or summary.end_us is None:
        return None
    return int(summary.start_us), int(summary.end_us)


def _check_against_recordings(pair: TraversePair, table: Any, q: npt.NDArray[np.int64],
                              r: npt.NDArray[np.int64]) -> None:
    """Refuse a ground truth that does not fit the pair's recordings.

    Places outside a recording would silently take its first or last window; a table made
    for the pair with reference and query swapped is recognised by the recording start
    times it states.
    """
    spans = {"reference": _recording_span(pair.reference, f"{pair.key}.reference"),
             "query": _recording_span(pair.query, f"{pair.key}.query")}
    stated_ref = getattr(table, "reference", None)
    stated_qry = getattr(table, "query", None)
    ref_span, qry_span = spans["reference"], spans["query"]
    if (ref_span and qry_span and stated_ref is not None and stated_qry is not None
            and stated_ref.start_us == qry_span[0] and stated_qry.start_us == ref_span[0]
            and ref_span[0] != qry_span[0]):
        raise EvalError(
            f"{pair.key}: {pair.gt} was made with {pair.query.name} as reference and "
            f"{pair.reference.name} as query (recording start times); swap reference and "
            "query"
        )
    for role, times in (("reference", r), ("query", q)):
        span = spans[role]
        if span is None:
            raise EvalError(f"{pair.key}.{role}: recording {getattr(pair, role)} is empty")
        outside = np.flatnonzero((times < span[0]) | (times > span[1]))
        if outside.size:
            i = int(outside[0])
            raise EvalError(
                f"{pair.key}.gt: {outside.size} {role} place time(s) lie outside the "
                f"{role} recording {getattr(pair, role).name} ({span[0]}..{span[1]} µs), "
                f"the first at place {i} (t={int(times[i])} µs); check that the ground truth "
                "belongs to these recordings"
            )


def _read_gt(pair: TraversePair) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    from evpr_dataset.groundtruth import read_ground_truth

    try:
        table = read_ground_truth(pair.gt)
    except EvprError as exc:
        raise EvalError(f"{pair.key}.gt: {exc}") from exc
    q = np.asarray(table.query_t_us, dtype=np.int64)
    r = np.asarray(table.reference_t_us, dtype=np.int64)
    if q.shape != r.shape or q.size == 0:
        raise EvalError(
            f"{pair.key}.gt: {pair.gt} has {q.size} query and {r.size} reference place "
            "times; the table needs one of each per place and at least one place"
        )
    if pair.places is not None:
        if pair.places > q.size:
            raise EvalError(
                f"{pair.key}.places: {pair.places} places asked for but {pair.gt} holds "
                f"{q.size}; lower `places` or remove it"
            )
        q, r = q[: pair.places], r[: pair.places]
    _check_against_recordings(pair, table, q, r)
    return q, r


def _frames_descriptors(recording: Path, times: npt.NDArray[np.int64], model: ModelSpec,
                        key: str) -> FloatMatrix:
    from evpr_dataset.vpr.aps_frames import describe_frames

    try:
        return describe_frames(recording, times, descriptor=model.descriptor,
                               descriptor_config=dict(model.descriptor_config) or None)
    except EvprError as exc:
        raise EvalError(f"{key} (aps_frames): {exc}") from exc


def evaluate(
    config: EvalConfig,
    *,
    describe: Describe | None = None,
    progress: bool = True,
) -> EvalResult:
    """Run the benchmark on every pair of ``config`` (see the module docstring).

    ``describe`` defaults to :func:`evpr_dataset.vpr.pipeline.describe_traverse`.
    """
    if not config.pairs:
        raise EvalError(
            "nothing to evaluate: give --reference, --query and --gt, or list `pairs` in the "
            "configuration"
        )
    if describe is None:
        from evpr_dataset.vpr.pipeline import describe_traverse

        describe = describe_traverse
    timer = _Timer()
    t_start = time.perf_counter()
    gts = {p.name: _read_gt(p) for p in config.pairs}
    store = TraverseDescriptors(describe, cache_dir=config.cache_dir, progress=progress)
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
    t0 = time.perf_counter()
    store.run(key_of)
    timer.add("describe", time.perf_counter() - t0)

    results: list[PairResult] = []
    scoring = "scoring: " + ("APS frames, " if config.aps_frames else "") + \
        "distances, ensembles, metrics"
    for p in track(config.pairs, scoring, unit="pairs", enabled=progress, announce=True):
        q_t, r_t = gts[p.name]
        ref = {w: store.get(p.reference, r_t, w, config.model)
               for w in config.reference_windows}
        qry = {w: store.get(p.query, q_t, w, config.model) for w in config.query_windows}
        members = {
            spec.name: {label: (store.get(p.reference, r_t, spec.window, m),
                                store.get(p.query, q_t, spec.window, m))
                        for label, m in zip(spec.labels, spec.models, strict=True)}
            for spec in config.model_ensembles
        }
        aps = None
        if config.aps_frames:
            t0 = time.perf_counter()
            aps = (_frames_descriptors(p.reference, r_t, config.model, f"{p.key}.reference"),
                   _frames_descriptors(p.query, q_t, config.model, f"{p.key}.query"))
            timer.add("describe_aps", time.perf_counter() - t0)
        pair_timer = _Timer()
        results.append(evaluate_descriptors(config, p, ref, qry, model_members=members,
                                            aps=aps, timer=pair_timer))
        for k, v in pair_timer.totals.items():
            timer.add(k, v)
    timer.add("total", time.perf_counter() - t_start)
    return EvalResult(config, tuple(results), summarise(results), dict(timer.totals))


def finite_or_none(x: float | None) -> float | None:
    """``x`` if it is a finite number, else ``None`` (JSON has no NaN)."""
    return x if x is not None and math.isfinite(x) else None
