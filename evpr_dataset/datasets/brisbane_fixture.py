"""A miniature Brisbane-Event-VPR: the dataset's files and layout, made from the simulator.

:func:`build_fixture` writes into one folder what ``dataset fetch`` downloads for the
real dataset, under the published names, plus a catalog describing them (the packaged
catalog's schema, with these files' md5 sums and this fixture's own ``video_beginning``
offsets), so that ``fetch``, ``prepare`` and ``eval`` run on it unchanged:

* six ROS 1 bags (``dvs_vpr_2020-04-…bag``) written with rosbags' ROS 1 writer:
  ``/dvs/events`` ``dvs_msgs/EventArray`` (one message per :data:`EVENT_MESSAGE_US`),
  ``/dvs/image_raw`` ``sensor_msgs/Image`` ``bgr8`` (the colour camera's frames come
  demosaiced), ``/dvs/imu`` ``sensor_msgs/Imu`` and ``/dvs/camera_info``; the bag clock
  starts at the time the bag's name gives (Brisbane time, UTC+10);
* the traverses are one simulated route (:mod:`evpr_dataset.sim`) driven in the six
  conditions (sunset twice, day, morning, sunrise, night), each cut to ``seconds``;
* the real bags' quirks, on purpose: the first frames of some traverses stamped with the
  camera's unsynchronised clock (``header.stamp.secs < 100``), one frame of another
  shape (``sunset2``), and a first event message stamped near ROS time 0 (``sunset1``);
* the simulated camera's hot pixels fire in the events, and ``*_hot_pixels.txt`` lists
  them (``x, y`` per line, the published format); :data:`BURSTS_PER_TRAVERSE` bursts
  (a fifth of the pixels firing within 300 µs) are added to each traverse;
* ``*_concat.nmea``: the consumer camera's GPS log along the simulated positions at 1 Hz
  from the video's start (RMC and GGA each second, GSV/VTG/GSA lines between, a short
  dropout with empty positions), around Brisbane (the route turned by
  :data:`ROUTE_BEARING_DEG` so that latitude and longitude both change);
* optionally (``real_bag``: the real DAVIS346 bag of ``shared/event_data/derived``) the
  real events of that bag spliced into the ``daytime`` traverse, three seconds in,
  slowed :data:`REAL_SLOWDOWN` times (at their own rate, 0.74 Mev/s, most of their
  500 µs bins would stand out of the simulated traverse's as bursts and be removed).

The published reader keeps a fix about every 11 m and the published matching searches
the first quarter of the reference for the first six queries, so traverses of a few
seconds give a handful of coarse places; 30 s (the default) gives a dozen or more.

Everything is seeded and deterministic (no wall clock).  At the defaults a build takes
seconds; the bags hold tens of thousands of events a second (the DVS threshold is raised
and frames come once a second to keep them small).
"""

from __future__ import annotations

import calendar
import datetime as _dt
import functools
import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.atomic import atomic_write_text, staged_path
from evpr_dataset.datasets.catalog import Catalog, load_catalog
from evpr_dataset.datasets.fixture_io import (
    camera_info_bytes,
    event_array_bytes,
    image_bytes,
    imu_bytes,
    nmea_lines,
    nmea_sentence,
    ros1_store,
)
from evpr_dataset.errors import EvprError
from evpr_dataset.events import EVENT_DTYPE, EventArray

__all__ = ["Fixture", "FixtureError", "FixtureTraverse", "bag_start_s", "build_fixture",
           "nmea_lines", "nmea_sentence", "read_real_events", "write_fixture_catalog"]

CONDITIONS = {"sunset1": "sunset", "sunset2": "sunset", "daytime": "day",
              "morning": "morning", "sunrise": "sunrise", "night": "night"}
"""Traverse -> simulated condition."""
LEAD_S = {"sunset1": 1.35, "sunset2": 1.65, "daytime": 0.8, "morning": 1.73,
          "sunrise": 0.91, "night": 1.1}
"""Fixture's ``video_beginning`` minus the bag's first message time, s (its own offsets)."""
SPARSE_SHIFT_S = {"sunset1": 11.0, "sunset2": 0.0, "daytime": 6.0, "morning": 6.0,
                  "sunrise": 8.0, "night": None}
