"""Checks on drawn matplotlib figures: nothing of what a plot says may be cut off."""

from __future__ import annotations

from typing import Any


def labelled_artists(fig: Any) -> list[Any]:
    """Legends, titles, axis labels and annotations of ``fig`` that show some text."""
    found: list[Any] = [*fig.legends, *fig.texts]
    if getattr(fig, "_suptitle", None) is not None:
        found.append(fig._suptitle)
    for ax in fig.axes:
        found += [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label,
                  *ax.texts]
        if ax.get_legend() is not None:
            found.append(ax.get_legend())
    return [a for a in found if a.get_visible() and (not hasattr(a, "get_text") or a.get_text())]


def outside_the_figure(fig: Any, *, tolerance_px: float = 1.0) -> list[str]:
    """Draw ``fig`` and name what reaches past its edges (an empty list when nothing does)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    page = fig.bbox
    problems = []
    for artist in labelled_artists(fig):
        box = artist.get_window_extent(renderer)
        if (box.x0 < page.x0 - tolerance_px or box.y0 < page.y0 - tolerance_px
                or box.x1 > page.x1 + tolerance_px or box.y1 > page.y1 + tolerance_px):
            what = artist.get_text() if hasattr(artist, "get_text") else type(artist).__name__
            problems.append(f"{what!r} at {box.bounds} outside {page.bounds}")
    tight = fig.get_tightbbox(renderer)  # everything drawn, tick labels included (inches)
    size = fig.get_size_inches()
    slack = tolerance_px / fig.dpi
    if (tight.x0 < -slack or tight.y0 < -slack or tight.x1 > size[0] + slack
            or tight.y1 > size[1] + slack):
        problems.append(f"drawn area {tight.bounds} exceeds the figure {tuple(size)} (inches)")
    return problems


def inside(inner: Any, outer: Any, *, tolerance_px: float = 1.0) -> bool:
    """Whether display-space box ``inner`` lies within ``outer``."""
    return bool(inner.x0 >= outer.x0 - tolerance_px and inner.y0 >= outer.y0 - tolerance_px
                and inner.x1 <= outer.x1 + tolerance_px and inner.y1 <= outer.y1 + tolerance_px)
