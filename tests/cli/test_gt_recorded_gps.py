"""``gt from-gps`` on recordings made with ``record --gps``, placed by their clock fit."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.events import EVENT_DTYPE
from evpr_dataset.gps import GPS_METADATA, fit_sentences
from evpr_dataset.gps.fake import synthetic_epochs
from evpr_dataset.groundtruth import read_ground_truth
from evpr_dataset.recording import RecordingWriter


def _drive(path: Path, start: dt.datetime, offset_us: int, drift_ppm: float,
           with_fit: bool) -> tuple[int, int]:
    """A 30 s drive at 5 Hz; the host clock is ``offset_us`` off GPS time and drifts."""
    gps0 = int(start.timestamp() * 1e6)
    epochs = synthetic_epochs(hz=5, start=start, speed_mps=8.0)
    stamped = []
    for k in range(150):
        gps = gps0 + k * 200_000
        host = gps + offset_us + round(drift_ppm * 1e-6 * (gps - gps0))
        stamped += [(host + 30_000 + 8_000 * j, s) for j, s in enumerate(next(epochs))]
    ev = np.zeros(2, dtype=EVENT_DTYPE)
    ev["t"] = [stamped[0][0] - 1_000_000, stamped[-1][0] + 1_000_000]
    with RecordingWriter(path) as rec:
        rec.write_events(ev)
        for t, s in stamped:
            rec.write_nmea(t, s, frame_id="gps")
        if with_fit:
            fit = fit_sentences(stamped)
            assert fit is not None
            rec.set_metadata(GPS_METADATA, {"url": "serial:///dev/ttyUSB0", "clock":
                                            fit.to_dict()})
    return stamped[0][0], int(ev["t"][0])


def test_gt_from_gps_reads_recordings_with_their_clock_fit(tmp_path: Path) -> None:
    start = dt.datetime(2025, 6, 1, 8, 0, tzinfo=dt.UTC)
    q_first, _ = _drive(tmp_path / "q.mcap", start, 5_000_000, 0.0, with_fit=False)
    r_first, _ = _drive(tmp_path / "r.mcap", start + dt.timedelta(days=1), -2_000_000, 100.0,
                        with_fit=True)
    out = tmp_path / "gt.csv"
    result = CliRunner().invoke(cli, ["gt", "from-gps", "--query", str(tmp_path / "q.mcap"),
                                      "--reference", str(tmp_path / "r.mcap"), "-o", str(out),
                                      "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["query_clock"]["offset_us"] == 5_030_000  # plus the first sentence's delay
    assert abs(report["reference_clock"]["drift_ppm"] - 100.0) < 0.01
    table = read_ground_truth(out)
    assert len(table) > 100
    # Same route, same speed: each place is as far into both drives, on each recording's
    # own clock, to the fit's rounding.
    dq = table.query_t_us - q_first
    dr = table.reference_t_us - r_first
    assert np.max(np.abs(dq * (1 + 100e-6) - dr)) <= 2
    assert float(np.max(table.dist_m)) < 0.5


def test_gt_from_gps_refuses_an_offset_for_a_recording(tmp_path: Path) -> None:
    start = dt.datetime(2025, 6, 1, 8, 0, tzinfo=dt.UTC)
    _drive(tmp_path / "q.mcap", start, 0, 0.0, with_fit=True)
    result = CliRunner().invoke(cli, ["gt", "from-gps", "--query", str(tmp_path / "q.mcap"),
                                      "--reference", str(tmp_path / "q.mcap"),
                                      "--query-offset-s", "3", "-o", str(tmp_path / "gt.csv")])
    assert result.exit_code == 2 and "is a recording" in result.stderr


def _split_copy(source: Path, folder: Path) -> None:
    """Write ``source`` again as a set of 10 s parts: events each second, NMEA between."""
    from evpr_dataset.recording import RecordingReader
    from evpr_dataset.recording.split import SplitRecordingWriter

    with RecordingReader(source) as r:
        t = r.read_events()["t"]
        sentences = r.read_nmea()
        meta = r.metadata.get(GPS_METADATA)
    ev = np.zeros(1, dtype=EVENT_DTYPE)
    ticks = [*range(int(t[0]), int(t[-1]) + 1, 1_000_000), int(t[-1])]
    with SplitRecordingWriter(folder, split_us=10_000_000, warm_messages=False) as rec:
        k = 0
        for tick in ticks:
            while k < len(sentences) and sentences[k][0] < tick:
                rec.write_nmea(sentences[k][0], sentences[k][1], frame_id="gps")
                k += 1
            ev["t"] = tick
            rec.write_events(ev)
        if meta is not None:
            rec.set_metadata(GPS_METADATA, meta)
    assert len(list(folder.glob("*.mcap"))) >= 3


def test_gt_from_gps_reads_split_recording_sets(tmp_path: Path) -> None:
    start = dt.datetime(2025, 6, 1, 8, 0, tzinfo=dt.UTC)
    _drive(tmp_path / "q.mcap", start, 5_000_000, 0.0, with_fit=False)
    _drive(tmp_path / "r.mcap", start + dt.timedelta(days=1), -2_000_000, 100.0, with_fit=True)
    _split_copy(tmp_path / "q.mcap", tmp_path / "q")
    _split_copy(tmp_path / "r.mcap", tmp_path / "r")

    def table(query: Path, reference: Path, out: Path) -> dict[str, object]:
        result = CliRunner().invoke(cli, ["gt", "from-gps", "--query", str(query),
                                          "--reference", str(reference), "-o", str(out),
                                          "--json"])
        assert result.exit_code == 0, result.output
        return dict(json.loads(result.stdout))

    whole = table(tmp_path / "q.mcap", tmp_path / "r.mcap", tmp_path / "whole.csv")
    split = table(tmp_path / "q", tmp_path / "r", tmp_path / "split.csv")
    assert split["query_clock"] == whole["query_clock"]
    assert split["reference_clock"] == whole["reference_clock"]
    a, b = read_ground_truth(tmp_path / "whole.csv"), read_ground_truth(tmp_path / "split.csv")
    assert len(a) > 100 and len(b) == len(a)
    assert np.array_equal(a.query_t_us, b.query_t_us)
    assert np.array_equal(a.reference_t_us, b.reference_t_us)
