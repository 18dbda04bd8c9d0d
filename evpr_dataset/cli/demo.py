"""``evpr-dataset demo``: the whole pipeline on a simulated DAVIS346, in one command."""

from __future__ import annotations

from pathlib import Path

import click

from evpr_dataset.cli.params import FiniteFloatRange
from evpr_dataset.demo import (
    DEFAULT_CONDITIONS,
    DEFAULT_LANDMARK_SPACING_M,
    DEFAULT_ROUTE_M,
    QUICK_ROUTE_M,
    STATIONARY_MODES,
    DemoOptions,
    run_demo,
)
from evpr_dataset.progress import configure as configure_progress


def _conditions(ctx: click.Context, param: click.Parameter, value: str) -> tuple[str, str]:
    parts = tuple(p.strip() for p in value.split(","))
    if len(parts) != 2 or not all(parts):
        raise click.BadParameter(f"{value!r}: give two conditions, reference,query (e.g. "
                                 "day,sunset)")
    return parts[0], parts[1]


@click.command("demo")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("evpr-demo"), show_default=True,
              help="Folder for the recordings, landmark files, ground truth, reports, plots.")
@click.option("--route-m", type=float, default=None,
              help=f"Route length, m [default: {DEFAULT_ROUTE_M:g}; {QUICK_ROUTE_M:g} with "
                   "--quick].")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Picks the route, the two drives along it and the annotator's jitter.")
@click.option("--quick", is_flag=True,
              help=f"A short run ({QUICK_ROUTE_M:g} m route, under a minute): the CI check.")
@click.option("--conditions", default=",".join(DEFAULT_CONDITIONS), show_default=True,
              callback=_conditions,
              help="Reference and query time of day: two of day, morning, sunrise, sunset, "
                   "night.")
@click.option("--landmark-spacing-m", type=FiniteFloatRange(min=0, min_open=True),
              default=DEFAULT_LANDMARK_SPACING_M,
              show_default=True, help="The annotator marks landmarks at least this far apart.")
@click.option("--stationary", type=click.Choice(STATIONARY_MODES), default="detect",
              show_default=True,
              help="Stops: detected in the recordings, or marked in the landmark files.")
@click.option("--keep-raw", is_flag=True,
              help="Keep the recordings as they came from the camera (NAME.raw.mcap).")
@click.option("--no-plots", is_flag=True, help="Skip the plots.")
@click.option("--overwrite", is_flag=True, help="Replace the output of an earlier demo in --out.")
@click.option("--quiet", is_flag=True, help="No stage lines or progress bars.")
@click.option("--json", "as_json", is_flag=True, help="Print demo.json instead of the tables.")
def demo(out_dir: Path, route_m: float | None, seed: int, quick: bool,
         conditions: tuple[str, str], landmark_spacing_m: float, stationary: str,
         keep_raw: bool, no_plots: bool, overwrite: bool, quiet: bool, as_json: bool) -> None:
    """Record, clean, annotate and benchmark two simulated traverses.

    Two drives along the same simulated route at different times of day stream from the
    mocked DAVIS346 through the real driver into recordings (as `record` does); they are
    cleaned (`clean`), a simulated annotator marks landmarks in both (`gt` files), the
    landmarks become 1 Hz ground truth (`gt interpolate`), checked against the
    simulator's exact truth, and `eval` runs the paper's nine window sets and the
    ensembles.  Prints the results table and how the mean ensemble compared with the
    best single window; everything is left in --out (demo.md is the summary).
    """
    options = DemoOptions(
        out_dir=out_dir,
        route_m=route_m if route_m is not None else (QUICK_ROUTE_M if quick else DEFAULT_ROUTE_M),
        seed=seed, conditions=conditions, landmark_spacing_m=landmark_spacing_m,
        stationary=stationary, keep_raw=keep_raw, plots=not no_plots, overwrite=overwrite,
    )

    def log(line: str) -> None:
        click.echo(line, err=True)

    if quiet:
        configure_progress(enabled=False)
    result = run_demo(options, log=None if quiet else log, progress=False if quiet else None)
    if as_json:
        click.echo(result.report_json.read_text(encoding="utf-8"), nl=False)
        return
    click.echo()
    click.echo(result.table)
    click.echo()
    click.echo(result.ensemble.sentence)
    acc = result.accuracy
    click.echo(f"ground truth vs the simulator's truth: median {acc.median_s:.2f} s / "
               f"{acc.median_m:.2f} m, worst {acc.worst_s:.2f} s / {acc.worst_m:.2f} m over "
               f"{acc.places} places")
    click.echo(f"report: {result.report_md} (benchmark: {result.eval_report.markdown}); "
               f"{result.timings_s['total']:.0f} s in all")