"""The second table's offsets minus the first's, as in the published tables."""
EARLY_FRAMES = {"sunset1": 2, "morning": 3}
"""Traverse -> frames at its start stamped with the camera's unsynchronised clock."""
ODD_FRAME_TRAVERSE = "sunset2"
EARLY_EVENTS_TRAVERSE = "sunset1"
EARLY_EVENTS = 40
REAL_TRAVERSE = "daytime"
REAL_AT_US = 3_000_000
REAL_SLOWDOWN = 8
EVENT_MESSAGE_US = 30_000
BURSTS_PER_TRAVERSE = 2
BURST_FRACTION = 0.2
BURST_US = 300
ROUTE_BEARING_DEG = 35.0
ORIGIN_LAT, ORIGIN_LON = -27.4698, 153.0251
GPS_CLOCK_OFFSET_S = 37
"""The consumer camera's UTC clock minus the bag clock, s (any value works: the
published reader counts seconds from the log's first fix)."""
DROPOUT_FIXES = (7, 9)
"""``[start, end)`` fix indices logged with empty positions (a short GPS dropout)."""
_BRISBANE = _dt.timezone(_dt.timedelta(hours=10))
_EARTH_R = 6_371_008.8


class FixtureError(EvprError):
    """The fixture cannot be built (bad parameters, an unreadable real bag)."""


@dataclass(frozen=True)
class FixtureTraverse:
    """What one traverse of the fixture holds (bag-clock times in µs since the epoch)."""

    name: str
    condition: str
    bag: Path
    nmea: Path
    hot_pixels: Path
    start_us: int
    end_us: int
    video_beginning_s: float
    hot_pixel_list: tuple[tuple[int, int], ...]
    burst_us: tuple[int, ...]
    events: int
    frames: int
    imu_samples: int
    early_frames: int
    odd_frames: int
    early_events: int
    real_events: int
    gps_fixes: int


@dataclass(frozen=True)
class Fixture:
    """A built fixture: its folder, catalog file and traverses."""

    directory: Path
    catalog_path: Path
    traverses: dict[str, FixtureTraverse] = field(default_factory=dict)

    def catalog(self) -> Catalog:
        """Load the fixture's catalog."""
        return load_catalog(self.catalog_path)


