"""What commands say about unfinished recordings: the exact ``recover`` command to run."""

from __future__ import annotations

import shlex
from collections.abc import Iterable
from pathlib import Path

import click

from evpr_dataset.recording import recording_is_finished


def recovered_name(path: Path) -> Path:
    """Return a name beside ``path``, not taken yet, for its recovered copy.

    A split set's folder gets a folder name (``drive`` → ``drive.recovered``).
    """
    suffix = "" if path.is_dir() else path.suffix or ".mcap"
    stem = path.name if path.is_dir() else path.stem
    target = path.with_name(f"{stem}.recovered{suffix}")
    n = 2
    while target.exists():
        target = path.with_name(f"{stem}.recovered-{n}{suffix}")
        n += 1
    return target


def recover_command(path: Path) -> str:
    """Return the exact shell command (quoted) that finishes ``path`` into a new file."""
    return (f"evpr-dataset recover {shlex.quote(str(path))} "
            f"{shlex.quote(str(recovered_name(path)))}")


def warn_if_unfinished(paths: Iterable[Path]) -> None:
    """Say on stderr, one line each, which of the recordings just read are unfinished.

    Readers read such a file up to its last complete chunk, so the command's result is
    valid; but it may lack the recording's end, and `recover` would finish the input.
    """
    for path in dict.fromkeys(paths):
        if path.exists() and not recording_is_finished(path):
            click.echo(
                f"warning: {path} is unfinished (no summary: its writer did not finish), so "
                f"it was read up to its last complete chunk; `{recover_command(path)}` "
                "finishes it",
                err=True,
            )
