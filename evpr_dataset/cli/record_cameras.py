"""``record OUT --device A --device B``: several cameras on one clock into one recording.

The cameras are put on the timestamp master's clock over their sync cable
(:func:`~evpr_dataset.davis.sync.synchronise`), their lock is measured
(:func:`~evpr_dataset.davis.sync.check_lock`: the clock offset of each slave, 0 µs when
locked), and each is captured on a thread of its own into the same file
(:class:`~evpr_dataset.recording.multi.MultiCameraWriter`: ``/dvs0/...``, ``/dvs1/...``,
in the order of the ``--device`` options).  The ``evpr.sync`` metadata record holds the
master, the slaves and the measured offsets.  A GPS receiver (``--gps``) is the rig's: it
rides along the master's capture, into the whole recording's ``/gps/...`` channels, and
its health goes into the master's stats.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import click
import numpy as np
import numpy.typing as npt

from evpr_dataset.cli.record_output import DISK_GUARD_EXIT
from evpr_dataset.cli.unfinished import recover_command
from evpr_dataset.davis import CaptureResult, Davis346, DeviceConfig, capture, open_device
from evpr_dataset.davis.sync import SYNC_METADATA, SyncState, check_lock, synchronise
from evpr_dataset.errors import RecordingError
from evpr_dataset.gps import GPS_METADATA
from evpr_dataset.gps.logger import GpsLogger, gps_summary
from evpr_dataset.recording.channels import camera_name
from evpr_dataset.recording.disk_guard import DiskGuard
from evpr_dataset.recording.multi import MultiCameraWriter
from evpr_dataset.recording.multi_split import SplitMultiCameraWriter
from evpr_dataset.samples import SpecialKind

_SLAVE_GRACE_S = 5.0
"""How long slaves may go on after the master's capture ended (to reach the same end)."""


def _sync_lines(state: SyncState) -> list[str]:
    """Say, per slave, whether it is on the master's clock and its measured offset."""
    lines = []
    master = state.master.info.serial
    for slave in state.slaves:
        serial = slave.info.serial
        offset = state.offsets_us.get(serial)
        lost = state.lost_lock_us.get(serial)
        if lost is not None:
            lines.append(f"warning: camera {serial} lost master {master}'s clock at {lost} µs "
                         "(it reset its timestamp on its own: the sync cable came off?); "
                         "its times after that are not on the master's clock")
        elif state.locked.get(serial) and offset == 0:
            lines.append(f"clock: camera {serial} is locked to master {master} "
                         "(offset 0 µs)")
        else:
            why = ("it showed none of the master's timestamp resets" if offset is None
                   else f"offset {offset} µs")
            lines.append(f"warning: camera {serial} is not locked to master {master}'s clock "
                         f"({why}); check the sync cable (master OUT to slave IN)")
    if state.masters_seen != 1:
        lines.append(f"warning: {state.masters_seen} cameras say they are timestamp master; "
                     "with the sync cable plugged in, only one is")
    return lines


class _ResetWatch:
    """A camera's sink that also notes the timestamp resets its stream shows."""

    def __init__(self, sink: Any) -> None:
        self.sink = sink
        self.resets: list[int] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.sink, name)

    def write_special(self, specials: npt.NDArray[np.void]) -> None:
        """Write special events, noting the timestamp resets."""
        self.resets.extend(
            specials["t"][specials["kind"] == SpecialKind.TIMESTAMP_RESET].tolist())
        self.sink.write_special(specials)


class _RigGpsSink:
    """The master camera's sink; the rig's GPS sentences, fixes and record go to the recording."""

    def __init__(self, camera: Any, rec: MultiCameraWriter | SplitMultiCameraWriter) -> None:
        self.camera = camera
        self.rec = rec

    def __getattr__(self, name: str) -> Any:
        return getattr(self.camera, name)

    def write_nmea(self, t_us: int, sentence: str, *, frame_id: str | None = None) -> None:
        """Append one NMEA sentence to the whole recording."""
        self.rec.write_nmea(t_us, sentence, frame_id=frame_id)

    def write_gps(self, fixes: npt.NDArray[np.void], *,
                  covariance: npt.NDArray[np.float64] | None = None,
                  frame_id: str | None = None) -> None:
        """Append GNSS fixes to the whole recording."""
        self.rec.write_gps(fixes, covariance=covariance, frame_id=frame_id)

    def set_metadata(self, name: str, data: Any) -> None:
        """Store ``evpr.gps`` for the whole recording, any other record for the camera."""
        (self.rec if name == GPS_METADATA else self.camera).set_metadata(name, data)


def _durations(devices: Sequence[Davis346], duration: float | None) -> list[float | None]:
    """Per camera, the duration that ends every camera at the same instant.

    A capture's limit counts from its camera's clock anchor (its own start, on the
    common clock), and the cameras started one after the other.
    """
    if duration is None:
        return [None] * len(devices)
    t0 = [d.anchor.host_time_us if d.anchor is not None else 0 for d in devices]
    first = min(t0)
    return [max(1e-6, duration - (t - first) / 1e6) for t in t0]


