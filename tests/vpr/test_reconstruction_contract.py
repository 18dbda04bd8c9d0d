"""The window contract, checked on every registered reconstruction.

A window's image depends only on that window's events, plus, for a recurrent network, the
state warmed up over the preceding windows of the same window set (the K before it, or
all of them with ``warmup_windows = None``).  The cases are drawn from the registry, so
a method registered later is covered without editing this file; a method that breaks the
contract must say so (``window_independent = False``), and the test then checks that
the mark is true.
"""

from __future__ import annotations

import ast
import inspect
from dataclasses import fields
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from evpr_dataset.errors import EvalError
from evpr_dataset.events import EVENT_DTYPE, EventArray
from evpr_dataset.vpr.config import ModelSpec, TraversePair, config_from_document
from evpr_dataset.vpr.evaluate import ensemble_warning, evaluate
from evpr_dataset.vpr.pipeline import describe_source, describe_traverse
from evpr_dataset.vpr.reconstruction import (
    FloatImage,
    Reconstruction,
    RecurrentReconstruction,
    StreamReconstruction,
    WindowReconstruction,
    make_reconstruction,
    reconstruct_windows,
    reconstruction_class,
    reconstruction_info,
    reconstruction_names,
    shared_state_warning,
)
from evpr_dataset.vpr.report import build_report, markdown_summary, validate_report
from evpr_dataset.vpr.results import EvalResult, summarise
from evpr_dataset.vpr.scoring import evaluate_descriptors
from evpr_dataset.vpr.windows import ArraySource, WindowSpec, WindowTable, build_window_table
from tests.conftest import SHARED, T0_US, random_events

SENSOR = (40, 30)
COUNT = WindowSpec("count", 0.25)  # 300 events per window
DURATION = WindowSpec("duration", 20)
TARGET = 8  # the window whose image is checked
WARMUP = 2  # K of the recurrent cases with a bounded warm-up


COLOUR = ":color"  # a case name's suffix: the method's colour mode (``color: true``)


def _cases() -> list[Any]:
    """``(name, K)`` for every registered method; recurrent ones with K = 2 and None, and
    in colour mode too where they have one (``name:color``)."""
    out = []
    for name in reconstruction_names():
        cls = reconstruction_class(name)
        if issubclass(cls, RecurrentReconstruction):
            colour = "color" in {f.name for f in fields(cls.config_type)}
            for variant in [name, *([name + COLOUR] if colour else [])]:
                out += [pytest.param(variant, WARMUP, id=f"{variant}-K{WARMUP}"),
                        pytest.param(variant, None, id=f"{variant}-Kfull")]
        else:
            out.append(pytest.param(name, None, id=name))
    return out


def _e2vid_checkpoint(path: Path) -> Path:
    """A small E2VID checkpoint with random weights (the contract needs no trained ones)."""
    pytest.importorskip("torch")
    from evpr_dataset.vpr.e2vid import E2VidArchitecture
    from tests.vpr.test_e2vid import checkpoint

    return checkpoint(path, E2VidArchitecture(num_encoders=2, base_num_channels=4,
                                              num_residual_blocks=1))


def _method(name: str, warmup: int | None, tmp_path: Path) -> Reconstruction:
    """The method ``name`` with what it needs to run here (weights), or a skip."""
    options: dict[str, Any] = {}
    if name.endswith(COLOUR):
        name = name.removesuffix(COLOUR)
        options["color"] = True
    if name == "firenet":
        weights = SHARED / "weights" / "firenet" / "firenet_1000_state_dict.npz"
        if not weights.is_file():
            pytest.skip("FireNet weights are not in ../shared/weights/firenet")
        options["weights"] = str(weights)
    elif name == "e2vid":
        options["weights"] = str(_e2vid_checkpoint(tmp_path / "e2vid.pth.tar"))
    cls = reconstruction_class(name)
    if issubclass(cls, RecurrentReconstruction) and "warmup_windows" in {
            f.name for f in fields(cls.config_type)}:
        options["warmup_windows"] = warmup
    return make_reconstruction(name, options, sensor_size=SENSOR)


