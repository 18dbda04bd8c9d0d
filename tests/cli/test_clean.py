from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cleaning import (
    METADATA_NAME,
    STAGES,
    CleanOptions,
    CleanResult,
    find_hot_pixels,
    write_hot_pixels,
)
from evpr_dataset.cleaning.hotpixels import HotPixels
from evpr_dataset.cli import cli
from evpr_dataset.cli.clean import _describe
from evpr_dataset.events import EventArray
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import Frame
from tests.cleaning.planted import SENSOR, Planted, planted
from tests.conftest import T0_US


def _recording(path: Path, events: EventArray) -> Path:
    with RecordingWriter(path, sensor_size=SENSOR) as rec:
        rec.write_events(events)
        rec.write_frame(Frame(T0_US, np.zeros((SENSOR[1], SENSOR[0]), np.uint16), T0_US,
                              T0_US + 100))
    return path


@pytest.fixture(scope="module")
def data() -> Planted:
    return planted()


def _run(*args: str | Path) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def test_clean_with_report(tmp_path: Path, data: Planted) -> None:
    src = _recording(tmp_path / "in.mcap", data.events)
    code, out, err = _run("clean", src, tmp_path / "out.mcap", "--report", tmp_path / "rep")
    assert code == 0, err
    lines = out.splitlines()
    kept = int(data.expected_keep.sum())
    assert lines[0] == (f"{src}: {data.events.size:,} events in, {kept:,} out "
                        f"({data.events.size - kept:,} removed, "
                        f"{100 * (data.events.size - kept) / data.events.size:.3f} %)")
    assert lines[1].startswith(f"  hot pixels: 4 (count > mean + 5·std), "
                               f"{int(data.at_hot.sum()):,} events removed")
    assert lines[2].startswith("  bursts: 2 in 4,000 bins of 500 µs")
    assert "copied 1 frames" in lines[3]
    assert lines[-1] == f"report in {tmp_path / 'rep'}"
    with RecordingReader(tmp_path / "out.mcap") as rec:
        assert rec.count_events() == kept
        assert rec.metadata[METADATA_NAME]["events_out"] == kept
    hot_txt = (tmp_path / "rep" / "hot_pixels.txt").read_text().splitlines()
    assert {tuple(int(v) for v in line.split(", ")) for line in hot_txt} == data.hot
    assert (tmp_path / "rep" / "event_rate.png").stat().st_size > 1000


def test_json_output_and_hot_pixel_file_round_trip(tmp_path: Path, data: Planted) -> None:
    src = _recording(tmp_path / "in.mcap", data.events)
    code, out, err = _run("clean", src, tmp_path / "a.mcap", "--no-bursts", "--report",
                          tmp_path / "rep", "--json")
    assert code == 0, err
    first = json.loads(out)
    assert first["removed"]["hot_pixels"] == int(data.at_hot.sum())
    assert first["report_dir"] == str(tmp_path / "rep")
    code, out, err = _run("clean", src, tmp_path / "b.mcap", "--no-bursts", "--hot-pixels-file",
                          tmp_path / "rep" / "hot_pixels.txt", "--json")
    assert code == 0, err
    second = json.loads(out)
    assert second["hot_pixels"]["rule"] == "file"
    assert second["removed"] == first["removed"]
    assert sorted((p["x"], p["y"], p["count"]) for p in second["hot_pixels"]["pixels"]) == sorted(
        (p["x"], p["y"], p["count"]) for p in first["hot_pixels"]["pixels"])


def test_options_reach_the_library(tmp_path: Path, data: Planted) -> None:
    src = _recording(tmp_path / "in.mcap", data.events)
    code, out, err = _run(
        "clean", src, tmp_path / "out.mcap", "--hot-top-n", "2", "--hot-per-polarity",
        "--burst-rule", "either", "--burst-active-fraction", "0.5", "--burst-bin-us", "1000",
        "--drop-first-s", "0.25", "--refractory-us", "800", "--refractory-refresh", "kept",
        "--ba-us", "4000", "--fast-decay-us", "3000", "--fast-decay-subdivision", "2",
        "--fast-decay-threshold", "1.5", "--knoise-us", "20000", "--json")
    assert code == 0, err
    summary = json.loads(out)
    opts = summary["options"]
    assert (opts["hot_top_n"], opts["hot_per_polarity"], opts["burst_k"],
            opts["burst_active_fraction"], opts["burst_bin_us"], opts["drop_first_us"],
            opts["refractory_us"], opts["refractory_refresh"], opts["ba_duration_us"],
            opts["fast_decay_us"], opts["fast_decay_subdivision"], opts["fast_decay_threshold"],
            opts["knoise_us"]) == (
        2, True, 5.0, 0.5, 1000, 250_000, 800, "kept", 4000, 3000, 2, 1.5, 20000)
    assert len(summary["hot_pixels"]["pixels"]) == 4  # two per polarity
    assert all(v > 0 for v in summary["removed"].values())


