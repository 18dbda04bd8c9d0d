"""``evpr-dataset info``: what a recording holds."""

from __future__ import annotations

import json
from pathlib import Path

import click

from evpr_dataset.cli.params import RECORDING
from evpr_dataset.recording import RecordingReader, RecordingSummary


def _format_summary(s: RecordingSummary) -> str:
    lines = [
        f"recording   {s.path}"
        + ("" if s.complete else "  (UNFINISHED: run `evpr-dataset recover`)"),
        f"size        {s.file_bytes / 1e6:.2f} MB"
        + (f" ({s.bytes_per_event:.2f} bytes/event)" if s.events else ""),
        f"sensor      {s.sensor_size[0]} x {s.sensor_size[1]}",
        f"duration    {s.duration_s:.3f} s"
        + (f" ({s.start_us} .. {s.end_us} µs)" if s.end_us is not None else ""),
        *(
            [f"last event  {s.last_event_us} µs; last message logged at {s.last_message_us} µs"]
            if s.last_event_us is not None
            else []
        ),
        f"events      {s.events:,} ({s.event_rate_hz / 1e6:.3f} Mev/s mean)",
        f"frames      {s.frames:,}",
        f"imu         {s.imu_samples:,} samples",
        f"special     {s.special_events:,} events",
        f"gps         {s.gps_fixes:,} fixes",
        "channels:",
    ]
    for topic, info in s.channels.items():
        lines.append(f"  {topic:24s} {info['type']:36s} {info['messages']:>10,} messages")
    if s.metadata:
        lines.append("metadata:")
        for name, record in s.metadata.items():
            keys = ", ".join(sorted(record))
            lines.append(f"  {name}: {keys}")
    return "\n".join(lines)


@click.command()
@click.argument("path", type=RECORDING)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
def info(path: Path, as_json: bool) -> None:
    """Show what recording PATH holds: duration, counts per channel, metadata.

    With --json, prints one object with at least events, frames, imu_samples,
    duration_s, sensor_size and channels.  end_us is the last time the recording
    covers (its last event, or a later message); last_event_us and last_message_us
    (the last MCAP log time) say which is which.
    """
    with RecordingReader(path) as reader:
        summary = reader.summary()
    if as_json:
        click.echo(json.dumps(summary.to_dict(), indent=2, sort_keys=True))
    else:
        click.echo(_format_summary(summary))
