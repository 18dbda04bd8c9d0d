from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evpr_dataset.events import EVENT_DTYPE
from evpr_dataset.exporters import export_e2vid, format_event_lines
from evpr_dataset.importers import ImporterError, import_text
from evpr_dataset.importers.text import iter_text_events
from evpr_dataset.recording import RecordingReader
from tests.conftest import random_events
from tests.importers.helpers import T0_US

ECD = "event_data/ecd_slider_depth_chunk"


@settings(max_examples=80, deadline=None)
@given(
    t=st.lists(st.integers(0, 4_102_444_800_000_000), min_size=1, max_size=50),
    seed=st.integers(0, 1000),
)
def test_lines_read_back_exactly(t: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    ev = np.zeros(len(t), dtype=EVENT_DTYPE)
    ev["t"] = np.sort(t)
    ev["x"] = rng.integers(0, 65535, len(t))
    ev["y"] = rng.integers(0, 65535, len(t))
    ev["p"] = rng.integers(0, 2, len(t))
    text = format_event_lines(ev)
    assert text.count(b"\n") == len(t)
    # Each line is plain "sec.micros x y p", as rpg_e2vid writes it.
    first = text.split(b"\n")[0].decode()
    sec, x, y, p = first.split(" ")
    assert sec == f"{ev['t'][0] // 1_000_000}.{ev['t'][0] % 1_000_000:06d}"
    assert (int(x), int(y), int(p)) == (ev["x"][0], ev["y"][0], ev["p"][0])
    got = np.concatenate(list(iter_text_events(io.BytesIO(text), name="t", t0_us=0,
                                               sensor_size=None)))
    assert got.tobytes() == ev.tobytes()


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_header_zip_and_folder_layouts(tmp_path: Path) -> None:
    ev = random_events(2000, seed=1, t0_us=T0_US, sensor_size=(240, 180))
    body = format_event_lines(ev).decode()
    plain = _write(tmp_path / "ev.txt", "240 180\n" + body)
    report = import_text(plain, tmp_path / "a.mcap")
    assert report.sensor_size == (240, 180) and report.events == 2000
    with RecordingReader(tmp_path / "a.mcap") as rec:
        assert rec.read_events().tobytes() == ev.tobytes()
        assert rec.metadata["source"]["header"] == [240, 180]
    archive = tmp_path / "ev.zip"
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("events.txt", "240 180\n" + body)
    assert import_text(archive, tmp_path / "b.mcap").format == "e2vid-zip"
    with RecordingReader(tmp_path / "b.mcap") as rec:
        assert rec.read_events().tobytes() == ev.tobytes()
    # An RPG dataset folder: events without header, images.txt, imu.txt, calib.txt.
    folder = tmp_path / "seq"
    folder.mkdir()
    (folder / "events.txt").write_text(body)
    (folder / "images").mkdir()
    import cv2

    img = np.arange(240 * 180, dtype=np.uint16).reshape(180, 240)
    cv2.imwrite(str(folder / "images" / "frame_00000000.png"), img)
    (folder / "images.txt").write_text(f"{T0_US / 1e6:.6f} images/frame_00000000.png\n")
    (folder / "imu.txt").write_text(f"{(T0_US + 10) / 1e6:.6f} 0.1 9.8 0.2 0.01 0.02 0.03\n")
    (folder / "calib.txt").write_text("199.0 199.0 120.0 90.0 0 0 0 0 0\n")
    report = import_text(folder, tmp_path / "c.mcap", sensor_size=(240, 180))
    assert (report.format, report.frames, report.imu_samples) == ("rpg-folder", 1, 1)
    with RecordingReader(tmp_path / "c.mcap") as rec:
        (frame,) = list(rec.iter_frames())
        assert frame.t_us == T0_US and frame.encoding == "mono16"
        assert np.array_equal(frame.image, img)
        imu = rec.read_imu()
        assert imu["t"][0] == T0_US + 10 and imu["ay"][0] == 9.8
        assert rec.metadata["source"]["calib_txt"].startswith("199.0")


def test_relative_times_need_an_origin(tmp_path: Path) -> None:
    src = _write(tmp_path / "rel.txt", "0.003811000 96 133 0\n0.003820001 127 171 0\n")
    with pytest.raises(ImporterError, match=r"start at 0\.003811 s.*--t0-us"):
        import_text(src, tmp_path / "a.mcap", sensor_size=(240, 180))
    assert not (tmp_path / "a.mcap").exists()
    import_text(src, tmp_path / "b.mcap", sensor_size=(240, 180), t0_us=T0_US)
    with RecordingReader(tmp_path / "b.mcap") as rec:
        assert rec.read_events()["t"].tolist() == [T0_US + 3811, T0_US + 3820]
        assert "t0_us" in rec.metadata["import"]["time_source"]


@pytest.mark.parametrize(("text", "message"), [
    ("1700000000.0 1 2 0\n1700000000.1 1 2\n", r"event row 2: p = .* is missing"),
    ("1700000000.0 1 2 0\n1700000000.1 1 2 0 7\n", r"event row 2 has 5 fields, not 4"),
    ("1700000000.0 1 2 0 7\n", r"event row 1 has 5 fields, not 4"),
    ("1700000000.0 1 2 0\n1700000000.1 1 2 0 7 8\n", r"line 3 has 6 fields, not 4"),
    ("1700000000.0 1 2 0\n1700000000.1 a 2 0\n", r"event row 2: x = 'a' is not a number"),
    ("1700000000.0 1 2 0\n1700000000.1 1 2 3\n", r"event row 2: p = .* not a polarity"),
    ("1700000000.0 -1 2 0\n", r"event row 1: x = .* not a pixel index"),
    ("1700000000.0 1.5 2 0\n", r"event row 1: x = .* not a pixel index"),
    ("1700000000.0 500 2 0\n", r"event row 1: pixel \(500, 2\) lies outside the 346x260"),
    ("346 260 9\n1.0 1 2 0\n", r"line 1: '346 260 9' is neither"),
    ("1700000000.1 1 2 0\n1700000000.0 1 2 0\n", r"go back in time"),
])
def test_malformed_rows_are_named(tmp_path: Path, text: str, message: str) -> None:
    src = _write(tmp_path / "bad.txt", "346 260\n" + text if not text.startswith("346") else text)
    with pytest.raises(ImporterError, match=message):
        import_text(src, tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists()


def test_missing_header_needs_a_sensor_size_and_bad_containers(tmp_path: Path) -> None:
    src = _write(tmp_path / "nohead.txt", "1700000000.0 1 2 0\n")
    with pytest.raises(ImporterError, match=r"no 'width height' header.*--sensor-size"):
        import_text(src, tmp_path / "a.mcap")
    archive = tmp_path / "two.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("a.txt", "x")
        zf.writestr("b.txt", "y")
    with pytest.raises(ImporterError, match="holds 2 candidate event files"):
        import_text(archive, tmp_path / "b.mcap")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ImporterError, match="holds 0 event files"):
        import_text(empty, tmp_path / "c.mcap")
    binary = tmp_path / "bin.txt"
    binary.write_bytes(b"346 260\n\xff\xfe\x00\x01 1 2\n")
    with pytest.raises(ImporterError):
        import_text(binary, tmp_path / "d.mcap")


def test_unsorted_rows_can_be_sorted(tmp_path: Path) -> None:
    ev = random_events(1000, seed=3, t0_us=T0_US, span_us=10_000)
    shuffled = ev.copy()
    shuffled[100:120] = shuffled[100:120][::-1]
    lines = format_event_lines(shuffled).decode()
    src = _write(tmp_path / "u.txt", "346 260\n" + lines)
    report = import_text(src, tmp_path / "o.mcap", unsorted="sort")
    assert report.reordered_events > 0
    with RecordingReader(tmp_path / "o.mcap") as rec:
        got = rec.read_events()
    assert np.array_equal(got["t"], ev["t"])
    order = ["t", "x", "y", "p"]
    assert np.sort(got, order=order).tobytes() == np.sort(ev, order=order).tobytes()


def test_round_trip_text_export_import_is_exact(tmp_path: Path) -> None:
    ev = random_events(5000, seed=9, t0_us=T0_US)
    src = _write(tmp_path / "in.txt", "346 260\n" + format_event_lines(ev).decode())
    import_text(src, tmp_path / "a.mcap")
    export_e2vid(tmp_path / "a.mcap", tmp_path / "out.txt")
    assert (tmp_path / "out.txt").read_bytes() == src.read_bytes()
    export_e2vid(tmp_path / "a.mcap", tmp_path / "rel.txt", time_origin="first")
    import_text(tmp_path / "rel.txt", tmp_path / "b.mcap", t0_us=int(ev["t"][0]))
    with RecordingReader(tmp_path / "b.mcap") as rec:
        assert rec.read_events().tobytes() == ev.tobytes()


def test_shared_ecd_chunk(shared_dir: Path, tmp_path: Path) -> None:
    folder = shared_dir / ECD
    report = import_text(folder, tmp_path / "ecd.mcap", sensor_size=(240, 180), t0_us=0)
    assert report.events == 50_000 and report.frames == 6
    raw = np.loadtxt(folder / "events_chunk.txt")
    with RecordingReader(tmp_path / "ecd.mcap") as rec:
        ev = rec.read_events()
        frames = list(rec.iter_frames())
    assert np.array_equal(ev["t"], np.rint(raw[:, 0] * 1e6).astype(np.int64))
    assert np.array_equal(ev["x"], raw[:, 1]) and np.array_equal(ev["p"], raw[:, 3])
    assert int(ev["t"][0]) == 3811 and int(ev["t"][-1]) == 174_156
    assert [f.t_us for f in frames][:2] == [0, 38_766]
    assert all(f.encoding == "mono8" and f.image.shape == (180, 240) for f in frames)
