"""``evpr-dataset localize``: live place recognition against a prior traverse."""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import click

from evpr_dataset.errors import EvalError, RecordingExistsError
from evpr_dataset.localize.answers import Answer, AnswerBus, Tally, json_lines, live_view
from evpr_dataset.localize.core import MODES
from evpr_dataset.localize.live import LocalizeObserver, replay
from evpr_dataset.localize.session import NullSink, Plan, plan
from evpr_dataset.progress import configure as configure_progress
from evpr_dataset.vpr.ensembles import RULES

_FILE = click.Path(exists=True, dir_okay=False, path_type=Path)


@click.command("localize")
@click.option("--reference", required=True, type=_FILE,
              help="The prior traverse to localise against (.mcap).")
@click.option("--device", "url", default=None,
              help="Localise a camera live (usb://, mock://...).")
@click.option("--replay", "query", type=_FILE, default=None,
              help="Localise a recorded query traverse (.mcap) instead of a camera.")
@click.option("--speed", type=click.FloatRange(min=0), default=1.0, show_default=True,
              help="With --replay: times real time; 0 = as fast as possible (the answers "
                   "are then exactly those of `eval`).")
@click.option("--gt", type=_FILE, default=None,
              help="With --replay: the pair's ground truth; its places are answered and "
                   "P@100R is printed at the end.")
@click.option("--config", "config_path", type=_FILE, default=None,
              help="The eval configuration (windows, model, metric, approximate window).")
@click.option("--cache-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Descriptor cache (the eval cache; overrides the configuration's).")
@click.option("--mode", type=click.Choice(MODES), default="full", show_default=True,
              help="full ensemble, the approximate one (one query window set), or both.")
@click.option("--rule", type=click.Choice(RULES), default="mean", show_default=True,
              help="How the full ensemble combines its members.")
@click.option("--approximate-window", default=None,
              help="The approximate ensemble's query window set (e.g. T66ms).")
@click.option("--period", "period_s", type=click.FloatRange(min=0, min_open=True),
              default=1.0, show_default=True,
              help="Without --gt: seconds between places.")
@click.option("--every-m", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Places every this many metres travelled, from the GNSS fixes: the "
                   "--replay recording's /gps/fix, or live those of --gps.")
@click.option("--gps", "gps_url", default=None, metavar="URL",
              help="With --device: a GNSS receiver to read beside the camera (as record "
                   "--gps), e.g. gpsd://127.0.0.1:2947; --every-m places by its fixes.")
@click.option("--record", "record_to", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="With --device: record the query traverse here, answers "
                                 "included (/evpr/localization).")
@click.option("--overwrite", is_flag=True, help="With --record: replace the file.")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="With --device: stop after this many seconds.")
@click.option("--budget-ms", type=click.FloatRange(min=0), default=250.0, show_default=True,
              help="An answer later than this after its place time counts as late.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Write the answers as JSON lines here (default: stdout).")
@click.option("--view", is_flag=True,
              help="With --device: serve the live view on 127.0.0.1 (events, rates, drops) "
                   "with the latest answer; its URL is printed.")
@click.option("--view-port", type=click.IntRange(0, 65535), default=0, show_default=True,
              help="The live view's port (0: a free one).")
@click.option("--quiet", is_flag=True, help="No status line.")
def localize(reference: Path, url: str | None, query: Path | None, speed: float,
             gt: Path | None, config_path: Path | None, cache_dir: Path | None, mode: str,
             rule: str, approximate_window: str | None, period_s: float,
             every_m: float | None, gps_url: str | None, record_to: Path | None,
             overwrite: bool, duration: float | None,
             budget_ms: float, out_path: Path | None, view: bool, view_port: int,
             quiet: bool) -> None:
    """Answer, at every place time, which reference place the stream is at.

    The reference is described once (through the eval cache); the live stream, from
    --device or --replay, is cut into the configured windows as events arrive, and at
    each place (every --period seconds, or the --gt places) the members are described
    and matched.  Each answer is one JSON line: the best reference place, its distance,
    the margin to the second best and the latency.  The summary (latency percentiles,
    drops and, with --gt, P@100R) goes to stderr at the end.
    """
    if (url is None) == (query is None):
        raise click.UsageError("give one of --device URL or --replay QUERY.mcap")
    if url is not None and gt is not None:
        raise click.UsageError("--gt goes with --replay (its places belong to a recording)")
    if query is not None and (record_to is not None or duration is not None):
        raise click.UsageError("--record and --duration go with --device")
    if query is not None and gps_url is not None:
        raise click.UsageError("--gps goes with --device (a replay's fixes are recorded)")
    if query is not None and view:
        raise click.UsageError("--view goes with --device (the live view of a camera)")
    if url is not None and every_m is not None and gps_url is None:
        raise click.UsageError("--every-m with --device needs a GNSS receiver: add --gps URL")
    if every_m is not None and gt is not None:
        raise click.UsageError("--every-m and --gt both choose the places; give one")
    if record_to is not None and record_to.exists() and not overwrite:
        raise RecordingExistsError(record_to)
    configure_progress(enabled=not quiet)
    p = plan(reference, config_path=config_path, gt=gt, query=query, cache_dir=cache_dir,
             mode=mode, rule=rule, approximate_window=approximate_window, period_s=period_s,
             progress=not quiet, every_m=every_m)
    tally = Tally(budget_ms=budget_ms, tolerance=p.spec.config.tolerance_places)
    bus = AnswerBus()
    with contextlib.ExitStack() as stack:
        stream: IO[str] = (stack.enter_context(out_path.open("w", encoding="utf-8"))
                           if out_path is not None else sys.stdout)
        bus.subscribe(json_lines(stream))
        show = not quiet and sys.stderr.isatty()
        if show:
            bus.subscribe(_status_line)
        if query is not None:
            summary = _replay(p, query, speed, bus, tally)
        else:
            assert url is not None
            summary = _device(p, url, bus, tally, record_to, overwrite, duration, gps_url,
                              view_port if view else None)
        if show:
            click.echo("", err=True)
    click.echo("summary: " + json.dumps(summary), err=True)


