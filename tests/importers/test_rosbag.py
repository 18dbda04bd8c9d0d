from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evpr_dataset.events import EVENT_DTYPE
from evpr_dataset.exporters import export_e2vid, export_ros2
from evpr_dataset.importers import (
    ImporterError,
    import_bag,
    import_text,
)
from evpr_dataset.importers.rosbag import (
    dvs_layout_matches,
    parse_cdr_event_array,
    parse_ros1_event_array,
    parse_ros1_event_words,
)
from evpr_dataset.recording import RecordingReader
from evpr_dataset.recording.messages import libcaer_data
from evpr_dataset.samples import GPS_DTYPE
from tests.importers.helpers import (
    EVENT_ARRAY_MSG,
    EVENT_MSG,
    T0_US,
    assert_same_recording,
    event_array,
    ros1_store,
    write_bag,
)

SHARED_BAG = "event_data/derived/davis346_emlb_demo-01_first200ms_dvs_msgs.bag"


def _cdr_store() -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register({**get_types_from_msg(EVENT_MSG, "dvs_msgs/msg/Event"),
                    **get_types_from_msg(EVENT_ARRAY_MSG, "dvs_msgs/msg/EventArray")})
    return store


# The property tests share one store of each kind: building a store compiles its types,
# which took most of their time and memory; an example only reads the store.
_shared_ros1_store = functools.cache(ros1_store)
_shared_cdr_store = functools.cache(_cdr_store)


def _expected(msg: Any) -> list[tuple[int, int, int, int]]:
    return [(e.ts.sec * 1_000_000 + e.ts.nanosec // 1000, e.x, e.y, int(e.polarity))
            for e in msg.events]


def _events_of(arr: np.ndarray[Any, Any]) -> list[tuple[int, int, int, int]]:
    return [(int(e["t"]), int(e["x"]), int(e["y"]), int(e["p"])) for e in arr]


event_lists = st.lists(
    st.tuples(st.integers(0, 345), st.integers(0, 259), st.integers(0, 2**31 - 1),
              st.integers(0, 999_999_999), st.booleans()),
    max_size=40,
)


@settings(max_examples=60, deadline=None)
@given(items=event_lists, frame_id=st.text(max_size=7))
def test_numpy_views_decode_what_rosbags_serialises(
    items: list[tuple[int, int, int, int, bool]], frame_id: str
) -> None:
    for store, parse, serialize in (
        (_shared_ros1_store(), parse_ros1_event_array, "serialize_ros1"),
        (_shared_cdr_store(), parse_cdr_event_array, "serialize_cdr"),
    ):
        t = store.types
        events = [t["dvs_msgs/msg/Event"](
            x=x, y=y, ts=t["builtin_interfaces/msg/Time"](sec=s, nanosec=ns), polarity=p)
            for x, y, s, ns, p in items]
        kwargs = {"seq": 7} if "seq" in t["std_msgs/msg/Header"].__dataclass_fields__ else {}
        msg = t["dvs_msgs/msg/EventArray"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id=frame_id,
                **kwargs),
            height=260, width=346, events=events)
        raw = getattr(store, serialize)(msg, "dvs_msgs/msg/EventArray")
        width, height, decoded = parse(bytes(raw))
        assert (width, height) == (346, 260)
        assert decoded.dtype == EVENT_DTYPE
        assert _events_of(decoded) == _expected(msg)


wide_event_lists = st.lists(
    st.tuples(st.integers(0, 2**16 - 1), st.integers(0, 2**16 - 1), st.integers(0, 2**31 - 1),
              st.integers(0, 999_999_999), st.booleans()),
    max_size=40,
)


