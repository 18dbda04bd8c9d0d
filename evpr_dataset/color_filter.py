"""The colour filter array of a colour DAVIS346: its layout, by libcaer's names.

A colour DAVIS346 has a 2×2 filter tile repeated over the whole chip, over the APS *and*
the DVS pixels: each event comes from a pixel under one colour.  libcaer reports the tile
in the APS module's ``COLOR_FILTER`` register (``caer_frame_event_color_filter``, reference
``davis346-protocol.md`` §6.6) and names it by four letters read **clockwise from the
top-left pixel**: top-left (even x, even y), top-right (odd x, even y), bottom-right
(odd x, odd y), bottom-left (even x, odd y), as libcaer's ``determinePixelColor`` places
them.  So ``RGBG`` (``COLOR_FILTER`` 1, the DAVIS346 colour) is the tile ``R G / G B`` with
red at the top-left, ROS's ``bayer_rggb``; the ``…W`` layouts put a white (unfiltered)
pixel in place of one green.  ``mono`` (0) is a camera without filters.

A recording stores the layout's name in the ``color_filter`` key of its ``evpr.sensor``
metadata record (:func:`set_color_filter`; ``record`` fills it from the camera's
register, ``import … --color-filter`` from the user; read back, typed, with
:attr:`~evpr_dataset.recording.RecordingReader.color_filter`).  A file without it does
not say (None), unless its ``evpr.device`` record (the camera's identity) does.

:func:`demosaic` turns a raw mosaic (an APS frame before demosaicing) into RGB with
OpenCV.  OpenCV names its Bayer codes after the **second row's second and third pixels**,
not the tile's top-left ones, so ROS's ``bayer_rggb`` is ``cv2.COLOR_BayerBG2RGB``
(``tests/test_color_filter.py`` checks every layout on a mosaic of a known image).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvprError

Channel = Literal["R", "G", "W", "B"]
"""A sub-grid's role: red, the first green, the second green or white, blue."""

COLOR_FILTER_CODES: dict[int, str] = {0: "mono", 1: "RGBG", 2: "GRGB", 3: "GBGR", 4: "BGRG",
                                      5: "RGBW", 6: "GRWB", 7: "WBGR", 8: "BWRG"}
"""libcaer's ``COLOR_FILTER`` register values and their names (``frame.h``)."""

COLOR_FILTER_NAMES: tuple[str, ...] = tuple(COLOR_FILTER_CODES.values())
"""Every valid layout name, ``mono`` first."""

METADATA_RECORD = "evpr.sensor"
"""Name of the metadata record holding facts of the sensor itself (the colour filter)."""
METADATA_KEY = "color_filter"
"""Key of the layout's name in the :data:`METADATA_RECORD` record."""

# Tile positions (row dy, column dx) in libcaer's clockwise reading order.
_CLOCKWISE = ((0, 0), (0, 1), (1, 1), (1, 0))

# ROS/OpenCV Bayer pattern (row-major letters of the tile) → OpenCV code, named after the
# second row's 2nd and 3rd pixels: the tile R G / G B is OpenCV's "BG".
_BAYER_CODES = {"rggb": "COLOR_BayerBG2RGB", "bggr": "COLOR_BayerRG2RGB",
                "gbrg": "COLOR_BayerGR2RGB", "grbg": "COLOR_BayerGB2RGB"}


class ColorFilterError(EvprError, ValueError):
    """A colour filter layout name that libcaer does not have, or a mosaic it cannot read."""


