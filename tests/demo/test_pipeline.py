"""The demo's options, traverse specs, simulated annotator and output checks (no recording)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from evpr_dataset.davis import (
    CameraError,
    CaptureResult,
    Davis346,
    DecoderStats,
    DeviceDisconnectedError,
    parse_device_url,
)
from evpr_dataset.demo import (
    DEFAULT_ROUTE_M,
    DemoConfigError,
    DemoError,
    DemoOptions,
    pipeline,
    run_demo,
    simulated_landmarks,
    traverse_specs,
)
from evpr_dataset.demo.pipeline import RecordedTraverse, write_eval_config
from evpr_dataset.groundtruth import RecordingIdentity, validate_landmarks
from evpr_dataset.mock.route_scene import register_route_scene
from evpr_dataset.mock.url import mock_camera_from_url
from evpr_dataset.sim import TraverseScene
from evpr_dataset.vpr.config import load_config
from evpr_dataset.vpr.windows import PAPER_WINDOWS

T0_US = 1_700_000_000_000_000


def test_defaults() -> None:
    opts = DemoOptions()
    assert opts.route_m == DEFAULT_ROUTE_M == 600.0
    assert opts.conditions == ("day", "sunset") and opts.stationary == "detect"
    assert not opts.keep_raw and opts.plots and not opts.overwrite
    assert opts.to_dict()["out_dir"] == "evpr-demo"


@pytest.mark.parametrize(("changes", "message"), [
    ({"route_m": 50.0}, r"route length 50.0 m is outside \[100, 10000\] m"),
    ({"route_m": float("nan")}, "route length nan m"),
    ({"seed": -1}, "seed -1 must be a non-negative integer"),
    ({"conditions": ("day",)}, "give exactly two"),
    ({"conditions": ("day", "noon")}, "unknown condition 'noon'"),
    ({"landmark_spacing_m": -1.0}, "landmark spacing -1.0 m"),
    ({"jitter_s": 9.0}, r"annotator jitter 9.0 s must lie in \[0, 5\] s"),
    ({"stationary": "gps"}, "stationary mode 'gps' is not one of detect, file"),
])
def test_bad_options_are_refused(changes: dict[str, object], message: str) -> None:
    with pytest.raises(DemoError, match=message) as err:
        DemoOptions(**changes)  # type: ignore[arg-type]
    assert isinstance(err.value, DemoConfigError) and isinstance(err.value, ValueError)


def test_traverse_specs() -> None:
    ref, qry = traverse_specs(DemoOptions(route_m=250.0, seed=3, conditions=("night", "day")))
    assert (ref.role, ref.name, ref.condition, ref.seed) == ("reference", "night", "night", 4)
    assert (qry.role, qry.name, qry.condition, qry.seed) == ("query", "day", "day", 5)
    assert ref.route_seed == qry.route_seed == 3
    same = traverse_specs(DemoOptions(conditions=("sunset", "sunset")))
    assert [s.name for s in same] == ["sunset1", "sunset2"]


def test_the_url_streams_the_spec_traverse() -> None:
    # The truth the demo rebuilds must be the traverse the mocked camera streams.
    register_route_scene()
    for spec in traverse_specs(DemoOptions(route_m=123.456789, seed=2)):
        url = parse_device_url(spec.url)
        assert url.options["speed"] == "0"
        scene = mock_camera_from_url(url).scene
        assert isinstance(scene, TraverseScene)
        truth = spec.traverse()
        assert scene.traverse.route.length_m == truth.route.length_m
        assert scene.traverse.duration_us == truth.duration_us
        assert scene.traverse.landmark_passes() == truth.landmark_passes()
        assert scene.traverse.condition == truth.condition


def test_simulated_landmarks() -> None:
    spec = traverse_specs(DemoOptions(route_m=300.0))[0]
    traverse = spec.traverse()
    identity = RecordingIdentity(T0_US + 5, T0_US + traverse.duration_us - 100_000, "day.mcap")
    lf = simulated_landmarks(traverse, identity, T0_US, name="day", spacing_m=40.0,
                             jitter_s=0.0, mark_stops=True)
    wanted = {lm.landmark_id for lm in traverse.route.spaced_landmarks(40.0)}
    passes = [p for p in traverse.landmark_passes() if p.landmark_id in wanted]
    assert [lm.id for lm in lf.landmarks] == [f"L{p.landmark_id:03d}" for p in passes]
    assert [lm.t_us for lm in lf.landmarks] == [T0_US + p.t_us for p in passes]
    assert [lm.label for lm in lf.landmarks] == [p.label for p in passes]
    assert lf.traverse == "day" and "jitter 0 s" in lf.annotator
    # the stops, cut to the recording: the start stop begins at its first message
    assert lf.stationary is not None and len(lf.stationary) == len(traverse.stops)
    assert lf.stationary[0].start_us == identity.start_us
    assert lf.stationary[-1].end_us == identity.end_us
    assert [p.note for p in lf.stationary] == [s.reason for s in traverse.stops]
    validate_landmarks(lf, recording=identity)
    unmarked = simulated_landmarks(traverse, identity, T0_US, jitter_s=0.3, annotator_seed=1)
    assert unmarked.stationary is None
    assert unmarked.ids == lf.ids and unmarked.times_us.tolist() != lf.times_us.tolist()


def test_existing_output_is_not_touched(tmp_path: Path) -> None:
    (tmp_path / "gt.csv").write_text("mine\n")
    with pytest.raises(DemoError, match=r"already holds demo output \(gt.csv\); choose "
                                        "another out_dir or pass overwrite=True"):
        run_demo(DemoOptions(out_dir=tmp_path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gt.csv"]
    assert (tmp_path / "gt.csv").read_text() == "mine\n"


def test_output_folder_must_be_a_folder(tmp_path: Path) -> None:
    target = tmp_path / "file"
    target.write_text("")
    with pytest.raises(DemoError, match="is a file; give a folder"):
        run_demo(DemoOptions(out_dir=target))


def test_eval_config_names_the_pair(tmp_path: Path) -> None:
    ref_spec, qry_spec = traverse_specs(DemoOptions())
    traverses = [RecordedTraverse(s, None, tmp_path / f"{s.name}.mcap",
                                  tmp_path / f"{s.name}.landmarks.csv", tmp_path, T0_US, {}, {},
                                  0) for s in (ref_spec, qry_spec)]
    path = write_eval_config(tmp_path / "eval.yaml", traverses[0], traverses[1],
                             tmp_path / "gt.csv")
    assert "evpr-dataset eval --config eval.yaml --out eval" in path.read_text()
    config = load_config(path, check_files=False)
    assert config.windows == tuple(w.name for w in PAPER_WINDOWS) and len(config.windows) == 9
    assert config.model.reconstruction == "highpass" and config.model.descriptor == "sad"
    assert config.aps_frames
    (pair,) = config.pairs
    assert pair.name == "sunset_vs_day"
    assert (pair.reference, pair.query, pair.gt) == (
        tmp_path / "day.mcap", tmp_path / "sunset.mcap", tmp_path / "gt.csv")


def _stopped(reason: str, error: CameraError | None) -> Any:
    def fake_capture(cam: Davis346, rec: Any, **kwargs: Any) -> CaptureResult:
        cam.start()
        cam.stop()
        return CaptureResult(
            stop_reason=reason, duration_s=0.5, events=0, frames=0, imu_samples=0,
            special_events=0, usb_bytes=0, dropped_transfers=0, dropped_bytes=0,
            dropped_events=0, stalls=0, decoder=DecoderStats(), max_lag_us=0, mean_lag_us=0.0,
            max_queue_depth=0, error=error)
    return fake_capture


def test_a_capture_that_stops_early_is_an_error(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    spec = traverse_specs(DemoOptions(route_m=100.0))[0]
    monkeypatch.setattr(pipeline, "capture",
                        _stopped("disconnected", DeviceDisconnectedError("camera unplugged")))
    with pytest.raises(DemoError, match=r"recording day from mock://\?scene=route.* stopped "
                                        r"early \(disconnected: camera unplugged\); the partial "
                                        "recording is in"):
        pipeline.record_traverse(spec, tmp_path / "day.raw.mcap")
    monkeypatch.setattr(pipeline, "capture", _stopped("ended", None))
    with pytest.raises(DemoError, match=r"stopped early \(ended\)"):
        pipeline.record_traverse(spec, tmp_path / "day.raw.mcap", overwrite=True)
    monkeypatch.setattr(pipeline, "capture", _stopped("interrupted", None))
    with pytest.raises(KeyboardInterrupt):
        pipeline.record_traverse(spec, tmp_path / "day.raw.mcap", overwrite=True)
