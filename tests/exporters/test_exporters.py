from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import yaml

from evpr_dataset.exporters import (
    ExporterError,
    export_e2vid,
    export_frames,
    export_h5,
    export_ros2,
)
from evpr_dataset.importers import import_text
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import Frame
from tests.conftest import random_events
from tests.importers.helpers import T0_US


def _u16(img: Any) -> np.ndarray[Any, np.dtype[np.uint16]]:
    return np.asarray(img, dtype=np.uint16)


def _recording(path: Path, *, n: int = 5000, frames: bool = True) -> None:
    ev = random_events(n, seed=11, t0_us=T0_US, span_us=100_000)
    rng = np.random.default_rng(12)
    with RecordingWriter(path) as rec:
        rec.write_events(ev)
        if frames:
            for k in range(3):
                t = T0_US + 10_000 + 30_000 * k
                img = (rng.integers(0, 1024, (260, 346)) << 6).astype(np.uint16)
                rec.write_frame(Frame(t, img, t, t + 2000 + k, "mono16", k))
            t = T0_US + 99_000
            rec.write_frame(rng.integers(0, 256, (260, 346, 3), dtype=np.uint8), t_us=t,
                            encoding="rgb8")


def test_e2vid_text_and_zip_layout(tmp_path: Path) -> None:
    src = tmp_path / "r.mcap"
    _recording(src)
    report = export_e2vid(src, tmp_path / "ev.txt")
    assert report.events == 5000 and report.time_unit == "s"
    lines = (tmp_path / "ev.txt").read_text().splitlines()
    assert lines[0] == "346 260" and len(lines) == 5001
    with RecordingReader(src) as rec:
        first = rec.read_events()[0]
    t, x, y, p = lines[1].split(" ")
    assert t == f"{first['t'] // 1_000_000}.{first['t'] % 1_000_000:06d}"
    assert (int(x), int(y), int(p)) == (first["x"], first["y"], first["p"])
    export_e2vid(src, tmp_path / "ev.zip")
    with zipfile.ZipFile(tmp_path / "ev.zip") as zf:
        assert zf.namelist() == ["ev.txt"]
        assert zf.infolist()[0].compress_type == zipfile.ZIP_DEFLATED
        assert zf.read("ev.txt") == (tmp_path / "ev.txt").read_bytes()
    rel = export_e2vid(src, tmp_path / "rel.txt", time_origin="first")
    assert (tmp_path / "rel.txt").read_text().splitlines()[1].startswith("0.000000 ")
    assert "first event" in rel.notes[0]


def test_h5_layout_matches_the_event_cnn_minimal_packager(tmp_path: Path) -> None:
    src = tmp_path / "r.mcap"
    _recording(src)
    report = export_h5(src, tmp_path / "r.h5")
    assert (report.events, report.frames) == (5000, 4)
    with RecordingReader(src) as rec:
        ev = rec.read_events()
        frames = list(rec.iter_frames())
    with h5py.File(tmp_path / "r.h5") as f:
        assert f["events/xs"].dtype == np.int16 and f["events/ps"].dtype == np.bool_
        assert f["events/ts"].dtype == np.float64
        assert np.array_equal(f["events/xs"][:], ev["x"])
        assert np.array_equal(f["events/ps"][:], ev["p"].astype(bool))
        # Float64 Unix seconds round back to the exact microsecond.
        assert np.array_equal(np.rint(f["events/ts"][:] * 1e6).astype(np.int64), ev["t"])
        attrs = dict(f.attrs)
        assert attrs["num_events"] == 5000 and attrs["num_imgs"] == 4
        assert attrs["num_pos"] + attrs["num_neg"] == 5000
        assert attrs["num_pos"] == int(ev["p"].sum())
        assert list(attrs["sensor_resolution"]) == [260, 346] and attrs["ts_unit"] == "s"
        assert attrs["t0"] == ev["t"][0] / 1e6 and attrs["tk"] == ev["t"][-1] / 1e6
        names = sorted(f["images"])
        assert names == [f"image{i:09d}" for i in range(4)]
        for name, frame in zip(names, frames, strict=True):
            dset = f["images"][name]
            assert dset.dtype == np.uint8
            assert dset.attrs["timestamp"] == frame.t_us / 1e6
            # The packager's event_idx: the last event before the frame.
            assert dset.attrs["event_idx"] == max(0, int(np.searchsorted(ev["t"], frame.t_us)) - 1)
        assert np.array_equal(f["images/image000000000"][:], _u16(frames[0].image) >> 8)
        assert f["images/image000000003"].shape == (260, 346, 3)
    export_h5(src, tmp_path / "native.h5", image_depth="native")
    with h5py.File(tmp_path / "native.h5") as f:
        assert np.array_equal(f["images/image000000001"][:], frames[1].image)
        assert f["images/image000000001"].attrs["exposure_end"] == frames[1].exposure_end_us / 1e6


