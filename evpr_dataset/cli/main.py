"""The click group and the error handling shared by every command."""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

import click

from evpr_dataset._version import __version__
from evpr_dataset.errors import EvprError, OutputExistsError
from evpr_dataset.progress import DEFAULT_INTERVAL_S
from evpr_dataset.progress import settings as progress_settings
from evpr_dataset.runtime import PROCESS_ENV, tune_for_streaming

# Before any command imports numpy (nothing above does): libraries read these on loading.
for _name, _value in PROCESS_ENV.items():
    os.environ.setdefault(_name, _value)

# Commands are imported only when used, so `evpr-dataset info` does not pay for loading the
# benchmark's or the annotation server's dependencies. name -> "module:attribute".
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("evpr_dataset.cli.info:info", "Show what a recording holds."),
    "devices": ("evpr_dataset.cli.devices:devices", "List connected DAVIS cameras."),
    "setup-udev": (
        "evpr_dataset.cli.devices:setup_udev",
        "Install the udev rule that lets users open the camera.",
    ),
    "record": ("evpr_dataset.cli.record:record", "Record a DAVIS346 (or a mock) to MCAP."),
    "recover": (
        "evpr_dataset.cli.recover:recover_cmd",
        "Finish a recording whose writer was killed.",
    ),
    "clean": ("evpr_dataset.cli.clean:clean", "Remove hot pixels and bursts from a recording."),
    "annotate": (
        "evpr_dataset.cli.annotate:annotate",
        "Mark landmarks in two traverses in the browser.",
    ),
    "gt": ("evpr_dataset.cli.gt:gt", "Ground truth: landmark files, interpolation, GPS."),
    "eval": ("evpr_dataset.cli.eval:eval_cmd", "Run the ensemble VPR benchmark."),
    "localize": (
        "evpr_dataset.cli.localize:localize",
        "Live place recognition against a prior traverse.",
    ),
    "import": (
        "evpr_dataset.cli.importing:import_group",
        "Import ROS1 bags, DDD-17, AEDAT4, E2VID text, parquet.",
    ),
    "dataset": (
        "evpr_dataset.cli.dataset:dataset_group",
        "Published datasets: fetch their files, prepare them.",
    ),
    "export": (
        "evpr_dataset.cli.exporting:export_group",
        "Export to E2VID, HDF5, PNG frames, rosbag2.",
    ),
    "render": (
        "evpr_dataset.cli.render:render",
        "A recording as a video: events beside APS frames.",
    ),
    "demo": (
        "evpr_dataset.cli.demo:demo",
        "The whole pipeline on two simulated traverses.",
    ),
}


class EvprGroup(click.Group):
    """The top-level group: lazily loaded commands, our errors as one clear line."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        """Name every command, loaded or not."""
        return sorted(set(super().list_commands(ctx)) | set(COMMANDS))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        """Import a command's module the first time the command is needed."""
        command = super().get_command(ctx, cmd_name)
        if command is None and cmd_name in COMMANDS:
            module_name, attr = COMMANDS[cmd_name][0].split(":")
            command = getattr(importlib.import_module(module_name), attr)
            if not isinstance(command, click.Command):
                raise TypeError(f"{COMMANDS[cmd_name][0]} is not a click command")
            self.add_command(command, cmd_name)
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """List the commands with their one-line help, without importing them."""
        rows = [(name, COMMANDS[name][1]) for name in sorted(COMMANDS)]
        rows += [
            (n, c.get_short_help_str())
            for n, c in sorted(self.commands.items())
            if n not in COMMANDS
        ]
        with formatter.section("Commands"):
            formatter.write_dl(sorted(rows))

    def invoke(self, ctx: click.Context) -> Any:
        """Run the command, mapping :class:`EvprError` to ``error: ...`` and exit code 1.

        An output that exists is bad input too (exit 1, not a usage error): the command
        line is well formed and would run were the file not there.
        """
        try:
            return super().invoke(ctx)
        except OutputExistsError as exc:
            click.echo(f"error: {exc.cli_message}", err=True)
            ctx.exit(1)
        except EvprError as exc:
            click.echo(f"error: {exc}", err=True)
            ctx.exit(1)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            ctx.exit(130)


@click.group(cls=EvprGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="evpr-dataset")
@click.option("--quiet", is_flag=True,
              help="No progress on stderr (a bar on a terminal, elsewhere a line every "
                   f"{DEFAULT_INTERVAL_S:g} s of long work).")
@click.pass_context
def cli(ctx: click.Context, quiet: bool) -> None:
    """Event-based visual place recognition with the iniVation DAVIS346.

    Record traverses into MCAP files, import existing datasets, clean them, build
    ground truth and run the ensemble-of-temporal-windows benchmark.
    """
    # Streaming commands churn megabyte buffers; keeping freed memory saves page faults.
    tune_for_streaming()
    # Progress lines name the command; the settings are restored when the command ends.
    ctx.with_resource(progress_settings(label=ctx.invoked_subcommand or "", enabled=not quiet))


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    cli.main(args=argv if argv is not None else sys.argv[1:], prog_name="evpr-dataset")
