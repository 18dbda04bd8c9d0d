"""Prepare Brisbane-Event-VPR as its authors did: import, clean, GPS ground truth.

:func:`prepare_dataset` (``evpr-dataset dataset prepare``) turns the files ``dataset
fetch`` downloaded into recordings and ground-truth tables.  Per traverse, each step
naming its source in the report:

1. **import** the bag with the numpy fast path (:func:`~evpr_dataset.importers.import_bag`),
   handling the bags' quirks explicitly: events stamped before ROS time
   :data:`MIN_EVENT_TIME_S` (20 s) are dropped — the published post-processing drops
   "events before ROS time 20 s"; the facts do not say more, and this reads it as
   absolute ROS time, the clock of a camera not yet synchronised to the host (as with
   the frames below); ``drop_first_s`` offers the other reading, seconds after the first
   event — frames whose ``header.stamp.secs`` is below 100 (the same unsynchronised
   clock) and frames of another shape than the sensor are dropped; frames keep the
   bag's encoding (``bgr8``/``rgb8``); every drop is counted;
2. **hot pixels**: the events of the pixels listed in the published
   ``*_hot_pixels.txt`` are removed;
3. **bursts**, as the authors did: 500 µs bins from the first event, a bin whose count
   is greater than mean + 5·std of all bins is a burst and all its events go
   (:mod:`evpr_dataset.cleaning`, the DESIGN §6 rule);
4. **GPS**: the NMEA log read by the published rules
   (:mod:`~evpr_dataset.groundtruth.fischer_gps`), fix times + ``video_beginning`` from
   the chosen offset table; a log less than half of whose fixes fall inside the bag's
   time span does not belong to it (wrong file or offset) and is refused.

Before any work, every selected traverse's files are checked: present, matching the
catalog's md5 where one is published (remembered by size and modification time in the
sidecar ``dataset fetch`` keeps, so only new files are read), the NMEA log covering its
bag.  Then, for the catalog's reference against each prepared query, the published windowed
matching gives a ground-truth table; places whose query or reference time lies outside
its prepared recording are dropped (counted).

Output layout (a contract the ``fischer2020`` evaluation reads)::

    DIR/prepared/<traverse>.mcap               imported + cleaned events, frames, IMU
    DIR/prepared/gt/<reference>__<query>.csv   GroundTruth CSV (method gps), one a pair
    DIR/prepared/prepare_report.json           inputs (md5, size), steps, counts, offsets

(:func:`pair_ground_truth` adds ``gt/<reference>__<query>.csv`` for other pairs.)

Every file appears complete or not at all (staged and renamed).  A traverse whose inputs
(name, size, modification time) and settings match the report is skipped, so an
interrupted run resumes; an output that exists for other inputs is kept unless
``overwrite``.  The offset table changes only the ground truth, which is then redone.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evpr_dataset.atomic import atomic_write_text, write_problem
from evpr_dataset.cleaning import CleanOptions, clean_recording
from evpr_dataset.datasets.catalog import Catalog, TraverseEntry, load_catalog
from evpr_dataset.datasets.download import Md5Cache
from evpr_dataset.errors import EvprError
from evpr_dataset.groundtruth import fischer_gps
from evpr_dataset.groundtruth.identity import format_utc, recording_identity
from evpr_dataset.groundtruth.table import GroundTruth, write_ground_truth

REPORT_FORMAT = "evpr-prepare-report"
REPORT_VERSION = 1
MIN_EVENT_TIME_S = 20
BURST_BIN_US = 500
BURST_K = 5.0
MIN_COVERED = 0.5
"""Least share of a log's kept fixes that must fall inside its bag's time span."""
IMPORT_SOURCE = ("evpr_dataset.importers.import_bag, numpy fast path over "
                 "dvs_msgs/EventArray; events and IMU samples before ROS time 20 s dropped "
                 "(the published post-processing, read as absolute ROS time); frames with "
                 "header.stamp.secs < 100 or of another shape dropped; frames kept in the "
                 "bag's encoding")
BURST_SOURCE = ("Brisbane-Event-VPR post-processing as published: 500 µs bins, a bin with "
                "count > mean + 5·std of all bins is a burst (evpr_dataset.cleaning)")


class PrepareError(EvprError):
    """A dataset that cannot be prepared: missing files, bad names, logs that do not fit."""


@dataclass
class PrepareReport:
    """What :func:`prepare_dataset` did (also ``DIR/prepared/prepare_report.json``).

    ``traverses`` maps each prepared traverse to its record (inputs, output, steps),
    ``ground_truth`` each ``<reference>__<query>`` pair to its table's record; ``skipped``
    names the traverses found already prepared; ``wall_s`` is this run's duration.
    """

    path: Path
    dataset: str
    catalog: str
    offset_table: str
    offset_table_source: str
    settings: dict[str, Any]
    traverses: dict[str, dict[str, Any]] = field(default_factory=dict)
    ground_truth: dict[str, dict[str, Any]] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    offsets_s: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """Return the JSON document."""
        return {"format": REPORT_FORMAT, "format_version": REPORT_VERSION,
                "dataset": self.dataset, "catalog": self.catalog,
                "offset_table": self.offset_table,
                "offset_table_source": self.offset_table_source,
                "video_beginning_s": self.offsets_s, "settings": self.settings,
                "traverses": self.traverses, "ground_truth": self.ground_truth,
                "skipped": self.skipped, "wall_s": round(self.wall_s, 3)}


def prepared_dir(data_dir: str | os.PathLike[str]) -> Path:
    """``DIR/prepared``, where the outputs go."""
    return Path(data_dir) / "prepared"


def ground_truth_path(data_dir: str | os.PathLike[str], reference: str, query: str) -> Path:
    """``DIR/prepared/gt/<reference>__<query>.csv``."""
    return prepared_dir(data_dir) / "gt" / f"{reference}__{query}.csv"


def _md5(path: Path) -> str:
    digest = hashlib.md5(usedforsecurity=False)
    with path.open("rb") as fh:
        while block := fh.read(1 << 22):
            digest.update(block)
    return digest.hexdigest()


def _stat(path: Path) -> dict[str, Any]:
    st = path.stat()
    return {"name": path.name, "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def _bag_span_us(bag: Path) -> tuple[int, int]:
    """Return the bag's receive-time span from its index (no message is read)."""
    from rosbags.rosbag1 import Reader

    try:
        with Reader(bag) as reader:
            return reader.start_time // 1000, reader.end_time // 1000
    except Exception as exc:  # rosbags raises several unrelated types for a bad file
        raise PrepareError(f"{bag} cannot be read as a ROS 1 bag ({exc}); fetch it again "
                           "(`evpr-dataset dataset fetch`)") from None


