from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks.synthetic_traverses import write_traverse_pair
from evpr_dataset.errors import EvalConfigError, EvalError
from evpr_dataset.events import make_events
from evpr_dataset.groundtruth import (
    GroundTruth,
    RecordingIdentity,
    read_ground_truth,
    write_ground_truth,
)
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.vpr.config import EvalConfig, TraversePair, config_from_document, load_config
from evpr_dataset.vpr.evaluate import evaluate
from evpr_dataset.vpr.results import summarise
from evpr_dataset.vpr.scoring import evaluate_descriptors
from evpr_dataset.vpr.windows import PAPER_WINDOWS, WindowSpec

T0 = 1_700_000_000_000_000
HOUR = 3_600_000_000


# --- configuration ------------------------------------------------------------------------


def _recording(path: Path, start_us: int, end_us: int) -> None:
    """A recording whose summary spans ``start_us..end_us`` (two events)."""
    with RecordingWriter(path, sensor_size=(32, 24), overwrite=True) as rec:
        rec.write_events(make_events([start_us, end_us], [1, 2], [1, 2], [1, 0]))


def _files(tmp_path: Path, n: int = 12, name: str = "gt.csv", q0: int = T0 + HOUR,
           r0: int = T0, query: str = "q.mcap", stated: bool = False) -> dict[str, str]:
    span = (n + 1) * 1_000_000
    _recording(tmp_path / "r.mcap", T0 - 1_000_000, T0 + span + 5_000_000)
    _recording(tmp_path / query, q0 - 1_000_000, q0 + span)
    ids: dict[str, Any] = {}
    if stated:
        ids = {"reference": RecordingIdentity(start_us=T0 - 1_000_000),
               "query": RecordingIdentity(start_us=q0 - 1_000_000)}
    gt = GroundTruth(place=np.arange(n), query_t_us=q0 + np.arange(n) * 1_000_000,
                     reference_t_us=r0 + np.arange(n) * 1_000_000, **ids)
    write_ground_truth(gt, tmp_path / name)
    return {"reference": "r.mcap", "query": query, "gt": name}


def _config(tmp_path: Path, doc: Mapping[str, Any]) -> EvalConfig:
    return config_from_document(doc, base_dir=tmp_path, source="eval.yaml")


def test_defaults_are_the_paper() -> None:
    cfg = config_from_document({})
    assert cfg.windows == tuple(w.name for w in PAPER_WINDOWS)
    assert cfg.windows == ("N0.1", "N0.3", "N0.6", "N0.8", "T44ms", "T66ms", "T88ms",
                           "T120ms", "T140ms")
    assert cfg.tolerance_places == 5 and cfg.max_tolerance_places == 20
    assert cfg.recall_at_k == (1, 5, 10, 20)
    assert "mean" in cfg.ensembles and cfg.metric_for(cfg.model) == "sad"
    assert cfg.pr_thresholds == 100


@pytest.mark.parametrize(("doc", "key", "text"), [
    ({"ensembles": ["mean", "average"]}, "ensembles[1]", "'average' is not a known method"),
    ({"windows": []}, "windows", "at least 1"),
    ({"windows": ["N0.1", "X44"]}, "windows[1]", "N<events per pixel>"),
    ({"windows": ["T44ms", "T44"]}, "windows", "listed twice"),
    ({"foo": 1}, "foo", "unknown key"),
    ({"pairs": [{"reference": "r.mcap", "gt": "gt.csv"}]}, "pairs[0].query", "required"),
    ({"reconstruction": "e2vid_magic"}, "reconstruction", "'e2vid_magic' is not a known"),
    ({"descriptor": "gist"}, "descriptor", "'gist' is not a known method"),
    ({"ensembles": ["weighted"]}, "weights", "needs a weight"),
    ({"windows": ["N0.1", "T44ms"], "ensembles": ["weighted"],
      "weights": {"N0.1": 1, "N0.9": 1}}, "weights.N0.9", "unknown"),
    ({"weights": {"N0.1": 1}}, "weights", "does not list 'weighted'"),
    ({"windows": ["N0.1"], "approximate": {"query_window": "T66ms"}},
     "approximate.query_window", "not one of the window sets"),
    ({"approximate": {"query_window": "T66ms", "rule": "weighted"}}, "approximate.rule",
     "not a known method"),
    ({"model_ensembles": [{"window": "T66ms", "models": [{"descriptor": "sad"},
                                                          {"descriptor": "bogus"}]}]},
     "model_ensembles[0].models[1].descriptor", "'bogus'"),
    ({"model_ensembles": [{"window": "T66ms", "models": [{"descriptor": "sad"}]}]},
     "model_ensembles[0].models", "at least 2"),
    ({"tolerance_places": 5, "max_tolerance_places": 3}, "max_tolerance_places", "below"),
    ({"tolerance_places": -1}, "tolerance_places", "minimum"),
    ({"metric": "l2"}, "metric", "not a known method"),
    ({"individual_windows": False, "ensembles": []}, "ensembles", "evaluates nothing"),
])
def test_bad_configs_name_the_key(tmp_path: Path, doc: dict[str, Any], key: str,
                                  text: str) -> None:
    with pytest.raises(EvalError) as err:
        _config(tmp_path, doc)
    message = str(err.value)
    assert message.startswith(f"eval config eval.yaml: {key}: "), message
    assert text in message
    assert isinstance(err.value, EvalConfigError) and isinstance(err.value, ValueError)


