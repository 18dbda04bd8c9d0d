"""``evpr-dataset eval``: the ensemble-of-temporal-windows VPR benchmark on traverse pairs."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import click

from evpr_dataset.cli.params import RECORDING
from evpr_dataset.cli.unfinished import warn_if_unfinished
from evpr_dataset.progress import configure as configure_progress
from evpr_dataset.vpr.config import load_config
from evpr_dataset.vpr.evaluate import evaluate
from evpr_dataset.vpr.report import (
    pair_statistics_line,
    pair_table,
    statistics_table,
    summary_table,
    text_table,
    write_report,
)
from evpr_dataset.vpr.results import EvalResult

if TYPE_CHECKING:
    from evpr_dataset.datasets.fischer2020 import PresetRun

_FILE = click.Path(exists=True, dir_okay=False, path_type=Path)


@click.command("eval")
@click.option("--reference", type=RECORDING, help="Reference traverse recording (.mcap).")
@click.option("--query", type=RECORDING, help="Query traverse recording (.mcap).")
@click.option("--gt", type=_FILE, help="Ground-truth place table (CSV or JSON).")
@click.option("--config", "config_path", type=_FILE,
              help="Evaluation configuration (YAML/JSON); may list several traverse pairs.")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for report.json, report.md and plots/.")
@click.option("--cache-dir", type=click.Path(file_okay=False, path_type=Path),
              help="Cache descriptors here (overrides the configuration's cache_dir).")
@click.option("--preset", type=click.Choice(["fischer2020"]),
              help="A published protocol: fischer2020 = Fischer & Milford (RA-L 2020) on "
                   "Brisbane-Event-VPR prepared under --data (see docs/reproduce-brisbane.md).")
@click.option("--data", "data_dir", type=click.Path(file_okay=False, path_type=Path),
              help="With --preset: the folder `dataset fetch` filled (prepared if needed).")
@click.option("--firenet-weights", type=_FILE,
              help="With --preset: FireNet weights (firenet_1000.pth.tar, .pth or .npz).")
@click.option("--netvlad", "netvlad_weights", type=click.Path(exists=True, path_type=Path),
              help="With --preset: NetVLAD weights (.mat, TensorFlow checkpoint or .pth.tar); "
                   "without them SAD is used and the report says so.")
@click.option("--catalog", "catalog_path", type=_FILE,
              help="With --preset: a dataset catalog file instead of the packaged one.")
@click.option("--traverse", "queries", multiple=True,
              help="With --preset: query traverses to evaluate (default: the catalog's).")
@click.option("--offsets", "offset_table", default=None,
              help="With --preset: the video_beginning offset table (default: the catalog's).")
@click.option("--places", type=click.IntRange(min=1), default=None,
              help="With --preset: only the first N places of each pair (a quick look).")
@click.option("--firenet-warmup", "warmup", type=click.IntRange(min=0), default=None,
              help="With --preset: FireNet warm-up windows before each place (default 20).")
@click.option("--grey", is_flag=True,
              help="With --preset: FireNet in grey instead of the paper's colour mode.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run on a Dask cluster: local:N (N worker processes here) or a scheduler "
                   "address such as tcp://host:8786 (needs the `cluster` extra; see "
                   "docs/scale.md).")
@click.option("--scheduler-file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Run on the Dask cluster whose scheduler wrote this file "
                                 "(dask-jobqueue, dask-mpi, dask scheduler --scheduler-file).")
@click.option("--worker-data", default=None, metavar="WHERE",
              help="With a cluster: where workers find the recordings: a folder or URL "
                   "(s3://bucket/runs) holding them by file name, or `send` (the client "
                   "sends them; small runs). Default: the same paths as here.")
@click.option("--scheduler-timeout", type=click.FloatRange(min=0.1), default=20.0,
              show_default=True, help="With a cluster: seconds to try to reach the scheduler.")
@click.option("--no-plots", is_flag=True, help="Skip the plots.")
@click.option("--quiet", is_flag=True, help="No progress bars or progress lines.")
@click.option("--json", "as_json", is_flag=True, help="Print report.json instead of tables.")
def eval_cmd(
    reference: Path | None, query: Path | None, gt: Path | None, config_path: Path | None,
    out: Path, cache_dir: Path | None, preset: str | None, data_dir: Path | None,
    firenet_weights: Path | None, netvlad_weights: Path | None, catalog_path: Path | None,
    queries: tuple[str, ...], offset_table: str | None, places: int | None,
    warmup: int | None, grey: bool, scheduler: str | None, scheduler_file: Path | None,
    worker_data: str | None, scheduler_timeout: float,
    no_plots: bool, quiet: bool, as_json: bool,
) -> None:
    """Run the VPR benchmark and write a report to --out.

    Give one traverse pair with --reference, --query and --gt, or list pairs in --config
    (both together evaluate the command-line pair first), or a published protocol with
    --preset and --data.  Prints one results table per pair (individual window sets,
    ensembles) and, across pairs, mean ± std with paired t-tests.  Distance matrices have
    rows = reference places, columns = query places.
    """
    given = [reference, query, gt]
    if any(given) and not all(given):
        raise click.UsageError("--reference, --query and --gt go together; give all three")
    if scheduler is not None and scheduler_file is not None:
        raise click.UsageError("give --scheduler or --scheduler-file, not both")
    on_cluster = scheduler is not None or scheduler_file is not None
    if worker_data is not None and not on_cluster:
        raise click.UsageError("--worker-data goes with --scheduler or --scheduler-file")
    shown = not quiet and not as_json
    if not shown:
        configure_progress(enabled=False)  # reading recordings too, not only describing
    preset_options = _PresetOptions(data_dir, firenet_weights, netvlad_weights, catalog_path,
                                    queries, offset_table, places, warmup, grey)
    run = None
    if preset is not None:
        if any(given) or config_path is not None:
            raise click.UsageError("--preset builds its own pairs; leave out --reference, "
                                   "--query, --gt and --config")
        run = preset_options.run(progress=shown)
        config = run.config
    else:
        preset_options.check_unused()
        extra = [(reference, query, gt)] if reference and query and gt else []
        # workers that read recordings from elsewhere: the client need not hold them
        held = worker_data is None or worker_data == "send"
        config = load_config(config_path, extra_pairs=extra, check_files=held)
    if cache_dir is not None:
        config = dataclasses.replace(config, cache_dir=cache_dir)
    if on_cluster:
        # imported only here: the in-process run never loads dask
        from evpr_dataset.vpr.cluster import ClusterOptions, evaluate_on_cluster

        options = ClusterOptions(scheduler, scheduler_file, worker_data, scheduler_timeout)
        result = evaluate_on_cluster(config, options, progress=shown)
    else:
        result = evaluate(config, progress=shown)
    files = write_report(result, out, plots=not no_plots)
    reproduction = None
    if run is not None:
        from evpr_dataset.datasets.fischer2020_report import write_reproduction

        reproduction = write_reproduction(run, result, out)
    warn_if_unfinished(path for p in config.pairs for path in (p.reference, p.query))
    if as_json:
        click.echo(files.json.read_text(encoding="utf-8"), nl=False)
        return
    _print_tables(result)
    if reproduction is not None and run is not None:
        click.echo(f"beside the paper ({run.settings['preset']}):")
        click.echo(text_table(reproduction.table))
        for note in reproduction.notes:
            click.echo(f"note: {note}")
        click.echo()
    click.echo(f"report: {files.markdown} ({len(files.plots)} plots)")
    click.echo("timings: " + ", ".join(f"{k} {v:.2f} s" for k, v in result.timings_s.items()))


def _print_tables(result: EvalResult) -> None:
    """Print each pair's table and, across pairs, the summary and the gains."""
    config = result.config
    for p in result.pairs:
        click.echo(f"{p.pair.name}: {p.n_places} places "
                   f"(tolerance {config.tolerance_places} places)")
        click.echo(text_table(pair_table(p, config.recall_at_k, config.tolerance_places)))
        line = pair_statistics_line(p, result.held_out, markdown=False)
        if line is not None:
            click.echo(line)
        click.echo()
    if len(result.pairs) > 1:
        click.echo(f"across {len(result.pairs)} pairs (mean ± std):")
        click.echo(text_table(summary_table(result.summary)))
        click.echo()
        stats = statistics_table(result.summary)
        if len(stats) > 1:
            click.echo("gains over each baseline (mean ± sd over pairs, paired t-test p):")
            click.echo(text_table(stats))
            click.echo()


