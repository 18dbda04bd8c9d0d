"""The demo's stages, from the simulated camera to the benchmark report.

:func:`run_demo` runs them in order; each stage is also a function of its own
(:func:`record_traverse`, :func:`clean_traverse`, :func:`write_landmark_file`,
:func:`build_ground_truth`, :func:`run_benchmark`) so tests and notebooks can run one.

Seeds: ``seed`` S picks the route (route seed S) and the two drives along it (traverse
seeds S+1 for the reference and S+2 for the query), and the simulated annotator's
jitter.  The same options give the same recordings (up to their absolute start times,
which come from the host clock as on a real camera), landmarks, ground truth and numbers.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

import evpr_dataset.mock  # noqa: F401 - registers the mock:// device URLs
from evpr_dataset.cleaning import CleanOptions, clean_recording
from evpr_dataset.davis import CaptureStatus, DeviceConfig, capture, open_device
from evpr_dataset.demo.report import (
    EnsembleComparison,
    compare_ensemble,
    results_table,
    write_demo_report,
)
from evpr_dataset.demo.truth import (
    SIMULATION_METADATA,
    GroundTruthAccuracy,
    ground_truth_accuracy,
    simulation_record,
    truth_table,
)
from evpr_dataset.errors import DemoConfigError, DemoError, OutputExistsError
from evpr_dataset.groundtruth import (
    GroundTruth,
    Landmark,
    LandmarkFile,
    RecordingIdentity,
    StationaryPeriod,
    compare_ground_truth,
    landmark_ground_truth,
    landmark_template,
    load_traverse,
    plot_comparison,
    recording_identity,
    write_ground_truth,
    write_landmarks,
)
from evpr_dataset.mock.route_scene import register_route_scene
from evpr_dataset.progress import Progress
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.sim import CONDITIONS, Traverse, get_condition, make_route
from evpr_dataset.sim import DEFAULT_ROUTE_M as SIM_DEFAULT_ROUTE_M
from evpr_dataset.sim.route import MAX_ROUTE_M, MIN_ROUTE_M
from evpr_dataset.vpr.config import load_config
from evpr_dataset.vpr.evaluate import evaluate
from evpr_dataset.vpr.report import ReportFiles, write_report
from evpr_dataset.vpr.results import EvalResult

DEFAULT_ROUTE_M = SIM_DEFAULT_ROUTE_M
"""Length of the demo's route (m): the simulator's default, 600 m, about 1.5 minutes of
driving per traverse with a red light or two."""
QUICK_ROUTE_M = 200.0
"""Route length of the short run (``--quick``, CI): about 30 s per traverse."""
DEFAULT_CONDITIONS = ("day", "sunset")
"""Reference and query conditions (times of day)."""
DEFAULT_LANDMARK_SPACING_M = 40.0
"""The simulated annotator marks landmarks at least this far apart along the road."""
DEFAULT_JITTER_S = 0.15
"""Standard deviation of the simulated annotator's marks around the true passing time."""
STATIONARY_MODES = ("detect", "file")
"""Where the ground truth's stops come from: ``detect`` — from the recordings' events and
IMU, as ``evpr-dataset gt interpolate`` does for files that list none; ``file`` — marked
in the landmark files (the simulator's true stops, as a careful annotator marks them)."""

Log = Callable[[str], None]


class DemoOutputExistsError(OutputExistsError, DemoError):
    """The output folder holds an earlier demo's files; pass ``overwrite=True`` to replace."""


def _check_route_m(route_m: float) -> None:
    if not (math.isfinite(route_m) and MIN_ROUTE_M <= route_m <= MAX_ROUTE_M):
        raise DemoConfigError(f"route length {route_m} m is outside [{MIN_ROUTE_M:g}, "
                              f"{MAX_ROUTE_M:g}] m; pick --route-m in that range")