@settings(max_examples=60, deadline=None)
@given(items=st.one_of(event_lists, wide_event_lists))
def test_ros1_words_are_the_libcaer_words_of_the_decoded_events(
    items: list[tuple[int, int, int, int, bool]],
) -> None:
    store = _shared_ros1_store()
    t = store.types
    msg = t["dvs_msgs/msg/EventArray"](
        header=t["std_msgs/msg/Header"](seq=1, stamp=t["builtin_interfaces/msg/Time"](
            sec=1, nanosec=2), frame_id="cam"),
        height=260, width=346, events=[t["dvs_msgs/msg/Event"](
            x=x, y=y, ts=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns), polarity=pol)
            for x, y, sec, ns, pol in items])
    raw = bytes(store.serialize_ros1(msg, "dvs_msgs/msg/EventArray"))
    _w, _h, events = parse_ros1_event_array(raw)
    got = parse_ros1_event_words(raw)
    if any(x >= 1 << 15 or y >= 1 << 15 for x, y, *_ in items):
        assert got is None  # libcaer has 15 bits per coordinate: the event path says why
        return
    assert got is not None
    width, height, times, data = got
    assert (width, height) == (346, 260)
    assert times.dtype == np.int64 and data.dtype == np.uint32
    assert np.array_equal(times, events["t"]) and np.array_equal(data, libcaer_data(events))


def test_sorted_bags_import_the_same_through_words_and_through_the_orderer(
    tmp_path: Path,
) -> None:
    bag = tmp_path / "in.bag"
    write_bag(bag, n_events=5000, frames=(), n_imu=0)
    import_bag(bag, tmp_path / "words.mcap")  # sorted input: straight to words
    import_bag(bag, tmp_path / "sorted.mcap", unsorted="sort")  # through event arrays
    assert_same_recording(tmp_path / "words.mcap", tmp_path / "sorted.mcap")


def test_truncated_event_message_is_refused() -> None:
    store = ros1_store()
    msg = event_array(store, _three_events())
    raw = bytes(store.serialize_ros1(msg, "dvs_msgs/msg/EventArray"))
    with pytest.raises(ImporterError, match="holds 3 events"):
        parse_ros1_event_array(raw[:-5])
    with pytest.raises(ImporterError, match="truncated"):
        parse_ros1_event_array(raw[:10])
    cdr = _cdr_store()
    raw2 = bytes(cdr.serialize_cdr(event_array(cdr, _three_events()), "dvs_msgs/msg/EventArray"))
    with pytest.raises(ImporterError, match="corrupt"):
        parse_cdr_event_array(raw2[:-8])


def _three_events() -> np.ndarray[Any, Any]:
    ev = np.zeros(3, dtype=EVENT_DTYPE)
    ev["t"] = T0_US + np.arange(3)
    ev["x"] = [1, 2, 3]
    return ev


def test_layout_check_accepts_dvs_msgs_only() -> None:
    assert dvs_layout_matches(ros1_store().generate_msgdef("dvs_msgs/msg/EventArray")[0])
    other = ros1_store("uint16 x\nuint16 y\ntime ts\nbool polarity\nuint8 extra\n")
    assert not dvs_layout_matches(other.generate_msgdef("dvs_msgs/msg/EventArray")[0])


def test_import_keeps_every_event_frame_imu_sample_and_camera_info(tmp_path: Path) -> None:
    bag = tmp_path / "in.bag"
    content = write_bag(bag, n_gps=12)
    out = tmp_path / "out.mcap"
    report = import_bag(bag, out)
    assert report.events == content.events.size == 6000
    assert report.frames == 5 and report.imu_samples == 30
    assert report.gps_fixes == 12 and report.camera_info == 2
    assert report.sensor_size == (346, 260) and report.format == "rosbag1"
    assert report.skipped == {"/dvs/exposure": 5}
    assert report.start_us == int(content.events["t"][0])
    with RecordingReader(out) as rec:
        assert rec.read_events().tobytes() == content.events.tobytes()
        frames = list(rec.iter_frames())
        for frame, (t, enc, img) in zip(frames, content.frames, strict=True):
            assert frame.t_us == t and frame.encoding == enc
            assert frame.image.dtype == img.dtype and np.array_equal(frame.image, img)
        imu = rec.read_imu()
        for name in ("t", "ax", "ay", "az", "gx", "gy", "gz"):
            assert np.array_equal(imu[name], content.imu[name])
        gps = rec.read_gps()
        for name in GPS_DTYPE.names or ():
            assert np.array_equal(gps[name], content.gps[name], equal_nan=True), name
        # Three CameraInfo messages, the first two alike: two distinct calibrations.
        calibrations = rec.read_camera_info()
        meta = rec.metadata
    assert [t for t, _c in calibrations] == [T0_US, T0_US + 40_000]
    first_cal, second_cal = (c for _t, c in calibrations)
    assert first_cal.k == (200.0, 0, 173.0, 0, 200.0, 130.0, 0, 0, 1.0)
    assert second_cal.k[0] == 210.0 and second_cal.d == (-0.1, 0.05, 0.0, 0.0, 0.0)
    assert (first_cal.width, first_cal.height, first_cal.distortion_model) == (
        346, 260, "plumb_bob")
    assert first_cal.p[:3] == (200.0, 0.0, 173.0) and first_cal.r == tuple(np.eye(3).ravel())
    assert meta["camera_info"]["distinct_calibrations"] == 2
    assert meta["camera_info"]["K"][0] == 200.0 and meta["camera_info"]["messages"] == 3
    assert meta["camera_info"]["messages_differing_from_first"] == 1
    assert meta["source"]["format"] == "rosbag1"
    assert meta["source"]["topics"]["/dvs/events"]["messages"] == 6
    assert meta["import"]["events_decoder"].startswith("numpy")
    assert meta["import"]["events"] == 6000