def _error_line(code: int, err: str) -> str:
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.mark.parametrize(("args", "needle"), [
    (["--hot-k", "-1"], "Invalid value for '--hot-k': -1.0 is not in the range x>=0."),
    (["--hot-k", "nan"], "Invalid value for '--hot-k': nan is not a finite number."),
    (["--hot-top-n", "0"], "Invalid value for '--hot-top-n': 0 is not in the range x>=1."),
    (["--burst-bin-us", "0"],
     "Invalid value for '--burst-bin-us': 0 is not in the range x>=1."),
    (["--burst-k", "-2"], "Invalid value for '--burst-k': -2.0 is not in the range x>=0."),
    (["--burst-k", "inf"], "Invalid value for '--burst-k': inf is not a finite number."),
    (["--burst-rule", "active", "--burst-active-fraction", "1.5"],
     "Invalid value for '--burst-active-fraction': 1.5 is not in the range 0<x<=1."),
    (["--burst-rule", "active", "--burst-active-fraction", "0"],
     "Invalid value for '--burst-active-fraction': 0.0 is not in the range 0<x<=1."),
    (["--drop-first-s", "-1"],
     "Invalid value for '--drop-first-s': -1.0 is not in the range x>=0."),
    (["--refractory-us", "0"],
     "Invalid value for '--refractory-us': 0 is not in the range x>=1."),
    (["--ba-us", "-3"], "Invalid value for '--ba-us': -3 is not in the range x>=1."),
])
def test_options_out_of_range_are_usage_errors(tmp_path: Path, data: Planted,
                                               args: list[str], needle: str) -> None:
    src = _recording(tmp_path / "in.mcap", data.events[:1000])
    code, _out, err = _run("clean", src, tmp_path / "out.mcap", *args)
    assert code == 2 and needle in err and "Traceback" not in err
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize(("args", "needle"), [
    (["--burst-rule", "active"], "needs --burst-active-fraction"),
    (["--burst-active-fraction", "0.3"], "needs --burst-rule active or either"),
    (["--hot-top-n", "3", "--hot-pixels-file", "HOT"],
     "--hot-pixels-file replaces detection; it cannot be combined with --hot-top-n or "
     "--hot-per-polarity"),
    (["--hot-per-polarity", "--hot-pixels-file", "HOT"], "--hot-pixels-file replaces"),
])
def test_options_that_do_not_go_together(tmp_path: Path, data: Planted, args: list[str],
                                         needle: str) -> None:
    src = _recording(tmp_path / "in.mcap", data.events[:1000])
    (tmp_path / "hot.txt").write_text("1, 2\n")
    args = [str(tmp_path / "hot.txt") if a == "HOT" else a for a in args]
    code, _out, err = _run("clean", src, tmp_path / "out.mcap", *args)
    assert needle in _error_line(code, err)
    assert not (tmp_path / "out.mcap").exists()