def _span(a_us: int, b_us: int) -> str:
    return f"{format_utc(a_us)} to {format_utc(b_us)}"


@dataclass
class _Inputs:
    """One traverse's input files, offset and GPS fixes, checked before any work."""

    entry: TraverseEntry
    bag: Path
    nmea: Path
    hot_pixels: Path
    offset_s: float
    fixes: fischer_gps.FischerFixes
    bag_span_us: tuple[int, int]

    def identity(self, settings: dict[str, Any]) -> dict[str, Any]:
        """Return what must be unchanged for a prepared traverse to be skipped."""
        return {"bag": _stat(self.bag), "nmea": _stat(self.nmea),
                "hot_pixels": _stat(self.hot_pixels), "settings": settings}


def _md5_of(path: Path, cache: Md5Cache) -> str:
    """Return the file's md5, remembered as ``dataset fetch`` does (by size and mtime)."""
    md5 = cache.get(path)
    if md5 is None:
        md5 = _md5(path)
        cache.put(path, md5)
    return md5


def _check_inputs(data_dir: Path, catalog: Catalog, name: str, table: str,
                  cache: Md5Cache) -> _Inputs:
    entry = catalog.traverse(name)
    kinds = {entry.bag.name: "bag", entry.nmea.name: "NMEA log",
             entry.hot_pixels.name: "hot-pixel list"}
    for f in entry.files():
        path = data_dir / f.name
        if not path.is_file():
            raise PrepareError(
                f"{path} is missing ({name}'s {kinds[f.name]}); download the dataset first: "
                f"evpr-dataset dataset fetch {catalog.name} {data_dir}")
        if f.md5 is not None and _md5_of(path, cache) != f.md5:
            raise PrepareError(
                f"{path} does not match its published md5 ({f.md5}, {catalog.source}); "
                f"fetch it again: evpr-dataset dataset fetch {catalog.name} {data_dir}")
    offset_s = entry.offset_s(table)
    bag, nmea = data_dir / entry.bag.name, data_dir / entry.nmea.name
    fixes = fischer_gps.read_fischer_gps(nmea)
    span = _bag_span_us(bag)
    t = fixes.event_times_us(offset_s)
    inside = int(np.count_nonzero((t >= span[0]) & (t <= span[1])))
    if inside < MIN_COVERED * t.size:
        raise PrepareError(
            f"{nmea} does not cover {bag.name}: its fixes + video_beginning "
            f"({table}) span {_span(int(t[0]), int(t[-1]))} but the bag spans "
            f"{_span(*span)} ({inside} of {t.size} fixes inside); check the file and "
            "the offset table (--offsets)")
    return _Inputs(entry, bag, nmea, data_dir / entry.hot_pixels.name, offset_s, fixes, span)


