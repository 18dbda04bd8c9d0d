"""``evpr-dataset import {bag,ddd17,aedat4,text,parquet}``: existing data into a recording."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


def _sensor_size(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    if value is None:
        return None
    from evpr_dataset.importers import ImporterError, parse_sensor_size

    try:
        return parse_sensor_size(value)
    except ImporterError as exc:
        raise click.BadParameter(str(exc)) from None


_MAX_T0_US = 2**62
"""Largest --t0-us: far past any real date, yet the sum with the file's times fits int64."""


def _t0_us(ctx: click.Context, param: click.Parameter, value: int | None) -> int | None:
    if value is not None and abs(value) > _MAX_T0_US:
        raise click.BadParameter(f"{value} µs is beyond any date; give µs since the Unix "
                                 "epoch, e.g. 1700000000000000 (2023-11-14)")
    return value


def _color_filter(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    if value is None:
        return None
    from evpr_dataset.color_filter import ColorFilterError, parse_color_filter

    try:
        return parse_color_filter(value).name
    except ColorFilterError as exc:
        raise click.BadParameter(str(exc)) from None


def _common(func: F) -> F:
    """Options every import command takes."""
    for option in reversed([
        click.option("--unsorted", type=click.Choice(["error", "sort"]), default="error",
                     show_default=True,
                     help="What to do when event times go back: refuse, or sort them."),
        click.option("--sort-window-ms", type=click.FloatRange(min=0, min_open=True),
                     default=100.0, show_default=True,
                     help="With --unsorted sort: how late (ms) an event may arrive."),
        click.option("--compression", type=click.Choice(["zstd", "lz4", "none"]),
                     default="zstd", show_default=True,
                     help="Chunk compression of TARGET (lz4: faster, bigger files)."),
        click.option("--color-filter", callback=_color_filter, metavar="LAYOUT",
                     help="The camera's colour filter layout, libcaer's name (RGBG for the "
                     "DAVIS346 colour, GRGB, GBGR, BGRG, RGBW, GRWB, WBGR, BWRG, or mono); "
                     "stored in TARGET's metadata for demosaicing and colour "
                     "reconstruction (default: not recorded)."),
        click.option("--overwrite", is_flag=True, help="Replace TARGET if it exists."),
        click.option("--json", "as_json", is_flag=True, help="Print the report as JSON."),
    ]):
        func = option(func)
    return func


def _print(report: Any, as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps(report.to_dict(), indent=2, sort_keys=True))
        return
    width, height = report.sensor_size
    span = ""
    if report.start_us is not None and report.end_us is not None:
        span = f" over {(report.end_us - report.start_us) / 1e6:.3f} s"
    click.echo(
        f"imported {report.source} ({report.format}) into {report.output}: "
        f"{report.events:,} events{span}, {report.frames:,} frames, "
        f"{report.imu_samples:,} IMU samples, {report.special_events:,} special events"
        + (f", {report.gps_fixes:,} GPS fixes" if report.gps_fixes else "")
        + (f", {report.signal_samples:,} vehicle-signal samples" if report.signal_samples
           else "")
        + (f", {report.camera_info:,} calibrations" if report.camera_info else "")
        + f"; sensor {width}x{height}"
    )
    for what, count in report.skipped.items():
        click.echo(f"  not imported: {what} ({count:,})")
    for note in report.notes:
        click.echo(f"  note: {note}")


def _window_us(ms: float) -> int:
    return max(1, round(ms * 1000))


@click.group("import")
def import_group() -> None:
    """Import existing data (ROS bags, DDD-17, AEDAT4, E2VID text, parquet) into a recording.

    Every importer streams (memory stays bounded on multi-GB inputs), keeps absolute
    Unix time in µs and stores the source's metadata in the recording.
    """


@import_group.command("bag")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--namespace", default="/dvs", show_default=True,
              help="Prefix of the default topics (NS/events, NS/image_raw, NS/imu ...).")
@click.option("--events-topic", help="Topic of the events (dvs_msgs/EventArray or "
              "event_camera_msgs/EventPacket).")
@click.option("--image-topic", help="Topic of the APS frames (sensor_msgs/Image).")
@click.option("--imu-topic", help="Topic of the IMU (sensor_msgs/Imu).")
@click.option("--camera-info-topic", help="Topic of the calibration (sensor_msgs/CameraInfo).")
@click.option("--gps-topic", help="Topic of the GNSS fixes (sensor_msgs/NavSatFix; default "
              "/gps/fix, else the one topic of that type).")
