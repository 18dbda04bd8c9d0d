"""Ground truth for VPR benchmarks: landmark files, stationary periods, interpolation, GPS.

The pieces (DESIGN §7):

* **Landmark files** (:func:`read_landmarks`, :func:`write_landmarks`): the landmarks
  an annotator marked in one traverse, tied to that traverse's recording by its identity
  (:class:`RecordingIdentity`).  Problems are reported with their row
  (:class:`LandmarkFileError`, :func:`find_problems`).
* **Stationary periods** (:func:`detect_stationary`): when the vehicle stood still, from
  events, IMU and GPS speed, or as marked in the landmark file.
* **Interpolation** (:class:`LandmarkMap`, :func:`interpolate_landmarks`): matched
  landmarks define a piecewise-linear map in moving time, sampled every Δt = 1 s of moving
  query time; :func:`preview_reference_time` evaluates it for annotation tools.
* **GPS** (:func:`read_nmea`, :func:`gps_ground_truth`): NMEA fixes and windowed,
  forward-only nearest-fix matching.
* **Tables** (:class:`GroundTruth`, :func:`read_ground_truth`, :func:`write_ground_truth`)
  and their comparison (:func:`compare_ground_truth`).
"""

from evpr_dataset.groundtruth.compare import Comparison, compare_ground_truth, plot_comparison
from evpr_dataset.groundtruth.geo import haversine_m
from evpr_dataset.groundtruth.gps import GpsMatchParams, gps_ground_truth
from evpr_dataset.groundtruth.identity import (
    RecordingIdentity,
    file_sha256,
    identity_mismatches,
    recording_identity,
)
from evpr_dataset.groundtruth.interpolate import (
    Interval,
    LandmarkMap,
    MovingClock,
    interpolate_landmarks,
    match_problems,
    preview_reference_time,
)
from evpr_dataset.groundtruth.landmarks import (
    CSV_COLUMNS,
    Landmark,
    LandmarkFile,
    LandmarkFileError,
    LandmarkProblem,
    StationaryPeriod,
    find_problems,
    landmark_template,
    parse_landmarks_csv,
    parse_landmarks_json,
    read_landmarks,
    render_landmarks_csv,
    validate_landmarks,
    write_landmarks,
)
from evpr_dataset.groundtruth.nmea import GpsTrack, NmeaReport, parse_nmea, read_nmea
from evpr_dataset.groundtruth.stationary import (
    StationaryParams,
    StationaryReport,
    detect_stationary,
    merge_periods,
)
from evpr_dataset.groundtruth.table import (
    GroundTruth,
    ground_truth_from_document,
    read_ground_truth,
    write_ground_truth,
)
from evpr_dataset.groundtruth.workflow import (
    STATIONARY_MODES,
    CheckResult,
    Traverse,
    check_files,
    landmark_ground_truth,
    load_traverse,
    pair_problems,
)

__all__ = [
    "CSV_COLUMNS",
    "STATIONARY_MODES",
    "CheckResult",
    "Comparison",
    "GpsMatchParams",
    "GpsTrack",
    "GroundTruth",
    "Interval",
    "Landmark",
    "LandmarkFile",
    "LandmarkFileError",
    "LandmarkMap",
    "LandmarkProblem",
    "MovingClock",
    "NmeaReport",
    "RecordingIdentity",
    "StationaryParams",
    "StationaryPeriod",
    "StationaryReport",
    "Traverse",
    "check_files",
    "compare_ground_truth",
    "detect_stationary",
    "file_sha256",
    "find_problems",
    "gps_ground_truth",
    "ground_truth_from_document",
    "haversine_m",
    "identity_mismatches",
    "interpolate_landmarks",
    "landmark_ground_truth",
    "landmark_template",
    "load_traverse",
    "match_problems",
    "merge_periods",
    "pair_problems",
    "parse_landmarks_csv",
    "parse_landmarks_json",
    "parse_nmea",
    "plot_comparison",
    "preview_reference_time",
    "read_ground_truth",
    "read_landmarks",
    "read_nmea",
    "recording_identity",
    "render_landmarks_csv",
    "validate_landmarks",
    "write_ground_truth",
    "write_landmarks",
]