def _scramble(events: EventArray, lo: int, hi: int, seed: int) -> EventArray:
    """A copy with new pixels and polarities for events ``lo:hi`` (times kept, so every
    window keeps its events: count and duration windows alike)."""
    out = events.copy()
    n = max(hi - lo, 0)
    rng = np.random.default_rng(seed)
    out["x"][lo:hi] = rng.integers(0, SENSOR[0], n)
    out["y"][lo:hi] = rng.integers(0, SENSOR[1], n)
    out["p"][lo:hi] = rng.integers(0, 2, n)
    return out


def _image(method: Reconstruction, events: EventArray, spec: WindowSpec, w: int
           ) -> tuple[FloatImage, WindowTable]:
    src = ArraySource(events, SENSOR)
    table = build_window_table(src, spec)
    images = dict(reconstruct_windows(method, src, table, [w]))
    return images[w], table


def _same_windows(a: WindowTable, b: WindowTable) -> None:
    np.testing.assert_array_equal(a.start, b.start)
    np.testing.assert_array_equal(a.stop, b.stop)


def _stream() -> EventArray:
    return random_events(4_500, seed=11, span_us=300_000, sensor_size=SENSOR)


def test_every_method_states_its_kind_and_the_contract() -> None:
    for name in reconstruction_names():
        info = reconstruction_info(name)
        cls = reconstruction_class(name)
        assert info["name"] == name and info["window_independent"] is cls.window_independent
        assert info["kind"] == ("window" if issubclass(cls, WindowReconstruction) else
                                "recurrent" if issubclass(cls, RecurrentReconstruction) else
                                "stream" if issubclass(cls, StreamReconstruction) else "other")
        # a filter over the whole stream cannot keep the contract
        assert not (info["kind"] == "stream" and info["window_independent"])
    assert reconstruction_info("highpass")["window_independent"]
    assert not reconstruction_info("highpass_stream")["window_independent"]


@pytest.mark.parametrize(("name", "warmup"), _cases())
@pytest.mark.parametrize("spec", [COUNT, DURATION], ids=lambda s: s.name)
def test_events_outside_the_window_and_its_warm_up_leave_its_image_alone(
    name: str, warmup: int | None, spec: WindowSpec, tmp_path: Path
) -> None:
    method = _method(name, warmup, tmp_path)
    events = _stream()
    base, table = _image(method, events, spec, TARGET)
    assert len(table) > TARGET + 3
    n = events.size
    start, stop = int(table.start[TARGET]), int(table.stop[TARGET])
    if isinstance(method, RecurrentReconstruction):
        k = method.warmup_windows
        first = 0 if k is None else int(table.start[max(TARGET - k, 0)])
    else:
        first = start
    # after the window: nothing may depend on the future
    after, t_after = _image(method, _scramble(events, stop, n, 1), spec, TARGET)
    _same_windows(table, t_after)
    np.testing.assert_array_equal(after, base)
    before, t_before = _image(method, _scramble(events, 0, first, 2), spec, TARGET)
    _same_windows(table, t_before)
    if method.window_independent:
        if first > 0:
            np.testing.assert_array_equal(before, base)
    else:
        # the mark is true: the image does depend on the stream before its window
        assert np.abs(before - base).max() > 0
    # the window's own events do count (so the checks above can fail)
    inside, _ = _image(method, _scramble(events, start, stop, 3), spec, TARGET)
    assert np.abs(inside - base).max() > 0
    if isinstance(method, RecurrentReconstruction) and method.warmup_windows:
        # ... and so does the first warm-up window: the warm-up is the K windows before
        w0 = TARGET - method.warmup_windows
        warm, _ = _image(method, _scramble(events, int(table.start[w0]),
                                           int(table.stop[w0]), 4), spec, TARGET)
        assert np.abs(warm - base).max() > 0