def _load_report(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text("utf-8"))
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) and doc.get("format") == REPORT_FORMAT else {}


def _prepare_traverse(inp: _Inputs, out: Path, work: Path, settings: dict[str, Any],
                      progress: bool | None, cache: Md5Cache) -> dict[str, Any]:
    """Import and clean one traverse into ``out`` (in the work folder); return its record."""
    from evpr_dataset.importers import import_bag

    imported = work / f"{inp.entry.name}.imported.mcap"
    report = import_bag(inp.bag, imported, min_event_time_us=MIN_EVENT_TIME_S * 1_000_000,
                        frame_quirks="drop", color_filter=settings["color_filter"],
                        overwrite=True, show_progress=progress is not False)
    options = CleanOptions(hot_pixels_file=str(inp.hot_pixels), bursts=True,
                           burst_bin_us=BURST_BIN_US, burst_k=BURST_K,
                           drop_first_us=round(settings["drop_first_s"] * 1e6))
    cleaned = clean_recording(imported, out, options, overwrite=True, progress=progress)
    imported.unlink(missing_ok=True)
    fx = inp.fixes
    hot = cleaned.hot_pixels
    return {
        "inputs": {k: {**_stat(p), "md5": _md5_of(p, cache)} for k, p in (
            ("bag", inp.bag), ("nmea", inp.nmea), ("hot_pixels", inp.hot_pixels))},
        "identity": inp.identity(settings),
        "output": {"path": f"prepared/{out.name}", "size": out.stat().st_size},
        "bag_span_us": list(inp.bag_span_us),
        "steps": [
            {"step": "import", "source": IMPORT_SOURCE, "events": report.events,
             "frames": report.frames, "imu_samples": report.imu_samples,
             "camera_info": report.camera_info, "dropped": report.dropped,
             "frame_encodings": "as in the bag", "notes": list(report.notes)},
            {"step": "hot_pixels", "source": f"published hot-pixel list {inp.hot_pixels.name}",
             "pixels": len(hot), "removed_events": cleaned.removed["hot_pixels"]},
            {"step": "bursts", "source": BURST_SOURCE, "bin_us": BURST_BIN_US, "k": BURST_K,
             "bursts": len(cleaned.bursts), "removed_events": cleaned.removed["bursts"]},
            *([{"step": "first_seconds", "source": "drop_first_s (seconds after the first "
                "event)", "seconds": settings["drop_first_s"],
                "removed_events": cleaned.removed["first_seconds"]}]
              if settings["drop_first_s"] else []),
            {"step": "gps", "source": fischer_gps.SOURCE, "nmea": inp.nmea.name,
             "lines": fx.lines, "fixes_kept": len(fx), "skipped": fx.skipped or {}},
        ],
        "events_out": cleaned.events_out,
    }