# What changes the text summary: the hot-pixel rule (k, top N, a file; none), the burst
# bin, bursts off, each stage that removed events, the report.
@pytest.mark.parametrize(("args", "hot_rule", "bursts", "stages"), [
    ([], "count > mean + 5·std", True, ()),
    (["--hot-k", "3.5", "--burst-bin-us", "1000"], "count > mean + 3.5·std", True, ()),
    (["--hot-top-n", "2", "--hot-per-polarity"], "top 2", True, ()),
    (["--hot-pixels-file", "HOT", "--no-bursts"], "listed in HOT", False, ()),
    (["--hot-pixels-file", "HOT"], "listed in HOT", True, ()),
    (["--no-hot-pixels", "--burst-rule", "either", "--burst-active-fraction", "0.5"],
     None, True, ()),
    (["--no-hot-pixels", "--no-bursts", "--drop-first-s", "0.25"], None, False,
     ("first seconds",)),
    (["--drop-first-s", "0.25", "--refractory-us", "800", "--ba-us", "4000"],
     "count > mean + 5·std", True, ("first seconds", "refractory", "background activity")),
    (["--report", "REPORT", "--no-bursts"], "count > mean + 5·std", False, ()),
    (["--no-hot-pixels", "--no-bursts", "--fast-decay-us", "3000", "--knoise-us", "20000"],
     None, False, ("fast decay", "k-noise")),
])
def test_the_text_summary_says_what_each_option_did(
    tmp_path: Path, data: Planted, args: list[str], hot_rule: str | None, bursts: bool,
    stages: tuple[str, ...],
) -> None:
    src = _recording(tmp_path / "in.mcap", data.events)
    hot_file = tmp_path / "hot.txt"
    write_hot_pixels(hot_file, find_hot_pixels(data.events, SENSOR))
    args = [{"HOT": str(hot_file), "REPORT": str(tmp_path / "rep")}.get(a, a) for a in args]
    code, out, err = _run("clean", src, tmp_path / "a.mcap", *args, "--json")
    assert code == 0, err
    summary = json.loads(out)
    code, out, err = _run("clean", src, tmp_path / "b.mcap", *args)
    assert code == 0, err
    n_in, removed = summary["events_in"], summary["removed"]
    gone = summary["events_removed"]
    want = [f"{src}: {n_in:,} events in, {summary['events_out']:,} out "
            f"({gone:,} removed, {100 * gone / n_in:.3f} %)"]
    if hot_rule is not None:
        pixels = len(summary["hot_pixels"]["pixels"])
        want.append(f"  hot pixels: {pixels} ({hot_rule.replace('HOT', str(hot_file))}), "
                    f"{removed['hot_pixels']:,} events removed")
    if bursts:
        stats = summary["bursts"]
        want.append(f"  bursts: {stats['count']} in {stats['stats']['bins']:,} bins of "
                    f"{summary['options']['burst_bin_us']} µs, "
                    f"{removed['bursts']:,} events removed")
    for stage in stages:
        n = removed[stage.replace(" ", "_").replace("k-noise", "knoise")]
        assert n > 0
        want.append(f"  {stage}: {n:,} events removed ({100 * n / n_in:.3f} % of the input)")
    want.append(f"wrote {tmp_path / 'b.mcap'} (copied 1 frames, 0 IMU samples, "
                "0 special events)")
    if "--report" in args:
        want.append(f"report in {tmp_path / 'rep'}")
    assert out.splitlines() == want
    assert err == ""


def test_the_text_summary_of_an_input_without_events() -> None:
    empty = CleanResult(options=CleanOptions(hot_pixels_file="hot.txt"), sensor_size=SENSOR,
                        events_in=0, events_out=0, removed=dict.fromkeys(STAGES, 0),
                        first_event_us=0, last_event_us=0,
                        hot_pixels=HotPixels(rule="file"), burst_stats=None, bursts=(),
                        source="in.mcap", target="out.mcap")
    assert _describe(empty) == [
        "in.mcap: 0 events in, 0 out (0 removed)",
        "  hot pixels: 0 (listed in hot.txt), 0 events removed",
        "wrote out.mcap (copied 0 frames, 0 IMU samples, 0 special events)",
    ]


def test_empty_recording(tmp_path: Path) -> None:
    src = tmp_path / "empty.mcap"
    with RecordingWriter(src, sensor_size=SENSOR):
        pass
    code, _out, err = _run("clean", src, tmp_path / "out.mcap")
    assert "holds no events" in _error_line(code, err)


def test_not_a_recording(tmp_path: Path) -> None:
    src = tmp_path / "junk.mcap"
    src.write_bytes(b"not an mcap file at all")
    code, _out, err = _run("clean", src, tmp_path / "out.mcap")
    _error_line(code, err)
    assert not (tmp_path / "out.mcap").exists()


def test_existing_target_needs_overwrite(tmp_path: Path, data: Planted) -> None:
    src = _recording(tmp_path / "in.mcap", data.events[:5000])
    (tmp_path / "out.mcap").write_bytes(b"old")
    code, _out, err = _run("clean", src, tmp_path / "out.mcap")
    assert "already exists" in _error_line(code, err)
    assert (tmp_path / "out.mcap").read_bytes() == b"old"
    code, _out, err = _run("clean", src, tmp_path / "out.mcap", "--overwrite")
    assert code == 0, err