def test_missing_files_name_the_pair_key(tmp_path: Path) -> None:
    files = _files(tmp_path)
    with pytest.raises(EvalError, match=r"pairs\[1\]\.gt: file .*nope.csv does not exist"):
        _config(tmp_path, {"pairs": [files, {**files, "gt": "nope.csv"}]})


def test_mismatched_place_counts_name_the_key(tmp_path: Path) -> None:
    files = _files(tmp_path, n=12)
    cfg = _config(tmp_path, {"pairs": [{**files, "places": 13}]})
    with pytest.raises(EvalError, match=r"pairs\[0\]\.places: 13 places asked for but .* 12"):
        evaluate(cfg, describe=_fake_describe({}))


def test_describe_with_wrong_row_count_is_refused(tmp_path: Path) -> None:
    files = _files(tmp_path, n=6)
    cfg = _config(tmp_path, {"windows": ["T44ms"], "pairs": [files]})

    def short(recording: str, times: np.ndarray, **kw: Any) -> dict[str, np.ndarray]:
        return {"T44ms": np.zeros((times.size - 1, 4), dtype=np.float32)}

    with pytest.raises(EvalError, match="5 descriptor rows for 6 places"):
        evaluate(cfg, describe=short)


def test_swapped_reference_and_query_are_refused(tmp_path: Path) -> None:
    files = _files(tmp_path, stated=True)
    ok = _config(tmp_path, {"windows": ["T44ms"], "pairs": [files]})
    evaluate(ok, describe=_fake_describe({}))  # the stated identities match
    swapped = {**files, "reference": files["query"], "query": files["reference"]}
    cfg = _config(tmp_path, {"windows": ["T44ms"], "pairs": [swapped]})
    with pytest.raises(EvalError, match=r"pairs\[0\]: .* swap reference and query"):
        evaluate(cfg, describe=_fake_describe({}))


def test_places_outside_the_recording_are_refused(tmp_path: Path) -> None:
    files = _files(tmp_path, n=6)
    _recording(tmp_path / "q.mcap", T0 + HOUR, T0 + HOUR + 3_000_000)  # too short
    cfg = _config(tmp_path, {"windows": ["T44ms"], "pairs": [files]})
    with pytest.raises(EvalError, match=r"pairs\[0\]\.gt: 2 query place time\(s\) lie "
                                        r"outside the query recording q.mcap"):
        evaluate(cfg, describe=_fake_describe({}))


def test_load_config_yaml_and_relative_paths(tmp_path: Path) -> None:
    files = _files(tmp_path)
    (tmp_path / "eval.yaml").write_text(
        "windows: [N0.1, T66]\n"
        "ensembles: [mean, majority_vote]\n"
        "approximate: {query_window: T66ms}\n"
        "cross_window: {rule: median}\n"
        "pr_thresholds: exact\n"
        "pairs:\n"
        f"  - {{name: day, reference: {files['reference']}, query: {files['query']}, "
        f"gt: {files['gt']}}}\n"
    )
    cfg = load_config(tmp_path / "eval.yaml")
    assert cfg.windows == ("N0.1", "T66ms")
    assert cfg.approximate_window == "T66ms"
    assert cfg.cross_window and cfg.cross_window_rule == "median"
    assert cfg.pr_thresholds is None
    assert cfg.pairs[0].name == "day" and cfg.pairs[0].reference == tmp_path / "r.mcap"