def test_ros_time_nanoseconds_are_floored_to_microseconds(tmp_path: Path) -> None:
    bag = tmp_path / "ns.bag"
    content = write_bag(bag, frames=(), n_imu=0, camera_info=False, extra_ns=999)
    import_bag(bag, tmp_path / "o.mcap")
    with RecordingReader(tmp_path / "o.mcap") as rec:
        assert np.array_equal(rec.read_events()["t"], content.events["t"])


def test_lz4_bag_and_slow_path_give_the_same_recording(tmp_path: Path) -> None:
    bag = tmp_path / "c.bag"
    write_bag(bag, compression="lz4", n_events=2000)
    import_bag(bag, tmp_path / "fast.mcap")
    report = import_bag(bag, tmp_path / "slow.mcap", fast_path=False)
    assert report.events == 2000
    assert_same_recording(tmp_path / "fast.mcap", tmp_path / "slow.mcap")
    with RecordingReader(tmp_path / "slow.mcap") as rec:
        assert rec.metadata["import"]["events_decoder"] == "rosbags deserialisation"


def test_an_unusual_event_definition_falls_back_to_deserialisation(tmp_path: Path) -> None:
    store = ros1_store("uint16 x\nuint16 y\ntime ts\nbool polarity\nuint8 extra\n")

    def event_with_extra(**kw: Any) -> Any:
        return store.types["dvs_msgs/msg/Event"](extra=9, **kw)

    class Shim:  # the helper builds Events without the extra field; add it
        def __init__(self) -> None:
            self.types = {**store.types, "dvs_msgs/msg/Event": event_with_extra}

        def __getattr__(self, name: str) -> Any:
            return getattr(store, name)

    bag = tmp_path / "custom.bag"
    content = write_bag(bag, frames=(), n_imu=0, camera_info=False, events_type_store=Shim(),
                        n_events=500)
    report = import_bag(bag, tmp_path / "o.mcap")
    assert any("differs from dvs_msgs" in n for n in report.notes)
    with RecordingReader(tmp_path / "o.mcap") as rec:
        assert rec.read_events().tobytes() == content.events.tobytes()


def test_round_trip_through_ros2_and_e2vid_is_exact(tmp_path: Path) -> None:
    bag = tmp_path / "in.bag"
    write_bag(bag, n_gps=8)
    first = tmp_path / "first.mcap"
    import_bag(bag, first)
    # import -> export ros2 -> import: every channel comes back.
    export_ros2(first, tmp_path / "ros2")
    report = import_bag(tmp_path / "ros2", tmp_path / "second.mcap")
    assert report.format == "rosbag2" and report.events == 6000 and report.frames == 5
    assert report.gps_fixes == 8 and report.camera_info == 2  # compared below as well
    assert_same_recording(first, tmp_path / "second.mcap")
    # import -> export e2vid (zip) -> import text: the events come back.
    export_e2vid(first, tmp_path / "ev.zip")
    import_text(tmp_path / "ev.zip", tmp_path / "third.mcap")
    assert_same_recording(first, tmp_path / "third.mcap", frames=False, imu=False,
                          extras=False)