@dataclass(frozen=True)
class ColorFilter:
    """A colour filter layout (see the module docstring).

    Attributes:
        name: libcaer's name (``"RGBG"``, ..., ``"mono"``).

    """

    name: str

    def __post_init__(self) -> None:
        if self.name not in COLOR_FILTER_NAMES:
            raise ColorFilterError(
                f"colour filter {self.name!r} is unknown; use one of "
                f"{', '.join(COLOR_FILTER_NAMES)} (libcaer's names)")

    @property
    def code(self) -> int:
        """Libcaer's ``COLOR_FILTER`` value."""
        return COLOR_FILTER_NAMES.index(self.name)

    @property
    def is_color(self) -> bool:
        """Return whether the camera has colour filters (not ``mono``)."""
        return self.name != "mono"

    def offsets(self) -> dict[Channel, tuple[int, int]]:
        """Return each sub-grid's ``(dy, dx)`` in the 2×2 tile, by role.

        The first green in libcaer's reading order is ``G``, the second green (or the
        white pixel) ``W``, as rpg_e2vid names the DAVIS346 colour's channels: for
        ``RGBG``, R (0, 0), G (0, 1), W (1, 0), B (1, 1).
        """
        if not self.is_color:
            raise ColorFilterError("a 'mono' camera has no colour sub-grids")
        out: dict[Channel, tuple[int, int]] = {}
        for letter, pos in zip(self.name, _CLOCKWISE, strict=True):
            role: Channel = ("W" if "G" in out or letter == "W" else "G") if letter in "GW" \
                else letter  # type: ignore[assignment]
            out[role] = pos
        return out

    def bayer_pattern(self) -> str:
        """Return the tile as ROS's row-major pattern (``rggb``), white read as green."""
        off = self.offsets()
        tile = [["", ""], ["", ""]]
        for role, (dy, dx) in off.items():
            tile[dy][dx] = "g" if role in "GW" else role.lower()
        return tile[0][0] + tile[0][1] + tile[1][0] + tile[1][1]

    def __str__(self) -> str:
        return self.name


MONO = ColorFilter("mono")


def parse_color_filter(value: Any) -> ColorFilter:
    """Return the layout named ``value`` (a name, case-insensitive, or libcaer's code).

    Raises:
        ColorFilterError: not a layout libcaer has (the valid names are listed).

    """
    if isinstance(value, ColorFilter):
        return value
    if isinstance(value, bool):
        raise ColorFilterError(f"colour filter {value!r} is not a layout name")
    if isinstance(value, int):
        if value not in COLOR_FILTER_CODES:
            raise ColorFilterError(
                f"colour filter code {value} is unknown; libcaer's are 0..8 "
                f"({', '.join(f'{k} {v}' for k, v in COLOR_FILTER_CODES.items())})")
        return ColorFilter(COLOR_FILTER_CODES[value])
    text = str(value).strip()
    name = "mono" if text.lower() == "mono" else text.upper()
    return ColorFilter(name)


def set_color_filter(writer: Any, value: Any) -> ColorFilter:
    """Store the layout ``value`` in a recording being written (``writer.set_metadata``).

    Raises:
        ColorFilterError: not a layout libcaer has.

    """
    layout = parse_color_filter(value)
    writer.set_metadata(METADATA_RECORD, {METADATA_KEY: layout.name})
    return layout


def bayer_code(pattern: str) -> int:
    """Return OpenCV's Bayer → RGB code of a ROS pattern (``rggb``, ``bggr``, ...)."""
    import cv2

    name = _BAYER_CODES.get(pattern.lower())
    if name is None:
        raise ColorFilterError(
            f"Bayer pattern {pattern!r} is unknown; use one of {', '.join(_BAYER_CODES)}")
    code: int = getattr(cv2, name)
    return code


def encoding_pattern(encoding: str) -> str | None:
    """Return the Bayer pattern of a ``bayer_*`` encoding (``bayer_rggb16`` → ``rggb``)."""
    if not encoding.startswith("bayer_"):
        return None
    return encoding.removeprefix("bayer_")[:4]


def demosaic(mosaic: npt.NDArray[Any], pattern: str) -> npt.NDArray[Any]:
    """Return the ``(H, W, 3)`` RGB image of a raw ``(H, W)`` mosaic (uint8 or uint16).

    OpenCV's bilinear demosaicing (``cv2.cvtColor`` with the code of :func:`bayer_code`);
    the dtype is kept.  A white pixel of an ``…W`` layout is read as green.
    """
    import cv2

    img = np.ascontiguousarray(mosaic)
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise ColorFilterError(
            f"a mosaic is a 2-D uint8 or uint16 image, got {img.dtype} {img.shape}")
    out: npt.NDArray[Any] = cv2.cvtColor(img, bayer_code(pattern))
    return out


def mosaic_of(rgb: npt.NDArray[Any], pattern: str) -> npt.NDArray[Any]:
    """Return the raw mosaic a ``pattern`` camera records of an ``(H, W, 3)`` RGB image."""
    h, w = rgb.shape[:2]
    out = np.zeros((h, w), dtype=rgb.dtype)
    for i, letter in enumerate(pattern.lower()):
        dy, dx = divmod(i, 2)
        out[dy::2, dx::2] = rgb[dy::2, dx::2, "rgb".index(letter)]
    return out