def test_missing_input_is_a_usage_error(tmp_path: Path) -> None:
    code, _out, err = _run("clean", tmp_path / "nope.mcap", tmp_path / "out.mcap")
    assert code == 2 and "does not exist" in err


def test_bad_hot_pixel_file(tmp_path: Path, data: Planted) -> None:
    src = _recording(tmp_path / "in.mcap", data.events[:5000])
    bad = tmp_path / "hot.txt"
    bad.write_text("1, 2\n999, 3\n")
    code, _out, err = _run("clean", src, tmp_path / "out.mcap", "--hot-pixels-file", bad)
    assert "hot.txt:2: pixel (999, 3) lies outside the 64x48 sensor" in _error_line(code, err)


def test_removing_every_event_is_refused(tmp_path: Path, data: Planted) -> None:
    """An empty output would be of no use: an error, and nothing is written."""
    src = _recording(tmp_path / "in.mcap", data.events)
    t = data.events["t"]
    span_us = int(t[-1] - t[0])
    out = tmp_path / "out.mcap"
    out.write_bytes(b"old")
    for seconds in ("1000", f"{(span_us + 1) / 1e6:.6f}"):
        code, _out, err = _run("clean", src, out, "--overwrite", "--drop-first-s", seconds)
        line = _error_line(code, err)
        assert "--drop-first-s" in line and "would remove every event" in line, line
        assert f"span {span_us / 1e6:.6f} s" in line and "nothing was written" in line
        assert out.read_bytes() == b"old"
    fired = np.unique(data.events["y"].astype(np.int64) * SENSOR[0] + data.events["x"]).size
    code, _out, err = _run("clean", src, out, "--overwrite", "--no-bursts", "--hot-top-n",
                           str(fired))
    line = _error_line(code, err)
    assert f"remove every one of the {data.events.size:,} events of {src}" in line, line
    assert "hot pixels" in line and "nothing was written" in line
    assert out.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap", "out.mcap"]
    # Dropping exactly the span keeps the events of its last µs: a valid result.
    code, _out, err = _run("clean", src, out, "--overwrite", "--no-hot-pixels", "--no-bursts",
                           "--drop-first-s", f"{span_us / 1e6:.6f}", "--json")
    assert code == 0, err
    with RecordingReader(out) as rec:
        assert rec.count_events() == int(np.count_nonzero(t == t[-1]))


def test_an_unfinished_input_is_cleaned_with_a_warning(tmp_path: Path, data: Planted) -> None:
    src = _recording(tmp_path / "in.mcap", data.events)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:-100])  # the summary is cut off, every chunk is there
    code, out, err = _run("clean", cut, tmp_path / "a.mcap", "--json")
    assert code == 0, err
    assert json.loads(out)["events_in"] == data.events.size
    warnings = [line for line in err.splitlines() if line.startswith("warning: ")]
    assert warnings == [
        f"warning: {cut} is unfinished (no summary: its writer did not finish), so it was "
        f"read up to its last complete chunk; `evpr-dataset recover {cut} "
        f"{tmp_path / 'cut.recovered.mcap'}` finishes it"
    ]
    code, _out, err = _run("clean", src, tmp_path / "b.mcap")
    assert code == 0 and "warning" not in err


def test_compression_option(tmp_path: Path, data: Planted) -> None:
    src = _recording(tmp_path / "in.mcap", data.events)
    code, _out, err = _run("clean", src, tmp_path / "a.mcap", "--ba-us", "3000")
    assert code == 0, err
    code, _out, err = _run("clean", src, tmp_path / "b.mcap", "--ba-us", "3000",
                           "--compression", "lz4")
    assert code == 0, err
    with RecordingReader(tmp_path / "a.mcap") as a, RecordingReader(tmp_path / "b.mcap") as b:
        np.testing.assert_array_equal(a.read_events(), b.read_events())
    code, _out, err = _run("clean", src, tmp_path / "c.mcap", "--compression", "zstd:50")
    line = _error_line(code, err)
    assert "compression 'zstd:50' is unknown" in line and "--compression" in line
    assert not (tmp_path / "c.mcap").exists()
