from __future__ import annotations

import json
import struct
from pathlib import Path

import matplotlib
import numpy as np

from evpr_dataset.cleaning import CleanOptions, clean_events, read_hot_pixels, write_report
from tests.cleaning.planted import SENSOR, planted


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def test_report_files(tmp_path: Path) -> None:
    data = planted()
    _out, result = clean_events(data.events, SENSOR, CleanOptions(drop_first_us=100_000))
    backend = matplotlib.get_backend()
    paths = write_report(result, tmp_path / "report")
    assert matplotlib.get_backend() == backend  # drawn on an Agg canvas, pyplot untouched
    assert sorted(p.name for p in (tmp_path / "report").iterdir()) == [
        "event_rate.png", "hot_pixel_map.png", "hot_pixels.txt", "pixel_count_histograms.png",
        "removed_by_stage.png", "summary.json"]
    summary = json.loads(paths["summary"].read_text())
    assert summary["events_in"] == data.events.size
    assert summary["events_out"] == result.events_out
    assert summary["removed"] == result.removed
    assert {(p["x"], p["y"]) for p in summary["hot_pixels"]["pixels"]} == data.hot
    assert all(p["count"] > 1000 for p in summary["hot_pixels"]["pixels"])
    assert [b["start_us"] for b in summary["bursts"]["list"]] == [b.start_us for b in
                                                                 result.bursts]
    assert summary["bursts"]["stats"]["count_threshold"] > 0
    assert summary["report_files"]["hot_pixels"] == "hot_pixels.txt"
    assert set(read_hot_pixels(paths["hot_pixels"], SENSOR).pixels()) == data.hot
    for key in ("hot_pixel_map", "event_rate", "histograms"):
        width, height = _png_size(paths[key])
        assert width > 300 and height > 200


def test_report_of_a_clean_run(tmp_path: Path) -> None:
    events = planted(hot=(), burst_bins=()).events
    _out, result = clean_events(events, SENSOR)
    paths = write_report(result, tmp_path)
    assert paths["hot_pixels"].read_text() == ""
    summary = json.loads(paths["summary"].read_text())
    assert summary["events_removed"] == 0 and summary["bursts"]["list"] == []
    assert np.isclose(summary["duration_s"], (int(events["t"][-1]) - int(events["t"][0])) / 1e6)
