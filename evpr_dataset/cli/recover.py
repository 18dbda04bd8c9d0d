"""``evpr-dataset recover``: finish a recording whose writer was killed."""

from __future__ import annotations

from pathlib import Path

import click

from evpr_dataset.recording import recover


@click.command("recover")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.argument("target", type=click.Path(path_type=Path))
@click.option("--overwrite", is_flag=True, help="Replace TARGET if it exists.")
def recover_cmd(source: Path, target: Path, overwrite: bool) -> None:
    """Rewrite SOURCE, possibly unfinished, as a finished recording TARGET.

    Keeps everything up to the last complete chunk of SOURCE, which is never changed.
    SOURCE may be a split recording set's folder: TARGET is then a new set's folder, the
    finished parts copied and the unfinished last one finished, with its metadata.yaml.
    """
    if source.is_dir():
        _recover_set(source, target, overwrite=overwrite)
        return
    if target.is_dir():
        raise click.UsageError(f"{target} is a folder; give the recovered file's name")
    result = recover(source, target, overwrite=overwrite)
    state = "was finished" if result.was_complete else f"was unfinished ({result.stop_reason})"
    click.echo(
        f"{source} {state}; wrote {target}: {result.events:,} events, {result.frames:,} frames, "
        f"{result.imu_samples:,} IMU samples, {result.special_events:,} special events"
    )


def _recover_set(source: Path, target: Path, *, overwrite: bool) -> None:
    from evpr_dataset.recording.recover_set import recover_set

    result = recover_set(source, target, overwrite=overwrite)
    state = ("was finished" if result.was_complete
             else f"was unfinished ({result.stop_reason})")
    click.echo(
        f"{source} {state}; wrote the set {target} ({result.parts} parts): "
        f"{result.events:,} events, {result.frames:,} frames, {result.imu_samples:,} IMU "
        f"samples, {result.special_events:,} special events")
    for name in result.dropped_parts:
        click.echo(f"note: {source / name} held no complete chunk (the writer stopped as it "
                   "opened it) and was left out", err=True)