def test_load_config_bad_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("windows: [N0.1\n")
    with pytest.raises(EvalError, match="not valid YAML at line"):
        load_config(bad)
    bad.write_text("- windows\n")
    with pytest.raises(EvalError, match="top level must be a mapping"):
        load_config(bad)
    with pytest.raises(EvalError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")


def test_no_pairs_is_an_error() -> None:
    with pytest.raises(EvalError, match="nothing to evaluate"):
        evaluate(config_from_document({}), describe=_fake_describe({}))


def test_configuration_errors_are_value_errors(tmp_path: Path) -> None:
    """What is wrong with the settings is a ValueError too; what goes wrong running is not."""
    bad = tmp_path / "bad.json"
    bad.write_text('{"windows": [')
    missing = tmp_path / "missing.yaml"
    for call in (lambda: load_config(bad), lambda: load_config(missing),
                 lambda: evaluate(config_from_document({}), describe=_fake_describe({})),
                 lambda: config_from_document({"pairs": [{"reference": "r.mcap",
                                                          "query": "q.mcap", "gt": "g.csv"}]},
                                              base_dir=tmp_path)):
        with pytest.raises(EvalConfigError) as err:
            call()
        assert isinstance(err.value, ValueError) and isinstance(err.value, EvalError)
    files = _files(tmp_path, n=6)
    cfg = _config(tmp_path, {"windows": ["T44ms"], "pairs": [files]})

    def short(recording: str, times: np.ndarray, **kw: Any) -> dict[str, np.ndarray]:
        return {"T44ms": np.zeros((times.size - 1, 4), dtype=np.float32)}

    with pytest.raises(EvalError) as run_err:
        evaluate(cfg, describe=short)
    assert not isinstance(run_err.value, ValueError)


# --- evaluation with a stand-in for describe_traverse ---------------------------------------


def _fake_describe(t0_of: Mapping[str, int], calls: list[dict[str, Any]] | None = None,
                   dim: int = 24) -> Callable[..., dict[str, np.ndarray]]:
    """Descriptors from the place position (seconds since the traverse's first place).

    Every window set sees the same place signal plus its own amount of noise, so windows
    differ in quality and the mean ensemble averages the noise away.
    """

    def describe(recording: str, times: np.ndarray, *, windows: Sequence[WindowSpec],
                 **kw: Any) -> dict[str, np.ndarray]:
        if calls is not None:
            calls.append({"recording": Path(recording).name,
                          "windows": [w.name for w in windows], "n": int(times.size), **kw})
        t0 = t0_of.get(Path(recording).name, int(times.min()))
        pos = np.round((times - t0) / 1e6).astype(np.int64)
        out = {}
        for k, w in enumerate(windows):
            base = np.stack([np.random.default_rng(int(p)).normal(size=dim) for p in pos])
            rng = np.random.default_rng([k, *Path(recording).name.encode(), int(times.size)])
            noise = 0.9 + 0.15 * k
            out[w.name] = (base + rng.normal(scale=noise, size=base.shape)).astype(np.float32)
        return out

    return describe


def test_approximate_ensemble_describes_only_one_query_window_set(tmp_path: Path) -> None:
    files = _files(tmp_path)
    cfg = _config(tmp_path, {"individual_windows": False, "ensembles": [],
                             "approximate": {"query_window": "T66ms"}, "pairs": [files]})
    calls: list[dict[str, Any]] = []
    res = evaluate(cfg, describe=_fake_describe({}, calls))
    by_rec = {c["recording"]: c["windows"] for c in calls}
    assert by_rec["q.mcap"] == ["T66ms"]  # one query window set
    assert sorted(by_rec["r.mcap"]) == sorted(cfg.windows)  # every reference window set
    assert [m.name for m in res.pairs[0].methods] == ["approximate_T66ms"]


def test_descriptors_are_reused_across_pairs(tmp_path: Path) -> None:
    _files(tmp_path, n=8, name="gt2.csv", q0=T0 + HOUR + 2_000_000, query="q2.mcap")
    files = _files(tmp_path, n=10)
    cfg = _config(tmp_path, {
        "windows": ["N0.1", "T44ms", "T88ms"], "ensembles": ["mean"],
        "pairs": [{**files, "name": "a"}, {**files, "name": "b"},
                  {**files, "query": "q2.mcap", "gt": "gt2.csv", "name": "c"}],
    })
    calls: list[dict[str, Any]] = []
    res = evaluate(cfg, describe=_fake_describe({"r.mcap": T0, "q.mcap": T0 + HOUR,
                                                 "q2.mcap": T0 + HOUR}, calls))
    # one call per recording although r.mcap is in three pairs and q.mcap in two
    assert sorted(c["recording"] for c in calls) == ["q.mcap", "q2.mcap", "r.mcap"]
    ref_call = next(c for c in calls if c["recording"] == "r.mcap")
    assert ref_call["n"] == 10  # the union of the reference places of all pairs
    a, b, c = res.pairs
    np.testing.assert_array_equal(a.method("N0.1").distances, b.method("N0.1").distances)
    assert c.n_places == 8
    # pair c's query starts 2 s later, so its place i is reference place i (same times)
    assert c.method("ensemble_mean").score > 0.9


def test_evaluate_on_stand_in_descriptors(tmp_path: Path) -> None:
    files = _files(tmp_path, n=40)
    cfg = _config(tmp_path, {
        "windows": ["N0.1", "N0.3", "T44ms", "T66ms"], "tolerance_places": 0,
        "ensembles": ["mean", "median", "majority_vote", "weighted", "weighted_alpha"],
        "weights": {"N0.1": 4, "N0.3": 3, "T44ms": 2, "T66ms": 1},
        "approximate": {"query_window": "N0.1"}, "cross_window": True,
        "model_ensembles": [{"window": "T44ms", "name": "two_models",
                             "models": [{"descriptor": "sad"},
                                        {"descriptor": "pixels"}]}],
        "pairs": [files],
    })
    calls: list[dict[str, Any]] = []
    res = evaluate(cfg, describe=_fake_describe({"r.mcap": T0, "q.mcap": T0 + HOUR}, calls))
    p = res.pairs[0]
    names = p.names
    assert names[:4] == ["N0.1", "N0.3", "T44ms", "T66ms"]
    for n in ("ensemble_mean", "ensemble_median", "ensemble_majority_vote", "ensemble_weighted",
              "weighted_alpha_0.5", "weighted_alpha_1.5", "approximate_N0.1",
              "cross_window_mean", "two_models/highpass/sad", "two_models/highpass/pixels",
              "two_models"):
        assert n in names
    individual = [p.method(w).score for w in cfg.windows]
    ens = p.method("ensemble_mean")
    assert ens.score >= max(individual)  # noise averages out in the stand-in
    assert ens.improvement is not None
    assert ens.improvement.best_individual == pytest.approx(max(individual))
    assert ens.improvement.over_mean == pytest.approx(
        (ens.score - np.mean(individual)) / np.mean(individual))
    assert p.method("N0.1").improvement is None
    model_gain = p.method("two_models").improvement
    assert model_gain is not None
    assert model_gain.best_individual_name.startswith("highpass/")
    # the model ensemble's descriptors were asked for with their own descriptor
    assert {c["descriptor"] for c in calls} == {"sad", "pixels"}
    w = p.method("weighted_alpha_1").params["weights"]
    assert sum(w.values()) == pytest.approx(1.0)
    assert w["N0.1"] > w["T66ms"]  # the better window set weighs more
    assert res.summary[0].name == "N0.1"
    assert res.timings_s["describe"] >= 0 and "metrics" in res.timings_s


def test_model_ensembles_alone_describe_no_window_sets(tmp_path: Path) -> None:
    files = _files(tmp_path, n=20)
    cfg = _config(tmp_path, {
        "individual_windows": False, "ensembles": [],
        "model_ensembles": [{"window": "T66ms", "models": [{"descriptor": "sad"},
                                                           {"descriptor": "pixels"}]}],
        "pairs": [files]})
    calls: list[dict[str, Any]] = []
    res = evaluate(cfg, describe=_fake_describe({"r.mcap": T0, "q.mcap": T0 + HOUR}, calls))
    assert all(c["windows"] == ["T66ms"] for c in calls) and len(calls) == 4
    assert res.pairs[0].names == ["model_ensemble_T66ms/highpass/sad",
                                  "model_ensemble_T66ms/highpass/pixels",
                                  "model_ensemble_T66ms"]


def test_alpha_grid_with_every_window_at_zero() -> None:
    cfg = config_from_document({"windows": ["N0.1", "T44ms"], "ensembles": ["weighted_alpha"],
                                "descriptor": "pixels", "tolerance_places": 0})
    pair = TraversePair("p", Path("r"), Path("q"), Path("g"))
    ref = np.eye(6, dtype=np.float32)
    qry = np.roll(ref, 3, axis=0)  # every best match 3 places off
    res = evaluate_descriptors(cfg, pair, {"N0.1": ref, "T44ms": ref},
                               {"N0.1": qry, "T44ms": qry})
    m = res.method("weighted_alpha_1")
    assert m.params["equal_weights_fallback"] is True
    assert m.params["weights"] == pytest.approx({"N0.1": 0.5, "T44ms": 0.5})
    assert m.improvement is not None and m.improvement.over_best is None  # baseline 0


def test_identical_members_give_the_member(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    base = rng.normal(size=(15, 8)).astype(np.float32)
    noisy = base + rng.normal(scale=0.8, size=base.shape).astype(np.float32)
    cfg = config_from_document({"windows": ["N0.1", "T44ms", "T66ms"],
                                "ensembles": ["mean", "median", "min", "max", "product",
                                              "trimmed_mean", "majority_vote"],
                                "descriptor": "pixels", "tolerance_places": 0})
    pair = TraversePair("p", Path("r"), Path("q"), Path("g"))
    same = {w: base for w in cfg.windows}
    res = evaluate_descriptors(cfg, pair, same, {w: noisy for w in cfg.windows})
    single = res.method("N0.1")
    for m in res.methods:
        if m.kind == "ensemble":
            assert m.score == pytest.approx(single.score)
            np.testing.assert_array_equal(m.metrics.best_match, single.metrics.best_match)


def test_summary_across_pairs_and_t_tests(tmp_path: Path) -> None:
    cfg = config_from_document({"windows": ["N0.1", "T44ms", "T66ms"], "ensembles": ["mean"],
                                "descriptor": "pixels", "tolerance_places": 0})
    results = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        base = rng.normal(size=(30, 16)).astype(np.float32)
        ref = {w: base + rng.normal(scale=0.3, size=base.shape).astype(np.float32)
               for w in cfg.windows}
        qry = {w: base + rng.normal(scale=1.2, size=base.shape).astype(np.float32)
               for w in cfg.windows}
        results.append(evaluate_descriptors(
            cfg, TraversePair(f"p{seed}", Path("r"), Path("q"), Path("g")), ref, qry))
    summary = {s.name: s for s in summarise(results)}
    ens = summary["ensemble_mean"]
    scores = [r.method("ensemble_mean").score for r in results]
    assert ens.score.mean == pytest.approx(np.mean(scores))
    assert ens.score.std == pytest.approx(np.std(scores, ddof=1))
    assert ens.t_test_vs_best_individual is not None and ens.t_test_vs_best_individual.n == 3
    assert ens.over_best is not None and ens.over_best.n == 3
    assert summary["N0.1"].over_mean is None
    assert summary["N0.1"].vs_mean_ensemble is not None


def test_query_descriptors_missing_for_a_window() -> None:
    cfg = config_from_document({"windows": ["N0.1", "T44ms"], "ensembles": ["mean"]})
    pair = TraversePair("p", Path("r"), Path("q"), Path("g"))
    d = np.zeros((4, 3), dtype=np.float32)
    with pytest.raises(EvalError, match=r"no query descriptors for window sets \['T44ms'\]"):
        evaluate_descriptors(cfg, pair, {"N0.1": d, "T44ms": d}, {"N0.1": d})
    with pytest.raises(EvalError, match="3 descriptor rows for 4 places"):
        evaluate_descriptors(cfg, pair, {"N0.1": d, "T44ms": d[:3]}, {"N0.1": d, "T44ms": d})


# --- end to end on synthetic recordings ---------------------------------------------------


def test_end_to_end_on_synthetic_recordings(tmp_path: Path) -> None:
    f = write_traverse_pair(tmp_path, n_places=16, frame_hz=10.0)
    cfg = load_config(None, extra_pairs=[(f.reference, f.query, f.gt)])
    cfg = dataclasses.replace(cfg, windows=("N0.1", "N0.6", "T44ms", "T120ms"),
                              ensembles=("mean", "majority_vote"), aps_frames=True,
                              approximate_window="T44ms", tolerance_places=1,
                              cache_dir=tmp_path / "cache")
    res = evaluate(cfg, progress=False)
    p = res.pairs[0]
    assert p.n_places == 16
    assert p.method("ensemble_mean").score >= 0.8
    assert p.method("aps_frames").score >= 0.8
    assert "ensemble_mean_with_aps" in p.names and "approximate_T44ms" in p.names
    assert any((tmp_path / "cache").iterdir())  # descriptors cached for the next run

    # the same recordings against a ground truth that pairs the wrong places
    right = read_ground_truth(f.gt)
    wrong = GroundTruth(place=np.arange(16), query_t_us=right.query_t_us,
                        reference_t_us=np.roll(right.reference_t_us, 8))
    write_ground_truth(wrong, tmp_path / "wrong.csv")
    bad = dataclasses.replace(cfg, pairs=(dataclasses.replace(cfg.pairs[0],
                                                              gt=tmp_path / "wrong.csv"),))
    assert evaluate(bad, progress=False).pairs[0].method("ensemble_mean").score < 0.5


# --- the APS-frame member -----------------------------------------------------------------


def test_frame_to_grey8() -> None:
    from evpr_dataset.samples import Frame
    from evpr_dataset.vpr.aps_frames import frame_to_grey8

    mono16 = Frame(0, np.array([[0, 65535], [256, 1023 << 6]], dtype=np.uint16), 0, 0, "mono16")
    assert frame_to_grey8(mono16).tolist() == [[0, 255], [1, 255]]
    bayer = Frame(0, np.array([[10, 20, 0], [30, 40, 0], [7, 7, 7]], dtype=np.uint8), 0, 0,
                  "bayer_rggb8")
    grey = frame_to_grey8(bayer)
    assert grey.shape == (3, 3)
    assert grey[0, 0] == grey[1, 1] == 25  # mean of the 2x2 quad (10+20+30+40)/4
    rgb = Frame(0, np.array([[[255, 0, 0]]], dtype=np.uint8), 0, 0, "rgb8")
    assert frame_to_grey8(rgb).tolist() == [[76]]  # BT.601: 0.299 * 255


def test_nearest_frames_by_exposure_midpoint(tmp_path: Path) -> None:
    from evpr_dataset.vpr.aps_frames import nearest_frames

    path = tmp_path / "frames.mcap"
    with RecordingWriter(path, sensor_size=(4, 3)) as rec:
        for k, t in enumerate((T0, T0 + 100_000, T0 + 200_000)):
            rec.write_frame(np.full((3, 4), k * 1000, dtype=np.uint16), t_us=t,
                            exposure_start_us=t, exposure_end_us=t + 20_000)
    # midpoints: T0+10 ms, T0+110 ms, T0+210 ms
    times = np.array([T0 + 210_000, T0, T0 + 60_000, T0 + 61_000, T0 + 900_000])
    images, index = nearest_frames(path, times)
    assert index.tolist() == [2, 0, 0, 1, 2]  # 60 ms is a tie: the earlier frame
    assert images.shape == (5, 3, 4) and images[3, 0, 0] == 1000 >> 8
    with pytest.raises(EvalError, match=r"place 4 at t=.* from the nearest APS frame"):
        nearest_frames(path, times, max_offset_us=500_000)


def test_aps_frames_on_a_recording_without_frames(tmp_path: Path) -> None:
    files = _files(tmp_path, n=5)
    cfg = _config(tmp_path, {"windows": ["T44ms"], "aps_frames": True, "pairs": [files]})
    with pytest.raises(EvalError, match=r"pairs\[0\]\.reference \(aps_frames\): recording "
                                        r".*r.mcap has no APS frames"):
        evaluate(cfg, describe=_fake_describe({}))