def _md5(path: Path) -> str:
    digest = hashlib.md5(usedforsecurity=False)
    with path.open("rb") as fh:
        for block in iter(functools.partial(fh.read, 1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def bag_start_s(bag_name: str) -> int:
    """Unix time (s) of the Brisbane local time in a bag's name (``dvs_vpr_Y-m-d-H-M-S``)."""
    stamp = _dt.datetime.strptime(Path(bag_name).stem[len("dvs_vpr_"):], "%Y-%m-%d-%H-%M-%S")
    return calendar.timegm(stamp.replace(tzinfo=_BRISBANE).utctimetuple())


def _to_lat_lon(x_m: npt.NDArray[np.float64], y_m: npt.NDArray[np.float64]
                ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Route metres -> degrees around Brisbane (turned so both coordinates change)."""
    a = np.radians(ROUTE_BEARING_DEG)
    east = x_m * np.cos(a) - y_m * np.sin(a)
    north = x_m * np.sin(a) + y_m * np.cos(a)
    lat = ORIGIN_LAT + np.degrees(north / _EARTH_R)
    lon = ORIGIN_LON + np.degrees(east / (_EARTH_R * np.cos(np.radians(ORIGIN_LAT))))
    return lat, lon


def read_real_events(path: str | os.PathLike[str]) -> EventArray:
    """Read the events of a real rpg_dvs_ros bag (its ``dvs_msgs/EventArray`` messages)."""
    from rosbags.highlevel import AnyReader

    from evpr_dataset.importers.bag_messages import parse_ros1_event_array

    parts: list[EventArray] = []
    try:
        with AnyReader([Path(path)]) as reader:
            conns = [c for c in reader.connections if c.msgtype == "dvs_msgs/msg/EventArray"]
            for _conn, _t, raw in reader.messages(connections=conns):
                parts.append(parse_ros1_event_array(raw)[2])
    except Exception as exc:  # rosbags raises several unrelated types for a bad file
        raise FixtureError(f"cannot read the real bag {path}: {exc}") from None
    if not parts:
        raise FixtureError(f"{path} holds no dvs_msgs/EventArray events")
    return np.concatenate(parts)


# -- one traverse -----------------------------------------------------------------------------

@dataclass
class _Built:
    events: EventArray
    frames: list[tuple[int, npt.NDArray[np.uint8]]]
    imu: npt.NDArray[np.void]
    hot: tuple[tuple[int, int], ...]
    duration_us: int


def _simulate(name: str, route: Any, seconds: float, seed: int, threshold: float,
              frame_interval_us: int) -> tuple[_Built, Any]:
    from evpr_dataset.sim import Traverse, TraverseScene
    from evpr_dataset.sim.aps import ApsConfig
    from evpr_dataset.sim.dvs import DvsConfig
    from evpr_dataset.sim.imu import ImuConfig
    from evpr_dataset.sim.scene import SensorConfig

    index = list(CONDITIONS).index(name)
    traverse = Traverse(route, CONDITIONS[name], seed=seed * 10 + index + 1)
    cfg = SensorConfig(
        dvs=DvsConfig(threshold_on=threshold, threshold_off=threshold, burst_rate_hz=0.0,
                      ba_scale=0.3),
        aps=ApsConfig(frame_interval_us=frame_interval_us), imu=ImuConfig(rate_hz=200.0),
        camera_seed=seed, step_m=1.0, step_px=12.0, max_step_us=100_000)
    scene = TraverseScene(traverse, cfg)
    end = min(int(seconds * 1e6), traverse.duration_us)
    chunks = [scene.chunk(t, min(t + 1_000_000, end)) for t in range(0, end, 1_000_000)]
    events = np.concatenate([c.events for c in chunks]).astype(EVENT_DTYPE, copy=False)
    frames = []
    for c in chunks:
        for fr in c.frames:
            grey = (np.asarray(fr.image, dtype=np.uint16) >> 8).astype(np.float32)
            # The colour camera's frames, demosaiced: a warm cast differing per channel.
            bgr = np.stack([grey * 0.88, grey, grey * 1.07], axis=-1)
            frames.append((int(fr.t_us), np.clip(bgr, 0, 255).astype(np.uint8)))
    imu = np.concatenate([c.imu for c in chunks])
    hot = tuple((int(x), int(y)) for x, y in scene.hot_pixels)
    return _Built(events, frames, imu, hot, end), traverse


def _bursts(rng: np.random.Generator, duration_us: int) -> tuple[EventArray, tuple[int, ...]]:
    n_px = int(346 * 260 * BURST_FRACTION)
    starts = sorted(int(v) for v in rng.uniform(0.2, 0.9, BURSTS_PER_TRAVERSE) * duration_us)
    parts = []
    for t0 in starts:
        pix = rng.choice(346 * 260, n_px, replace=False)
        ev = np.zeros(n_px, dtype=EVENT_DTYPE)
        ev["t"] = t0 + rng.integers(0, BURST_US, n_px)
        ev["x"], ev["y"] = pix % 346, pix // 346
        ev["p"] = rng.integers(0, 2, n_px)
        parts.append(ev)
    return np.concatenate(parts), tuple(starts)


def _merge(*parts: EventArray) -> EventArray:
    ev = np.concatenate(parts)
    return ev[np.argsort(ev["t"], kind="stable")]


def _write_bag(path: Path, store: Any, events: EventArray, early: EventArray,
               frames: Sequence[tuple[int, int, npt.NDArray[np.uint8]]],
               imu: npt.NDArray[np.void], start_us: int) -> None:
    """Write the bag in receive-time order (frames: ``(receive_us, stamp_us, image)``)."""
    from rosbags.rosbag1 import Writer

    records: list[tuple[int, int, bytes]] = []  # (receive ns, connection, payload)
    if early.size:
        records.append((start_us * 1000, 0, event_array_bytes(store, early, 0)))
    edges = np.searchsorted(events["t"], np.arange(
        start_us, int(events["t"][-1]) + EVENT_MESSAGE_US + 1, EVENT_MESSAGE_US))
    for k in range(edges.size - 1):
        part = events[edges[k]:edges[k + 1]]
        if part.size:
            records.append(((int(part["t"][-1]) + 800) * 1000, 0,
                            event_array_bytes(store, part, len(records))))
    for k, (recv, stamp, img) in enumerate(frames):
        records.append((recv * 1000 + 300_000, 1, image_bytes(store, stamp, img, k)))
        records.append((recv * 1000 + 310_000, 3, camera_info_bytes(store, recv, k)))
    for k, sample in enumerate(imu):
        records.append((int(sample["t"]) * 1000 + 150_000, 2, imu_bytes(store, sample, k)))
    records.sort(key=lambda r: (r[0], r[1]))
    with staged_path(path, error=FixtureError) as tmp, Writer(tmp) as bag:
        conns = [bag.add_connection(topic, msgtype, typestore=store) for topic, msgtype in (
            ("/dvs/events", "dvs_msgs/msg/EventArray"),
            ("/dvs/image_raw", "sensor_msgs/msg/Image"),
            ("/dvs/imu", "sensor_msgs/msg/Imu"),
            ("/dvs/camera_info", "sensor_msgs/msg/CameraInfo"))]
        for t_ns, c, payload in records:
            bag.write(conns[c], t_ns, payload)


def _write_nmea(path: Path, traverse: Any, t0_us: int, video_s: float, end_us: int,
                rng: np.random.Generator) -> int:
    """Write the GPS log from the video's start to the bag's end; return its fixes."""
    n = int(end_us / 1e6 - video_s) + 1
    t_bag = video_s + np.arange(n)
    t_sim = np.clip(np.round(t_bag * 1e6 - t0_us).astype(np.int64), 0, None)
    pos = traverse.position_at(t_sim)
    noise = rng.normal(scale=0.8, size=(2, n))
    lat, lon = _to_lat_lon(pos.x_m + noise[0], pos.y_m + noise[1])
    lines = []
    utc0 = int(np.floor(video_s)) + GPS_CLOCK_OFFSET_S
    fixes = 0
    for i in range(n):
        void = DROPOUT_FIXES[0] <= i < DROPOUT_FIXES[1]
        fixes += 0 if void else 1
        lines += nmea_lines(utc0 + i, None if void else float(lat[i]),
                            None if void else float(lon[i]), float(pos.speed_mps[i]),
                            extra=i % 3 == 1)
    with staged_path(path, error=FixtureError) as tmp:
        tmp.write_bytes(("\r\n".join(lines) + "\r\n").encode("ascii"))
    return fixes


def _traverse(directory: Path, name: str, entry: Any, route: Any, store: Any, *, seconds: float,
              seed: int, threshold: float, frame_interval_us: int,
              real: EventArray | None) -> FixtureTraverse:
    rng = np.random.default_rng([seed, list(CONDITIONS).index(name), 0xB15])
    built, traverse = _simulate(name, route, seconds, seed, threshold, frame_interval_us)
    start_us = bag_start_s(entry.bag.name) * 1_000_000 + 500_000
    end_us = start_us + built.duration_us
    bursts, burst_rel = _bursts(rng, built.duration_us)
    parts = [built.events, bursts]
    n_real = 0
    if real is not None and name == REAL_TRAVERSE:
        shifted = real.copy()
        shifted["t"] = (real["t"] - real["t"][0]) * REAL_SLOWDOWN + REAL_AT_US
        parts.append(shifted[shifted["t"] < built.duration_us])
        n_real = int(parts[-1].size)
    events = _merge(*parts)
    events["t"] += start_us
    early = np.zeros(EARLY_EVENTS if name == EARLY_EVENTS_TRAVERSE else 0, dtype=EVENT_DTYPE)
    if early.size:
        early["t"] = 2_000_000 + np.arange(early.size) * 1000  # ROS time ~2 s: unsynchronised
        early["x"], early["y"] = rng.integers(0, 346, early.size), rng.integers(0, 260, early.size)
    frames: list[tuple[int, int, npt.NDArray[np.uint8]]] = []
    n_early = EARLY_FRAMES.get(name, 0)
    for k, (t, img) in enumerate(built.frames):
        stamp = start_us + t
        if k < n_early:
            stamp = 3_000_000 + t  # the camera's own clock, before synchronisation
        if name == ODD_FRAME_TRAVERSE and k == len(built.frames) // 2:
            img = img[:-1]  # one frame a row short
        frames.append((start_us + t, stamp, img))
    imu = built.imu.copy()
    imu["t"] += start_us
    _write_bag(directory / entry.bag.name, store, events, early, frames, imu, start_us)
    video_s = start_us / 1e6 + LEAD_S[name]
    fixes = _write_nmea(directory / entry.nmea.name, traverse, start_us, video_s, end_us, rng)
    hot_text = "".join(f"{x}, {y}\n" for x, y in built.hot)
    atomic_write_text(directory / entry.hot_pixels.name, hot_text)
    return FixtureTraverse(
        name=name, condition=CONDITIONS[name], bag=directory / entry.bag.name,
        nmea=directory / entry.nmea.name, hot_pixels=directory / entry.hot_pixels.name,
        start_us=int(events["t"][0]), end_us=int(events["t"][-1]), video_beginning_s=video_s,
        hot_pixel_list=built.hot, burst_us=tuple(start_us + b for b in burst_rel),
        events=int(events.size), frames=len(frames), imu_samples=int(imu.size),
        early_frames=min(n_early, len(frames)),
        odd_frames=1 if name == ODD_FRAME_TRAVERSE and frames else 0,
        early_events=int(early.size), real_events=n_real, gps_fixes=fixes)


def build_fixture(
    directory: str | os.PathLike[str], *, seconds: float = 30.0, seed: int = 0,
    real_bag: str | os.PathLike[str] | None = None, threshold: float = 0.9,
    frame_interval_s: float = 1.0, traverses: Sequence[str] | None = None,
) -> Fixture:
    """Write the miniature Brisbane-Event-VPR into ``directory`` (see the module notes).

    Args:
        directory: the folder to write into (made if missing).
        seconds: length of each traverse (at most the simulated drive's).
        seed: the route, the drives and the camera.
        real_bag: the real DAVIS346 bag whose events are spliced into ``daytime``.
        threshold: the simulated DVS contrast threshold (higher: fewer events).
        frame_interval_s: APS frame interval.
        traverses: build only these (default all six); the catalog lists all six.

    Returns the :class:`Fixture`; its ``catalog.json`` is ``directory/catalog.json``.

    """
    from evpr_dataset.sim import make_route

    if not 4.0 <= seconds <= 300.0:
        raise FixtureError(f"seconds={seconds} is out of range; give 4 to 300 s a traverse")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    published = load_catalog("brisbane-event-vpr")
    names = list(published.traverses) if traverses is None else list(traverses)
    for name in names:
        published.traverse(name)
    route = make_route(max(120.0, seconds * 9.0), seed=seed)
    store = ros1_store()
    real = None if real_bag is None else read_real_events(real_bag)
    built = {name: _traverse(out, name, published.traverses[name], route, store,
                             seconds=seconds, seed=seed, threshold=threshold,
                             frame_interval_us=round(frame_interval_s * 1e6), real=real)
             for name in names}
    catalog_path = write_fixture_catalog(out, published, built)
    return Fixture(out, catalog_path, built)


def write_fixture_catalog(directory: Path, published: Catalog,
                          built: dict[str, FixtureTraverse]) -> Path:
    """Write ``catalog.json``: the published catalog's schema with the fixture's facts."""
    traverses: dict[str, Any] = {}
    for name, entry in published.traverses.items():
        fx = built.get(name)
        first = None if fx is None else round(fx.video_beginning_s, 6)
        shift = SPARSE_SHIFT_S[name]
        traverses[name] = {
            "bag": {"name": entry.bag.name,
                    "md5": None if fx is None else _md5(fx.bag)},
            "nmea": {"name": entry.nmea.name, "md5": None if fx is None else _md5(fx.nmea)},
            "hot_pixels": {"name": entry.hot_pixels.name, "md5": None},
            "parquet": entry.parquet,
            "video_beginning": {
                "ensemble-event-vpr": first,
                "sparse-event-vpr": None if first is None or shift is None else first + shift},
        }
    doc = {
        "name": published.name,
        "title": "miniature Brisbane-Event-VPR (simulated test fixture)",
        "licence": "CC0-1.0",
        "camera": "simulated DAVIS346 colour, 346x260",
        "sensor_size": list(published.sensor_size),
        "color_filter": published.color_filter,
        "base_url": "http://127.0.0.1:8000/",
        "url_suffix": "",
        "offset_tables": {
            "ensemble-event-vpr": "the fixture's own video_beginning (the time of its "
                                  "first GPS fix on the bag clock)",
            "sparse-event-vpr": "the fixture's offsets shifted as the published "
                                "sparse-event-vpr table differs from ensemble-event-vpr's",
        },
        "default_offset_table": published.default_offset_table,
        "reference": published.reference,
        "queries": list(published.queries),
        "checksum_source": "md5 sums of the fixture's files as built",
        "traverses": traverses,
    }
    return atomic_write_text(directory / "catalog.json", json.dumps(doc, indent=1) + "\n")
