"""The cleaning report: a JSON summary, ``hot_pixels.txt``, four pictures and the scores.

Pictures are drawn with matplotlib's Agg canvas directly (no pyplot), so writing a
report never changes the backend of a program that uses matplotlib itself.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import numpy.typing as npt
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from evpr_dataset.cleaning._common import CleaningError
from evpr_dataset.cleaning.hotpixels import BOTH, write_hot_pixels
from evpr_dataset.cleaning.result import CleanResult

SUMMARY_FILE = "summary.json"
HOT_PIXELS_FILE = "hot_pixels.txt"
HOT_PIXEL_MAP_FILE = "hot_pixel_map.png"
EVENT_RATE_FILE = "event_rate.png"
HISTOGRAM_FILE = "pixel_count_histograms.png"
STAGES_FILE = "removed_by_stage.png"
SCORES_FILE = "scores.txt"


def write_report(result: CleanResult, directory: str | os.PathLike[str]) -> dict[str, Path]:
    """Write the report of a cleaning run into ``directory`` (created if missing).

    Files: ``summary.json`` (:meth:`CleanResult.summary`), ``hot_pixels.txt`` (``x, y``
    per line), ``hot_pixel_map.png`` (hot pixels over the input's event-count image),
    ``event_rate.png`` (input and output event rate over time, bursts marked) and
    ``pixel_count_histograms.png`` (per-pixel counts before and after),
    ``removed_by_stage.png`` (the rate of events each stage removed over time, with the
    share of the input each removed) and, when the input was labelled, ``scores.txt``
    (precision, recall and F1 per stage and noise kind; also in the summary).  Returns
    the paths by kind.
    """
    out = Path(directory)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CleaningError(f"cannot create report folder {out}: {exc.strerror}") from exc
    paths = {
        "summary": out / SUMMARY_FILE, "hot_pixels": out / HOT_PIXELS_FILE,
        "hot_pixel_map": out / HOT_PIXEL_MAP_FILE, "event_rate": out / EVENT_RATE_FILE,
        "histograms": out / HISTOGRAM_FILE, "removed_by_stage": out / STAGES_FILE,
    }
    if result.scores is not None:
        paths["scores"] = out / SCORES_FILE
    summary = result.summary()
    summary["report_files"] = {k: p.name for k, p in paths.items()}
    try:
        paths["summary"].write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise CleaningError(f"cannot write {paths['summary']}: {exc.strerror}") from exc
    write_hot_pixels(paths["hot_pixels"], result.hot_pixels)
    _hot_pixel_map(result, paths["hot_pixel_map"])
    _event_rate(result, paths["event_rate"])
    _histograms(result, paths["histograms"])
    _removed_by_stage(result, paths["removed_by_stage"])
    if result.scores is not None:
        from evpr_dataset.cleaning.scoring import format_scores

        text = "\n".join(format_scores(result.scores)) + "\n"
        try:
            paths["scores"].write_text(text, encoding="utf-8")
        except OSError as exc:
            raise CleaningError(f"cannot write {paths['scores']}: {exc.strerror}") from exc
    return paths


def _figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> None:
    try:
        fig.savefig(path)
    except OSError as exc:
        raise CleaningError(f"cannot write {path}: {exc.strerror}") from exc


def _hot_pixel_map(result: CleanResult, path: Path) -> None:
    width, height = result.sensor_size
    total = result.counts_before.sum(axis=0)
    fig = _figure(8.0, 8.0 * height / width + 0.8)
    ax = fig.add_subplot()
    image = ax.imshow(np.log10(1.0 + total), cmap="gray", interpolation="nearest")
    fig.colorbar(image, ax=ax, shrink=0.8, label="log10(1 + events per pixel)")
    hot = result.hot_pixels
    for polarity, colour, label in ((BOTH, "red", "hot"), (1, "red", "hot (ON)"),
                                    (0, "deepskyblue", "hot (OFF)")):
        sel = hot.polarity == polarity
        if sel.any():
            ax.scatter(hot.x[sel], hot.y[sel], s=40, facecolors="none", edgecolors=colour,
                       linewidths=0.9, label=f"{label}: {int(sel.sum())}")
    if len(hot):
        ax.legend(loc="upper right", fontsize="small")
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    ax.set_xlabel("x [px]")
    ax.set_ylabel("y [px]")
    ax.set_title(f"Event counts of the input and {len(hot)} hot pixels ({hot.rule} rule)")
    _save(fig, path)


def _event_rate(result: CleanResult, path: Path) -> None:
    bin_s = result.timeline_bin_us / 1e6
    t_s = np.arange(result.timeline_in.size) * bin_s
    fig = _figure(10.0, 4.0)
    ax = fig.add_subplot()
    ax.step(t_s, result.timeline_in / bin_s, where="post", color="0.55", lw=0.8, label="input")
    ax.step(t_s, result.timeline_out / bin_s, where="post", color="tab:blue", lw=0.8,
            label="output")
    if result.bursts:
        first = result.first_event_us
        spans = [((b.start_us - first) / 1e6, (b.end_us - b.start_us) / 1e6)
                 for b in result.bursts]
        ax.broken_barh(spans, (0.0, 1.0), transform=ax.get_xaxis_transform(), color="red",
                       alpha=0.3)
        # A 500 µs burst is narrower than a pixel on a long timeline: mark it on top too.
        ax.scatter([s for s, _w in spans], np.full(len(spans), 0.98), marker="v", s=18,
                   color="red", transform=ax.get_xaxis_transform(), clip_on=False,
                   label=f"bursts: {len(spans)}")
    if result.options.drop_first_us:
        ax.axvspan(0.0, result.options.drop_first_us / 1e6, color="0.8", alpha=0.5,
                   label="dropped start")
    ax.set_xlabel("time since the first event [s]")
    ax.set_ylabel(f"events/s (bins of {result.timeline_bin_us / 1000:g} ms)")
    ax.set_xlim(0.0, max(float(t_s[-1]) + bin_s if t_s.size else bin_s, bin_s))
    ax.set_ylim(bottom=0.0)
    ax.legend(loc="upper right", fontsize="small")
    ax.set_title("Event rate before and after cleaning")
    _save(fig, path)


def _count_bins(values: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.float64], bool]:
    """Histogram bins for per-pixel counts, and whether the count axis is logarithmic.

    Hot pixels sit orders of magnitude above the rest, so wide ranges get log-spaced bins.
    """
    top = int(values.max()) if values.size else 1
    if top <= 100:
        return np.arange(0.5, top + 1.5, 1.0), False
    return np.geomspace(0.9, top * 1.1, 80), True


def _histograms(result: CleanResult, path: Path) -> None:
    before = result.counts_before.sum(axis=0).ravel()
    after = result.counts_after.sum(axis=0).ravel()
    bins, log_x = _count_bins(before)
    fig = _figure(10.0, 4.0)
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    for ax, counts, name in ((axes[0], before, "before"), (axes[1], after, "after")):
        fired = counts[counts > 0]
        if fired.size:
            ax.hist(fired, bins=bins, color="tab:blue" if name == "after" else "0.45", log=True)
        ax.set_title(f"{name}: {int(counts.sum()):,} events on {int(fired.size):,} pixels")
        ax.set_xlabel("events per pixel")
        if log_x:
            ax.set_xscale("log")
    axes[0].set_ylabel("pixels")
    for plane in result.hot_pixels.planes:
        if plane.threshold is not None and plane.polarity == BOTH:
            for ax in axes:
                ax.axvline(plane.threshold, color="red", ls="--", lw=1.0,
                           label=f"hot threshold {plane.threshold:.1f}")
            axes[0].legend(fontsize="small")
    _save(fig, path)


def _removed_by_stage(result: CleanResult, path: Path) -> None:
    """Draw the rate of events each stage removed over time, with each one's share."""
    bin_s = result.timeline_bin_us / 1e6
    fig = _figure(10.0, 4.0)
    ax = fig.add_subplot()
    n_in = max(result.events_in, 1)
    drawn = 0
    for stage, counts in result.timeline_removed.items():
        removed = result.removed.get(stage, 0)
        if not removed:
            continue
        t_s = np.arange(counts.size) * bin_s
        ax.step(t_s, counts / bin_s, where="post", lw=0.8,
                label=f"{stage.replace('_', ' ')}: {removed:,} ({100 * removed / n_in:.2f} %)")
        drawn += 1
    if not drawn:
        ax.text(0.5, 0.5, "no stage removed any event", ha="center", va="center",
                transform=ax.transAxes)
    else:
        ax.legend(loc="upper right", fontsize="small")
    ax.set_xlabel("time since the first event [s]")
    ax.set_ylabel(f"events removed/s (bins of {result.timeline_bin_us / 1000:g} ms)")
    if drawn:
        # A burst removes in one bin a thousand times what a filter removes per bin.
        ax.set_yscale("log", nonpositive="mask")
        ax.set_ylim(bottom=0.5 / bin_s)
    ax.set_title("What each cleaning stage removed, over time (share of the input)")
    _save(fig, path)