def test_topics_are_configurable_and_found_by_type(tmp_path: Path) -> None:
    bag = tmp_path / "cam.bag"
    write_bag(bag, namespace="/cam0", n_events=600)
    report = import_bag(bag, tmp_path / "a.mcap", namespace="/cam0")
    assert report.events == 600 and report.frames == 5 and report.imu_samples == 30
    # Without the namespace the only topic of each type is found by its type.
    auto = import_bag(bag, tmp_path / "b.mcap")
    assert auto.events == 600 and auto.frames == 5
    explicit = import_bag(bag, tmp_path / "c.mcap", events_topic="/cam0/events",
                          images=False, imu=False)
    assert explicit.frames == 0 and explicit.imu_samples == 0
    assert explicit.skipped["/cam0/image_raw"] == 5
    with pytest.raises(ImporterError, match=r"no topic '/dvs/events'.*--events-topic"):
        import_bag(bag, tmp_path / "d.mcap", events_topic="/dvs/events")
    with pytest.raises(ImporterError, match="has type sensor_msgs/msg/Image"):
        import_bag(bag, tmp_path / "e.mcap", events_topic="/cam0/image_raw")


def test_gps_topic_is_configurable_and_found_by_type(tmp_path: Path) -> None:
    bag = tmp_path / "gps.bag"
    content = write_bag(bag, frames=(), n_imu=0, camera_info=False, n_events=300, n_gps=5,
                        gps_topic="/ublox/fix")
    auto = import_bag(bag, tmp_path / "a.mcap")  # the one NavSatFix topic, by its type
    assert auto.gps_fixes == 5
    named = import_bag(bag, tmp_path / "b.mcap", gps_topic="/ublox/fix")
    assert named.gps_fixes == 5
    with RecordingReader(tmp_path / "b.mcap") as rec:
        assert rec.read_gps()["t"].tolist() == content.gps["t"].tolist()
    off = import_bag(bag, tmp_path / "c.mcap", gps=False)
    assert off.gps_fixes == 0 and off.skipped["/ublox/fix"] == 5
    with pytest.raises(ImporterError, match=r"no topic '/gps/fix' \(GPS\).*--gps-topic"):
        import_bag(bag, tmp_path / "d.mcap", gps_topic="/gps/fix")


def test_a_signal_recording_comes_back_from_its_ros2_export(tmp_path: Path) -> None:
    from evpr_dataset.recording import RecordingWriter
    from evpr_dataset.samples import CameraInfo
    from tests.conftest import random_events

    first = tmp_path / "first.mcap"
    with RecordingWriter(first) as rec:
        rec.write_events(random_events(500, seed=3, t0_us=T0_US, span_us=50_000))
        t = T0_US + np.arange(5_000) * 1_000  # more samples than one write batch
        rec.write_signal("vehicle_speed", t, np.linspace(0, 50, t.size), unit="km/h")
        rec.write_signal("vehicle_speed", [T0_US + 6_000_000], [51.0], unit="mph")
        rec.write_signal("brake_pedal_status", [T0_US, T0_US + 10], [1.0, 0.0], unit="bool")
        rec.write_camera_info(CameraInfo(346, 260, "equidistant", (0.1, 0.2, 0.3, 0.4),
                                         roi=(1, 2, 3, 4, True)), t_us=T0_US)
    export_ros2(first, tmp_path / "bag")
    report = import_bag(tmp_path / "bag", tmp_path / "second.mcap")
    assert report.signal_samples == 5_003 and report.camera_info == 1
    assert_same_recording(first, tmp_path / "second.mcap")
    without = import_bag(tmp_path / "bag", tmp_path / "third.mcap", signals=False)
    assert without.skipped["/vehicle/vehicle_speed"] == 5_001


def test_rpg_imu_axes_are_undone_on_request(tmp_path: Path) -> None:
    bag = tmp_path / "imu.bag"
    content = write_bag(bag, frames=(), n_events=300, camera_info=False)
    import_bag(bag, tmp_path / "o.mcap", imu_axes="rpg")
    with RecordingReader(tmp_path / "o.mcap") as rec:
        imu = rec.read_imu()
    assert np.array_equal(imu["ax"], -content.imu["ax"])
    assert np.array_equal(imu["ay"], content.imu["ay"])
    assert np.array_equal(imu["gz"], -content.imu["gz"])