@click.option("--no-images", is_flag=True, help="Leave the frames out.")
@click.option("--no-imu", is_flag=True, help="Leave the IMU samples out.")
@click.option("--no-gps", is_flag=True, help="Leave the GNSS fixes out.")
@click.option("--sensor-size", callback=_sensor_size, metavar="WxH",
              help="Sensor size in pixels (default: the event messages' width x height).")
@click.option("--imu-axes", type=click.Choice(["as-is", "rpg"]), default="as-is",
              show_default=True,
              help="'rpg' undoes rpg_dvs_ros's sign flips of IMU x and z (sensor axes).")
@click.option("--slow-path", is_flag=True,
              help="Read with rosbags' AnyReader and deserialise every message object by "
              "object (slow; for comparison).")
@_common
def bag_cmd(source: Path, target: Path, namespace: str, events_topic: str | None,
            image_topic: str | None, imu_topic: str | None, camera_info_topic: str | None,
            gps_topic: str | None, no_images: bool, no_imu: bool, no_gps: bool,
            sensor_size: Any, imu_axes: str, slow_path: bool,
            unsorted: str, sort_window_ms: float, compression: str,
            color_filter: str | None, overwrite: bool, as_json: bool) -> None:
    """Import a ROS 1 bag (or a rosbag2 folder) SOURCE into the recording TARGET.

    Reads dvs_msgs/EventArray (Brisbane-Event-VPR, rpg_dvs_ros) through a numpy fast
    path, or event_camera_msgs/EventPacket (libcaer); sensor_msgs/Image (mono8, mono16,
    rgb8, bgr8, Bayer), sensor_msgs/Imu, sensor_msgs/CameraInfo (each distinct
    calibration once) and sensor_msgs/NavSatFix (GNSS fixes).
    """
    from evpr_dataset.importers import import_bag

    report = import_bag(
        source, target, namespace=namespace, events_topic=events_topic,
        image_topic=image_topic, imu_topic=imu_topic, camera_info_topic=camera_info_topic,
        gps_topic=gps_topic, images=not no_images, imu=not no_imu, gps=not no_gps,
        sensor_size=sensor_size, imu_axes=imu_axes,
        unsorted=unsorted, sort_window_us=_window_us(sort_window_ms),
        fast_path=not slow_path, compression=compression, overwrite=overwrite,
        color_filter=color_filter,
        show_progress=not as_json,
    )
    _print(report, as_json)


@import_group.command("ddd17")
@click.argument("source", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--sensor-size", callback=_sensor_size, metavar="WxH", default="346x260",
              show_default=True, help="Sensor size in pixels (DDD-17/20: DAVIS346B).")
@click.option("--rotate-180", "rotate180", is_flag=True,
              help="Turn events, frames and IMU axes by 180° (the camera hung upside down).")
@click.option("--no-signals", is_flag=True,
              help="Leave the vehicle signals out (no /vehicle/... channels).")
@click.option("--no-gps", is_flag=True, help="Do not join latitude/longitude into GPS fixes.")
@click.option("--gps-pair-ms", type=click.FloatRange(min=0), default=250.0, show_default=True,
              help="Largest gap (ms) between a latitude and its longitude in one fix.")
