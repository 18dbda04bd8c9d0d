"""``evpr-dataset clean``: remove hot pixels and bursts from a recording, with a report."""

from __future__ import annotations

import json
from pathlib import Path

import click

from evpr_dataset.cleaning import CleaningError, CleanOptions, CleanResult, clean_recording
from evpr_dataset.cleaning.scoring import format_scores
from evpr_dataset.cli.params import RECORDING, FiniteFloatRange
from evpr_dataset.cli.unfinished import warn_if_unfinished


def _options(
    *, no_hot_pixels: bool, hot_k: float, hot_top_n: int | None, hot_per_polarity: bool,
    hot_pixels_file: Path | None, no_bursts: bool, burst_bin_us: int, burst_rule: str,
    burst_k: float, burst_active_fraction: float | None, drop_first_s: float,
    refractory_us: int | None, refractory_refresh: str, ba_us: int | None,
    fast_decay_us: int | None = None, fast_decay_subdivision: int = 4,
    fast_decay_threshold: float = 6.0, knoise_us: int | None = None,
) -> CleanOptions:
    if burst_rule == "count" and burst_active_fraction is not None:
        raise CleaningError(
            "--burst-active-fraction needs --burst-rule active or either; with the default "
            "rule 'count' it would have no effect"
        )
    if burst_rule != "count" and burst_active_fraction is None and not no_bursts:
        raise CleaningError(
            f"--burst-rule {burst_rule} needs --burst-active-fraction F (the fraction of "
            "pixels, 0 < F <= 1, that must fire in one bin for a burst)"
        )
    if hot_pixels_file is not None and (hot_top_n is not None or hot_per_polarity):
        raise CleaningError(
            "--hot-pixels-file replaces detection; it cannot be combined with --hot-top-n "
            "or --hot-per-polarity"
        )
    return CleanOptions(
        hot_pixels=not no_hot_pixels, hot_k=hot_k, hot_top_n=hot_top_n,
        hot_per_polarity=hot_per_polarity,
        hot_pixels_file=None if hot_pixels_file is None else str(hot_pixels_file),
        bursts=not no_bursts, burst_bin_us=burst_bin_us,
        burst_k=None if burst_rule == "active" else burst_k,
        burst_active_fraction=None if burst_rule == "count" else burst_active_fraction,
        drop_first_us=round(drop_first_s * 1e6), refractory_us=refractory_us,
        refractory_refresh="kept" if refractory_refresh == "kept" else "all",
        ba_duration_us=ba_us, fast_decay_us=fast_decay_us,
        fast_decay_subdivision=fast_decay_subdivision,
        fast_decay_threshold=fast_decay_threshold, knoise_us=knoise_us,
    )


def _hot_rule(result: CleanResult) -> str:
    """How the hot pixels were found, in words (each rule has its own parameter)."""
    hot = result.hot_pixels
    if hot.rule == "std":
        return f"count > mean + {hot.k:g}·std"
    if hot.rule == "top_n":
        return f"top {hot.top_n}"
    if hot.rule == "file":
        return f"listed in {result.options.hot_pixels_file}"
    return hot.rule


def _describe(result: CleanResult) -> list[str]:
    n_in = result.events_in
    share = f", {100 * result.events_removed / n_in:.3f} %" if n_in else ""
    lines = [
        f"{result.source}: {n_in:,} events in, {result.events_out:,} out "
        f"({result.events_removed:,} removed{share})"
    ]
    hot = result.hot_pixels
    if result.options.hot_pixels:
        rule = _hot_rule(result)
        lines.append(f"  hot pixels: {len(hot)} ({rule}), "
                     f"{result.removed['hot_pixels']:,} events removed")
    if result.burst_stats is not None:
        lines.append(f"  bursts: {len(result.bursts)} in {result.burst_stats.n_bins:,} bins of "
                     f"{result.options.burst_bin_us} µs, "
                     f"{result.removed['bursts']:,} events removed")
    for stage, label in (("first_seconds", "first seconds"), ("refractory", "refractory"),
                         ("background_activity", "background activity"),
                         ("fast_decay", "fast decay"), ("knoise", "k-noise")):
        if result.removed[stage]:
            lines.append(f"  {label}: {result.removed[stage]:,} events removed "
                         f"({100 * result.removed[stage] / n_in:.3f} % of the input)")
    copied = result.copied
    lines.append(f"wrote {result.target} (copied {copied.get('frames', 0):,} frames, "
                 f"{copied.get('imu_samples', 0):,} IMU samples, "
                 f"{copied.get('special_events', 0):,} special events)")
    return lines


@click.command("clean")
@click.argument("source", type=RECORDING)
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--hot-k", type=FiniteFloatRange(min=0), default=5.0, show_default=True,
              help="Hot pixel: count > mean + K·std of the pixels that fired.")
@click.option("--hot-top-n", type=click.IntRange(min=1), default=None,
              help="Instead of --hot-k, the N pixels with the most events are hot.")
@click.option("--hot-per-polarity", is_flag=True,
              help="Judge ON and OFF events separately; remove only the hot polarity.")
