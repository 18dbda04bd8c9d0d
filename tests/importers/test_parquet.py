"""``import parquet``: event tables with columns t (µs), x, y, p, as pyarrow writes them."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cli import cli
from evpr_dataset.events import EventArray
from evpr_dataset.importers import ImporterError, import_parquet
from evpr_dataset.importers import parquet as pq_importer
from evpr_dataset.recording import RecordingReader
from tests.conftest import random_events
from tests.importers.helpers import T0_US

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")


def write_parquet(path: Path, columns: dict[str, Any], *, row_group_size: int = 1000) -> Path:
    pq.write_table(pa.table(columns), path, row_group_size=row_group_size)
    return path


def _columns(ev: EventArray, polarity: str = "int") -> dict[str, Any]:
    p: Any = {"bool": ev["p"].astype(bool), "int": ev["p"].astype(np.int64),
              "signed": np.where(ev["p"] > 0, 1, -1).astype(np.int8),
              "float": np.where(ev["p"] > 0, 1.0, -1.0)}[polarity]
    return {"t": ev["t"].astype(np.int64), "x": ev["x"].astype(np.int16),
            "y": ev["y"].astype(np.int16), "p": p}


@pytest.mark.parametrize("polarity", ["bool", "int", "signed", "float"])
def test_round_trip_over_row_groups_and_batches(tmp_path: Path, polarity: str,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    ev = random_events(5000, seed=3, t0_us=T0_US)
    src = write_parquet(tmp_path / "ev.parquet", _columns(ev, polarity))
    sizes: list[int] = []
    convert = pq_importer.convert_batch

    def spy(batch: Any, **kw: Any) -> EventArray:
        sizes.append(batch.num_rows)
        return convert(batch, **kw)

    monkeypatch.setattr(pq_importer, "convert_batch", spy)
    report = import_parquet(src, tmp_path / "ev.mcap", batch_rows=700)
    assert max(sizes) <= 700 and sum(sizes) == 5000  # never the whole table at once
    assert report.events == 5000 and report.format == "parquet"
    assert report.sensor_size == (346, 260) and report.skipped == {}
    assert (report.start_us, report.end_us) == (int(ev["t"][0]), int(ev["t"][-1]))
    with RecordingReader(tmp_path / "ev.mcap") as rec:
        assert rec.read_events().tobytes() == ev.tobytes()
        assert rec.metadata["source"]["rows"] == 5000
        assert rec.metadata["source"]["row_groups"] == 5
        assert rec.metadata["import"]["command"] == "import parquet"


def test_other_columns_unsigned_and_float_pixels_and_relative_times(tmp_path: Path) -> None:
    ev = random_events(300, seed=4, t0_us=0, sensor_size=(240, 180))
    cols = {"t": ev["t"].astype(np.uint64), "x": ev["x"].astype(np.float32),
            "y": ev["y"].astype(np.uint16), "p": ev["p"].astype(np.uint8),
            "extra": np.zeros(300)}
    src = write_parquet(tmp_path / "ev.parquet", cols)
    with pytest.raises(ImporterError, match=r"count from the start of the sequence.*--t0-us"):
        import_parquet(src, tmp_path / "a.mcap", sensor_size=(240, 180))
    assert not (tmp_path / "a.mcap").exists()
    report = import_parquet(src, tmp_path / "a.mcap", sensor_size=(240, 180), t0_us=T0_US)
    assert report.skipped == {"column extra": 300}
    with RecordingReader(tmp_path / "a.mcap") as rec:
        got = rec.read_events()
    assert np.array_equal(got["t"], ev["t"] + T0_US)
    for col in ("x", "y", "p"):
        assert np.array_equal(got[col], ev[col])


def test_unsorted_times_are_refused_or_sorted(tmp_path: Path) -> None:
    ev = random_events(2000, seed=5, t0_us=T0_US)
    t = ev["t"].copy()
    t[1500], t[1501] = t[1501], t[1500] - 10  # one event 10+ µs late
    cols = _columns(ev)
    cols["t"] = t
    src = write_parquet(tmp_path / "ev.parquet", cols)
    with pytest.raises(ImporterError, match=r"timestamps go back in time \(rows 1001-2000\).*"
                                            r"--unsorted sort"):
        import_parquet(src, tmp_path / "a.mcap", batch_rows=1000)
    assert not (tmp_path / "a.mcap").exists()
    report = import_parquet(src, tmp_path / "a.mcap", unsorted="sort", batch_rows=1000)
    assert report.reordered_events == 1 and report.events == 2000
    with RecordingReader(tmp_path / "a.mcap") as rec:
        assert np.array_equal(rec.read_events()["t"], np.sort(t))


def _bad(tmp_path: Path, match: str, **kw: Any) -> None:
    with pytest.raises(ImporterError, match=match):
        import_parquet(tmp_path / "bad.parquet", tmp_path / "bad.mcap", **kw)
    assert not (tmp_path / "bad.mcap").exists()


def test_bad_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.parquet"
    bad.write_text("t x y p\n1 2 3 1\n")
    _bad(tmp_path, r"bad.parquet is not a readable parquet file")
    bad.write_bytes(b"")
    _bad(tmp_path, r"bad.parquet is empty")
    ev = random_events(10, seed=6, t0_us=T0_US)
    cols = _columns(ev)
    write_parquet(bad, {k: v for k, v in cols.items() if k != "p"} | {"pol": cols["p"]})
    _bad(tmp_path, r"has no column p \(its columns: t, x, y, pol\)")
    write_parquet(bad, cols | {"x": [str(v) for v in cols["x"]]})
    _bad(tmp_path, r"column x holds string, not numbers")
    write_parquet(bad, cols | {"y": pa.array([*cols["y"][:7].tolist(), None, 1, 2])})
    _bad(tmp_path, r"row 8: y = None is missing")
    x = cols["x"].copy()
    x[4] = 346
    write_parquet(bad, cols | {"x": x})
    _bad(tmp_path, r"row 5: x = 346 is outside the 346x260 sensor \(pass the right "
                   r"--sensor-size WxH\)")
    write_parquet(bad, cols | {"t": cols["t"] + 0.5})
    _bad(tmp_path, r"row 1: t = .* is not a whole number")
    p = cols["p"].copy()
    p[2] = 2
    write_parquet(bad, cols | {"p": p})
    _bad(tmp_path, r"row 3: p = 2 is not a polarity")
    write_parquet(bad, {k: v[:0] for k, v in cols.items()})
    _bad(tmp_path, r"holds no events \(0 rows\)")


def test_pyarrow_missing_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = write_parquet(tmp_path / "ev.parquet", _columns(random_events(5, t0_us=T0_US)))
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(ImporterError, match=r"needs pyarrow; install it with "
                                            r"`pip install 'evpr-dataset\[parquet\]'`"):
        import_parquet(src, tmp_path / "a.mcap")


def test_cli_import_parquet(tmp_path: Path) -> None:
    ev = random_events(400, seed=7, t0_us=T0_US)
    src = write_parquet(tmp_path / "ev.parquet", _columns(ev, "signed"))
    out = tmp_path / "ev.mcap"
    result = CliRunner().invoke(cli, ["import", "parquet", str(src), str(out)])
    assert result.exit_code == 0, result.output
    assert "(parquet)" in result.output and "400 events" in result.output
    assert "sensor 346x260" in result.output
    small = CliRunner().invoke(cli, ["import", "parquet", str(src), str(tmp_path / "s.mcap"),
                                     "--sensor-size", "100x100"])
    assert small.exit_code == 1 and small.output.startswith("error: ")
    assert "outside the 100x100 sensor" in small.output and small.output.count("\n") == 1
    assert not (tmp_path / "s.mcap").exists()



def test_cli_stores_the_colour_filter(tmp_path: Path) -> None:
    ev = random_events(400, seed=7, t0_us=T0_US)
    src = write_parquet(tmp_path / "ev.parquet", _columns(ev, "signed"))
    out = tmp_path / "ev.mcap"
    result = CliRunner().invoke(cli, ["import", "parquet", str(src), str(out),
                                      "--color-filter", "RGBG"])
    assert result.exit_code == 0, result.output
    with RecordingReader(out) as reader:
        layout = reader.color_filter
        assert layout is not None and layout.name == "RGBG"
