"""``evpr-dataset record``: record a DAVIS346 (or a mocked one) into an MCAP file."""

from __future__ import annotations

import contextlib
import json
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

import click

import evpr_dataset.mock  # noqa: F401 - registers the mock:// device URLs
from evpr_dataset.cli.camera_control import pixel_mask_from_file
from evpr_dataset.cli.record_cameras import several_cameras
from evpr_dataset.cli.record_options import gps_url_option, rig_option
from evpr_dataset.cli.record_output import (
    DISK_GUARD_EXIT,
    open_output,
    output_options,
    output_path,
)
from evpr_dataset.cli.unfinished import recover_command
from evpr_dataset.color_filter import COLOR_FILTER_CODES, set_color_filter
from evpr_dataset.davis import (
    CaptureResult,
    CaptureStatus,
    DeviceConfig,
    capture,
    load_preset,
    open_device,
)
from evpr_dataset.davis.autoexposure import AutoExposure
from evpr_dataset.davis.config import EXPOSURE_US_RANGE, FRAME_INTERVAL_US_MAX
from evpr_dataset.errors import RecordingExistsError
from evpr_dataset.gps.logger import GpsLogger, gps_summary
from evpr_dataset.liveview import record_view
from evpr_dataset.recording import recording_is_finished
from evpr_dataset.recording.disk_guard import DiskGuard
from evpr_dataset.recording.split import recording_bytes
from evpr_dataset.rig import RIG_METADATA, Rig

_STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)
"""Each asks the recording to stop: Ctrl-C, `kill`/`timeout`/a system shutdown, a hang-up."""