def _capture_all(devices: Sequence[Davis346], rec: MultiCameraWriter | SplitMultiCameraWriter,
                 urls: Sequence[str], *,
                 duration: float | None, stop_requested: Callable[[], bool],
                 master: Davis346, state: SyncState,
                 gps: GpsLogger | None = None) -> list[CaptureResult]:
    """Capture every camera on a thread of its own; one that fails stops the others.

    ``gps`` (started) rides along the master's capture.
    """
    results: list[CaptureResult | None] = [None] * len(devices)
    lead = list(devices).index(master)
    sinks = [_ResetWatch(rec.camera(i) if i != lead or gps is None
                         else gps.sink(_RigGpsSink(rec.camera(i), rec)))
             for i in range(len(devices))]
    durations = _durations(devices, duration)
    errors: list[BaseException] = []
    stop = threading.Event()

    def run(i: int) -> None:
        try:
            result = capture(devices[i], sinks[i], duration_s=durations[i],
                             stop_requested=lambda: stop.is_set(),
                             observers=[gps] if gps is not None and i == lead else [],
                             extra_metadata={"url": urls[i], "camera": camera_name(i)})
            results[i] = result
            if result.stop_reason != "duration":
                stop.set()
        except BaseException as exc:
            errors.append(exc)
            stop.set()

    threads = [threading.Thread(target=run, args=(i,), name=f"capture-{camera_name(i)}")
               for i in range(len(devices))]
    for t in threads:
        t.start()
    master_thread = threads[lead]
    master_done: float | None = None
    while any(t.is_alive() for t in threads):
        for t in threads:
            t.join(timeout=0.2)  # the main thread stays free for the stop signals
        if stop_requested():
            stop.set()
        if not master_thread.is_alive():
            # Slaves make data only while the master runs: once it is done, they are too.
            master_done = master_done or time.monotonic()
            if time.monotonic() - master_done > _SLAVE_GRACE_S:
                stop.set()
    state.note_resets({d.info.serial: s.resets for d, s in zip(devices, sinks, strict=True)})
    if errors:
        raise errors[0]
    return [r for r in results if r is not None]


def several_cameras(ctx: click.Context, out: Path, urls: Sequence[str], *,
                    config: DeviceConfig, duration: float | None, realtime: bool,
                    overwrite: bool, as_json: bool, stops: Any, guard: DiskGuard,
                    split_bytes: int | None = None, split_us: int | None = None,
                    gps: GpsLogger | None = None) -> None:
    """``record`` with several ``--device``: the signal handlers and the disk guard too."""
    with contextlib.suppress(ValueError):
        stops.install()
    try:
        record_cameras(ctx, out, urls, config=config, duration=duration, realtime=realtime,
                       overwrite=overwrite, as_json=as_json, gps=gps,
                       split_bytes=split_bytes, split_us=split_us,
                       stop_requested=lambda: stops.requested() or guard.requested())
    except BaseException as exc:
        signum = getattr(exc, "signum", None)  # a second stop signal: quit at once
        if not isinstance(signum, int):
            raise
        click.echo(f"signal {signum} again: quit at once; {out} is unfinished "
                   f"(`{recover_command(out)}` finishes it)", err=True)
        ctx.exit(128 + signum)
    finally:
        stops.restore()
    if guard.tripped:
        click.echo(guard.message(), err=True)
        ctx.exit(DISK_GUARD_EXIT)


def record_cameras(ctx: click.Context, out: Path, urls: Sequence[str], *,
                   config: DeviceConfig, duration: float | None, realtime: bool,
                   overwrite: bool, as_json: bool, stop_requested: Callable[[], bool],
                   gps: GpsLogger | None = None, split_bytes: int | None = None,
                   split_us: int | None = None) -> None:
    """Record the cameras ``urls`` on one clock into ``out`` and report the lock.

    ``gps``: the rig's receiver, logged along the master camera (not started yet).
    ``split_bytes``/``split_us``: write ``out`` as a set of parts, each of every camera.
    """
    with ExitStack() as stack:
        devices = [stack.enter_context(open_device(u, realtime=realtime)) for u in urls]
        sizes = {d.info.sensor_size for d in devices}
        if len(sizes) != 1:
            raise RecordingError(f"the cameras have different sensor sizes ({sorted(sizes)}); "
                                 "record them separately")
        for device in devices:
            device.configure(config)
        state = check_lock(synchronise(devices))
        rec: MultiCameraWriter | SplitMultiCameraWriter
        if split_bytes is None and split_us is None:
            rec = MultiCameraWriter(out, len(devices), sensor_size=devices[0].info.sensor_size,
                                    overwrite=overwrite)
        else:
            rec = SplitMultiCameraWriter(out, len(devices), split_bytes=split_bytes,
                                         split_us=split_us, overwrite=overwrite,
                                         sensor_size=devices[0].info.sensor_size)
        with rec:
            rec.set_metadata(SYNC_METADATA, state.to_dict())
            try:
                results = _capture_all(devices, rec, urls, duration=duration,
                                       stop_requested=stop_requested, master=state.master,
                                       state=state,
                                       gps=None if gps is None else gps.start())
            finally:
                if gps is not None:
                    gps.close()
            rec.set_metadata(SYNC_METADATA, state.to_dict())  # with what the drive showed
    gps_meta = None if gps is None else gps.metadata()
    if as_json:
        click.echo(json.dumps({"path": str(out), "sync": state.to_dict(),
                               "cameras": [r.to_dict() for r in results],
                               **({} if gps_meta is None else {"gps": gps_meta})}))
    else:
        for i, r in enumerate(results):
            click.echo(f"{out} {camera_name(i)} ({devices[i].info.serial}): "
                       f"{r.duration_s:.2f} s, {r.events:,} events, {r.frames} frames, "
                       f"{r.imu_samples:,} IMU samples; dropped {r.dropped_transfers} "
                       f"transfers ({r.stop_reason})")
        if gps_meta is not None:
            click.echo(gps_summary(gps_meta))
    for line in _sync_lines(state):
        click.echo(line, err=True)
    failed = [r for r in results if r.stop_reason in ("disconnected", "error")]
    if failed:
        click.echo(f"error: {failed[0].error}; the recording up to then is complete in {out}",
                   err=True)
        ctx.exit(1)
