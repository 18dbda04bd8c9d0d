"""``evpr-dataset devices`` and ``evpr-dataset setup-udev``: find cameras, grant access."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import click

from evpr_dataset.davis import list_cameras
from evpr_dataset.davis.errors import UDEV_FIX
from evpr_dataset.davis.udev import RULES_DIR, install_commands, install_rule

USB_BACKEND = "usb_backend"
"""Key of the click context object (a mapping) naming the pyusb backend to search.

A program that embeds the command line, or a test with a mocked bus, passes
``obj={USB_BACKEND: backend}`` to ``cli.main()`` or ``CliRunner.invoke()``; without it
the system's libusb is searched.
"""


def _usb_backend(ctx: click.Context) -> Any:
    obj = ctx.obj
    return obj.get(USB_BACKEND) if isinstance(obj, Mapping) else None


@click.command()
@click.option("--json", "as_json", is_flag=True, help="Print one JSON list instead of text.")
@click.pass_context
def devices(ctx: click.Context, as_json: bool) -> None:
    """List connected DAVIS cameras: serial, USB bus/address and speed, firmware.

    A camera that cannot be opened is listed with the reason; for missing permissions
    that is the udev fix (`evpr-dataset setup-udev`).
    """
    cameras = list_cameras(_usb_backend(ctx))
    if as_json:
        click.echo(json.dumps([c.to_dict() for c in cameras], indent=2))
        return
    if not cameras:
        click.echo("no DAVIS camera found (USB ID 152a:841a or 152a:841b); plug one in, or "
                   "try `mock://` URLs for a simulated one")
        return
    for cam in cameras:
        bus = f"bus {cam.bus:03d} address {cam.address:03d}" if cam.bus is not None else "bus ?"
        serial = cam.serial or "????????"
        click.echo(f"{cam.url:18s} serial {serial}  {cam.model}  {bus}  {cam.speed} USB  "
                   f"firmware {cam.firmware_version}")
        if cam.problem:
            click.echo(f"  cannot open: {cam.problem}")
    if any(not c.accessible for c in cameras):
        click.echo(f"fix: {UDEV_FIX}", err=True)


@click.command("setup-udev")
@click.option("--rules-dir", type=click.Path(file_okay=False, path_type=Path),
              default=RULES_DIR, show_default=True, help="Where udev reads rules from.")
@click.option("--print", "print_only", is_flag=True,
              help="Only print the commands, even as root.")
def setup_udev(rules_dir: Path, print_only: bool) -> None:
    """Install the udev rule that lets plugdev members open DAVIS cameras (Linux).

    As root it writes the rule and reloads udev; otherwise it prints the commands to run.
    """
    if print_only or os.geteuid() != 0:
        if not print_only:
            click.echo("not root; run these commands (or `sudo evpr-dataset setup-udev`):")
        for line in install_commands(rules_dir):
            click.echo(line)
        return
    done = install_rule(rules_dir)
    click.echo(done.message)
