"""What ``record --mask-hot-pixels`` and ``record --auto-exposure`` set up on the camera."""

from __future__ import annotations

from pathlib import Path

import click

from evpr_dataset.davis.config import PIXEL_MASK_SLOTS
from evpr_dataset.davis.constants import DAVIS346_COLUMNS, DAVIS346_ROWS

SENSOR_SIZE = (DAVIS346_ROWS, DAVIS346_COLUMNS)
"""The DAVIS346's output ``(width, height)``, which a list for its pixel filter must fit."""


def pixel_mask_from_file(path: Path) -> tuple[tuple[int, int], ...]:
    """Read a ``hot_pixels.txt`` (as ``clean`` writes it) into the camera's pixel mask.

    An unreadable list, or one with a pixel outside the sensor, raises
    :class:`~evpr_dataset.cleaning.CleaningError` (one line naming the file).  The camera
    silences at most :data:`PIXEL_MASK_SLOTS` pixels: of a longer list (hottest first,
    as ``clean`` writes it) the first ones are masked and stderr says so.
    """
    # Imported here: only this option needs the cleaning package.
    from evpr_dataset.cleaning.hotpixels import read_hot_pixels

    pixels = read_hot_pixels(path, SENSOR_SIZE).pixels()
    if not pixels:
        click.echo(f"note: {path} lists no pixels; the camera masks none", err=True)
    if len(pixels) > PIXEL_MASK_SLOTS:
        click.echo(
            f"note: the camera's pixel filter holds {PIXEL_MASK_SLOTS} pixels; masking the "
            f"first {PIXEL_MASK_SLOTS} of the {len(pixels)} in {path} (a list from clean is "
            f"hottest first); `evpr-dataset clean --hot-pixels-file {path}` removes the "
            "others from the recording", err=True)
    return tuple((int(x), int(y)) for x, y in pixels[:PIXEL_MASK_SLOTS])