def _shared_window_stream() -> EventArray:
    """Events whose window 2 of ``COUNT`` is window 1 of ``DURATION`` (events 600..899).

    Two bursts, each closed by an event more than 20 ms after the last window's end (a
    duration window includes the event that closes it), then random events.
    """
    rng = np.random.default_rng(5)
    t = np.r_[np.sort(rng.integers(0, 5_000, 599)), 30_000,
              np.sort(rng.integers(31_000, 36_000, 299)), 60_000,
              np.sort(rng.integers(61_000, 400_000, 3000))]
    out = np.zeros(t.size, dtype=EVENT_DTYPE)
    out["t"] = T0_US + t
    out["x"] = rng.integers(0, SENSOR[0], t.size)
    out["y"] = rng.integers(0, SENSOR[1], t.size)
    out["p"] = rng.integers(0, 2, t.size)
    return out


@pytest.mark.parametrize("name", [n for n in reconstruction_names()
                                  if issubclass(reconstruction_class(n), WindowReconstruction)])
def test_the_same_window_in_two_window_sets_gives_the_same_image(
    name: str, tmp_path: Path
) -> None:
    method = _method(name, None, tmp_path)
    assert method.window_independent
    events = _shared_window_stream()
    src = ArraySource(events, SENSOR)
    count, duration = build_window_table(src, COUNT), build_window_table(src, DURATION)
    assert (count.start[2], count.stop[2]) == (duration.start[1], duration.stop[1]) == (600, 900)
    a = dict(reconstruct_windows(method, src, count, [0, 1, 2, 5]))[2]
    b = dict(reconstruct_windows(method, src, duration, [0, 1, 3]))[1]
    np.testing.assert_array_equal(a, b)
    # the pipeline too, both window sets in one call, a place inside the shared window
    desc = describe_source(src, np.array([T0_US + 33_000]), windows=[COUNT, DURATION],
                           reconstruction=name, reconstruction_config=dict(
                               _config_of(method)), descriptor="pixels", progress=False)
    np.testing.assert_array_equal(desc[COUNT.name], desc[DURATION.name])


def _config_of(method: Reconstruction) -> dict[str, Any]:
    return {f.name: getattr(method.config, f.name) for f in fields(method.config)}


# --- defaults and warnings ------------------------------------------------------------------


def _benchmark_default() -> str:
    """The ``--reconstruction`` default of ``benchmarks/eval.py``, read from its source."""
    tree = ast.parse((Path(__file__).parents[2] / "benchmarks" / "eval.py").read_text())
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and node.args
                and isinstance(node.args[0], ast.Constant)
                and node.args[0].value == "--reconstruction"):
            for kw in node.keywords:
                if kw.arg == "default" and isinstance(kw.value, ast.Constant):
                    return str(kw.value.value)
    raise AssertionError("benchmarks/eval.py has no --reconstruction default")


def test_no_default_builds_ensembles_from_a_method_that_shares_state(tmp_path: Path) -> None:
    from evpr_dataset.demo.pipeline import write_eval_config

    defaults = {
        "EvalConfig": config_from_document({}).model.reconstruction,
        "ModelSpec": ModelSpec().reconstruction,
        "describe_traverse": inspect.signature(describe_traverse)
        .parameters["reconstruction"].default,
        "describe_source": inspect.signature(describe_source)
        .parameters["reconstruction"].default,
        "benchmarks/eval.py": _benchmark_default(),
    }
    traverse = SimpleNamespace(path=tmp_path / "r.mcap", spec=SimpleNamespace(name="r"))
    path = write_eval_config(tmp_path / "eval.yaml", traverse, traverse,  # type: ignore[arg-type]
                             tmp_path / "gt.csv")
    import yaml

    defaults["demo"] = yaml.safe_load(path.read_text())["reconstruction"]
    for where, name in defaults.items():
        assert reconstruction_info(name)["window_independent"], where


def test_ensembles_from_a_state_sharing_method_are_warned_about() -> None:
    stream = config_from_document({"reconstruction": "highpass_stream"})
    warning = ensemble_warning(stream)
    assert warning is not None and "\n" not in warning
    assert warning.startswith("warning: reconstruction 'highpass_stream' shares its state")
    assert "9 window sets" in warning
    assert ensemble_warning(config_from_document({})) is None
    # no ensemble over window sets, or one window set: nothing to warn about
    assert ensemble_warning(config_from_document({
        "reconstruction": "highpass_stream", "ensembles": [], "windows": ["N0.1", "T44ms"]})
    ) is None
    assert ensemble_warning(config_from_document({
        "reconstruction": "highpass_stream", "windows": ["N0.1"]})) is None
    assert shared_state_warning("highpass", 9) is None


