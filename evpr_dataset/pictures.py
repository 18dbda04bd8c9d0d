"""Events drawn as a picture: ON and OFF colours on a dark background.

The live view of a recording and ``evpr-dataset render`` draw events the same way, so a
video looks like what was seen in the field.  A picture is built in two steps: a plane of
polarity *codes* (:data:`NO_EVENT`, :data:`OFF`, :data:`ON`), then :func:`colour`, one
table look-up.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from evpr_dataset.events import EventArray, SensorSize

NO_EVENT, OFF, ON = 0, 1, 2
"""Polarity codes of a plane: no event, OFF (darker), ON (brighter)."""

BACKGROUND_RGB = (24, 24, 24)
OFF_RGB = (255, 72, 48)
ON_RGB = (72, 176, 255)
POLARITY_RGB: npt.NDArray[np.uint8] = np.array([BACKGROUND_RGB, OFF_RGB, ON_RGB],
                                               dtype=np.uint8)
"""Colour of each polarity code (rows indexed by code), RGB."""


def mark_latest(plane: npt.NDArray[np.uint8], events: EventArray, width: int) -> None:
    """Set each event's pixel of the flat ``plane`` to its polarity code, in place.

    Where a pixel has several events one of them wins (numpy does not say which): cheap
    enough for a live view of millions of events a second, where one frame lasts 50 ms.
    """
    flat = events["y"].astype(np.intp) * width + events["x"]
    plane[flat] = events["p"] + 1  # OFF = p 0 + 1, ON = p 1 + 1


def net_polarity(events: EventArray, sensor_size: SensorSize) -> npt.NDArray[np.uint8]:
    """Return the ``(height, width)`` code plane of the events' net polarity per pixel.

    ON where a pixel had more ON than OFF events, OFF where fewer, no event where as many
    (or none): the same for any order of the events, so a rendered frame is exact.
    """
    width, height = sensor_size
    flat = events["y"].astype(np.intp) * width + events["x"]
    sign = events["p"].astype(np.int64) * 2 - 1
    net = np.bincount(flat, weights=sign, minlength=width * height)[: width * height]
    codes = np.where(net > 0, ON, np.where(net < 0, OFF, NO_EVENT)).astype(np.uint8)
    return codes.reshape(height, width)


def colour(codes: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """Return the RGB picture ``codes.shape + (3,)`` of a plane of polarity codes."""
    out: npt.NDArray[np.uint8] = POLARITY_RGB[codes]
    return out