@dataclasses.dataclass(frozen=True)
class _PresetOptions:
    """The options that only go with --preset."""

    data_dir: Path | None
    firenet_weights: Path | None
    netvlad_weights: Path | None
    catalog_path: Path | None
    queries: tuple[str, ...]
    offset_table: str | None
    places: int | None
    warmup: int | None
    grey: bool

    def check_unused(self) -> None:
        """Refuse preset options given without --preset (a usage error)."""
        names = {"data_dir": "--data", "firenet_weights": "--firenet-weights",
                 "netvlad_weights": "--netvlad", "catalog_path": "--catalog",
                 "queries": "--traverse", "offset_table": "--offsets", "places": "--places",
                 "warmup": "--firenet-warmup", "grey": "--grey"}
        used = [flag for attr, flag in names.items() if getattr(self, attr)]
        if used:
            raise click.UsageError(f"{', '.join(used)} go with --preset")

    def run(self, *, progress: bool) -> PresetRun:
        """Build the fischer2020 preset's run (the only preset so far)."""
        if self.data_dir is None:
            raise click.UsageError("--preset needs --data DIR (the folder `dataset fetch` "
                                   "filled)")
        from evpr_dataset.datasets.fischer2020 import fischer2020_run

        return fischer2020_run(
            self.data_dir, firenet_weights=self.firenet_weights, netvlad=self.netvlad_weights,
            catalog=self.catalog_path or "brisbane-event-vpr", queries=self.queries or None,
            offset_table=self.offset_table, places=self.places, color=not self.grey,
            warmup_windows=self.warmup, progress=progress)