def test_frames_are_lossless_pngs_with_timestamps(tmp_path: Path) -> None:
    import cv2

    src = tmp_path / "r.mcap"
    _recording(src)
    out = tmp_path / "frames"
    report = export_frames(src, out)
    assert report.frames == 4
    with RecordingReader(src) as rec:
        frames = list(rec.iter_frames())
    stamps = (out / "timestamps.txt").read_text().splitlines()
    assert stamps == [f"{f.t_us // 1_000_000}.{f.t_us % 1_000_000:06d}" for f in frames]
    index = (out / "images.txt").read_text().splitlines()
    assert index[0] == f"{stamps[0]} frame_0000000000.png"
    first = cv2.imread(str(out / "frame_0000000000.png"), cv2.IMREAD_UNCHANGED)
    assert first is not None and first.dtype == np.uint16
    assert np.array_equal(first, frames[0].image)
    colour = cv2.imread(str(out / "frame_0000000003.png"), cv2.IMREAD_UNCHANGED)
    assert colour is not None
    assert np.array_equal(colour[:, :, ::-1], frames[3].image)  # PNG holds RGB
    export_frames(src, tmp_path / "eight", eight_bit=True)
    low = cv2.imread(str(tmp_path / "eight" / "frame_0000000001.png"), cv2.IMREAD_UNCHANGED)
    assert low is not None and low.dtype == np.uint8
    assert np.array_equal(low, _u16(frames[1].image) >> 8)
    # The folder (with an events.txt beside) is an RPG dataset folder again.
    export_e2vid(src, out / "events.txt")
    back = import_text(out, tmp_path / "back.mcap")
    assert back.frames == 4 and back.events == 5000
    with RecordingReader(tmp_path / "back.mcap") as rec:
        again = list(rec.iter_frames())
    assert [f.t_us for f in again] == [f.t_us for f in frames]
    assert np.array_equal(again[2].image, frames[2].image)


def test_ros2_folder_opens_with_rosbags(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    src = tmp_path / "r.mcap"
    _recording(src)
    report = export_ros2(src, tmp_path / "bag")
    assert report.time_unit == "ns" and report.events == 5000
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts["/dvs/image_raw"] == 4
    n_images = 0
    with AnyReader([tmp_path / "bag"]) as reader:
        for conn, _t, raw in reader.messages():
            if conn.topic == "/dvs/image_raw":
                msg: Any = reader.deserialize(raw, conn.msgtype)
                n_images += 1
                assert msg.width == 346
    assert n_images == 4


def test_exporters_refuse_bad_input(tmp_path: Path) -> None:
    src = tmp_path / "r.mcap"
    _recording(src, frames=False)
    with pytest.raises(ExporterError, match="holds no APS frames"):
        export_frames(src, tmp_path / "f")
    (tmp_path / "taken.txt").write_text("x")
    with pytest.raises(ExporterError, match="already exists"):
        export_e2vid(src, tmp_path / "taken.txt")
    assert (tmp_path / "taken.txt").read_text() == "x"
    with pytest.raises(ExporterError, match="time_origin='start' is unknown"):
        export_e2vid(src, tmp_path / "a.txt", time_origin="start")
    with pytest.raises(ExporterError, match="image_depth"):
        export_h5(src, tmp_path / "a.h5", image_depth="12")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ExporterError, match="not a folder"):
        export_ros2(src, tmp_path / "file")
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_what_a_format_cannot_hold_is_named_in_the_report(tmp_path: Path) -> None:
    from evpr_dataset.samples import empty_gps

    src = tmp_path / "r.mcap"
    ev = random_events(300, seed=4, t0_us=T0_US, span_us=30_000)
    with RecordingWriter(src) as rec:
        rec.write_events(ev)
        rec.write_frame(np.zeros((260, 346), np.uint8), t_us=T0_US + 10, encoding="mono8")
        fixes = empty_gps(2)
        fixes["t"] = [T0_US, T0_US + 1000]
        rec.write_gps(fixes)
        rec.write_signal("vehicle_speed", [T0_US], [12.5], unit="km/h")
    notes = export_e2vid(src, tmp_path / "ev.txt").notes
    assert notes[1] == ("not in this format (export ros2 keeps them): /dvs/exposure (1), "
                        "/dvs/image_raw (1), /gps/fix (2), /vehicle/vehicle_speed (1)")
    h5_notes = export_h5(src, tmp_path / "r.h5").notes
    assert "/dvs/image_raw" not in h5_notes[1] and "/gps/fix (2)" in h5_notes[1]
    frame_notes = export_frames(src, tmp_path / "fr").notes
    assert "/dvs/events (" in frame_notes[1] and "/vehicle/vehicle_speed (1)" in frame_notes[1]
    # ros2 carries everything, so it names nothing.
    assert not any("not in this format" in n for n in export_ros2(src, tmp_path / "b").notes)
