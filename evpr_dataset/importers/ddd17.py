"""Import DDD-17 / DDD-20 raw HDF5 recordings (the ``ddd17-utils`` recorder's layout).

The recorder (J. Binas 2017; DDD-20 kept it) writes one HDF5 file per drive:

* ``dvs/data``: ``(N, 3)`` rows of variable-length ``uint8``, one cAER packet per row:
  ``[host time as ASCII digits, 28-byte packet header, packet payload]``;
* ``dvs/timestamp``: ``(N,)`` int, the host's Unix time in µs when the packet arrived;
* one group per vehicle signal from the OpenXC interface (``vehicle_speed``,
  ``steering_wheel_angle``, ``latitude``, ``longitude`` ...), each with ``data``
  ``(M, 2)`` float rows ``[host µs, value]`` and ``timestamp`` ``(M,)`` int, the host's
  Unix time when the message arrived.

Each signal becomes its own channel ``/vehicle/<name>`` with its unit; latitude and
longitude, which OpenXC sends as two messages, are also joined into ``/gps/fix`` fixes
(:func:`~evpr_dataset.importers.ddd17_signals.pair_gps`); the signals' side of the import
is :mod:`evpr_dataset.importers.ddd17_signals`.

Datasets grow in blocks, so rows past the last written one are empty (zero timestamp,
empty packet); they are skipped.  The packet header is libcaer's ``caer_event_packet_header``
(``int16 type, int16 source, int32 eventSize, eventTSOffset, eventTSOverflow,
eventCapacity, eventNumber, eventValid``); the payloads are libcaer events:

* polarity (type 1): ``uint32 data`` (bit 0 valid, bit 1 polarity, bits 2-16 y,
  bits 17-31 x), ``int32 timestamp`` (µs, 31 bits; the header's overflow counter gives the
  high bits);
* frame (type 2): ``uint32 info`` (bit 0 valid, bits 1-3 channels, 4-7 colour filter),
  ``int32`` start/end of frame, start/end of exposure, ``int32 lengthX, lengthY,
  positionX, positionY``, then ``uint16`` pixels;
* IMU6 (type 3): ``uint32 info``, ``int32 timestamp``, ``float32`` acceleration x/y/z (g),
  gyro x/y/z (°/s), temperature (°C);
* special (type 0): ``uint32 data`` (bit 0 valid, bits 1-7 type, bits 8-31 value),
  ``int32 timestamp``.

Device timestamps count µs from the camera's last timestamp reset.  They are put on the
Unix time axis with the host time of the first packet after each reset: the packet's
last event is taken to have happened when the packet arrived (so absolute times are late
by the USB and cAER latency, a few ms; differences between events are exact).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvprError
from evpr_dataset.events import DAVIS346_SENSOR_SIZE, EVENT_DTYPE, EventArray, SensorSize
from evpr_dataset.importers.common import (
    DEFAULT_SORT_WINDOW_US,
    IMPORTER,
    EventOrderer,
    ImporterError,
    ImportOutputExistsError,
    ImportReport,
    check_color_filter,
    check_policy,
    progress,
    staged_output,
    store_color_filter,
    time_range,
)
from evpr_dataset.importers.ddd17_signals import (
    DEFAULT_GPS_PAIR_US,
    VehicleSignals,
    default_signals_path,
    is_signal_group,
    signal_rows,
    write_signals_csv,
)
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.recording.channels import SIGNAL_PREFIX
from evpr_dataset.recording.merge import time_pieces
from evpr_dataset.samples import IMU_DTYPE, SPECIAL_DTYPE, SpecialKind

PACKET_HEADER = struct.Struct("<hhiiiiii")
SPECIAL, POLARITY, FRAME, IMU6 = 0, 1, 2, 3
PACKET_TYPES = {SPECIAL: "special", POLARITY: "polarity", FRAME: "frame", IMU6: "imu6",
                4: "imu9"}
FRAME_HEADER = struct.Struct("<Iiiiiiiii")
IMU6_EVENT = np.dtype([("info", "<u4"), ("t", "<i4"), ("ax", "<f4"), ("ay", "<f4"),
                       ("az", "<f4"), ("gx", "<f4"), ("gy", "<f4"), ("gz", "<f4"),
                       ("temp", "<f4")])
STANDARD_GRAVITY = 9.80665  # m/s² per g (CGPM 1901)
ROWS_PER_READ = 256


@dataclass(frozen=True)
class Packet:
    """One cAER packet: its header fields and payload (``number`` events of ``size`` B)."""

    row: int
    host_us: int
    type: int
    source: int
    size: int
    overflow: int
    capacity: int
    number: int
    valid: int
    payload: npt.NDArray[np.uint8]


def parse_packet(row: int, host_us: int, header: Any, payload: Any) -> Packet | None:
    """Parse one ``dvs/data`` row; ``None`` for the empty rows past the end."""
    head = np.asarray(header, dtype=np.uint8)
    if head.size == 0:
        return None
    if head.size != PACKET_HEADER.size:
        raise ImporterError(
            f"dvs/data row {row}: the packet header has {head.size} bytes, not "
            f"{PACKET_HEADER.size}; this is not a DDD-17/DDD-20 recording"
        )
    etype, source, size, _ts_offset, overflow, capacity, number, valid = (
        PACKET_HEADER.unpack(head.tobytes())
    )
    data = np.asarray(payload, dtype=np.uint8)
    if size <= 0 or number < 0 or data.size < number * size:
        raise ImporterError(
            f"dvs/data row {row}: the packet says it holds {number} events of {size} bytes "
            f"but carries {data.size} bytes; the file is truncated or corrupt"
        )
    return Packet(row, host_us, etype, source, size, overflow, capacity, number, valid,
                  data[: number * size])


def _time64(ts: npt.NDArray[Any], overflow: int) -> npt.NDArray[np.int64]:
    return (np.int64(overflow) << 31) | (ts.astype(np.int64) & 0x7FFFFFFF)


def polarity_events(packet: Packet) -> tuple[npt.NDArray[np.int64], EventArray, int]:
    """Decode a polarity packet: ``(device µs, events with t unset, invalid count)``."""
    words = packet.payload.view("<u4").reshape(-1, packet.size // 4)
    data, ts = words[:, 0], words[:, 1]
    valid = (data & 1).astype(bool)
    invalid = int(valid.size - np.count_nonzero(valid))
    if invalid:
        data, ts = data[valid], ts[valid]
    out = np.empty(data.size, dtype=EVENT_DTYPE)
    out["x"] = data >> 17
    out["y"] = (data >> 2) & 0x7FFF
    out["p"] = (data >> 1) & 1
    return _time64(ts, packet.overflow), out, invalid


@dataclass(frozen=True)
class _Frame:
    start_frame: int
    start_exposure: int
    end_exposure: int
    color_filter: int
    image: npt.NDArray[np.uint16]


def frame_events(packet: Packet) -> Iterator[_Frame]:
    """Decode the valid frames of a frame packet (device µs times, ``uint16`` pixels)."""
    raw = packet.payload.tobytes()
    for i in range(packet.number):
        base = i * packet.size
        info, t_sf, _t_ef, t_se, t_ee, lx, ly, _px, _py = FRAME_HEADER.unpack_from(raw, base)
        if not info & 1:
            continue
        channels = (info >> 1) & 0x7
        n_px = lx * ly * channels
        if lx <= 0 or ly <= 0 or channels <= 0 or FRAME_HEADER.size + 2 * n_px > packet.size:
            raise ImporterError(
                f"dvs/data row {packet.row}: a frame of {lx}x{ly} px, {channels} channel(s) "
                f"does not fit its {packet.size}-byte event; the file is corrupt"
            )
        pixels = np.frombuffer(raw, dtype="<u2", count=n_px, offset=base + FRAME_HEADER.size)
        shape = (ly, lx) if channels == 1 else (ly, lx, channels)
        t = _time64(np.array([t_sf, t_se, t_ee]), packet.overflow)
        yield _Frame(int(t[0]), int(t[1]), int(t[2]), (info >> 4) & 0xF,
                     pixels.reshape(shape).astype(np.uint16))


def imu_samples(packet: Packet) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.void]]:
    """Decode an IMU6 packet into device µs and SI samples (t unset)."""
    ev = packet.payload.view(np.uint8).reshape(-1, packet.size)[:, : IMU6_EVENT.itemsize]
    rec = np.ascontiguousarray(ev).view(IMU6_EVENT).ravel()
    rec = rec[(rec["info"] & 1).astype(bool)]
    out = np.zeros(rec.size, dtype=IMU_DTYPE)
    for axis in "xyz":
        out["a" + axis] = rec["a" + axis].astype(np.float64) * STANDARD_GRAVITY
        out["g" + axis] = np.deg2rad(rec["g" + axis].astype(np.float64))
    out["temperature_c"] = rec["temp"]
    return _time64(rec["t"], packet.overflow), out


def special_events(packet: Packet) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.void]]:
    """Decode a special-event packet into device µs and ``SPECIAL_DTYPE`` (t unset)."""
    words = packet.payload.view("<u4").reshape(-1, packet.size // 4)
    data = words[:, 0]
    keep = (data & 1).astype(bool)
    data, ts = data[keep], words[keep, 1]
    out = np.zeros(data.size, dtype=SPECIAL_DTYPE)
    out["kind"] = (data >> 1) & 0x7F
    out["data"] = data >> 8
    return _time64(ts, packet.overflow), out


# --- the file ---------------------------------------------------------------------------


def inspect(f: h5py.File, name: str, skip_groups: tuple[str, ...] = ()) -> list[str]:
    """Check the file's layout; return the names of its vehicle-signal groups."""
    if "dvs" not in f or not isinstance(f["dvs"], h5py.Group):
        raise ImporterError(
            f"{name} has no 'dvs' group (it has {sorted(f.keys())}); this is not a "
            "DDD-17/DDD-20 recording"
        )
    dvs = f["dvs"]
    data, ts = dvs.get("data"), dvs.get("timestamp")
    if not (isinstance(data, h5py.Dataset) and data.ndim == 2 and data.shape[1] == 3
            and data.dtype == object and isinstance(ts, h5py.Dataset)
            and ts.shape == (data.shape[0],)):
        have = {k: getattr(v, "shape", "group") for k, v in dvs.items()}
        raise ImporterError(
            f"{name}: group 'dvs' holds {have}; a DDD-17 recording has dvs/data (N, 3) of "
            "variable-length bytes and dvs/timestamp (N,)"
        )
    for key in skip_groups:
        if key == "dvs" or key not in f:
            why = ("'dvs' holds the camera's data and cannot be left out" if key == "dvs"
                   else f"it has no top-level group {key!r}")
            raise ImporterError(
                f"{name}: --skip-group {key}: {why}; its groups are {sorted(f.keys())}"
            )
    signals = []
    for key, item in f.items():
        if key == "dvs" or key in skip_groups:
            continue
        if isinstance(item, h5py.Group) and is_signal_group(item):
            signals.append(key)
            continue
        what = (f"a group holding {sorted(item.keys())}" if isinstance(item, h5py.Group)
                else f"a dataset of shape {item.shape}")
        raise ImporterError(
            f"{name}: unexpected {key!r} ({what}); a DDD-17 file holds 'dvs' and vehicle "
            "signals, each a group with data (N, 2) and timestamp (N,); pass "
            f"--skip-group {key} to import the rest"
        )
    return signals


