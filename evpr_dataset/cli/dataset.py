"""``evpr-dataset dataset ...``: published datasets, by name (or by a catalog file).

Every subcommand takes the dataset as its first argument: a packaged name
(``brisbane-event-vpr``) or the path of a catalog JSON in the packaged format; ``--catalog
FILE`` gives a catalog for a named dataset (a mirror's, or a miniature copy's, whose md5
sums differ).  :func:`catalog_arguments` and :func:`resolve_catalog` are shared by the
subcommands.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


def catalog_arguments(func: F) -> F:
    """Add the ``DATASET`` argument and the ``--catalog FILE`` option (every subcommand)."""
    func = click.option(
        "--catalog", "catalog_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
        help="A catalog JSON for DATASET (the packaged format: files, md5 sums, offsets), "
             "e.g. a mirror's.")(func)
    return click.argument("dataset", metavar="DATASET")(func)


def resolve_catalog(dataset: str, catalog_file: Path | None) -> Any:
    """Return the :class:`~evpr_dataset.datasets.Catalog` of ``DATASET`` and ``--catalog``.

    Without ``--catalog``, ``dataset`` is a packaged name or a catalog path.  With it, the
    file's catalog is used and must describe ``dataset`` (unless ``dataset`` is itself a
    path), so a catalog of another dataset is not taken by mistake.
    """
    from evpr_dataset.datasets import CatalogError, load_catalog

    if catalog_file is None:
        return load_catalog(dataset)
    catalog = load_catalog(catalog_file)
    if catalog.name != dataset and not Path(dataset).is_file():
        raise CatalogError(f"{catalog_file} describes the dataset {catalog.name!r}, not "
                           f"{dataset!r}; pass the catalog of {dataset}, or name "
                           f"{catalog.name!r}")
    return catalog


@click.group("dataset")
def dataset_group() -> None:
    """Fetch and check the files of published datasets (Brisbane-Event-VPR).

    DATASET is a packaged dataset's name (brisbane-event-vpr) or a catalog JSON file.
    """


def _base_url(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    if value is None:
        return None
    from evpr_dataset.datasets.download import check_base_url
    from evpr_dataset.datasets.transfer import DownloadError

    try:
        return check_base_url(value)
    except DownloadError as exc:
        raise click.BadParameter(str(exc)) from None


@dataset_group.command("fetch")
@catalog_arguments
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=Path))
@click.option("--traverse", "traverses", multiple=True, metavar="NAME",
              help="A traverse to fetch (repeat for several; default: all).")
@click.option("--base-url", callback=_base_url, metavar="URL",
              help="Download from this folder URL (a mirror) instead of the catalog's.")
@click.option("--from", "from_dir", metavar="SRC_DIR",
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Take the files from this folder (checked, then hard-linked or copied) "
                   "instead of downloading them.")
@click.option("--retries", type=click.IntRange(0, 100), default=3, show_default=True,
              help="Times a dropped connection is resumed before giving up.")
@click.option("--json", "as_json", is_flag=True, help="Print the files as JSON.")
def fetch_cmd(dataset: str, catalog_file: Path | None, folder: Path,
              traverses: tuple[str, ...], base_url: str | None, from_dir: Path | None,
              retries: int, as_json: bool) -> None:
    """Download the files of DATASET (bags, NMEA logs, hot-pixel lists) into DIR.

    Each file is checked against its published md5 before it gets its name; a stopped
    download resumes where it ended when the command is run again, and files already
    there and verified are skipped.
    """
    import json

    from evpr_dataset.datasets.download import fetch_dataset
    from evpr_dataset.datasets.transfer import size_text

    catalog = resolve_catalog(dataset, catalog_file)
    files = fetch_dataset(catalog, folder, traverses=traverses or None, base_url=base_url,
                          from_dir=from_dir, retries=retries, show_progress=not as_json)
    if as_json:
        click.echo(json.dumps([f.to_dict() for f in files], indent=2))
        return
    rows = [(f.path.name, size_text(f.size), f.how, f.status) for f in files]
    widths = [max(len(r[i]) for r in [("file", "size", "how", "checksum"), *rows])
              for i in range(4)]
    for row in [("file", "size", "how", "checksum"), *rows]:
        click.echo("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True))
                   .rstrip())
    unverified = sum(not f.verified for f in files)
    click.echo(f"{len(files)} files in {folder}"
               + (f"; {unverified} not verified (no published checksum)" if unverified
                  else ", all verified"))