@dataclass(frozen=True)
class DemoOptions:
    """What the demo simulates and where it writes (every field has a working default).

    Attributes:
        out_dir: folder for everything the demo writes (created if missing).
        route_m: route length, m.
        seed: picks the route, the two drives and the annotator's jitter (see the module).
        conditions: ``(reference, query)`` conditions, names of :data:`evpr_dataset.sim.CONDITIONS`.
        landmark_spacing_m: the annotator marks landmarks at least this far apart (m).
        jitter_s: standard deviation of the annotator's marks (s).
        stationary: one of :data:`STATIONARY_MODES`.
        keep_raw: keep the recordings as they came from the camera (``NAME.raw.mcap``)
            next to the cleaned ones; by default they are deleted once cleaned, which
            halves the disk space (the cleaned recording's ``evpr.cleaning`` record and the
            cleaning report say what was removed).
        plots: draw the cleaning, ground-truth and benchmark plots.
        overwrite: replace the files of an earlier demo in ``out_dir``.

    """

    out_dir: Path = Path("evpr-demo")
    route_m: float = DEFAULT_ROUTE_M
    seed: int = 0
    conditions: tuple[str, str] = DEFAULT_CONDITIONS
    landmark_spacing_m: float = DEFAULT_LANDMARK_SPACING_M
    jitter_s: float = DEFAULT_JITTER_S
    stationary: str = "detect"
    keep_raw: bool = False
    plots: bool = True
    overwrite: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        object.__setattr__(self, "conditions", tuple(self.conditions))
        _check_route_m(float(self.route_m))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise DemoConfigError(f"seed {self.seed!r} must be a non-negative integer")
        if len(self.conditions) != 2:
            raise DemoConfigError(f"conditions {list(self.conditions)}: give exactly two, the "
                                  "reference's and the query's, e.g. day,sunset")
        for c in self.conditions:
            if c not in CONDITIONS:
                raise DemoConfigError(
                    f"unknown condition {c!r}; use two of {', '.join(CONDITIONS)}")
        if not (math.isfinite(self.landmark_spacing_m) and self.landmark_spacing_m >= 0):
            raise DemoConfigError(f"landmark spacing {self.landmark_spacing_m} m must be >= 0 m")
        if not (math.isfinite(self.jitter_s) and 0 <= self.jitter_s <= 5):
            raise DemoConfigError(f"annotator jitter {self.jitter_s} s must lie in [0, 5] s")
        if self.stationary not in STATIONARY_MODES:
            raise DemoConfigError(f"stationary mode {self.stationary!r} is not one of "
                                  f"{', '.join(STATIONARY_MODES)}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view."""
        d = dataclasses.asdict(self)
        d["out_dir"] = str(self.out_dir)
        d["conditions"] = list(self.conditions)
        return d


@dataclass(frozen=True)
class TraverseSpec:
    """One drive of the demo: its role, file name, condition, seed and route."""

    role: str
    name: str
    condition: str
    seed: int
    route_m: float
    route_seed: int
    camera_seed: int = 0

    @property
    def url(self) -> str:
        """The mocked camera streaming this traverse as fast as it is read (``speed=0``)."""
        # repr keeps every digit of the length, so the scene builds exactly this route.
        return (f"mock://?scene=route&condition={self.condition}&seed={self.seed}"
                f"&route_m={float(self.route_m)!r}&route_seed={self.route_seed}"
                f"&camera_seed={self.camera_seed}&speed=0")

    def traverse(self) -> Traverse:
        """Build the traverse itself, with its truth (the one the URL's scene drives)."""
        return Traverse(make_route(float(self.route_m), self.route_seed), self.condition,
                        self.seed)


def traverse_specs(options: DemoOptions) -> tuple[TraverseSpec, TraverseSpec]:
    """Return the reference and the query drive the options ask for."""
    ref_c, qry_c = options.conditions
    names = (ref_c, qry_c) if ref_c != qry_c else (f"{ref_c}1", f"{qry_c}2")
    return (
        TraverseSpec("reference", names[0], ref_c, options.seed + 1, options.route_m,
                     options.seed),
        TraverseSpec("query", names[1], qry_c, options.seed + 2, options.route_m, options.seed),
    )


@dataclass(frozen=True)
class Recorded:
    """What :func:`record_traverse` produced: the file, the scene origin and the capture."""

    path: Path
    origin_us: int
    capture: Mapping[str, Any]


@dataclass(frozen=True)
class RecordedTraverse:
    """One traverse after recording, cleaning and annotation."""

    spec: TraverseSpec
    raw_path: Path | None
    path: Path
    landmarks_path: Path
    cleaning_dir: Path
    origin_us: int
    capture: Mapping[str, Any]
    cleaning: Mapping[str, Any]
    landmarks: int
    stationary: tuple[StationaryPeriod, ...] = ()
    stationary_source: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        c, k = self.capture, self.cleaning
        return {
            "role": self.spec.role, "name": self.spec.name, "condition": self.spec.condition,
            "seed": self.spec.seed, "url": self.spec.url,
            "raw_recording": None if self.raw_path is None else self.raw_path.name,
            "recording": self.path.name, "landmarks_file": self.landmarks_path.name,
            "scene_origin_unix_us": self.origin_us,
            "capture": {key: c.get(key) for key in (
                "stop_reason", "duration_s", "events", "frames", "imu_samples",
                "special_events", "dropped_transfers", "dropped_events",
                "device_dropped_events")},
            "cleaning": {key: k.get(key) for key in (
                "events_in", "events_out", "events_removed", "removed_fraction", "removed")},
            "hot_pixels": len((k.get("hot_pixels") or {}).get("pixels", [])),
            "bursts": (k.get("bursts") or {}).get("count"),
            "landmarks": self.landmarks,
            "stationary_source": self.stationary_source,
            "stationary_s": [[(p.start_us - self.origin_us) / 1e6,
                              (p.end_us - self.origin_us) / 1e6] for p in self.stationary],
        }


@dataclass(frozen=True, eq=False)
class DemoResult:
    """Everything a demo run produced (paths are inside ``options.out_dir``)."""

    options: DemoOptions
    reference: RecordedTraverse
    query: RecordedTraverse
    ground_truth: GroundTruth
    gt_path: Path
    truth_path: Path
    accuracy: GroundTruthAccuracy
    eval_config: Path
    eval_result: EvalResult
    eval_report: ReportFiles
    ensemble: EnsembleComparison
    table: str
    report_md: Path
    report_json: Path
    timings_s: Mapping[str, float] = field(default_factory=dict)


# --- the stages ---------------------------------------------------------------------------


def record_traverse(spec: TraverseSpec, path: Path, *, overwrite: bool = False,
                    progress: bool | None = None) -> Recorded:
    """Record ``spec`` from the mocked camera through the real driver, as ``record`` does.

    The APS exposure is the condition's (frames follow the camera's registers, so the
    simulated frames get it too); the capture stops after the traverse's duration of
    device time.  The recording gets a :data:`SIMULATION_METADATA` record so that its
    truth can be rebuilt (:func:`evpr_dataset.demo.truth.simulated_traverse`).
    """
    register_route_scene()  # evpr_dataset.mock does not register the `route` scene itself
    traverse = spec.traverse()
    config = DeviceConfig(exposure_us=get_condition(spec.condition).exposure_us)
    duration_s = traverse.duration_us / 1e6
    with Progress(f"recording {spec.name}", total=round(duration_s, 1), unit="s",
                  enabled=progress) as bar:

        def on_status(s: CaptureStatus) -> None:
            bar.update_to(round(min(s.elapsed_s, duration_s), 1))

        with open_device(spec.url) as cam:
            cam.configure(config)
            with RecordingWriter(path, sensor_size=cam.info.sensor_size,
                                 overwrite=overwrite) as rec:
                result = capture(cam, rec, duration_s=duration_s, on_status=on_status)
                if cam.anchor is None:
                    raise DemoError(f"the camera at {spec.url} never started streaming")
                # Scene time 0 is device time 0, which the driver anchored on the host clock.
                origin_us = cam.anchor.host_time_us
                rec.set_metadata(SIMULATION_METADATA, simulation_record(
                    traverse, route_m=spec.route_m, route_seed=spec.route_seed,
                    origin_us=origin_us, camera_seed=spec.camera_seed, url=spec.url))
    if result.stop_reason == "interrupted":
        raise KeyboardInterrupt  # Ctrl-C: capture finished the file; stop the demo here
    # A camera whose scene ends on its own may stop a transfer short of the limit.
    whole = result.stop_reason == "duration" or (
        result.stop_reason == "ended" and result.duration_s >= duration_s - 0.1)
    if not whole:
        why = f"{result.stop_reason}: {result.error}" if result.error else result.stop_reason
        raise DemoError(f"recording {spec.name} from {spec.url} stopped early ({why}); the "
                        f"partial recording is in {path}")
    return Recorded(path, origin_us, result.to_dict())


def clean_traverse(raw: Path, path: Path, report_dir: Path | None, *, overwrite: bool = False,
                   progress: bool | None = None) -> dict[str, Any]:
    """Clean ``raw`` into ``path`` with the default rules (hot pixels, bursts); the summary."""
    result = clean_recording(raw, path, CleanOptions(), report_dir=report_dir,
                             overwrite=overwrite, progress=progress)
    return result.summary()


def simulated_landmarks(traverse: Traverse, identity: RecordingIdentity, origin_us: int, *,
                        name: str = "", spacing_m: float = DEFAULT_LANDMARK_SPACING_M,
                        jitter_s: float = DEFAULT_JITTER_S, annotator_seed: int = 0,
                        mark_stops: bool = False) -> LandmarkFile:
    """Return the landmark file a simulated annotator makes for one recorded traverse.

    The annotator marks the same landmarks in every traverse of the route (those at least
    ``spacing_m`` apart), each at its true passing time plus N(0, ``jitter_s``), on the
    recording's clock (scene time + ``origin_us``).  With ``mark_stops`` the file also
    lists the traverse's stops (the simulator's, cut to the recording); otherwise it says
    nothing about them and they are detected from the recording later.
    """
    ids = [lm.landmark_id for lm in traverse.route.spaced_landmarks(spacing_m)]
    marks = traverse.annotate(seed=annotator_seed, jitter_s=jitter_s, landmark_ids=ids)
    landmarks = tuple(Landmark(f"L{m.landmark_id:03d}", origin_us + m.t_us, m.label)
                      for m in marks)
    stationary: tuple[StationaryPeriod, ...] | None = None
    if mark_stops:
        end = identity.end_us if identity.end_us is not None else origin_us + traverse.duration_us
        cut = [(max(origin_us + s.start_us, identity.start_us), min(origin_us + s.end_us, end),
                s.reason) for s in traverse.stops]
        stationary = tuple(StationaryPeriod(a, b, reason) for a, b, reason in cut if b > a)
    template = landmark_template(
        identity, traverse=name,
        annotator=f"simulated (jitter {jitter_s:g} s, seed {annotator_seed})")
    return dataclasses.replace(template, landmarks=landmarks, stationary=stationary)


def write_landmark_file(spec: TraverseSpec, recording: Path, origin_us: int, path: Path, *,
                        spacing_m: float = DEFAULT_LANDMARK_SPACING_M,
                        jitter_s: float = DEFAULT_JITTER_S, annotator_seed: int = 0,
                        mark_stops: bool = False) -> int:
    """Write :func:`simulated_landmarks` for ``recording`` to ``path``; returns the marks."""
    lf = simulated_landmarks(spec.traverse(), recording_identity(recording), origin_us,
                             name=spec.name, spacing_m=spacing_m, jitter_s=jitter_s,
                             annotator_seed=annotator_seed, mark_stops=mark_stops)
    write_landmarks(lf, path)
    return len(lf.landmarks)


def build_ground_truth(
    reference: RecordedTraverse, query: RecordedTraverse, path: Path, *,
    progress: bool | None = None,
) -> tuple[GroundTruth, RecordedTraverse, RecordedTraverse]:
    """Interpolate the landmark files into the 1 Hz table at ``path``, as ``gt interpolate``.

    Stops come from the files when they list them, else they are detected in the
    recordings.  Returns the table and both traverses with the stops used.
    """
    loaded = [load_traverse(t.landmarks_path, recording=t.path, stationary="auto",
                            progress=progress) for t in (query, reference)]
    gt, _ = landmark_ground_truth(loaded[0], loaded[1])
    write_ground_truth(gt, path)
    q, r = (dataclasses.replace(t, stationary=tuple(lt.stationary),
                                stationary_source=lt.stationary_source)
            for t, lt in zip((query, reference), loaded, strict=True))
    return gt, r, q


def write_eval_config(path: Path, reference: RecordedTraverse, query: RecordedTraverse,
                      gt: Path) -> Path:
    """Write the benchmark's configuration (paths relative to its folder); returns ``path``."""
    doc = {
        "windows": "paper", "reconstruction": "highpass", "descriptor": "sad",
        "aps_frames": True,
        "pairs": [{"name": f"{query.spec.name}_vs_{reference.spec.name}",
                   "reference": reference.path.name, "query": query.path.name,
                   "gt": gt.name}],
    }
    text = ("# The demo's benchmark; run it again with\n"
            f"#   evpr-dataset eval --config {path.name} --out eval\n"
            + yaml.safe_dump(doc, sort_keys=False))
    path.write_text(text, encoding="utf-8")
    return path


def run_benchmark(config_path: Path, out_dir: Path, *, plots: bool = True,
                  progress: bool | None = None) -> tuple[EvalResult, ReportFiles]:
    """Run ``eval`` on the configuration and write its report into ``out_dir``."""
    config = load_config(config_path)
    result = evaluate(config, progress=progress is not False)
    return result, write_report(result, out_dir, plots=plots)


# --- the whole demo -----------------------------------------------------------------------


def _outputs(options: DemoOptions) -> list[Path]:
    out = options.out_dir
    files = [out / n for n in ("gt.csv", "gt_truth.csv", "eval.yaml", "eval", "cleaning",
                               "plots", "demo.md", "demo.json")]
    for spec in traverse_specs(options):
        files += [out / f"{spec.name}.raw.mcap", out / f"{spec.name}.mcap",
                  out / f"{spec.name}.landmarks.csv"]
    return files


def _prepare(options: DemoOptions) -> Path:
    out = options.out_dir
    if out.exists() and not out.is_dir():
        raise DemoError(f"--out {out} is a file; give a folder")
    existing = [p for p in _outputs(options) if p.exists()]
    if existing and not options.overwrite:
        raise DemoOutputExistsError(out, state=f"already holds demo output ({existing[0].name})",
                                    instead="choose another out_dir",
                                    cli_instead="choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DemoError(f"cannot create the output folder {out}: {exc.strerror or exc}") from exc
    return out


def _n(x: Any) -> str:
    return f"{int(x):,}"


def run_demo(options: DemoOptions | None = None, *, log: Log | None = None,
             progress: bool | None = None) -> DemoResult:
    """Run every stage (see the package docstring) and write the demo's report.

    ``log`` receives one line per stage and a summary line after it (None: silent);
    ``progress=False`` shows no progress; otherwise each stage shows a bar on a terminal
    and a line now and then elsewhere (:mod:`evpr_dataset.progress`).
    """
    opts = options or DemoOptions()
    say: Log = log or (lambda _line: None)
    out = _prepare(opts)
    specs = traverse_specs(opts)
    timings: dict[str, float] = {}
    overwrite = opts.overwrite
    t_all = time.perf_counter()

    recorded: list[Recorded] = []
    for k, spec in enumerate(specs):
        say(f"[{k + 1}/6] record the {spec.role} traverse {spec.name!r}: "
            f"{opts.route_m:g} m in the {spec.condition} light, through the mocked DAVIS346 "
            f"and the real driver ({spec.url})")
        t0 = time.perf_counter()
        rec = record_traverse(spec, out / f"{spec.name}.raw.mcap", overwrite=overwrite,
                              progress=progress)
        timings[f"record_{spec.role}"] = time.perf_counter() - t0
        c = rec.capture
        say(f"      {c['duration_s']:.1f} s, {_n(c['events'])} events, {c['frames']} frames, "
            f"{_n(c['imu_samples'])} IMU samples, {c['dropped_transfers']} transfers dropped "
            f"-> {rec.path.name} ({rec.path.stat().st_size / 1e6:.0f} MB, "
            f"{timings[f'record_{spec.role}']:.1f} s)")
        recorded.append(rec)

    say("[3/6] clean both recordings: hot pixels (> mean + 5 std) and bursts (500 µs bins)")
    t0 = time.perf_counter()
    traverses: list[RecordedTraverse] = []
    for spec, rec in zip(specs, recorded, strict=True):
        clean_path = out / f"{spec.name}.mcap"
        report_dir = out / "cleaning" / spec.name
        summary = clean_traverse(rec.path, clean_path, report_dir if opts.plots else None,
                                 overwrite=overwrite, progress=progress)
        removed = summary["removed"]
        say(f"      {spec.name}: {len(summary['hot_pixels'].get('pixels', []))} hot pixels "
            f"({_n(removed['hot_pixels'])} events) and {summary['bursts']['count']} bursts "
            f"({_n(removed['bursts'])} events) removed -> {clean_path.name}")
        raw: Path | None = rec.path
        if not opts.keep_raw:
            rec.path.unlink()
            raw = None
        traverses.append(RecordedTraverse(
            spec, raw, clean_path, out / f"{spec.name}.landmarks.csv", report_dir,
            rec.origin_us, rec.capture, summary, 0))
    timings["clean"] = time.perf_counter() - t0
    if not opts.keep_raw:
        say("      (the raw recordings are deleted once cleaned; --keep-raw keeps them)")

    say(f"[4/6] landmarks: the simulated annotator marks landmarks >= "
        f"{opts.landmark_spacing_m:g} m apart in both traverses (jitter {opts.jitter_s:g} s)"
        + (", and the stops" if opts.stationary == "file" else ""))
    t0 = time.perf_counter()
    for i, t in enumerate(traverses):
        n = write_landmark_file(t.spec, t.path, t.origin_us, t.landmarks_path,
                                spacing_m=opts.landmark_spacing_m, jitter_s=opts.jitter_s,
                                annotator_seed=opts.seed, mark_stops=opts.stationary == "file")
        traverses[i] = dataclasses.replace(t, landmarks=n)
        say(f"      {t.spec.name}: {n} landmarks -> {t.landmarks_path.name}")
    timings["landmarks"] = time.perf_counter() - t0

    say("[5/6] ground truth: landmarks interpolated in moving time, one place per second")
    t0 = time.perf_counter()
    gt_path = out / "gt.csv"
    gt, ref, qry = build_ground_truth(traverses[0], traverses[1], gt_path, progress=progress)
    q_traverse, r_traverse = qry.spec.traverse(), ref.spec.traverse()
    truth = truth_table(gt, q_traverse, r_traverse, qry.origin_us, ref.origin_us)
    truth_path = write_ground_truth(truth, out / "gt_truth.csv")
    accuracy = ground_truth_accuracy(gt, q_traverse, r_traverse, qry.origin_us, ref.origin_us)
    if opts.plots and len(gt) >= 2:
        (out / "plots").mkdir(exist_ok=True)
        plot_comparison(compare_ground_truth(gt, truth), out / "plots" / "gt_vs_truth.png",
                        labels=("landmarks", "simulator truth"))
    timings["ground_truth"] = time.perf_counter() - t0
    for t in (ref, qry):
        stops = ", ".join(f"{(p.start_us - t.origin_us) / 1e6:.1f}–"
                          f"{(p.end_us - t.origin_us) / 1e6:.1f} s" for p in t.stationary)
        say(f"      {t.spec.name}: stops ({t.stationary_source}) {stops or 'none'}")
    say(f"      {len(gt)} places -> {gt_path.name}; against the simulator's truth: median "
        f"{accuracy.median_s:.2f} s / {accuracy.median_m:.2f} m, worst {accuracy.worst_s:.2f} s"
        f" / {accuracy.worst_m:.2f} m ({truth_path.name})")
    if len(gt) < 2:
        raise DemoError(f"the ground truth has only {len(gt)} place(s); lengthen the route "
                        "(--route-m) or mark landmarks closer together (--landmark-spacing-m)")

    say("[6/6] benchmark: the paper's nine window sets (N0.1 N0.3 N0.6 N0.8, T44 T66 T88 "
        "T120 T140 ms), highpass reconstruction, SAD descriptors, ensembles, APS frames")
    t0 = time.perf_counter()
    config_path = write_eval_config(out / "eval.yaml", ref, qry, gt_path)
    result, files = run_benchmark(config_path, out / "eval", plots=opts.plots,
                                  progress=progress)
    timings["benchmark"] = time.perf_counter() - t0
    pair = result.pairs[0]
    table = results_table(result)
    ensemble = compare_ensemble(pair, result.config.tolerance_places)
    timings["total"] = time.perf_counter() - t_all
    md, js = write_demo_report(
        out, options=opts.to_dict(), traverses=[ref.to_dict(), qry.to_dict()],
        ground_truth={"file": gt_path.name, "truth_file": truth_path.name, "places": len(gt),
                      "accuracy": accuracy.to_dict(),
                      "stationary": opts.stationary},
        result=result, table=table, ensemble=ensemble, eval_report=files, timings=timings)
    return DemoResult(opts, ref, qry, gt, gt_path, truth_path, accuracy, config_path, result,
                      files, ensemble, table, md, js, timings)

