"""``evpr-dataset render``: a recording as a video (events beside APS frames)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from evpr_dataset.cli.unfinished import warn_if_unfinished


@click.command("render")
@click.argument("recording", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=25.0,
              show_default=True, help="Frames per second of video.")
@click.option("--speed", type=click.FloatRange(min=0, min_open=True), default=1.0,
              show_default=True, help="Seconds of recording per second of video (0.1: slow "
                                      "motion).")
@click.option("--window-ms", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Events drawn in one frame, ms before its time [default: one frame's "
                   "step, speed/fps].")
@click.option("--from", "from_s", type=click.FloatRange(min=0), default=None,
              help="Start, seconds after the recording's start.")
@click.option("--to", "to_s", type=click.FloatRange(min=0, min_open=True), default=None,
              help="End, seconds after the recording's start.")
@click.option("--scale", type=click.IntRange(min=1, max=8), default=2, show_default=True,
              help="Each sensor pixel as a SCALE x SCALE block.")
@click.option("--format", "fmt", type=click.Choice(["mp4", "avi", "gif", "png"]), default=None,
              help="mp4, avi, gif, or png (a folder of pictures) [default: from OUT's suffix; "
                   "none: png].")
@click.option("--no-frames", is_flag=True, help="Events only, without the APS frames.")
@click.option("--overwrite", is_flag=True, help="Replace OUT (and its frame table) if it exists.")
@click.option("--json", "as_json", is_flag=True, help="Print what was written as JSON.")
def render(recording: Path, out: Path, fps: float, speed: float, window_ms: float | None,
           from_s: float | None, to_s: float | None, scale: int, fmt: str | None,
           no_frames: bool, overwrite: bool, as_json: bool) -> None:
    """Render RECORDING as a video OUT: events of each frame's window beside the APS frames.

    Below the pictures, the time since the recording's start and the event rate.  OUT.mp4
    and .avi through OpenCV's video writer, .gif (short clips), or a folder of PNG
    pictures (lossless).  Every frame's times go to a table: NAME.frames.csv beside a
    file, frames.csv in a folder.
    """
    from evpr_dataset.video import RenderOptions
    from evpr_dataset.video import render as render_video

    opts = RenderOptions(fps=fps, speed=speed,
                         window_us=None if window_ms is None else max(1, round(window_ms * 1e3)),
                         from_s=from_s, to_s=to_s, scale=scale, frames=not no_frames, fmt=fmt)
    result = render_video(recording, out, opts, overwrite=overwrite)
    warn_if_unfinished([recording])
    if as_json:
        click.echo(json.dumps({"out": str(result.out), "table": str(result.table),
                               "format": result.fmt, "frames": result.frames,
                               "width": result.width, "height": result.height,
                               "start_us": result.start_us, "end_us": result.end_us,
                               "step_us": result.step_us, "window_us": result.window_us}))
    else:
        click.echo(f"{result.out}: {result.frames} frames ({result.fmt}, {result.width}x"
                   f"{result.height}, {result.step_us / 1e3:g} ms of recording each); "
                   f"frame times in {result.table}")