@click.option("--signals-csv", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write the vehicle signals to this CSV (t_us,signal,value).")
@click.option("--skip-group", multiple=True, help="A top-level HDF5 group to leave out.")
@_common
def ddd17_cmd(source: Path, target: Path, sensor_size: Any, rotate180: bool,
              no_signals: bool, no_gps: bool, gps_pair_ms: float, signals_csv: Path | None,
              skip_group: tuple[str, ...], unsorted: str, sort_window_ms: float,
              compression: str, color_filter: str | None, overwrite: bool,
              as_json: bool) -> None:
    """Import a DDD-17 / DDD-20 raw HDF5 recording SOURCE into the recording TARGET.

    Events, APS frames, IMU and special events come from the cAER packets in dvs/data;
    each vehicle signal (speed, steering, pedals ...) goes to its own /vehicle/NAME
    channel with its unit, and latitude/longitude are joined into /gps/fix fixes.
    """
    from evpr_dataset.importers import import_ddd17

    report = import_ddd17(
        source, target, sensor_size=sensor_size, rotate180=rotate180,
        signals=not no_signals, gps=not no_gps, gps_pair_us=round(gps_pair_ms * 1000),
        signals_csv=signals_csv, skip_groups=skip_group,
        unsorted=unsorted, sort_window_us=_window_us(sort_window_ms), compression=compression,
        overwrite=overwrite, color_filter=color_filter, show_progress=not as_json,
    )
    _print(report, as_json)


@import_group.command("aedat4")
@click.argument("source", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--sensor-size", callback=_sensor_size, metavar="WxH",
              help="Sensor size in pixels (default: the event stream's resolution).")
@click.option("--events-stream", help="Name of the event stream (default: the only one).")
@click.option("--frames-stream", help="Name of the frame stream.")
@click.option("--imu-stream", help="Name of the IMU stream.")
@click.option("--triggers-stream", help="Name of the trigger stream.")
@_common
def aedat4_cmd(source: Path, target: Path, sensor_size: Any, events_stream: str | None,
               frames_stream: str | None, imu_stream: str | None,
               triggers_stream: str | None, unsorted: str, sort_window_ms: float,
               compression: str, color_filter: str | None, overwrite: bool,
              as_json: bool) -> None:
    """Import an AEDAT 4.0 file SOURCE (iniVation DV) into the recording TARGET.

    Events, frames, IMU (converted to m/s² and rad/s) and triggers, decoded by
    iniVation's dv-processing.
    """
    from evpr_dataset.importers import import_aedat4

    report = import_aedat4(
        source, target, sensor_size=sensor_size, events_stream=events_stream,
        frames_stream=frames_stream, imu_stream=imu_stream, triggers_stream=triggers_stream,
        unsorted=unsorted, sort_window_us=_window_us(sort_window_ms), compression=compression,
        overwrite=overwrite, color_filter=color_filter, show_progress=not as_json,
    )
    _print(report, as_json)


@import_group.command("text")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--sensor-size", callback=_sensor_size, metavar="WxH",
              help="Sensor size in pixels (needed when the file has no 'W H' header).")
@click.option("--t0-us", type=int, callback=_t0_us,
              help="Absolute start (µs since the Unix epoch) added to relative times; "
              "0 keeps them as they are.")
@_common
def text_cmd(source: Path, target: Path, sensor_size: Any, t0_us: int | None, unsorted: str,
             sort_window_ms: float, compression: str, color_filter: str | None,
             overwrite: bool, as_json: bool) -> None:
    """Import E2VID / rpg text SOURCE ('t x y p', t in s) into the recording TARGET.

    SOURCE is a text file, a zip holding one, or an RPG Event-Camera Dataset folder
    (events.txt with images.txt, imu.txt and calib.txt when present).
    """
    from evpr_dataset.importers import import_text

    report = import_text(
        source, target, sensor_size=sensor_size, t0_us=t0_us, unsorted=unsorted,
        sort_window_us=_window_us(sort_window_ms), compression=compression,
        overwrite=overwrite, color_filter=color_filter, show_progress=not as_json,
    )
    _print(report, as_json)


@import_group.command("parquet")
@click.argument("source", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--sensor-size", callback=_sensor_size, metavar="WxH", default="346x260",
              show_default=True, help="Sensor size in pixels (the file does not say).")
@click.option("--t0-us", type=int, callback=_t0_us,
              help="Absolute start (µs since the Unix epoch) added to relative times; "
              "0 keeps them as they are.")
@_common
def parquet_cmd(source: Path, target: Path, sensor_size: Any, t0_us: int | None,
                unsorted: str, sort_window_ms: float, compression: str,
                color_filter: str | None, overwrite: bool, as_json: bool) -> None:
    """Import a parquet event table SOURCE (columns t µs, x, y, p) into the recording TARGET.

    The layout of Brisbane-Event-VPR's cleaned versions
    (*_no_hot_pixels_nobursts_denoised.parquet); read with pyarrow (the 'parquet'
    extra), one record batch at a time.
    """
    from evpr_dataset.importers import import_parquet

    report = import_parquet(
        source, target, sensor_size=sensor_size, t0_us=t0_us, unsorted=unsorted,
        sort_window_us=_window_us(sort_window_ms), compression=compression,
        overwrite=overwrite, color_filter=color_filter, show_progress=not as_json,
    )
    _print(report, as_json)
