"""``export aedat4``: the inverse of ``import aedat4``, and a file DV itself opens."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cli import cli
from evpr_dataset.exporters import ExporterError, export_aedat4
from evpr_dataset.importers import import_aedat4
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import SPECIAL_DTYPE, STANDARD_GRAVITY, Frame, SpecialKind
from tests.conftest import random_events
from tests.importers.helpers import T0_US, sample_imu

dv = pytest.importorskip("dv_processing")

SPAN_US = 700_000  # several of the exporter's 200 ms event batches


def _special() -> np.ndarray[Any, Any]:
    out = np.zeros(4, dtype=SPECIAL_DTYPE)
    out["t"] = T0_US + np.array([50, 250_000, 250_001, 600_000])
    out["kind"] = [SpecialKind.EXTERNAL_INPUT_RISING_EDGE, SpecialKind.TIMESTAMP_WRAP,
                   SpecialKind.APS_EXPOSURE_END, SpecialKind.TIMESTAMP_RESET]
    return out


def _recording(path: Path, *, mosaic: str | None = None) -> None:
    """Events, frames (mono16, mono8, bgr8, rgb8; or one Bayer layout), IMU, specials."""
    rng = np.random.default_rng(7)
    with RecordingWriter(path) as rec:
        rec.write_events(random_events(6000, seed=8, t0_us=T0_US, span_us=SPAN_US))
        encodings = ["mono16", "mono8", "bgr8", "rgb8", "mono16"] if mosaic is None else [
            f"bayer_{mosaic}16", f"bayer_{mosaic}8", f"bayer_{mosaic}16"]
        for k, enc in enumerate(encodings):
            start = T0_US + 20_000 + 130_000 * k
            shape: tuple[int, ...] = (260, 346, 3) if enc in ("bgr8", "rgb8") else (260, 346)
            if enc.endswith("16"):
                img = (rng.integers(0, 1024, shape) << 6).astype(np.uint16)
            else:
                img = rng.integers(0, 256, shape, dtype=np.uint8)
            rec.write_frame(Frame(start, img, start, start + 3000 + 17 * k, enc, k))
        imu = sample_imu(500, seed=9)  # 1 kHz: across the event batches
        imu["az"] += 9.81
        imu["temperature_c"][::2] = 31.25
        rec.write_imu(imu)
        rec.write_special(_special())


def _float32(values: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    return values.astype(np.float32).astype(np.float64)


def test_round_trip_is_exact_on_events_frames_imu_and_triggers(tmp_path: Path) -> None:
    src, out, back = tmp_path / "r.mcap", tmp_path / "r.aedat4", tmp_path / "back.mcap"
    _recording(src)
    report = export_aedat4(src, out)
    assert (report.events, report.frames, report.format, report.time_unit) == (
        6000, 5, "aedat4", "µs")
    assert report.notes[:2] == ("500 IMU samples as float32 g and °/s",
                                "3 special events as triggers")
    assert any("1 rgb8 frames written in BGR" in n for n in report.notes)
    assert any("1 special events of kinds DV has no trigger type" in n for n in report.notes)
    import_aedat4(out, back)
    with RecordingReader(src) as a, RecordingReader(back) as b:
        assert b.sensor_size == a.sensor_size == (346, 260)
        assert b.read_events().tobytes() == a.read_events().tobytes()
        for x, y in zip(a.iter_frames(), b.iter_frames(), strict=True):
            assert (y.t_us, y.exposure_start_us, y.exposure_end_us) == (
                x.t_us, x.exposure_start_us, x.exposure_end_us)
            assert y.encoding == ("bgr8" if x.encoding == "rgb8" else x.encoding)
            want = x.image[..., ::-1] if x.encoding == "rgb8" else x.image
            assert y.image.dtype == x.image.dtype and np.array_equal(y.image, want)
        ia, ib = a.read_imu(), b.read_imu()
        assert np.array_equal(ib["t"], ia["t"])
        for axis in ("ax", "ay", "az"):
            # DV's float32 g, and back: the float32 nearest the value, in m/s² again.
            assert np.array_equal(ib[axis], _float32(ia[axis] / STANDARD_GRAVITY)
                                  * STANDARD_GRAVITY), axis
            np.testing.assert_allclose(ib[axis], ia[axis], rtol=2e-7, atol=0)
        for axis in ("gx", "gy", "gz"):
            assert np.array_equal(ib[axis], np.deg2rad(_float32(np.rad2deg(ia[axis])))), axis
            np.testing.assert_allclose(ib[axis], ia[axis], rtol=2e-7, atol=0)
        assert np.array_equal(ib["temperature_c"], ia["temperature_c"], equal_nan=True)
        sa, sb = a.read_special(), b.read_special()
        kept = sa[sa["kind"] != SpecialKind.TIMESTAMP_WRAP]
        assert sb.tobytes() == kept.tobytes()


def test_dv_processing_itself_reads_the_file(tmp_path: Path) -> None:
    src, out = tmp_path / "r.mcap", tmp_path / "r.aedat4"
    _recording(src)
    export_aedat4(src, out, compression="zstd")
    rec = dv.io.MonoCameraRecording(str(out))
    assert sorted(rec.getStreamNames()) == ["events", "frames", "imu", "triggers"]
    assert tuple(rec.getEventResolution("events")) == (346, 260)
    parts = []
    while (batch := rec.getNextEventBatch("events")) is not None:
        parts.append(batch.numpy())
    got = np.concatenate(parts)
    with RecordingReader(src) as r:
        events, frames, imu = r.read_events(), list(r.iter_frames()), r.read_imu()
    assert np.array_equal(got["timestamp"], events["t"])
    assert np.array_equal(got["x"], events["x"]) and np.array_equal(got["y"], events["y"])
    assert np.array_equal(got["polarity"], events["p"])
    first = rec.getNextFrame("frames")
    assert (first.timestamp, first.exposure.microseconds) == (
        frames[0].exposure_start_us, frames[0].exposure_us)
    assert str(first.source).endswith("SENSOR")
    assert np.array_equal(np.asarray(first.image), frames[0].image)
    sample = rec.getNextImuBatch("imu")[0]
    assert sample.timestamp == imu["t"][0]
    assert sample.accelerometerZ == pytest.approx(imu["az"][0] / STANDARD_GRAVITY, rel=1e-6)
    assert sample.gyroscopeX == pytest.approx(np.rad2deg(imu["gx"][0]), rel=1e-6)
    triggers = rec.getNextTriggerBatch("triggers")
    assert str(triggers[0].type).endswith("EXTERNAL_SIGNAL_RISING_EDGE")


def test_events_are_streamed_in_batches_with_the_rest_interleaved(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from evpr_dataset.exporters import aedat4

    src = tmp_path / "r.mcap"
    _recording(src)
    written: list[tuple[str, int]] = []

    def spying(kind: str) -> Any:
        original = getattr(aedat4._Copy, kind)

        def spy(self: Any, item: Any, *rest: Any) -> None:
            written.append((kind, 1 if kind == "frame" else len(item)))
            original(self, item, *rest)
        return spy

    for kind in ("events", "frame", "imu"):
        monkeypatch.setattr(aedat4._Copy, kind, spying(kind))
    monkeypatch.setattr(aedat4, "_PUSH_EVENTS", 100)  # the slices fed to dv-processing
    export_aedat4(src, tmp_path / "r.aedat4")
    batches = [n for kind, n in written if kind == "events"]
    assert sum(batches) == 6000 and len(batches) >= 3 and max(batches) < 6000 / 2
    kinds = [kind for kind, _n in written]
    # frames and IMU samples go out between event batches, not all at the end
    assert kinds.index("frame") < len(kinds) - kinds[::-1].index("events") - 1
    assert kinds.index("imu") < len(kinds) - kinds[::-1].index("events") - 1
    with RecordingReader(tmp_path / "r.mcap") as rec:
        expect = rec.read_events()
    got = dv.io.MonoCameraRecording(str(tmp_path / "r.aedat4"))
    parts = []
    while (batch := got.getNextEventBatch("events")) is not None:
        parts.append(batch.numpy())
    assert np.array_equal(np.concatenate(parts)["timestamp"], expect["t"])


@pytest.mark.parametrize("layout", ["rggb", "gbrg"])
def test_a_raw_colour_mosaic_keeps_its_layout(tmp_path: Path, layout: str) -> None:
    src, out, back = tmp_path / "r.mcap", tmp_path / "r.aedat4", tmp_path / "back.mcap"
    _recording(src, mosaic=layout)
    export_aedat4(src, out)
    names = {"rggb": "RGBG", "gbrg": "GBGR"}
    meta = dict(dv.io.MonoCameraRecording(str(out)).getStreamMetadata("frames"))
    assert meta["colorFilter"] == names[layout]
    import_aedat4(out, back)
    with RecordingReader(src) as a, RecordingReader(back) as b:
        for x, y in zip(a.iter_frames(), b.iter_frames(), strict=True):
            assert y.encoding == x.encoding and y.image.dtype == x.image.dtype
            assert np.array_equal(y.image, x.image)


def test_frames_that_mix_mosaic_layouts_are_refused(tmp_path: Path) -> None:
    src = tmp_path / "r.mcap"
    with RecordingWriter(src) as rec:
        rec.write_events(random_events(50, seed=1, t0_us=T0_US, span_us=10_000))
        rec.write_frame(np.zeros((4, 6), np.uint8), t_us=T0_US + 1, encoding="bayer_rggb8")
        rec.write_frame(np.zeros((4, 6), np.uint8), t_us=T0_US + 2, encoding="mono8")
    with pytest.raises(ExporterError, match="one colour filter layout"):
        export_aedat4(src, tmp_path / "r.aedat4")
    assert not (tmp_path / "r.aedat4").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["r.mcap"]


def test_cli_exports_and_refuses_bad_input(tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    src, out = tmp_path / "r.mcap", tmp_path / "r.aedat4"
    _recording(src)
    runner = CliRunner()
    ok = runner.invoke(cli, ["export", "aedat4", str(src), str(out)])
    assert ok.exit_code == 0, ok.output
    assert "6,000 events, 5 frames; time unit: µs" in ok.stdout
    before = out.read_bytes()
    again = runner.invoke(cli, ["export", "aedat4", str(src), str(out)])
    assert again.exit_code == 1 and again.stdout == ""
    assert again.stderr.splitlines() == [
        f"error: {out} already exists; choose another name or pass --overwrite"]
    assert out.read_bytes() == before
    replaced = runner.invoke(cli, ["export", "aedat4", str(src), str(out), "--overwrite",
                                   "--compression", "none", "--json"])
    assert replaced.exit_code == 0 and '"format": "aedat4"' in replaced.stdout
    assert out.stat().st_size > len(before)  # uncompressed now

    empty = tmp_path / "empty.mcap"
    with RecordingWriter(empty) as rec:
        rec.write_events(random_events(0))
    nothing = runner.invoke(cli, ["export", "aedat4", str(empty), str(tmp_path / "e.aedat4")])
    assert nothing.exit_code == 1 and "Traceback" not in nothing.output
    assert nothing.stderr.splitlines() == [
        f"error: {empty} holds no events, frames or IMU samples; there is nothing to export"]
    assert not (tmp_path / "e.aedat4").exists()

    imu_only = tmp_path / "imu.mcap"
    with RecordingWriter(imu_only) as rec:
        rec.write_imu(sample_imu(20))
    result = runner.invoke(cli, ["export", "aedat4", str(imu_only), str(tmp_path / "i.aedat4")])
    assert result.exit_code == 0, result.output
    import_aedat4(tmp_path / "i.aedat4", tmp_path / "i.mcap")
    with RecordingReader(tmp_path / "i.mcap") as rec:
        assert rec.count_events() == 0 and rec.read_imu().size == 20

    monkeypatch.setitem(sys.modules, "dv_processing", None)  # as if it were not installed
    missing = runner.invoke(cli, ["export", "aedat4", str(src), str(tmp_path / "m.aedat4")])
    assert missing.exit_code == 1
    assert missing.stderr.splitlines() == [
        "error: writing AEDAT4 needs dv-processing; install it with "
        "`pip install 'evpr-dataset[aedat4]'` (or `pip install dv-processing`)"]
    usage = runner.invoke(cli, ["export", "aedat4", str(src), str(out), "--compression", "x"])
    assert usage.exit_code == 2


def test_an_unknown_colour_filter_is_named_on_import(tmp_path: Path) -> None:
    from evpr_dataset.importers import ImporterError

    src = tmp_path / "odd.aedat4"
    config = dv.io.MonoCameraWriter.Config("DAVIS346_1")
    config.addEventStream((346, 260))
    config.addFrameStream((346, 260))
    config.addStreamMetadata("frames", ("colorFilter", "RGBW"))
    writer = dv.io.MonoCameraWriter(str(src), config)
    writer.writeFrame(dv.Frame(T0_US, np.zeros((260, 346), np.uint8)))
    del writer  # the file is finished when the writer is destroyed
    with pytest.raises(ImporterError, match="colorFilter 'RGBW' is unknown"):
        import_aedat4(src, tmp_path / "odd.mcap")
    assert not (tmp_path / "odd.mcap").exists()