def test_bag_without_event_topic_is_refused(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Writer

    store = ros1_store()
    bag = tmp_path / "no_events.bag"
    with Writer(bag) as w:
        c = w.add_connection("/dvs/imu", "sensor_msgs/msg/Imu", typestore=store)
        from tests.importers.helpers import imu_msg, sample_imu

        w.write(c, T0_US * 1000, bytes(store.serialize_ros1(imu_msg(store, sample_imu(1)[0]),
                                                           c.msgtype)))
    out = tmp_path / "o.mcap"
    with pytest.raises(ImporterError, match=r"has no event topic.*\/dvs\/imu"):
        import_bag(bag, out)
    assert not out.exists() and list(tmp_path.iterdir()) == [bag]


def test_truncated_and_unindexed_bags_get_one_clear_error(tmp_path: Path) -> None:
    bag = tmp_path / "full.bag"
    write_bag(bag, n_events=3000)
    data = bag.read_bytes()
    for keep in (len(data) // 2, len(data) - 100):
        cut = tmp_path / f"cut{keep}.bag"
        cut.write_bytes(data[:keep])
        with pytest.raises(ImporterError, match=r"truncated.*rosbag reindex"):
            import_bag(cut, tmp_path / f"o{keep}.mcap")
        assert not (tmp_path / f"o{keep}.mcap").exists()
    # A recorder killed before closing leaves index_pos = 0 in the bag header.
    pos = data.index(b"index_pos=") + len(b"index_pos=")
    unindexed = tmp_path / "unindexed.bag"
    unindexed.write_bytes(data[:pos] + b"\x00" * 8 + data[pos + 8:])
    with pytest.raises(ImporterError, match="truncated or was never closed"):
        import_bag(unindexed, tmp_path / "u.mcap")
    not_a_bag = tmp_path / "x.bag"
    not_a_bag.write_bytes(b"hello")
    with pytest.raises(ImporterError, match=r"x.bag"):
        import_bag(not_a_bag, tmp_path / "x.mcap")
    folder = tmp_path / "folder"
    folder.mkdir()
    with pytest.raises(ImporterError, match=r"not a bag.*rosbag2 folder"):
        import_bag(folder, tmp_path / "f.mcap")


def test_mixed_sensor_sizes_are_refused_unless_a_size_is_given(tmp_path: Path) -> None:
    bag = tmp_path / "mixed.bag"
    sizes = [(346, 260)] * 3 + [(640, 480)] * 3
    content = write_bag(bag, sizes=sizes, frames=(), n_imu=0, camera_info=False, n_events=600)
    with pytest.raises(ImporterError, match=r"mixed sensor sizes.*640x480.*346x260"):
        import_bag(bag, tmp_path / "a.mcap")
    report = import_bag(bag, tmp_path / "b.mcap", sensor_size=(640, 480))
    assert report.events == content.events.size and report.sensor_size == (640, 480)


def test_events_outside_the_stated_sensor_are_refused(tmp_path: Path) -> None:
    bag = tmp_path / "small.bag"
    write_bag(bag, sizes=[(100, 100)] * 6, frames=(), n_imu=0, camera_info=False, n_events=600)
    with pytest.raises(ImporterError, match="outside the 100x100 sensor"):
        import_bag(bag, tmp_path / "a.mcap")


def _unsorted_bag(path: Path) -> np.ndarray[Any, Any]:
    from rosbags.rosbag1 import Writer

    store = ros1_store()
    ev = np.zeros(300, dtype=EVENT_DTYPE)
    ev["t"] = T0_US + np.arange(300) * 10
    ev["x"] = np.arange(300) % 346
    # One event arrives 2490 µs late, in the last message.
    shuffled = np.concatenate((ev[:50], ev[51:], ev[50:51]))
    with Writer(path) as w:
        c = w.add_connection("/dvs/events", "dvs_msgs/msg/EventArray", typestore=store)
        for i, part in enumerate(np.array_split(shuffled, 3)):
            raw = store.serialize_ros1(event_array(store, part), c.msgtype)
            w.write(c, (T0_US + i) * 1000, bytes(raw))
    return ev


def test_times_that_go_back_are_rejected_or_sorted_and_reported(tmp_path: Path) -> None:
    bag = tmp_path / "unsorted.bag"
    ev = _unsorted_bag(bag)
    with pytest.raises(ImporterError, match=r"go back in time.*--unsorted sort"):
        import_bag(bag, tmp_path / "a.mcap")
    assert not (tmp_path / "a.mcap").exists()
    report = import_bag(bag, tmp_path / "b.mcap", unsorted="sort", sort_window_us=5000)
    assert report.events == 300 and report.reordered_events == 1
    assert report.max_backstep_us == 2490 and any("sorted" in n for n in report.notes)
    with RecordingReader(tmp_path / "b.mcap") as rec:
        assert rec.read_events().tobytes() == ev.tobytes()
        assert rec.metadata["import"]["reordered_events"] == 1
    with pytest.raises(ImporterError, match="more than the sort window of 1000 µs"):
        import_bag(bag, tmp_path / "c.mcap", unsorted="sort", sort_window_us=1000)
    assert not (tmp_path / "c.mcap").exists()


def test_existing_output_is_kept_unless_overwrite(tmp_path: Path) -> None:
    bag = tmp_path / "in.bag"
    write_bag(bag, n_events=600, frames=(), n_imu=0, camera_info=False)
    out = tmp_path / "o.mcap"
    out.write_bytes(b"keep me")
    with pytest.raises(ImporterError, match="already exists"):
        import_bag(bag, out)
    assert out.read_bytes() == b"keep me"
    import_bag(bag, out, overwrite=True)
    with RecordingReader(out) as rec:
        assert rec.count_events() == 600


def test_shared_real_bag_matches_rosbags_deserialisation(shared_dir: Path, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    bag = shared_dir / SHARED_BAG
    expected: list[np.ndarray[Any, Any]] = []
    frames = imu = 0
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/dvs/events":
                part = np.zeros(len(msg.events), dtype=EVENT_DTYPE)
                part["t"] = [e.ts.sec * 1_000_000 + e.ts.nanosec // 1000 for e in msg.events]
                part["x"] = [e.x for e in msg.events]
                part["y"] = [e.y for e in msg.events]
                part["p"] = [e.polarity for e in msg.events]
                expected.append(part)
            frames += conn.topic == "/dvs/image_raw"
            imu += conn.topic == "/dvs/imu"
    want = np.concatenate(expected)
    report = import_bag(bag, tmp_path / "real.mcap")
    assert report.events == want.size == 147_699
    assert (report.frames, report.imu_samples) == (frames, imu) == (5, 200)
    with RecordingReader(tmp_path / "real.mcap") as rec:
        assert rec.read_events().tobytes() == want.tobytes()
        assert rec.sensor_size == (346, 260)
        assert all(f.encoding == "mono8" and f.image.shape == (260, 346)
                   for f in rec.iter_frames())


@pytest.mark.parametrize("storage", ["SQLITE3", "MCAP"])
def test_rosbag2_with_dvs_event_arrays_uses_the_cdr_fast_path(tmp_path: Path,
                                                              storage: str) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from tests.conftest import random_events

    store = _cdr_store()
    events = random_events(3000, seed=8, t0_us=T0_US, span_us=30_000)
    folder = tmp_path / "bag2"
    with Writer(folder, version=9, storage_plugin=getattr(StoragePlugin, storage)) as w:
        conn = w.add_connection("/dvs/events", "dvs_msgs/msg/EventArray", typestore=store)
        for part in np.array_split(events, 4):
            raw = store.serialize_cdr(event_array(store, part), conn.msgtype)
            w.write(conn, int(part["t"][-1]) * 1000, bytes(raw))
    report = import_bag(folder, tmp_path / "o.mcap")
    assert report.format == "rosbag2" and report.events == 3000
    with RecordingReader(tmp_path / "o.mcap") as rec:
        assert rec.read_events().tobytes() == events.tobytes()
        assert rec.metadata["import"]["events_decoder"].startswith("numpy")