def _attrs(obj: h5py.HLObject) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in obj.attrs.items():
        if isinstance(value, bytes):
            out[key] = value.decode("utf-8", "replace")
        elif isinstance(value, np.ndarray):
            out[key] = value.tolist() if value.dtype.kind in "biuf" else str(value)
        elif isinstance(value, np.generic):
            out[key] = value.item()
        else:
            out[key] = str(value) if not isinstance(value, (int, float, str)) else value
    return out


def import_ddd17(
    source: str | os.PathLike[str], target: str | os.PathLike[str], *,
    sensor_size: SensorSize = DAVIS346_SENSOR_SIZE, rotate180: bool = False,
    signals: bool = True, gps: bool = True, gps_pair_us: int = DEFAULT_GPS_PAIR_US,
    signals_csv: str | os.PathLike[str] | bool | None = None,
    skip_groups: tuple[str, ...] = (), unsorted: str = "error",
    sort_window_us: int = DEFAULT_SORT_WINDOW_US, compression: str = "zstd",
    overwrite: bool = False, show_progress: bool = False,
    color_filter: str | None = None,
) -> ImportReport:
    """Import a DDD-17 / DDD-20 HDF5 recording into the recording ``target``.

    Vehicle signals go to one channel each, ``/vehicle/<group name>``, with their OpenXC
    unit (booleans as 0/1 with unit ``bool``, text states as the recorder's codes with
    unit ``state code``, see :data:`~evpr_dataset.importers.ddd17_signals.STATE_CODES`);
    latitude and longitude are also joined into ``/gps/fix`` fixes by
    :func:`~evpr_dataset.importers.ddd17_signals.pair_gps`.

    Args:
        source: the ``.hdf5`` file.
        target: the ``.mcap`` recording to write.
        sensor_size: ``(width, height)``; DDD-17 and DDD-20 used a DAVIS346B (346x260).
        rotate180: turn events, frames and IMU axes by 180° (the camera was mounted upside
            down; the dataset's own viewer shows it turned).
        signals: write the vehicle signals to ``/vehicle/...`` channels (``False``: they
            are listed as skipped).
        gps: join latitude and longitude into GNSS fixes on ``/gps/fix``.
        gps_pair_us: the largest gap (µs) between the two halves of one fix.
        signals_csv: also write the signals as CSV (``t_us,signal,value``): ``True`` =
            ``OUT.vehicle.csv`` beside the recording, or a path; ``None``/``False``: no CSV.
        skip_groups: top-level groups to leave out (e.g. ones another tool added).
        unsorted: ``"error"`` rejects event times that go back; ``"sort"`` reorders them.
        sort_window_us: with ``"sort"``, how late (µs) an event may arrive and be placed.
        compression: chunk compression of the recording (``zstd``, ``lz4``, ``none``).
        overwrite: replace ``target`` (and the CSV) if they exist.
        color_filter: the camera's colour filter layout (libcaer's name: ``RGBG``, ...,
            ``mono``), stored in the recording's metadata; None: not known.
        show_progress: show progress (a bar on a terminal, a line now and then elsewhere).

    """
    src = Path(source)
    dst = Path(target)
    policy = check_policy(unsorted)
    layout = check_color_filter(color_filter)
    if gps_pair_us < 0:
        raise ImporterError(
            f"GPS pairing gap {gps_pair_us} µs must not be negative; pass e.g. 250000"
        )
    if not src.is_file():
        raise ImporterError(f"{src} does not exist or is not a file")
    try:
        f = h5py.File(src, "r")
    except OSError as exc:
        raise ImporterError(
            f"{src} is not a readable HDF5 file ({exc}); pass a DDD-17/DDD-20 .hdf5 recording"
        ) from None
    with f:
        groups = inspect(f, str(src), tuple(skip_groups))
        csv_path: Path | None = None
        if groups and signals_csv is not None and signals_csv is not False:
            csv_path = (default_signals_path(dst) if signals_csv is True
                        else Path(signals_csv))
            if csv_path.exists() and not overwrite:
                raise ImportOutputExistsError(csv_path, instead="choose another signals_csv",
                                              cli_instead="choose another --signals-csv")
        run = _DddImport(f, src, dst, sensor_size=sensor_size, rotate180=rotate180,
                         policy=policy, sort_window_us=sort_window_us)
        with ExitStack() as stack:
            # The CSV is staged first, so it is moved into place only after the recording.
            csv_tmp = (stack.enter_context(staged_output(csv_path, overwrite=overwrite))
                       if csv_path is not None else None)
            path = stack.enter_context(staged_output(dst, overwrite=overwrite))
            writer = stack.enter_context(RecordingWriter(
                path, sensor_size=sensor_size, overwrite=True, compression=compression,
                warm_messages=False))
            store_color_filter(writer, layout)
            writer.set_metadata("source", {
                "format": "ddd17-hdf5", "file": src.name, "bytes": src.stat().st_size,
                "attributes": _attrs(f), "dvs_rows": int(f["dvs"]["data"].shape[0]),
                "signals": {s: signal_rows(f, s) for s in groups},
                "skipped_groups": list(skip_groups),
            })
            # Signals and fixes are written between the camera's packets, by time.
            vehicle = VehicleSignals(f, groups, src, writer, signals=signals, gps=gps,
                                     gps_pair_us=gps_pair_us)
            run.events(writer, show_progress, vehicle.write_before)
            record: dict[str, Any] = {
                "time": "host Unix time when the value arrived, µs",
                "channel_prefix": SIGNAL_PREFIX,
                **vehicle.finish(),
            }
            run.notes.extend(vehicle.notes)
            run.signal_samples = vehicle.signal_samples
            run.gps_fixes = vehicle.gps_fixes
            skipped_signals = vehicle.left_out
            if csv_path is not None and csv_tmp is not None:
                write_signals_csv(f, groups, csv_tmp)
                record["csv"] = {"file": csv_path.name, "columns": ["t_us", "signal", "value"]}
            if "signals" in record or "gps" in record or "csv" in record:
                writer.set_metadata("vehicle_signals", record)
            report = run.report(skipped_signals, csv_path)
            writer.set_metadata("import", {
                "importer": IMPORTER, "command": "import ddd17",
                "options": {"sensor_size": list(sensor_size), "rotate180": rotate180,
                            "signals": signals, "gps": gps, "gps_pair_us": gps_pair_us,
                            "unsorted": policy, "sort_window_us": sort_window_us,
                            "skip_groups": list(skip_groups)},
                "time_source": "device µs anchored to the host Unix time of the first packet "
                "after each timestamp reset (its last event = its arrival time)",
                "anchors": run.anchors, "invalid_events": run.invalid,
                "empty_rows": run.empty_rows, "packet_types": run.packet_types,
                "events": report.events, "frames": report.frames,
                "imu_samples": report.imu_samples, "special_events": report.special_events,
                "signal_samples": report.signal_samples, "gps_fixes": report.gps_fixes,
                "reordered_events": report.reordered_events,
                "max_backstep_us": report.max_backstep_us, "skipped": report.skipped,
                "notes": list(report.notes),
            })
    return report


