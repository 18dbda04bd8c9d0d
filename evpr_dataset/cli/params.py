"""Option types shared by the commands."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click


class FiniteFloatRange(click.FloatRange):
    """:class:`click.FloatRange` that also refuses ``nan`` and ``inf``.

    A range check alone lets ``nan`` through (it compares false with every bound), and
    the library would then refuse it in its own words; this way it is a usage error
    naming the option, like any other value out of range.
    """

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> Any:
        """Convert and check ``value`` (see :class:`click.FloatRange`)."""
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{number} is not a finite number.", param, ctx)
        return number


RECORDING = click.Path(exists=True, path_type=Path)
"""A recording to read: an ``.mcap`` file, or the folder of a split recording set."""