def _ground_truth(data_dir: Path, catalog: Catalog, reference: str, query: str,
                  table: str) -> dict[str, Any]:
    prep = prepared_dir(data_dir)
    fixes = {n: fischer_gps.read_fischer_gps(data_dir / catalog.traverse(n).nmea.name)
             for n in (reference, query)}
    ids = {n: recording_identity(prep / f"{n}.mcap") for n in (reference, query)}
    gt = fischer_gps.fischer_ground_truth(
        fixes[reference], fixes[query],
        reference_offset_s=catalog.traverse(reference).offset_s(table),
        query_offset_s=catalog.traverse(query).offset_s(table),
        reference_identity=ids[reference], query_identity=ids[query],
        params={"reference": reference, "query": query, "offset_table": table})

    def inside(t: np.ndarray[Any, Any], name: str) -> np.ndarray[Any, Any]:
        end = ids[name].end_us
        return np.asarray((t >= ids[name].start_us) & (t <= (end if end is not None else t.max())))

    keep = inside(gt.query_t_us, query) & inside(gt.reference_t_us, reference)
    if not keep.any():
        raise PrepareError(
            f"no GPS place of {query} against {reference} lies inside both recordings; "
            "check the offset table (--offsets)")
    kept = GroundTruth(
        place=np.arange(int(keep.sum()), dtype=np.int64), query_t_us=gt.query_t_us[keep],
        reference_t_us=gt.reference_t_us[keep], query_lat=gt.query_lat[keep],
        query_lon=gt.query_lon[keep], reference_lat=gt.reference_lat[keep],
        reference_lon=gt.reference_lon[keep], dist_m=gt.dist_m[keep], method="gps",
        query=gt.query, reference=gt.reference,
        params={**gt.params, "query_fix": np.flatnonzero(keep).tolist()})
    path = write_ground_truth(kept, ground_truth_path(data_dir, reference, query))
    return {"path": str(path.relative_to(data_dir)), "places": len(kept),
            "dropped_outside_recordings": int(np.count_nonzero(~keep)),
            "source": fischer_gps.SOURCE,
            "median_dist_m": float(np.median(kept.dist_m))}


def prepare_dataset(
    data_dir: str | os.PathLike[str], catalog: Catalog | str | os.PathLike[str] =
    "brisbane-event-vpr", traverses: Sequence[str] | None = None,
    offset_table: str | None = None, *, overwrite: bool = False, drop_first_s: float = 0.0,
    progress: bool | None = None,
) -> PrepareReport:
    """Prepare the fetched dataset in ``data_dir`` (see the module notes for the steps).

    Args:
        data_dir: the folder ``dataset fetch`` filled.
        catalog: a :class:`Catalog`, a packaged dataset's name or a catalog file.
        traverses: the traverses to prepare (default: all of the catalog's).
        offset_table: the ``video_beginning`` table (default: the catalog's default).
        overwrite: prepare again even what is prepared, and replace outputs made from
            other inputs.
        drop_first_s: also drop the events of the first seconds after each bag's first
            event (the other reading of "before ROS time 20 s"; default none).
        progress: show progress (see :mod:`evpr_dataset.progress`).

    Raises:
        PrepareError: a missing file (run ``dataset fetch``), an NMEA log that does not
            cover its bag, an output made from other inputs (without ``overwrite``).
        CatalogError: a traverse or an offset table the catalog does not have.

    """
    started = time.monotonic()
    cat = catalog if isinstance(catalog, Catalog) else load_catalog(catalog)
    table = cat.offset_table(offset_table)
    data = Path(data_dir)
    if not data.is_dir():
        raise PrepareError(f"{data} is not a folder; fetch the dataset into it first: "
                           f"evpr-dataset dataset fetch {cat.name} {data}")
    names = list(cat.traverses) if traverses is None else list(dict.fromkeys(traverses))
    for n in names:
        cat.traverse(n)
    settings = {"min_event_time_s": MIN_EVENT_TIME_S, "frame_quirks": "drop",
                "burst_bin_us": BURST_BIN_US, "burst_k": BURST_K,
                "drop_first_s": float(drop_first_s), "gps_rules": fischer_gps.RULES,
                # The camera's colour filter (the catalog's), for colour reconstruction.
                "color_filter": cat.color_filter}
    # Every input is checked before any work, so a bad one leaves nothing behind.
    cache = Md5Cache(data)
    inputs = {n: _check_inputs(data, cat, n, table, cache) for n in names}
    prep = prepared_dir(data)
    report_path = prep / "prepare_report.json"
    old = _load_report(report_path)
    old_gt = dict(old.get("ground_truth", {}))
    if old_gt and old.get("offset_table") != table:
        # Another offset table moves every place: the old tables go and are redone.
        for rec in old_gt.values():
            (data / str(rec.get("path", ""))).unlink(missing_ok=True)
        old_gt = {}
    report = PrepareReport(report_path, cat.name, cat.source, table, cat.offset_tables[table],
                           settings, dict(old.get("traverses", {})), old_gt)
    todo = []
    for n, inp in inputs.items():
        out = prep / f"{n}.mcap"
        rec = report.traverses.get(n) or {}
        same = (rec.get("identity") == inp.identity(settings) and out.is_file()
                and out.stat().st_size == rec.get("output", {}).get("size"))
        if same and not overwrite:
            report.skipped.append(n)
        elif out.exists() and not overwrite:
            raise PrepareError(
                f"{out} exists but was not prepared from the inputs in {data} with these "
                "settings; pass --overwrite to prepare it again")
        else:
            todo.append(n)
    try:
        _run(report, inputs, todo, data, cat, table, progress)
        report.offsets_s = {n: cat.traverse(n).offset_s(table) for n in report.traverses}
        report.wall_s = time.monotonic() - started
        _write_report(report)
    except OSError as exc:  # a folder that cannot be written, a full disk
        raise PrepareError(write_problem(exc.filename or report.path, exc)) from None
    return report


