"""The miniature Brisbane-Event-VPR: the published layout, its quirks and its catalog."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from evpr_dataset.cleaning import read_hot_pixels
from evpr_dataset.datasets import load_catalog
from evpr_dataset.datasets.brisbane_fixture import (
    BURST_US,
    EARLY_EVENTS,
    Fixture,
    bag_start_s,
    build_fixture,
)
from evpr_dataset.groundtruth.fischer_gps import read_fischer_gps
from evpr_dataset.importers.bag_messages import parse_ros1_event_array

TOPICS = {"/dvs/events": "dvs_msgs/msg/EventArray", "/dvs/image_raw": "sensor_msgs/msg/Image",
          "/dvs/imu": "sensor_msgs/msg/Imu", "/dvs/camera_info": "sensor_msgs/msg/CameraInfo"}


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes(), usedforsecurity=False).hexdigest()


def _read(bag: Path, topic: str) -> list[tuple[int, Any]]:
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [(t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages(connections=conns)]


def _events(bag: Path) -> np.ndarray[Any, Any]:
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/dvs/events"]
        return np.concatenate([parse_ros1_event_array(raw)[2]
                               for _c, _t, raw in reader.messages(connections=conns)])


def test_the_files_have_the_published_names_and_the_catalog_their_md5s(
        brisbane_fixture: Fixture) -> None:
    published = load_catalog("brisbane-event-vpr")
    catalog = brisbane_fixture.catalog()
    assert catalog.name == published.name
    assert list(catalog.traverses) == list(published.traverses)
    assert (catalog.reference, catalog.queries) == (published.reference, published.queries)
    assert set(catalog.offset_tables) == set(published.offset_tables)
    assert catalog.default_offset_table == published.default_offset_table
    names = set()
    for name, entry in catalog.traverses.items():
        pub = published.traverses[name]
        assert [f.name for f in entry.files()] == [f.name for f in pub.files()]
        for f in (entry.bag, entry.nmea):
            assert f.md5 == _md5(brisbane_fixture.directory / f.name)
        assert entry.hot_pixels.md5 is None  # none published
        assert entry.offset_s("ensemble-event-vpr") == pytest.approx(
            brisbane_fixture.traverses[name].video_beginning_s)
        names |= {f.name for f in entry.files()}
    assert {p.name for p in brisbane_fixture.directory.iterdir()} == names | {"catalog.json"}
    with pytest.raises(Exception, match="night"):
        catalog.traverse("night").offset_s("sparse-event-vpr")


def test_bags_hold_the_four_topics_with_bgr8_frames(brisbane_fixture: Fixture) -> None:
    for fx in brisbane_fixture.traverses.values():
        with AnyReader([fx.bag]) as reader:
            assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
            start_s = reader.start_time / 1e9
        assert start_s == pytest.approx(bag_start_s(fx.bag.name) + 0.5, abs=1e-3)
        frames = _read(fx.bag, "/dvs/image_raw")
        assert len(frames) == fx.frames > 0
        assert {m.encoding for _t, m in frames} == {"bgr8"}
        early = [m for _t, m in frames if m.header.stamp.sec < 100]
        odd = [m for _t, m in frames if (m.height, m.width) != (260, 346)]
        assert (len(early), len(odd)) == (fx.early_frames, fx.odd_frames)
        assert len(_read(fx.bag, "/dvs/imu")) == fx.imu_samples > 0
        assert _read(fx.bag, "/dvs/camera_info")[0][1].width == 346
    quirks = brisbane_fixture.traverses
    assert quirks["sunset1"].early_frames and quirks["morning"].early_frames
    assert quirks["sunset2"].odd_frames == 1


def test_event_messages_decode_alike_by_numpy_and_by_rosbags(brisbane_fixture: Fixture) -> None:
    fx = brisbane_fixture.traverses["sunset1"]
    with AnyReader([fx.bag]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/dvs/events")
        messages = reader.messages(connections=[conn])
        for k, (_c, _t, raw) in enumerate(messages):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            ours = parse_ros1_event_array(raw)[2]
            assert (msg.width, msg.height) == (346, 260)
            assert [e.x for e in msg.events] == ours["x"].tolist()
            assert [e.ts.sec * 1_000_000 + e.ts.nanosec // 1000 for e in msg.events] == \
                ours["t"].tolist()
            assert [int(e.polarity) for e in msg.events] == ours["p"].tolist()
            if k == 0:  # the unsynchronised first message
                assert len(msg.events) == EARLY_EVENTS and msg.events[0].ts.sec < 20
            if k == 2:
                break


def test_hot_pixels_fire_and_bursts_are_in_the_events(brisbane_fixture: Fixture) -> None:
    for name in ("sunset1", "night"):
        fx = brisbane_fixture.traverses[name]
        hot = read_hot_pixels(fx.hot_pixels, (346, 260))
        assert len(hot) == len(fx.hot_pixel_list) > 0
        ev = _events(fx.bag)
        counts = np.bincount(ev["y"].astype(np.int64) * 346 + ev["x"], minlength=346 * 260)
        hot_counts = counts[hot.y * 346 + hot.x]
        assert hot_counts.min() > 20 * np.median(counts[counts > 0])
        for t0 in fx.burst_us:
            in_burst = np.count_nonzero((ev["t"] >= t0) & (ev["t"] < t0 + BURST_US))
            assert in_burst > 10_000


def test_nmea_logs_follow_the_route_from_the_video_start(brisbane_fixture: Fixture) -> None:
    for fx in brisbane_fixture.traverses.values():
        text = fx.nmea.read_text()
        for kind in ("GPRMC", "GPGGA", "GPGSV", "GPVTG", "GPGSA"):
            assert f"${kind}," in text
        fixes = read_fischer_gps(fx.nmea)
        assert len(fixes) >= 3
        assert fixes.skipped is not None and fixes.skipped.get("zero", 0) >= 2  # the dropout
        t = fixes.event_times_us(fx.video_beginning_s)
        assert t[0] == round(fx.video_beginning_s * 1e6)
        assert fx.start_us <= t[0] and t[-1] <= fx.end_us
        assert np.all(np.abs(fixes.lat + 27.47) < 0.01)
        assert np.all(np.abs(fixes.lon - 153.03) < 0.01)


def test_the_real_bag_is_spliced_into_daytime_when_shared_is_there(
        brisbane_fixture: Fixture) -> None:
    fx = brisbane_fixture.traverses["daytime"]
    from tests.datasets.conftest import SHARED_BAG

    if not SHARED_BAG.is_file():
        assert fx.real_events == 0
        pytest.skip("../shared (the real DAVIS346 bag) is absent")
    assert fx.real_events > 100_000


def test_the_build_is_deterministic(tmp_path: Path) -> None:
    a = build_fixture(tmp_path / "a", seconds=4, traverses=["sunrise"])
    b = build_fixture(tmp_path / "b", seconds=4, traverses=["sunrise"])
    for name in ("bag", "nmea", "hot_pixels"):
        pa, pb = getattr(a.traverses["sunrise"], name), getattr(b.traverses["sunrise"], name)
        assert _md5(pa) == _md5(pb)
    assert (tmp_path / "a" / "catalog.json").read_text() == \
        (tmp_path / "b" / "catalog.json").read_text()


def test_dataset_fetch_takes_the_fixture_with_its_catalog(brisbane_fixture: Fixture,
                                                          tmp_path: Path) -> None:
    from evpr_dataset.datasets.download import fetch_dataset

    files = fetch_dataset(brisbane_fixture.catalog(), tmp_path / "fetched",
                          from_dir=brisbane_fixture.directory)
    assert len(files) == 18
    assert sum(f.verified for f in files) == 12  # bags and NMEA logs; hot pixels have no md5
