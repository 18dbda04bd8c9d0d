"""``evpr-dataset dataset prepare``: import, clean and ground-truth a fetched dataset."""

from __future__ import annotations

import json
from pathlib import Path

import click

from evpr_dataset.cli.dataset import catalog_arguments, resolve_catalog
from evpr_dataset.datasets.brisbane_prepare import PrepareReport, prepare_dataset


def _summary(report: PrepareReport) -> str:
    lines = [f"prepared {report.dataset} in {report.path.parent} "
             f"(offsets: {report.offset_table}) in {report.wall_s:.1f} s"]
    for name, rec in report.traverses.items():
        if name in report.skipped:
            lines.append(f"  {name}: already prepared (inputs unchanged), skipped")
            continue
        steps = {s["step"]: s for s in rec["steps"]}
        dropped = steps["import"]["dropped"]
        lines.append(
            f"  {name}: {steps['import']['events']:,} events imported, "
            f"{steps['hot_pixels']['removed_events']:,} on "
            f"{steps['hot_pixels']['pixels']} hot pixels and "
            f"{steps['bursts']['removed_events']:,} in {steps['bursts']['bursts']} bursts "
            f"removed; {steps['import']['frames']} frames"
            + (f" ({', '.join(f'{k} {v}' for k, v in dropped.items())} dropped)"
               if dropped else "")
            + f"; {steps['gps']['fixes_kept']} GPS fixes")
    for rec in report.ground_truth.values():
        lines.append(f"  {rec['path']}: {rec['places']} places")
    return "\n".join(lines)


@click.command("prepare")
@catalog_arguments
@click.argument("data_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--traverse", "traverses", multiple=True,
              help="Prepare only this traverse (repeatable; default all).")
@click.option("--offsets", "offset_table", default=None,
              help="video_beginning table (default: the catalog's, ensemble-event-vpr for "
                   "Brisbane-Event-VPR; or sparse-event-vpr).")
@click.option("--overwrite", is_flag=True, help="Prepare again what is already prepared.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def prepare(dataset: str, catalog_file: Path | None, data_dir: Path,
            traverses: tuple[str, ...], offset_table: str | None, overwrite: bool,
            as_json: bool) -> None:
    """Import, clean and build the GPS ground truth of a fetched DATASET in DATA_DIR.

    Per traverse: the bag imported (pre-sync stamps and odd frames dropped), the published
    hot pixels and the bursts removed, the NMEA log read by the published rules; then
    DATA_DIR/prepared/<traverse>.mcap, prepared/gt/<reference>__<query>.csv and
    prepared/prepare_report.json.  What is already prepared from the same files is skipped.
    """
    catalog = resolve_catalog(dataset, catalog_file)
    report = prepare_dataset(data_dir, catalog, traverses or None, offset_table,
                             overwrite=overwrite)
    click.echo(json.dumps(report.to_dict(), indent=1) if as_json else _summary(report))
