"""``evpr-dataset gt``: landmark files, stationary periods, ground-truth tables, GPS."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import Any

import click

from evpr_dataset.cli.params import RECORDING
from evpr_dataset.errors import AnnotationError, AnnotationExistsError
from evpr_dataset.gps.recorded import is_recording, recorded_track
from evpr_dataset.groundtruth import (
    STATIONARY_MODES,
    GpsMatchParams,
    GpsTrack,
    RecordingIdentity,
    StationaryParams,
    Traverse,
    check_files,
    compare_ground_truth,
    detect_stationary,
    gps_ground_truth,
    landmark_ground_truth,
    landmark_template,
    load_traverse,
    plot_comparison,
    read_ground_truth,
    read_nmea,
    recording_identity,
    write_ground_truth,
    write_landmarks,
)
from evpr_dataset.groundtruth.stationary import SIGNALS

_FILE = click.Path(exists=True, dir_okay=False, path_type=Path)
_OUT = click.Path(dir_okay=False, path_type=Path)
_DATE = click.DateTime(formats=["%Y-%m-%d"])


def _echo_json(data: Any) -> None:
    click.echo(json.dumps(data, indent=2, sort_keys=True, default=str))


def _gps(path: Path | None, offset_s: float, first_fix_us: int | None,
         date: _dt.datetime | None) -> GpsTrack | None:
    if path is None:
        return None
    track, _report = read_nmea(path, offset_s=offset_s, first_fix_us=first_fix_us,
                               date=None if date is None else date.date())
    return track


def _plot_path(ctx: click.Context, param: click.Parameter, value: Path | None) -> Path | None:
    """Refuse an image suffix matplotlib cannot write before any work (it would raise)."""
    if value is None or not value.suffix:
        return value
    from matplotlib.backend_bases import FigureCanvasBase

    if value.suffix.lower().lstrip(".") not in FigureCanvasBase.get_supported_filetypes():
        raise click.BadParameter(f"{value}: cannot write a '{value.suffix}' image; name the "
                                 "file .png (or .pdf, .svg)")
    return value


def _check_output(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise AnnotationExistsError(path)


@click.group("gt")
def gt() -> None:
    """Ground truth: landmark files, stationary periods, interpolation and GPS.

    Annotators mark the same landmarks in two traverses (`gt template` makes the file);
    `gt interpolate` turns them into one place per second of moving query time,
    `gt from-gps` matches GPS fixes instead, `gt compare` finds where the two disagree
    and `gt check` finds mistakes in the files.
    """


@gt.command("template")
@click.argument("recording", type=RECORDING)
@click.option("-o", "--output", required=True, type=_OUT,
              help="Landmark file to create (.csv for people, .json).")
@click.option("--traverse", default="", help="Name of the traverse, e.g. sunset1.")
@click.option("--annotator", default="", help="Who annotates it.")
@click.option("--hash", "with_hash", is_flag=True,
              help="Pin the recording's SHA-256 too (then a cleaned copy no longer matches).")
@click.option("--overwrite", is_flag=True, help="Replace an existing file.")
def template_cmd(recording: Path, output: Path, traverse: str, annotator: str,
                 with_hash: bool, overwrite: bool) -> None:
    """Create an empty landmark file for RECORDING, its identity filled in."""
    ident = recording_identity(recording, with_hash=with_hash)
    _check_output(output, overwrite)
    write_landmarks(landmark_template(ident, traverse=traverse, annotator=annotator), output)
    click.echo(f"wrote {output} for {ident.describe()}")


def _describe_traverse(name: str, tr: Traverse) -> str:
    periods = ", ".join(
        f"{tr.landmarks.relative_s(p.start_us):.1f}–{tr.landmarks.relative_s(p.end_us):.1f} s"
        for p in tr.stationary)
    total = sum(p.duration_us for p in tr.stationary) / 1e6
    return (f"{name:9s} {tr.landmarks.source}: {len(tr.landmarks.landmarks)} landmarks; "
            f"stationary ({tr.stationary_source}) {len(tr.stationary)} period(s), {total:.1f} s"
            + (f": {periods}" if periods else ""))


@gt.command("interpolate")
@click.option("--query", "query_path", required=True, type=_FILE, help="Query landmark file.")
@click.option("--reference", "reference_path", required=True, type=_FILE,
              help="Reference landmark file.")
@click.option("--query-recording", type=RECORDING,
              help="Query recording: identity and range check, stop detection.")
@click.option("--reference-recording", type=RECORDING, help="Reference recording (same uses).")
@click.option("--query-nmea", type=_FILE, help="Query GPS log, for stop detection by speed.")
@click.option("--reference-nmea", type=_FILE, help="Reference GPS log (same use).")
@click.option("--query-gps-offset-s", type=float, default=0.0, show_default=True,
              help="Query recording time minus GPS time, s.")
@click.option("--reference-gps-offset-s", type=float, default=0.0, show_default=True,
              help="Reference recording time minus GPS time, s.")
@click.option("--date", type=_DATE, help="UTC date for GPS logs without RMC sentences.")
@click.option("--dt-s", type=click.FloatRange(min=1e-6), default=1.0, show_default=True,
              help="Place spacing in moving query time, s.")
@click.option("--stationary", type=click.Choice(STATIONARY_MODES), default="auto",
              show_default=True,
              help="Stops to cut out: the file's if it lists any, else detected (auto); "
                   "file, detect, both or none.")
@click.option("--allow-unmatched", is_flag=True,
              help="Ignore landmarks marked in only one file instead of failing.")
@click.option("-o", "--output", required=True, type=_OUT, help="Table to write (.csv or .json).")
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary.")
def interpolate_cmd(query_path: Path, reference_path: Path, query_recording: Path | None,
                    reference_recording: Path | None, query_nmea: Path | None,
                    reference_nmea: Path | None, query_gps_offset_s: float,
                    reference_gps_offset_s: float, date: _dt.datetime | None, dt_s: float,
                    stationary: str, allow_unmatched: bool, output: Path, overwrite: bool,
                    as_json: bool) -> None:
    """Interpolate matched landmarks to one place every DT_S of moving query time."""
    _check_output(output, overwrite)
    query = load_traverse(query_path, recording=query_recording, stationary=stationary,
                          gps=_gps(query_nmea, query_gps_offset_s, None, date))
    reference = load_traverse(reference_path, recording=reference_recording,
                              stationary=stationary,
                              gps=_gps(reference_nmea, reference_gps_offset_s, None, date))
    table, lmap = landmark_ground_truth(query, reference, dt_s=dt_s,
                                        allow_unmatched=allow_unmatched)
    write_ground_truth(table, output)
    warnings = [str(p) for p in lmap.problems()]
    if as_json:
        _echo_json({"output": str(output), "places": len(table), **table.params,
                    "warnings": warnings})
        return
    click.echo(_describe_traverse("query", query))
    click.echo(_describe_traverse("reference", reference))
    p = table.params
    click.echo(f"matched   {p['matched_landmarks']} landmarks ({p['first_landmark']} … "
               f"{p['last_landmark']}); moving time query {p['query_moving_s']:.1f} s, "
               f"reference {p['reference_moving_s']:.1f} s")
    for name in ("unmatched_query", "unmatched_reference"):
        if p[name]:
            click.echo(f"ignored   {name.replace('_', ' ')}: {', '.join(p[name])}")
    for w in warnings:
        click.echo(f"warning: {w}", err=True)
    click.echo(f"wrote {output}: {len(table)} places every {dt_s:g} s of moving query time")


@gt.command("from-gps")
@click.option("--query", "query_nmea", required=True, type=RECORDING,
              help="Query NMEA log, or a recording made with record --gps (a "
                   "split set's folder too).")
@click.option("--reference", "reference_nmea", required=True, type=RECORDING,
              help="Reference NMEA log, or a recording made with record --gps (a "
                   "split set's folder too).")
@click.option("--query-offset-s", type=float, default=0.0, show_default=True,
              help="Query recording time minus GPS (UTC) time, s.")
@click.option("--reference-offset-s", type=float, default=0.0, show_default=True,
              help="Reference recording time minus GPS (UTC) time, s.")
@click.option("--query-first-fix-us", type=int,
              help="Instead of the offset: query recording time of the log's first epoch, µs "
                   "(Brisbane-Event-VPR's video_beginning).")
@click.option("--reference-first-fix-us", type=int, help="The same for the reference.")
@click.option("--date", type=_DATE, help="UTC date for logs without RMC sentences.")
@click.option("--query-recording", type=RECORDING, help="Cut the query fixes to this recording.")
@click.option("--reference-recording", type=RECORDING,
              help="Cut the reference fixes to this recording.")
@click.option("--window-fixes", type=click.IntRange(min=1), default=GpsMatchParams.window_fixes,
              show_default=True,
              help="Forward search window, reference fixes.")
@click.option("--initial-fraction", type=click.FloatRange(0, 1, min_open=True),
              default=GpsMatchParams.initial_fraction,
              show_default=True, help="Share of the reference searched for the first fix.")
@click.option("--max-dist-m", type=click.FloatRange(min=0, min_open=True),
              default=GpsMatchParams.max_dist_m, show_default=True,
              help="Drop matches farther than this, m.")
@click.option("--min-spacing-m", type=click.FloatRange(min=0),
              default=GpsMatchParams.min_spacing_m,
              show_default=True, help="Thin query fixes to this spacing, m.")
@click.option("--stationary-speed-mps", type=click.FloatRange(min=0), default=0.5,
              show_default=True,
              help="Leave out query fixes slower than this, m/s.")
@click.option("--keep-stationary", is_flag=True, help="Keep slow query fixes too.")
@click.option("--refine", is_flag=True,
              help="Project onto the reference track for reference times between fixes.")
@click.option("-o", "--output", required=True, type=_OUT, help="Table to write (.csv or .json).")
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary.")
def from_gps_cmd(query_nmea: Path, reference_nmea: Path, query_offset_s: float,
                 reference_offset_s: float, query_first_fix_us: int | None,
                 reference_first_fix_us: int | None, date: _dt.datetime | None,
                 query_recording: Path | None, reference_recording: Path | None,
                 window_fixes: int, initial_fraction: float, max_dist_m: float,
                 min_spacing_m: float, stationary_speed_mps: float, keep_stationary: bool,
                 refine: bool, output: Path, overwrite: bool, as_json: bool) -> None:
    """Match each query GPS fix to the nearest reference fix (windowed, forward only)."""
    _check_output(output, overwrite)
    params = GpsMatchParams(window_fixes=window_fixes, initial_fraction=initial_fraction,
                            max_dist_m=max_dist_m, min_spacing_m=min_spacing_m,
                            stationary_speed_mps=None if keep_stationary else stationary_speed_mps,
                            refine=refine)
    tracks: list[GpsTrack] = []
    idents: list[RecordingIdentity | None] = []
    reports = []
    clocks: list[dict[str, Any] | None] = []
    for nmea, offset, first, rec in (
        (query_nmea, query_offset_s, query_first_fix_us, query_recording),
        (reference_nmea, reference_offset_s, reference_first_fix_us, reference_recording),
    ):
        if is_recording(nmea):  # recorded with --gps: its own clock fit places the fixes
            if offset or first is not None:
                raise click.UsageError(f"{nmea} is a recording: its GPS clock fit gives the "
                                       "offset; leave out the offset and first-fix options")
            track, report, fit = recorded_track(nmea, date=None if date is None else date.date())
            clocks.append(fit.to_dict())
            rec = rec or nmea
        else:
            track, report = read_nmea(nmea, offset_s=offset, first_fix_us=first,
                                      date=None if date is None else date.date())
            clocks.append(None)
        reports.append(report)
        ident = None if rec is None else recording_identity(rec)
        if ident is not None:
            cut = track.between(ident.start_us, ident.end_us)
            if len(cut) == 0:
                raise AnnotationError(
                    f"no fix of {nmea} ({int(track.t_us[0])} … {int(track.t_us[-1])} µs after "
                    f"the offset) lies inside {rec} ({ident.start_us} … {ident.end_us} µs); "
                    "set the clock offset (--query-offset-s/--reference-offset-s)")
            track = cut
        tracks.append(track)
        idents.append(ident)
    table = gps_ground_truth(tracks[0], tracks[1], params=params, query_identity=idents[0],
                             reference_identity=idents[1])
    write_ground_truth(table, output)
    if as_json:
        _echo_json({"output": str(output), "places": len(table), **table.params,
                    "query_nmea": reports[0].to_dict(), "reference_nmea": reports[1].to_dict(),
                    "query_clock": clocks[0], "reference_clock": clocks[1]})
        return
    for name, rep in (("query", reports[0]), ("reference", reports[1])):
        click.echo(f"{name:9s} {rep.fixes} valid fixes ({rep.rmc} RMC, {rep.gga} GGA, "
                   f"{rep.void} void epochs, {rep.repeated} repeated, {rep.bad_checksum} bad "
                   "checksums)")
    p = table.params
    click.echo(f"matched   {len(table)} of {p['query_fixes_used']} query fixes "
               f"({p['unmatched_query_fixes']} beyond {max_dist_m:g} m); distance median "
               f"{p['median_dist_m']:.1f} m, worst {p['max_dist_found_m']:.1f} m")
    click.echo(f"wrote {output}: {len(table)} places")


@gt.command("check")
@click.argument("paths", nargs=-1, required=True, type=_FILE)
@click.option("--recording", "recordings", multiple=True, type=RECORDING,
              help="Recording of each landmark file, in the same order (repeat).")
@click.option("--max-speed-ratio", type=click.FloatRange(min=1), default=3.0, show_default=True,
              help="Flag intervals whose implied speed ratio exceeds this.")
@click.option("--allow-unmatched", is_flag=True, help="Landmarks in one file only are warnings.")
@click.option("--strict", is_flag=True, help="Fail on warnings too.")
@click.option("--json", "as_json", is_flag=True, help="Print the problems as JSON.")
def check_cmd(paths: tuple[Path, ...], recordings: tuple[Path, ...], max_speed_ratio: float,
              allow_unmatched: bool, strict: bool, as_json: bool) -> None:
    """Check landmark files (one, or a query/reference pair) or a ground-truth table.

    Schema, order, duplicates, range, recording identity; for a pair also matching and
    the implied speed ratio per interval.  Exits 1 on errors (and on warnings with --strict).
    """
    result = check_files(paths, recordings, max_speed_ratio=max_speed_ratio,
                         allow_unmatched=allow_unmatched)
    failed = bool(result.errors) or (strict and bool(result.warnings))
    if as_json:
        _echo_json({"kind": result.kind, "ok": not failed, **result.summary,
                    "problems": [{"severity": p.severity, "where": p.where, "message": p.message,
                                  "index": p.index, "line": p.line,
                                  "landmark_id": p.landmark_id} for p in result.problems]})
    else:
        for p in result.problems:
            click.echo(f"{p.severity}: {p}")
        click.echo(f"{result.kind}: {len(result.errors)} error(s), {len(result.warnings)} "
                   f"warning(s)" + ("" if failed else " — ok"))
    if failed:
        raise click.exceptions.Exit(1)


@gt.command("compare")
@click.argument("a", type=_FILE)
@click.argument("b", type=_FILE)
@click.option("--reference-nmea", type=_FILE,
              help="Reference GPS log, to give disagreements in metres.")
@click.option("--reference-offset-s", type=float, default=0.0, show_default=True,
              help="Reference recording time minus GPS time, s.")
@click.option("--reference-first-fix-us", type=int,
              help="Instead of the offset: recording time of the log's first epoch, µs.")
@click.option("--date", type=_DATE, help="UTC date for logs without RMC sentences.")
@click.option("--max-gap-s", type=click.FloatRange(min=0), default=5.0, show_default=True,
              help="Skip A's places farther than this from any place of B, s.")
@click.option("--plot", type=_OUT, callback=_plot_path,
              help="Save a PNG of both mappings and the disagreement.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def compare_cmd(a: Path, b: Path, reference_nmea: Path | None, reference_offset_s: float,
                reference_first_fix_us: int | None, date: _dt.datetime | None,
                max_gap_s: float, plot: Path | None, as_json: bool) -> None:
    """Compare two ground-truth tables of one traverse pair (e.g. landmarks A vs GPS B)."""
    track = _gps(reference_nmea, reference_offset_s, reference_first_fix_us, date)
    cmp = compare_ground_truth(read_ground_truth(a), read_ground_truth(b),
                               reference_track=track, max_gap_s=max_gap_s)
    summary = cmp.summary()
    if plot is not None:
        plot_comparison(cmp, plot, labels=(a.name, b.name))
        summary["plot"] = str(plot)
    if as_json:
        _echo_json(summary)
        return
    if not len(cmp):
        raise AnnotationError(f"{a} and {b} share no query time range; nothing to compare")
    click.echo(f"compared  {summary['compared']} of {summary['places_a']} places of {a.name}")
    click.echo(f"seconds   median {summary['median_s']:.3f}  p95 {summary['p95_s']:.3f}  worst "
               f"{summary['worst_s']:.3f} (place {summary['worst_s_place']})")
    if "median_m" in summary:
        click.echo(f"metres    median {summary['median_m']:.2f}  p95 {summary['p95_m']:.2f}  "
                   f"worst {summary['worst_m']:.2f} (place {summary['worst_m_place']})")
    else:
        click.echo("metres    (no reference positions: pass --reference-nmea or a GPS table)")
    for iv in summary.get("worst_intervals", []):
        click.echo(f"interval  {iv['interval']:>16s}  median {iv['median_s']:.3f} s  worst "
                   f"{iv['worst_s']:.3f} s  ({iv['places']} places)")
    if plot is not None:
        click.echo(f"wrote {plot}")


@gt.command("stationary")
@click.argument("recording", type=RECORDING)
@click.option("--nmea", type=_FILE, help="GPS log of the traverse, for speed.")
@click.option("--gps-offset-s", type=float, default=0.0, show_default=True,
              help="Recording time minus GPS time, s.")
@click.option("--gps-first-fix-us", type=int,
              help="Instead of the offset: recording time of the log's first epoch, µs.")
@click.option("--date", type=_DATE, help="UTC date for logs without RMC sentences.")
@click.option("--signals", default=",".join(SIGNALS), show_default=True,
              help="Comma-separated signals to use.")
@click.option("--bin-s", type=click.FloatRange(min=0, min_open=True),
              default=StationaryParams.bin_s, show_default=True,
              help="Bin length of the signals, s.")
@click.option("--min-duration-s", type=click.FloatRange(min=0),
              default=StationaryParams.min_duration_s,
              show_default=True, help="Shortest stop reported, s.")
@click.option("--json", "as_json", is_flag=True, help="Print periods and per-signal statistics.")
def stationary_cmd(recording: Path, nmea: Path | None, gps_offset_s: float,
                   gps_first_fix_us: int | None, date: _dt.datetime | None, signals: str,
                   bin_s: float, min_duration_s: float, as_json: bool) -> None:
    """Detect when the vehicle stood still in RECORDING (events, IMU, GPS speed)."""
    params = StationaryParams(bin_s=bin_s, min_duration_s=min_duration_s,
                              signals=tuple(s.strip() for s in signals.split(",") if s.strip()))
    report = detect_stationary(recording, gps=_gps(nmea, gps_offset_s, gps_first_fix_us, date),
                               params=params)
    if as_json:
        _echo_json(report.to_dict())
        return
    click.echo(f"signals   {', '.join(report.signals)}")
    for p in report.periods:
        click.echo(f"stopped   {(p.start_us - report.start_us) / 1e6:9.1f} s … "
                   f"{(p.end_us - report.start_us) / 1e6:9.1f} s  ({p.duration_us / 1e6:.1f} s)")
    click.echo(f"total     {len(report.periods)} period(s), {report.stationary_s:.1f} s of "
               f"{(report.end_us - report.start_us) / 1e6:.1f} s")
