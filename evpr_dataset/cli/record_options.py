"""``record``'s ``--gps`` and ``--rig`` options: their click callbacks."""

from __future__ import annotations

from pathlib import Path

import click

from evpr_dataset.errors import GpsError, RigError
from evpr_dataset.gps.sources import parse_gps_url
from evpr_dataset.rig import OPTION_FIELDS, Rig, load_rig


def gps_url_option(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    """``--gps``'s callback: a URL that does not parse is a usage error (exit 2)."""
    if value is not None:
        try:
            parse_gps_url(value)
        except GpsError as exc:
            raise click.BadParameter(str(exc), ctx=ctx, param=param) from None
    return value


def rig_option(ctx: click.Context, param: click.Parameter, value: Path | None) -> Rig | None:
    """``--rig``'s callback (an eager option): the file's settings become the defaults.

    Raises :class:`RigError` when the file sets something this ``record`` has no option
    for, naming the field and the option, or several cameras for a single ``--device``.
    """
    if value is None:
        return None
    rig = load_rig(value)
    params = {p.name: p for p in ctx.command.params}
    options = rig.options()
    problems = []
    for name in options:
        field, flag = OPTION_FIELDS[name]
        if name not in params:
            problems.append(f"rig file {value}: {field}: this record has no {flag} option; "
                            "leave the field out")
    url = params.get("urls")
    if url is not None and getattr(url, "multiple", False) and isinstance(options["urls"], str):
        options["urls"] = [options["urls"]]  # a --device given several times takes a list
    if isinstance(options["urls"], list) and url is not None and not url.multiple:
        problems.append(f"rig file {value}: devices: {len(options['urls'])} cameras, but this "
                        "record takes one --device; list one camera")
    if problems:
        raise RigError("\n".join(problems))
    ctx.default_map = {**(ctx.default_map or {}), **options}
    return rig