def _run(report: PrepareReport, inputs: dict[str, _Inputs], todo: list[str], data: Path,
         cat: Catalog, table: str, progress: bool | None) -> None:
    """Prepare the traverses in ``todo``, then every ground truth that changed."""
    prep = report.path.parent
    (prep / "gt").mkdir(parents=True, exist_ok=True)
    work = prep / ".work"
    shutil.rmtree(work, ignore_errors=True)  # what an interrupted run left
    work.mkdir()
    try:
        for n in todo:
            report.traverses.pop(n, None)
            new, out = work / f"{n}.mcap", prep / f"{n}.mcap"
            report.traverses[n] = _prepare_traverse(inputs[n], new, work, report.settings,
                                                    progress, Md5Cache(data))
            # The report lists the traverse before its recording takes its place: a run
            # killed in between finds the recording missing and prepares it again.
            out.unlink(missing_ok=True)
            _write_report(report)
            os.replace(new, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    done = report.traverses
    if cat.reference in done:
        for q in cat.queries:
            key = f"{cat.reference}__{q}"
            if q in done and (cat.reference in todo or q in todo
                              or key not in report.ground_truth
                              or not (data / report.ground_truth[key]["path"]).is_file()):
                report.ground_truth[key] = _ground_truth(data, cat, cat.reference, q, table)


def _write_report(report: PrepareReport) -> None:
    atomic_write_text(report.path, json.dumps(report.to_dict(), indent=1) + "\n")


def pair_ground_truth(
    data_dir: str | os.PathLike[str], catalog: Catalog | str | os.PathLike[str],
    reference: str, query: str, *, offset_table: str | None = None,
) -> Path:
    """Build the ground truth of any prepared (reference, query) pair; return its path.

    :func:`prepare_dataset` builds the catalog's reference against each query; this
    builds another pair of prepared traverses (the public notebook's sunset2 reference
    against the sunset1 query, say) by the same rules, at
    ``DIR/prepared/gt/<reference>__<query>.csv``, and lists it in the report, so that a
    later preparation with another offset table removes it with the others.

    Raises :class:`PrepareError` when a traverse is not prepared, or was prepared with
    another offset table (run ``dataset prepare`` with ``--offsets`` first).
    """
    cat = catalog if isinstance(catalog, Catalog) else load_catalog(catalog)
    table = cat.offset_table(offset_table)
    data = Path(data_dir)
    path = prepared_dir(data) / "prepare_report.json"
    doc = _load_report(path)
    for name in (reference, query):
        cat.traverse(name)
        if name not in doc.get("traverses", {}) or not (
                prepared_dir(data) / f"{name}.mcap").is_file():
            raise PrepareError(f"{name} is not prepared in {prepared_dir(data)}; run "
                               f"`evpr-dataset dataset prepare {cat.name} {data}` first")
    if doc.get("offset_table") != table:
        raise PrepareError(
            f"{prepared_dir(data)} was prepared with the offset table "
            f"{doc.get('offset_table')!r}, not {table!r}; run `evpr-dataset dataset prepare "
            f"{cat.name} {data} --offsets {table}` first")
    try:
        rec = _ground_truth(data, cat, reference, query, table)
        doc.setdefault("ground_truth", {})[f"{reference}__{query}"] = rec
        atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    except OSError as exc:
        raise PrepareError(write_problem(exc.filename or path, exc)) from None
    return data / str(rec["path"])