class _InterruptedAgain(BaseException):
    """A second stop signal: quit at once, leaving the file unfinished.

    Not a ``KeyboardInterrupt``, which :func:`capture` takes as a request to finish.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


class _StopSignals:
    """The record command's own handlers for :data:`_STOP_SIGNALS`.

    A process started in the background (``nohup ... &``) inherits SIGINT ignored, and
    the default SIGTERM and SIGHUP end it without finishing the file, so the command
    installs handlers of its own and puts the earlier ones back when done.  The first
    signal sets a flag that :func:`capture` polls, so the file is finished; a second one,
    while that is still going on, quits at once.  A SIGHUP that is ignored when the
    command starts stays ignored: ``nohup`` asked the recording to outlive the terminal.
    """

    def __init__(self, out: Path, *, status_line: bool) -> None:
        self.out = out
        self.received: int | None = None
        self.finished = False  # the file is complete: later signals change nothing
        self._status_line = status_line
        self.announced = False  # the stop has been announced on stderr
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        """Take over the signals (ValueError outside the main thread)."""
        for sig in _STOP_SIGNALS:
            current = signal.getsignal(sig)
            if sig == getattr(signal, "SIGHUP", None) and current is signal.SIG_IGN:
                continue
            signal.signal(sig, self._handle)
            self._previous[sig] = current

    def restore(self) -> None:
        """Put back the handlers found at :meth:`install`."""
        for sig, previous in self._previous.items():
            # None: a handler set outside Python, which cannot be put back; the default is.
            signal.signal(sig, signal.SIG_DFL if previous is None else previous)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is None:
            self.received = signum
            return
        if self.finished:
            return
        # A third signal ends the process at once, whatever the cleanup is doing.
        for sig in self._previous:
            signal.signal(sig, signal.SIG_DFL)
        raise _InterruptedAgain(signum)

    def requested(self) -> bool:
        """Whether a stop signal came (polled by :func:`capture`; says so the first time)."""
        if self.received is None:
            return False
        if not self.announced:
            self.announced = True
            end_status_line = "\n" if self._status_line else ""
            click.echo(f"{end_status_line}{_name(self.received)}: stopping and finishing "
                       f"{self.out} (interrupt again to quit at once, leaving it unfinished)",
                       err=True)
        return True


def _name(signum: int) -> str:
    return signal.Signals(signum).name


def _quit_message(out: Path, signum: int) -> str:
    """Say what a second signal left behind, with the command that finishes the file."""
    again = f"{_name(signum)} again: quit at once"
    if not out.exists():
        return f"{again}, before {out} was created"
    if recording_is_finished(out):  # it came as the last bytes were being written
        return f"{again}; {out} was already finished"
    return (f"{again}, so {out} is unfinished; `{recover_command(out)}` writes what it holds "
            "as a finished recording")


def _frame_interval(ctx: click.Context, param: click.Parameter, value: int) -> int:
    hint = ("give the µs from one frame's start to the next (40000 = 25 fps), or --no-aps "
            "for no frames")
    if value < 0:
        raise click.BadParameter(f"{value} µs is negative; {hint}", ctx=ctx, param=param)
    if value > FRAME_INTERVAL_US_MAX:
        raise click.BadParameter(f"{value} µs is over the camera's longest interval, "
                                 f"{FRAME_INTERVAL_US_MAX} µs; {hint}", ctx=ctx, param=param)
    if value == 0:
        # The register is a minimum start-to-start interval (reference §3.3), so 0 would
        # not turn frames off: the camera would take them back to back, as fast as it can.
        raise click.BadParameter(
            "0 is no interval: the camera would take frames back to back, as fast as "
            f"exposure and readout allow (a rate that depends on the exposure); {hint}",
            ctx=ctx, param=param)
    return value


def _status_line(out: Path, extra: Callable[[], str] | None = None,
                 ) -> Callable[[CaptureStatus], None]:
    def show(s: CaptureStatus) -> None:
        size = recording_bytes(out) / 1e6
        click.echo(
            f"\r{s.elapsed_s:8.1f} s  {s.event_rate_hz / 1e6:6.2f} Mev/s  "
            f"{s.frame_rate_hz:5.1f} fps  {s.imu_rate_hz:6.0f} IMU/s  "
            f"dropped {s.dropped_transfers}  garbled {s.garbled_words}  "
            f"queue {s.queue_depth}/{s.queue_capacity}  {size:8.1f} MB "
            + (f" {extra()} " if extra is not None else ""),
            nl=False, err=True)
    return show


@click.command()
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--device", "urls", default=("usb://",), show_default=True, multiple=True,
              help="usb://, usb://SERIAL or mock://?scene=...&seed=...&rate=...; repeat it "
                   "for cameras on one sync cable (one recording, /dvs0/..., /dvs1/...). "
                   "?transfers=N sets the USB transfers kept in flight (default 8; 1 reads "
                   "one at a time).")
@click.option("--biases", default="libcaer", show_default=True,
              help="A preset (libcaer, rpg_dvs_ros, ddd17) or a YAML file.")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop after this many seconds of device time (default: Ctrl-C).")
@click.option("--no-aps", is_flag=True, help="Record no APS frames.")
@click.option("--no-imu", is_flag=True, help="Record no IMU samples.")
@click.option("--exposure-us", type=click.IntRange(*EXPOSURE_US_RANGE), default=4000,
              show_default=True,
              help="APS exposure, µs.")
@click.option("--frame-interval-us", type=int, default=40_000, show_default=True,
              callback=_frame_interval,
              help="APS frame interval: µs from one frame's start to the next (40000 = 25 "
                   "fps); frames come no faster than exposure and readout allow.")
@click.option("--auto-exposure", is_flag=True,
              help="Steer the APS exposure towards a mid-grey mean, a bounded step a frame "
                   "(starting from --exposure-us); the changes go into the metadata.")
@click.option("--mask-hot-pixels", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Silence the pixels of this hot_pixels.txt (as `clean` "
                                 "writes it) in the camera's pixel filter (up to 8).")
@click.option("--realtime/--no-realtime", default=True, show_default=True,
              help="mock:// only: stream in real time, or as fast as the file is written.")
@click.option("--overwrite", is_flag=True, help="Replace OUT if it exists.")
@click.option("--progress/--no-progress", default=None,
              help="Live status line (default: on when stderr is a terminal).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as one JSON object.")
@click.option("--view", is_flag=True,
              help="Serve a live view (events, APS frame, rates, drops, disk) on 127.0.0.1; "
                   "its URL, with the access token, is printed on stderr.")
@click.option("--view-port", type=click.IntRange(0, 65535), default=0, show_default=True,
              help="The live view's port (0: a free one).")
@click.option("--gps", "gps_url", default=None, metavar="URL", callback=gps_url_option,
              help="Log a GPS receiver too: serial:///dev/ttyUSB0?baud=9600 or "
                   "gpsd://127.0.0.1:2947.")
@click.option("--rig", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              is_eager=True, callback=rig_option,
              help="A rig file (YAML): devices, biases, frames, IMU, GPS, splitting; options "
                   "given on the command line override it.")
@output_options
@click.pass_context
def record(ctx: click.Context, out: Path, urls: tuple[str, ...], biases: str,
           duration: float | None,
           no_aps: bool, no_imu: bool, exposure_us: int, frame_interval_us: int,
           auto_exposure: bool, mask_hot_pixels: Path | None,
           realtime: bool, overwrite: bool, progress: bool | None, as_json: bool,
           view: bool, view_port: int, gps_url: str | None, rig: Rig | None,
           split_bytes: int | None, split_us: int | None, min_free: int) -> None:
    """Record a camera into OUT.mcap: events, frames, IMU, health, configuration.

    Ctrl-C, SIGTERM (`kill`, `timeout`, a shutdown) and SIGHUP stop and finish the file
    (exit 0); a second one while it is being finished quits at once and prints the
    `evpr-dataset recover` command that finishes it.  An unplugged camera also finishes
    the file, then exits 1 with the reason.  A mocked camera streaming a scene of finite
    length (``duration_s=``, ``scene=route``) stops by itself when the scene is over
    (exit 0).  ``--split-size``/``--split-duration`` write OUT as a folder of parts that
    every command reads as one recording; when OUT's disk has less than ``--min-free``
    left, the recording stops and is finished, and the command exits 3.  Several
    ``--device`` record cameras on one sync cable, on the master's clock, into one file.
    """
    out = output_path(out, split=split_bytes is not None or split_us is not None)
    if out.exists() and not overwrite:
        raise RecordingExistsError(out)  # bad input like any other: exit 1, one line
    if auto_exposure and no_aps:
        raise click.UsageError("--auto-exposure steers the APS frames; drop --no-aps")
    mask = () if mask_hot_pixels is None else pixel_mask_from_file(mask_hot_pixels)
    config = DeviceConfig(biases=load_preset(biases), aps=not no_aps, imu=not no_imu,
                          exposure_us=exposure_us, frame_interval_us=frame_interval_us,
                          pixel_mask=mask)
    show = progress if progress is not None else sys.stderr.isatty()
    gps = None if gps_url is None else GpsLogger(gps_url)
    stops = _StopSignals(out, status_line=show)
    guard = DiskGuard(out, min_free)
    guard.check_start()
    if len(urls) > 1:
        several_cameras(ctx, out, urls, config=config, duration=duration, realtime=realtime,
                        overwrite=overwrite, as_json=as_json, stops=stops, guard=guard,
                        split_bytes=split_bytes, split_us=split_us, gps=gps)
        return
    url = urls[0]
    try:
        with (open_device(url, realtime=realtime) as cam,
              record_view(view, cam.info.sensor_size, out, port=view_port,
                          on_status=(_status_line(out, None if gps is None else gps.status_text)
                                     if show else None),
                          announce=lambda u: click.echo(f"live view: {u}", err=True)) as live):
            cam.configure(config)
            if gps is not None and live.view is not None:
                gps.on_fix = live.view.show_gps  # the page shows the latest fix
            # Outside the main thread (ValueError) Ctrl-C arrives as KeyboardInterrupt.
            with contextlib.suppress(ValueError):
                stops.install()
            rec = open_output(out, sensor_size=cam.info.sensor_size, overwrite=overwrite,
                              split_bytes=split_bytes, split_us=split_us)
            if cam.info.color_filter in COLOR_FILTER_CODES:  # the camera's own register
                set_color_filter(rec, cam.info.color_filter)
            if rig is not None:
                rec.set_metadata(RIG_METADATA, rig.metadata())
            sink = rec if gps is None else gps.start().sink(rec)
            try:
                result = capture(cam, sink, duration_s=duration, on_status=live.on_status,
                                 stop_requested=lambda: stops.requested() or guard.requested(),
                                 observers=[*([AutoExposure(cam)] if auto_exposure else []),
                                            *live.observers, *(() if gps is None else (gps,))])
            except _InterruptedAgain:
                raise  # quit at once: the file stays as it is
            except BaseException:
                rec.close()  # keep what was recorded, whatever went wrong
                raise
            finally:
                if gps is not None:
                    gps.close()
            rec.close()
            stops.finished = True
    except _InterruptedAgain as again:
        click.echo(_quit_message(out, again.signum), err=True)
        ctx.exit(128 + again.signum)
    finally:
        stops.restore()
    if show and not stops.announced:
        click.echo("", err=True)  # end the status line
    _report(ctx, out, result, None if gps is None else gps.metadata(), stops.received,
            as_json=as_json)
    if guard.tripped:
        click.echo(guard.message(), err=True)
        ctx.exit(DISK_GUARD_EXIT)


def _report(ctx: click.Context, out: Path, result: CaptureResult,
            gps_meta: dict[str, Any] | None, stop_signal: int | None, *, as_json: bool) -> None:
    """Say how the recording ended: the totals on stdout, why it stopped on stderr.

    An unplugged or failed camera exits 1 (the file is complete all the same).
    """
    size_mb = recording_bytes(out) / 1e6
    if as_json:
        click.echo(json.dumps({**result.to_dict(), "path": str(out), "file_mb": size_mb,
                               **({} if gps_meta is None else {"gps": gps_meta})}))
    else:
        click.echo(
            f"{out}: {result.duration_s:.2f} s, {result.events:,} events, {result.frames} "
            f"frames, {result.imu_samples:,} IMU samples, {size_mb:.1f} MB; dropped "
            f"{result.dropped_transfers} transfers, {result.decoder.garbled_words} garbled "
            f"words ({result.stop_reason})")
        if gps_meta is not None:
            click.echo(gps_summary(gps_meta))
    if result.stop_reason == "interrupted" and stop_signal is not None:
        click.echo(f"stopped by {_name(stop_signal)} after {result.duration_s:.2f} s; "
                   f"{out} is complete", err=True)
    if result.stop_reason == "ended":
        click.echo(f"the camera's stream ended after {result.duration_s:.2f} s (the scene "
                   f"is over); {out} is complete", err=True)
    if result.stop_reason in ("disconnected", "error"):
        click.echo(f"error: {result.error}; the recording up to then is complete in {out}",
                   err=True)
        ctx.exit(1)
