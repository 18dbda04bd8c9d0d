"""``evpr-dataset record``: record a DAVIS346 (or a mocked one) into an MCAP file."""

from __future__ import annotations

import json
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from types import FrameType

import click

import evpr_dataset.mock  # noqa: F401 - registers the mock:// device URLs
from evpr_dataset.davis import (
    CaptureStatus,
    DeviceConfig,
    capture,
    load_preset,
    open_device,
)
from evpr_dataset.errors import RecordingExistsError
from evpr_dataset.recording import RecordingWriter


def _status_line(out: Path) -> Callable[[CaptureStatus], None]:
    def show(s: CaptureStatus) -> None:
        try:
            size = out.stat().st_size / 1e6
        except OSError:
            size = 0.0
        click.echo(
            f"\r{s.elapsed_s:8.1f} s  {s.event_rate_hz / 1e6:6.2f} Mev/s  "
            f"{s.frame_rate_hz:5.1f} fps  {s.imu_rate_hz:6.0f} IMU/s  "
            f"dropped {s.dropped_transfers}  garbled {s.garbled_words}  "
            f"queue {s.queue_depth}/{s.queue_capacity}  {size:8.1f} MB ",
            nl=False, err=True)
    return show


@click.command()
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--device", "url", default="usb://", show_default=True,
              help="usb://, usb://SERIAL or mock://?scene=...&seed=...&rate=...")
@click.option("--biases", default="libcaer", show_default=True,
              help="A preset (libcaer, rpg_dvs_ros, ddd17) or a YAML file.")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop after this many seconds of device time (default: Ctrl-C).")
@click.option("--no-aps", is_flag=True, help="Record no APS frames.")
@click.option("--no-imu", is_flag=True, help="Record no IMU samples.")
@click.option("--exposure-us", type=int, default=4000, show_default=True,
              help="APS exposure, µs.")
@click.option("--frame-interval-us", type=int, default=40_000, show_default=True,
              help="APS frame interval, µs (40000 = 25 fps).")
@click.option("--realtime/--no-realtime", default=True, show_default=True,
              help="mock:// only: stream in real time, or as fast as the file is written.")
@click.option("--overwrite", is_flag=True, help="Replace OUT if it exists.")
@click.option("--progress/--no-progress", default=None,
              help="Live status line (default: on when stderr is a terminal).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as one JSON object.")
@click.pass_context
def record(ctx: click.Context, out: Path, url: str, biases: str, duration: float | None,
           no_aps: bool, no_imu: bool, exposure_us: int, frame_interval_us: int,
           realtime: bool, overwrite: bool, progress: bool | None, as_json: bool) -> None:
    """Record a camera into OUT.mcap: events, frames, IMU, health, configuration.

    Ctrl-C stops and finishes the file (exit 0); an unplugged camera also finishes it,
    then exits 1 with the reason.  A mocked camera streaming a scene of finite length
    (``duration_s=``, ``scene=route``) stops by itself when the scene is over (exit 0).
    """
    if out.exists() and not overwrite:
        raise RecordingExistsError(out)  # bad input like any other: exit 1, one line
    config = DeviceConfig(biases=load_preset(biases), aps=not no_aps, imu=not no_imu,
                          exposure_us=exposure_us, frame_interval_us=frame_interval_us)
    show = progress if progress is not None else sys.stderr.isatty()
    stop = {"requested": False}

    def on_sigint(signum: int, frame: FrameType | None) -> None:
        if stop["requested"]:
            raise KeyboardInterrupt  # a second Ctrl-C does not wait
        stop["requested"] = True

    with open_device(url, realtime=realtime) as cam:
        cam.configure(config)
        with RecordingWriter(out, sensor_size=cam.info.sensor_size, overwrite=overwrite) as rec:
            try:
                previous = signal.signal(signal.SIGINT, on_sigint)
            except ValueError:  # not the main thread: Ctrl-C arrives as KeyboardInterrupt
                previous = None
            try:
                result = capture(cam, rec, duration_s=duration,
                                 on_status=_status_line(out) if show else None,
                                 stop_requested=lambda: stop["requested"])
            finally:
                if previous is not None:
                    signal.signal(signal.SIGINT, previous)
    if show:
        click.echo("", err=True)
    size_mb = out.stat().st_size / 1e6
    if as_json:
        click.echo(json.dumps({**result.to_dict(), "path": str(out), "file_mb": size_mb}))
    else:
        click.echo(
            f"{out}: {result.duration_s:.2f} s, {result.events:,} events, {result.frames} "
            f"frames, {result.imu_samples:,} IMU samples, {size_mb:.1f} MB; dropped "
            f"{result.dropped_transfers} transfers, {result.decoder.garbled_words} garbled "
            f"words ({result.stop_reason})")
    if result.stop_reason == "ended":
        click.echo(f"the camera's stream ended after {result.duration_s:.2f} s (the scene "
                   f"is over); {out} is complete", err=True)
    if result.stop_reason in ("disconnected", "error"):
        click.echo(f"error: {result.error}; the recording up to then is complete in {out}",
                   err=True)
        ctx.exit(1)
