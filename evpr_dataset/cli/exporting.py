"""``evpr-dataset export {e2vid,h5,frames,ros2,aedat4}``: a recording in other tools' formats."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from evpr_dataset.cli.unfinished import warn_if_unfinished

_ORIGIN = click.option(
    "--time-origin", type=click.Choice(["unix", "first"]), default="unix", show_default=True,
    help="Times as seconds since the Unix epoch, or since the first event.",
)
_OVERWRITE = click.option("--overwrite", is_flag=True, help="Replace TARGET if it exists.")
_JSON = click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
_SOURCE = click.argument("source", type=click.Path(exists=True, path_type=Path))


def _print(report: Any, as_json: bool) -> None:
    warn_if_unfinished([Path(report.source)])
    if as_json:
        click.echo(json.dumps(report.to_dict(), indent=2, sort_keys=True))
        return
    what = [f"{report.events:,} events"] if report.events else []
    if report.frames:
        what.append(f"{report.frames:,} frames")
    click.echo(f"exported {report.source} to {report.output} ({report.format}): "
               f"{', '.join(what) or 'nothing'}; time unit: {report.time_unit}")
    for note in report.notes:
        click.echo(f"  note: {note}")


@click.group("export")
def export_group() -> None:
    """Export a recording to the formats other tools read (every event is kept).

    Only ros2 keeps every channel (aedat4 keeps events, frames, IMU and triggers); the
    others say in a note which channels (IMU, GPS, vehicle signals, calibration ...)
    their format has no place for.
    """


@export_group.command("e2vid")
@_SOURCE
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@_ORIGIN
@_OVERWRITE
@_JSON
def e2vid_cmd(source: Path, target: Path, time_origin: str, overwrite: bool,
              as_json: bool) -> None:
    """Write SOURCE's events as E2VID text TARGET (.txt), or a zip of it (.zip).

    First line 'width height', then 't x y p' per event, t in seconds (6 decimals).
    """
    from evpr_dataset.exporters import export_e2vid

    _print(export_e2vid(source, target, time_origin=time_origin, overwrite=overwrite,
                        show_progress=not as_json), as_json)


@export_group.command("h5")
@_SOURCE
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--image-depth", type=click.Choice(["8", "native"]), default="8",
              show_default=True, help="8-bit images (the layout's type) or the recording's.")
@_ORIGIN
@_OVERWRITE
@_JSON
def h5_cmd(source: Path, target: Path, image_depth: str, time_origin: str, overwrite: bool,
           as_json: bool) -> None:
    """Write SOURCE as HDF5 TARGET: events/{xs,ys,ts,ps} (ts in s) and images/.

    The layout of events_contrast_maximization and event_cnn_minimal.
    """
    from evpr_dataset.exporters import export_h5

    _print(export_h5(source, target, image_depth=image_depth, time_origin=time_origin,
                     overwrite=overwrite, show_progress=not as_json), as_json)


@export_group.command("frames")
@_SOURCE
@click.argument("target", type=click.Path(file_okay=False, path_type=Path))
@click.option("--eight-bit", is_flag=True, help="Write 16-bit frames as 8-bit PNGs (top byte).")
@click.option("--demosaic", is_flag=True,
              help="Write raw colour mosaics (bayer_* frames, or grey frames of a recording "
              "whose metadata names a colour filter) as colour PNGs (OpenCV, bilinear).")
@_ORIGIN
@_OVERWRITE
@_JSON
def frames_cmd(source: Path, target: Path, eight_bit: bool, demosaic: bool, time_origin: str,
               overwrite: bool, as_json: bool) -> None:
    """Write SOURCE's APS frames as PNGs in folder TARGET, with timestamps.txt (s)."""
    from evpr_dataset.exporters import export_frames

    _print(export_frames(source, target, eight_bit=eight_bit, demosaic=demosaic,
                         time_origin=time_origin, overwrite=overwrite,
                         show_progress=not as_json), as_json)


@export_group.command("ros2")
@_SOURCE
@click.argument("target", type=click.Path(file_okay=False, path_type=Path))
@_OVERWRITE
@_JSON
def ros2_cmd(source: Path, target: Path, overwrite: bool, as_json: bool) -> None:
    """Write SOURCE as the rosbag2 folder TARGET (metadata.yaml + MCAP) for ros2 bag play."""
    from evpr_dataset.exporters import export_ros2

    _print(export_ros2(source, target, overwrite=overwrite), as_json)


@export_group.command("aedat4")
@_SOURCE
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--compression", type=click.Choice(["lz4", "lz4-high", "zstd", "zstd-high",
                                                  "none"]),
              default="lz4", show_default=True, help="Packet compression of the file.")
@_OVERWRITE
@_JSON
def aedat4_cmd(source: Path, target: Path, compression: str, overwrite: bool,
               as_json: bool) -> None:
    """Write SOURCE as the AEDAT 4.0 file TARGET that iniVation DV opens.

    Events, frames (exposure start and length), IMU (g, °/s) and triggers, through
    dv-processing (pip install 'evpr-dataset[aedat4]'); `import aedat4` reads it back.
    """
    from evpr_dataset.exporters import export_aedat4

    _print(export_aedat4(source, target, compression=compression, overwrite=overwrite,
                         show_progress=not as_json), as_json)