class _DddImport:
    """One run of :func:`import_ddd17` over ``dvs/data``."""

    def __init__(self, f: h5py.File, src: Path, dst: Path, *, sensor_size: SensorSize,
                 rotate180: bool, policy: Any, sort_window_us: int) -> None:
        self.f = f
        self.src = src
        self.dst = dst
        self.size = sensor_size
        self.rotate = rotate180
        self.orderer = EventOrderer(policy, window_us=sort_window_us, source=str(src),
                                    hint="--unsorted sort (or a larger --sort-window-ms)")
        self.offset_us: int | None = None
        self.anchors: list[dict[str, int]] = []
        self.invalid = 0
        self.empty_rows = 0
        self.packet_types: dict[str, int] = {}
        self.frames = 0
        self.imu = 0
        self.special = 0
        self.first: int | None = None
        self.last: int | None = None
        self.notes: list[str] = []
        self.color_frames = 0
        self.signal_samples = 0
        self.gps_fixes = 0

    def _anchor(self, packet: Packet, device_us: npt.NDArray[np.int64]) -> int:
        if self.offset_us is None:
            last = int(device_us.max())
            self.offset_us = packet.host_us - last
            self.anchors.append({"row": packet.row, "host_us": packet.host_us,
                                 "device_us": last, "offset_us": self.offset_us})
        return self.offset_us

    def _packets(self, show_progress: bool) -> Iterator[Packet]:
        data, stamps = self.f["dvs"]["data"], self.f["dvs"]["timestamp"]
        n = data.shape[0]
        with progress(n, f"import {self.src.name}", "packet", enabled=show_progress) as bar:
            for lo in range(0, n, ROWS_PER_READ):
                rows = data[lo : lo + ROWS_PER_READ]
                hosts = np.asarray(stamps[lo : lo + ROWS_PER_READ], dtype=np.int64)
                for i in range(rows.shape[0]):
                    packet = parse_packet(lo + i, int(hosts[i]), rows[i, 1], rows[i, 2])
                    if packet is None:
                        self.empty_rows += 1
                    else:
                        yield packet
                bar.update(rows.shape[0])

    def events(self, writer: RecordingWriter, show_progress: bool,
               before: Callable[[int], None]) -> None:
        """Write the camera's packets; ``before(t)`` runs before data timed ``t`` is written."""
        step = {POLARITY: self._polarity, FRAME: self._frames, IMU6: self._imu,
                SPECIAL: self._specials}
        for packet in self._packets(show_progress):
            kind = PACKET_TYPES.get(packet.type, f"type {packet.type}")
            self.packet_types[kind] = self.packet_types.get(kind, 0) + 1
            if packet.number == 0:
                continue
            if (write := step.get(packet.type)) is not None:
                write(writer, packet, before)
        self._write(writer, self.orderer.flush(), -1, before)

    def _polarity(self, writer: RecordingWriter, packet: Packet,
                  before: Callable[[int], None]) -> None:
        width, height = self.size
        device, events, invalid = polarity_events(packet)
        self.invalid += invalid
        if events.size == 0:
            return
        events["t"] = device + self._anchor(packet, device)
        if self.rotate:
            events["x"] = width - 1 - events["x"].astype(np.int64)
            events["y"] = height - 1 - events["y"].astype(np.int64)
        self._write(writer, self.orderer.push(events, f"dvs/data row {packet.row}"),
                    packet.row, before)

    def _frames(self, writer: RecordingWriter, packet: Packet,
                before: Callable[[int], None]) -> None:
        for fr in frame_events(packet):
            device = np.array([fr.start_exposure], dtype=np.int64)
            off = self._anchor(packet, device)
            img = np.rot90(fr.image, 2) if self.rotate else fr.image
            if fr.color_filter:
                self.color_frames += 1
            before(fr.start_exposure + off)
            writer.write_frame(np.ascontiguousarray(img), t_us=fr.start_exposure + off,
                               exposure_start_us=fr.start_exposure + off,
                               exposure_end_us=fr.end_exposure + off,
                               encoding="mono16")
            self.frames += 1

    def _imu(self, writer: RecordingWriter, packet: Packet,
             before: Callable[[int], None]) -> None:
        device, samples = imu_samples(packet)
        if samples.size:
            samples["t"] = device + self._anchor(packet, device)
            if self.rotate:  # a half turn about the optical (z) axis
                for name in ("ax", "ay", "gx", "gy"):
                    samples[name] = -samples[name]
            before(int(samples["t"].min()))
            writer.write_imu(samples)
            self.imu += samples.size

    def _specials(self, writer: RecordingWriter, packet: Packet,
                  before: Callable[[int], None]) -> None:
        device, specials = special_events(packet)
        if specials.size == 0:
            return
        specials["t"] = device + self._anchor(packet, device)
        order = np.argsort(specials["t"], kind="stable")
        before(int(specials["t"][order[0]]))
        writer.write_special(specials[order])
        self.special += specials.size
        if np.any(specials["kind"] == SpecialKind.TIMESTAMP_RESET):
            # Device time restarts at 0: anchor again on the next packet.
            self.offset_us = None

    def _write(self, writer: RecordingWriter, events: EventArray, row: int,
               before: Callable[[int], None]) -> None:
        if events.size == 0:
            return
        t = np.ascontiguousarray(events["t"])
        for lo, hi in time_pieces(t):
            before(int(t[lo]))
            try:
                writer.write_events(events[lo:hi])
            except EvprError as exc:
                where = "the end of dvs/data" if row < 0 else f"dvs/data row {row}"
                raise ImporterError(
                    f"{self.src}, {where}: {exc} (DDD-17 used a DAVIS346B, 346x260; pass "
                    "--sensor-size WxH for another camera)"
                ) from None
        self.first, self.last = time_range(self.first, self.last, events["t"][[0, -1]])

    def report(self, skipped_signals: list[str], csv_path: Path | None) -> ImportReport:
        skipped = {f"signal {s}": signal_rows(self.f, s) for s in skipped_signals}
        for kind, n in self.packet_types.items():
            if kind not in PACKET_TYPES.values() or kind == "imu9":
                skipped[f"{kind} packets"] = n
        notes = list(self.notes)
        if self.invalid:
            notes.append(f"{self.invalid} events were marked invalid by the camera "
                         "(libcaer's valid bit) and are not events")
        if self.color_frames:
            notes.append(f"{self.color_frames} frames are colour mosaics, stored as mono16")
        if csv_path is not None:
            notes.append(f"vehicle signals also written to {csv_path}")
        if len(self.anchors) > 1:
            notes.append(f"{len(self.anchors) - 1} timestamp reset(s): the time axis was "
                         "re-anchored to the host clock after each")
        if self.orderer.reordered:
            notes.append(f"{self.orderer.reordered} events were out of time order (up to "
                         f"{self.orderer.max_backstep_us} µs back) and were sorted")
        return ImportReport(
            source=str(self.src), output=str(self.dst), format="ddd17-hdf5",
            sensor_size=self.size, events=self.orderer.count, frames=self.frames,
            imu_samples=self.imu, special_events=self.special,
            signal_samples=self.signal_samples, gps_fixes=self.gps_fixes, start_us=self.first,
            end_us=self.last, reordered_events=self.orderer.reordered,
            max_backstep_us=self.orderer.max_backstep_us, skipped=skipped, notes=tuple(notes),
        )