def _scored(reconstruction: str, models: list[str] | None = None) -> EvalResult:
    """A one-pair result of ``reconstruction`` (descriptors drawn, not reconstructed)."""
    doc: dict[str, Any] = {"windows": ["N0.1", "T44ms"], "reconstruction": reconstruction,
                           "ensembles": ["mean"]}
    if models:
        doc["model_ensembles"] = [{"window": "T44ms",
                                   "models": [{"reconstruction": m} for m in models]}]
    cfg = config_from_document(doc)
    rng = np.random.default_rng(0)
    base = rng.normal(size=(12, 8)).astype(np.float32)
    ref = {w: base + rng.normal(scale=0.5, size=base.shape).astype(np.float32)
           for w in cfg.windows}
    qry = {w: base + rng.normal(scale=0.8, size=base.shape).astype(np.float32)
           for w in cfg.windows}
    members = {s.name: {label: (ref["T44ms"], qry["T44ms"]) for label in s.labels}
               for s in cfg.model_ensembles}
    pair = evaluate_descriptors(
        cfg, TraversePair("p", Path("r.mcap"), Path("q.mcap"), Path("gt.csv")), ref, qry,
        model_members=members)
    return EvalResult(cfg, (pair,), summarise([pair]), {"total": 0.1})


def test_reports_say_whether_the_members_depend_on_their_own_windows() -> None:
    doc = build_report(_scored("highpass_stream", ["event_count", "highpass_stream"]))
    validate_report(doc)
    assert [(r["name"], r["kind"], r["window_independent"]) for r in doc["reconstructions"]] \
        == [("highpass_stream", "stream", False), ("event_count", "window", True)]
    md = markdown_summary(_scored("highpass_stream"), {}, Path("."))
    assert "**`highpass_stream` shares its state across window sets**" in md
    good = build_report(_scored("highpass"))
    assert good["reconstructions"] == [reconstruction_info("highpass")]
    assert "`highpass` keeps the window contract" in markdown_summary(
        _scored("highpass"), {}, Path("."))
    broken = {**good, "reconstructions": [{**good["reconstructions"][0],
                                           "window_independent": "yes"}]}
    with pytest.raises(EvalError, match=r"reconstructions\[0\]\.window_independent"):
        validate_report(broken)
    without = {k: v for k, v in good.items() if k != "reconstructions"}
    with pytest.raises(EvalError, match="'reconstructions' is a required property"):
        validate_report(without)


def test_evaluate_warns_once_on_stderr(tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    from tests.vpr.test_evaluate import _fake_describe, _files

    pair = _files(tmp_path)
    for reconstruction, warned in (("highpass_stream", True), ("highpass", False)):
        cfg = config_from_document({"reconstruction": reconstruction, "pairs": [pair]},
                                   base_dir=tmp_path)
        evaluate(cfg, describe=_fake_describe({}), progress=False)
        err = capsys.readouterr().err.splitlines()
        assert [line for line in err if line.startswith("warning:")] == (
            [ensemble_warning(cfg)] if warned else [])


def test_highpass_is_the_stream_filter_run_over_the_window_alone() -> None:
    events = _stream()
    window = make_reconstruction("highpass", {"cutoff_hz": 5.0}, sensor_size=SENSOR)
    assert isinstance(window, WindowReconstruction)
    parts = np.array_split(events, 5)
    for part in [parts[3], parts[1], parts[3]]:  # nothing carries from one call to the next
        stream = make_reconstruction("highpass_stream", {"cutoff_hz": 5.0}, sensor_size=SENSOR)
        assert isinstance(stream, StreamReconstruction)
        stream.feed(part)
        np.testing.assert_array_equal(window.reconstruct(part),
                                      stream.image(int(part["t"][-1])))
    empty = window.reconstruct(events[:0])
    assert empty.shape == (SENSOR[1], SENSOR[0]) and np.all(empty == 0.5)
