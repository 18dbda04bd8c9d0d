"""The whole toolkit on a simulated DAVIS346, in one call: ``evpr-dataset demo``.

:func:`run_demo` drives two traverses of one procedural route (:mod:`evpr_dataset.sim`)
at two times of day and runs every stage a field team, an annotator and a benchmark user
would run on real data, each through the project's own library code:

1. **record** — each traverse streams from the mocked camera
   (``mock://?scene=route&...``, :mod:`evpr_dataset.mock`) through the real driver into
   an MCAP recording, exactly as ``evpr-dataset record`` does it
   (:func:`evpr_dataset.davis.capture`);
2. **clean** — hot pixels and bursts are removed (:func:`evpr_dataset.cleaning.clean_recording`);
3. **landmarks** — a simulated annotator marks the route's landmarks in each traverse
   (the true passing times plus reaction-time jitter) and the marks are written as
   landmark files (:func:`evpr_dataset.groundtruth.write_landmarks`);
4. **ground truth** — the landmarks are interpolated in moving time, with the stops
   detected from the recordings (:func:`evpr_dataset.groundtruth.landmark_ground_truth`),
   and the table is scored against the simulator's exact truth (:mod:`.truth`);
5. **benchmark** — the ensemble of temporal windows with the paper's nine window sets
   (:func:`evpr_dataset.vpr.evaluate.evaluate`), its report and plots;
6. **report** — ``demo.md`` and ``demo.json`` saying what each stage did and how the
   mean ensemble compared with the best single window set.

Example::

    from evpr_dataset.demo import DemoOptions, run_demo

    result = run_demo(DemoOptions(out_dir="demo-out", route_m=300), log=print)
    print(result.ensemble.sentence)

Nothing in the benchmark knows the data is simulated: the numbers are whatever the
pipeline measures.
"""

from evpr_dataset.demo.pipeline import (
    DEFAULT_CONDITIONS,
    DEFAULT_LANDMARK_SPACING_M,
    DEFAULT_ROUTE_M,
    QUICK_ROUTE_M,
    STATIONARY_MODES,
    DemoOptions,
    DemoOutputExistsError,
    DemoResult,
    RecordedTraverse,
    TraverseSpec,
    run_demo,
    simulated_landmarks,
    traverse_specs,
)
from evpr_dataset.demo.report import EnsembleComparison, compare_ensemble
from evpr_dataset.demo.truth import (
    SIMULATION_METADATA,
    GroundTruthAccuracy,
    TruthError,
    ground_truth_accuracy,
    simulated_traverse,
    truth_table,
)
from evpr_dataset.errors import DemoConfigError, DemoError

__all__ = [
    "DEFAULT_CONDITIONS",
    "DEFAULT_LANDMARK_SPACING_M",
    "DEFAULT_ROUTE_M",
    "QUICK_ROUTE_M",
    "SIMULATION_METADATA",
    "STATIONARY_MODES",
    "DemoConfigError",
    "DemoError",
    "DemoOptions",
    "DemoOutputExistsError",
    "DemoResult",
    "EnsembleComparison",
    "GroundTruthAccuracy",
    "RecordedTraverse",
    "TraverseSpec",
    "TruthError",
    "compare_ensemble",
    "ground_truth_accuracy",
    "run_demo",
    "simulated_landmarks",
    "simulated_traverse",
    "traverse_specs",
    "truth_table",
]
