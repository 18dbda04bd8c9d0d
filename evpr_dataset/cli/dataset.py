"""``evpr-dataset dataset``: published datasets (prepare them for the benchmark)."""

from __future__ import annotations

import click

from evpr_dataset.cli.dataset_prepare import prepare


@click.group("dataset")
def dataset_group() -> None:
    """Fetch and prepare published datasets (Brisbane-Event-VPR) for the benchmark."""


dataset_group.add_command(prepare)