@click.option("--hot-pixels-file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="Remove the pixels of this hot_pixels.txt instead of detecting.")
@click.option("--no-hot-pixels", is_flag=True, help="Keep hot pixels.")
@click.option("--burst-bin-us", type=click.IntRange(min=1), default=500, show_default=True,
              help="Burst bin length in µs.")
@click.option("--burst-rule", type=click.Choice(["count", "active", "either"]), default="count",
              show_default=True,
              help="count: bin count > mean + K·std; active: more than a fraction of the "
                   "pixels fired in the bin; either: both rules.")
@click.option("--burst-k", type=FiniteFloatRange(min=0), default=5.0, show_default=True,
              help="K of the count rule.")
@click.option("--burst-active-fraction", type=FiniteFloatRange(0, 1, min_open=True),
              default=None,
              help="Fraction (0..1] of the pixels of the active rule.")
@click.option("--no-bursts", is_flag=True, help="Keep bursts.")
@click.option("--drop-first-s", type=FiniteFloatRange(min=0), default=0.0, show_default=True,
              help="Also remove the events of the first seconds.")
@click.option("--refractory-us", type=click.IntRange(min=1), default=None,
              help="Refractory-period filter: period in µs (off by default).")
@click.option("--refractory-refresh", type=click.Choice(["all", "kept"]), default="all",
              show_default=True,
              help="all: every event restarts the period; kept: only kept events do.")
@click.option("--ba-us", type=click.IntRange(min=1), default=None,
              help="Background-activity filter: window in µs (off by default).")
@click.option("--fast-decay-us", type=click.IntRange(min=1), default=None,
              help="Fast-decay filter (dv-processing's): counter half-life in µs, e.g. "
                   "10000 (off by default).")
@click.option("--fast-decay-subdivision", type=click.IntRange(min=1), default=4,
              show_default=True, help="Fast-decay filter: cell side in pixels.")
@click.option("--fast-decay-threshold", type=FiniteFloatRange(min=0), default=6.0,
              show_default=True, help="Fast-decay filter: keep when the cell's counter "
                                      "exceeds this.")
@click.option("--knoise-us", type=click.IntRange(min=1), default=None,
              help="K-noise filter (Khodamoradi's, as dv-processing's): window in µs, e.g. "
                   "1000 (off by default).")
@click.option("--score", "labels", type=click.Path(dir_okay=False, path_type=Path),
              default=None,
              help="Score every stage against this labels file (REC.labels.npy of a simulated "
                   "recording): precision, recall and F1 per noise kind, signal lost.")
@click.option("--report", "report_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="Write the report (summary.json, hot_pixels.txt, plots) here.")
@click.option("--compression", default="zstd", show_default=True, metavar="CODEC",
              help="TARGET's chunk compression: zstd (the recorder's tuned setting), "
                   "zstd:LEVEL (e.g. zstd:1: faster, larger), lz4 (fastest, largest) or none.")
@click.option("--overwrite", is_flag=True, help="Replace TARGET if it exists.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON object.")
def clean(source: Path, target: Path, hot_k: float, hot_top_n: int | None,
          hot_per_polarity: bool, hot_pixels_file: Path | None, no_hot_pixels: bool,
          burst_bin_us: int, burst_rule: str, burst_k: float,
          burst_active_fraction: float | None, no_bursts: bool, drop_first_s: float,
          refractory_us: int | None, refractory_refresh: str, ba_us: int | None,
          fast_decay_us: int | None, fast_decay_subdivision: int, fast_decay_threshold: float,
          knoise_us: int | None, labels: Path | None, report_dir: Path | None,
          compression: str, overwrite: bool, as_json: bool) -> None:
    """Clean SOURCE of hot pixels and bursts into a new recording TARGET.

    Two streaming passes (memory bounded whatever the length): the first learns the
    per-pixel counts and the 500 µs bin counts over the whole recording, the second
    removes the events of hot pixels (count > mean + 5·std of the pixels that fired) and
    of burst bins (count > mean + 5·std of all bins).  Every other channel (frames, IMU,
    special events, stats, GPS, calibration, vehicle signals) is copied; TARGET's metadata
    record `evpr.cleaning` says what was removed.  Optional noise filters (refractory,
    background activity, fast decay, k-noise) run after these, in that order; --score
    compares what each stage removed with the labels of a simulated recording.  Without
    hot-pixel detection and bursts (--no-hot-pixels or --hot-pixels-file, and
    --no-bursts) nothing needs the whole recording first, and one pass does it all.
    """
    options = _options(
        no_hot_pixels=no_hot_pixels, hot_k=hot_k, hot_top_n=hot_top_n,
        hot_per_polarity=hot_per_polarity, hot_pixels_file=hot_pixels_file,
        no_bursts=no_bursts, burst_bin_us=burst_bin_us, burst_rule=burst_rule, burst_k=burst_k,
        burst_active_fraction=burst_active_fraction, drop_first_s=drop_first_s,
        refractory_us=refractory_us, refractory_refresh=refractory_refresh, ba_us=ba_us,
        fast_decay_us=fast_decay_us, fast_decay_subdivision=fast_decay_subdivision,
        fast_decay_threshold=fast_decay_threshold, knoise_us=knoise_us,
    )
    result = clean_recording(source, target, options, report_dir=report_dir,
                             overwrite=overwrite, labels=labels,
                             compression=compression)
    warn_if_unfinished([source])
    if as_json:
        summary = result.summary()
        if report_dir is not None:
            summary["report_dir"] = str(report_dir)
        click.echo(json.dumps(summary))
        return
    for line in _describe(result):
        click.echo(line)
    if result.scores is not None:
        click.echo(f"scores against {labels} (precision / recall / F1, %):")
        for line in format_scores(result.scores):
            click.echo(f"  {line}")
    if report_dir is not None:
        click.echo(f"report in {report_dir}")