def _both(first: Callable[[Any], None], second: Callable[[Any], None]
          ) -> Callable[[Any], None]:
    """Return a callback that calls ``first`` then ``second``."""
    def call(x: Any) -> None:
        first(x)
        second(x)
    return call


def _status_line(answer: Answer) -> None:
    click.echo(f"\r{answer.status()}\x1b[K", err=True, nl=False)


def _replay(p: Plan, query: Path, speed: float, bus: AnswerBus, tally: Tally
            ) -> dict[str, Any]:
    from evpr_dataset.recording import RecordingReader
    from evpr_dataset.vpr.pipeline import color_filter_config

    with RecordingReader(query) as reader:
        if not reader.has("events"):
            raise EvalError(f"query {query} has no events channel")
        sensor = reader.sensor_size
        config = color_filter_config(dict(p.spec.config.model.reconstruction_config) or None,
                                     reader)
    loc = p.localizer(sensor, reconstruction_config=dict(config) if config else None)
    replay(loc, query, speed=speed, bus=bus, tally=tally)
    return tally.summary(dropped=loc.dropped, places=loc.places.total,
                         extra={"speed": speed, "subscriber_errors": bus.errors})


def _device(p: Plan, url: str, bus: AnswerBus, tally: Tally, record_to: Path | None,
            overwrite: bool, duration: float | None, gps_url: str | None,
            view_port: int | None) -> dict[str, Any]:
    import evpr_dataset.mock  # noqa: F401 - registers the mock:// device URLs
    from evpr_dataset.davis import DeviceConfig, capture, load_preset, open_device
    from evpr_dataset.gps.logger import GpsLogger
    from evpr_dataset.liveview import record_view
    from evpr_dataset.recording import RecordingWriter

    gps = None if gps_url is None else GpsLogger(gps_url)
    with open_device(url) as cam, contextlib.ExitStack() as stack:
        cam.configure(DeviceConfig(biases=load_preset("libcaer")))
        sensor = cam.info.sensor_size
        # The page first: a busy --view-port is refused before anything is written.
        live = stack.enter_context(record_view(
            view_port is not None, sensor, record_to, port=view_port or 0,
            announce=lambda u: click.echo(f"live view: {u}", err=True)))
        # Device times are host µs since the Unix epoch: the latency runs from them.
        observer = LocalizeObserver(p, sensor, bus=bus, tally=tally,
                                    record=record_to is not None)
        if live.view is not None:  # the page shows the latest answer
            bus.subscribe(live_view(live.view.show_localization, tally,
                                    lambda: observer.skipped_events))
        rec: Any = (RecordingWriter(record_to, sensor_size=sensor, overwrite=overwrite)
                    if record_to is not None else NullSink())
        sink = rec
        if gps is not None:
            # Places every N metres come from its fixes; the page shows the latest.
            gps.on_fix = (observer.on_fix if live.view is None
                          else _both(observer.on_fix, live.view.show_gps))
            sink = gps.start().sink(rec)
        try:
            result = capture(cam, sink, duration_s=duration, on_status=live.on_status,
                             # The logger first: its last fixes reach the localiser
                             # before the localiser finishes.
                             observers=[*(() if gps is None else (gps,)), observer,
                                        *live.observers])
        except KeyboardInterrupt:
            observer.close()
            raise
        finally:
            if gps is not None:
                gps.close()
            if record_to is not None:
                rec.close()
    return {**observer.summary(), "events": result.events,
            "dropped_events": result.dropped_events, "stop_reason": result.stop_reason}
