"""The colour filter layout: libcaer's names, OpenCV demosaicing, the recording's metadata."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.color_filter import (
    COLOR_FILTER_NAMES,
    ColorFilter,
    ColorFilterError,
    demosaic,
    mosaic_of,
    parse_color_filter,
    set_color_filter,
)
from evpr_dataset.davis import constants as k
from evpr_dataset.errors import RecordingError
from evpr_dataset.exporters import format_event_lines
from evpr_dataset.recording import RecordingReader, RecordingWriter
from evpr_dataset.samples import Frame
from evpr_dataset.vpr.aps_frames import frame_to_grey8, frame_to_rgb8
from tests.conftest import random_events
from tests.importers.helpers import write_bag

# libcaer's determinePixelColor (frame_utils.c), written out: the colour at (x & 1, y & 1).
LIBCAER = {
    "RGBG": {(0, 0): "R", (1, 0): "G", (0, 1): "G", (1, 1): "B"},
    "GRGB": {(0, 0): "G", (1, 0): "R", (0, 1): "B", (1, 1): "G"},
    "GBGR": {(0, 0): "G", (1, 0): "B", (0, 1): "R", (1, 1): "G"},
    "BGRG": {(0, 0): "B", (1, 0): "G", (0, 1): "G", (1, 1): "R"},
    "RGBW": {(0, 0): "R", (1, 0): "G", (0, 1): "W", (1, 1): "B"},
    "GRWB": {(0, 0): "G", (1, 0): "R", (0, 1): "B", (1, 1): "W"},
    "WBGR": {(0, 0): "W", (1, 0): "B", (0, 1): "R", (1, 1): "G"},
    "BWRG": {(0, 0): "B", (1, 0): "W", (0, 1): "G", (1, 1): "R"},
}


@pytest.mark.parametrize("name", list(LIBCAER))
def test_each_layout_puts_its_colours_where_libcaer_does(name: str) -> None:
    layout = ColorFilter(name)
    off = layout.offsets()
    assert sorted(off) == ["B", "G", "R", "W"] and len(set(off.values())) == 4
    for role, (dy, dx) in off.items():
        colour = LIBCAER[name][(dx, dy)]
        assert colour == role or (role == "W" and colour == "G")
    assert layout.code == next(c for c, n in k.COLOR_FILTERS.items() if n == name)


def test_the_davis346_colour_is_rpg_e2vids_layout() -> None:
    # R = [0::2, 0::2], G = [0::2, 1::2], W = [1::2, 0::2], B = [1::2, 1::2]
    assert ColorFilter("RGBG").offsets() == {"R": (0, 0), "G": (0, 1), "W": (1, 0),
                                             "B": (1, 1)}
    assert ColorFilter("RGBG").bayer_pattern() == "rggb"


def test_names_codes_and_one_clear_error() -> None:
    assert parse_color_filter("rgbg").name == "RGBG" and parse_color_filter(1).name == "RGBG"
    assert parse_color_filter("Mono") == ColorFilter("mono") and not ColorFilter("mono").is_color
    with pytest.raises(ColorFilterError) as err:
        parse_color_filter("RGGB")
    message = str(err.value)
    assert "'RGGB'" in message and "\n" not in message
    assert all(n in message for n in COLOR_FILTER_NAMES)
    with pytest.raises(ColorFilterError, match=r"0\.\.8"):
        parse_color_filter(9)


def _picture(h: int = 24, w: int = 32) -> np.ndarray:
    """A smooth colour image: bilinear demosaicing gives it back inside the border."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    rgb = np.stack([40 + 5 * xx, 200 - 4 * yy, 60 + 2 * xx + 3 * yy], axis=-1)
    out: np.ndarray = np.clip(rgb, 0, 255).astype(np.uint8)
    return out


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_demosaic_gives_back_a_known_colour_image(pattern: str) -> None:
    rgb = _picture()
    out = demosaic(mosaic_of(rgb, pattern), pattern)
    assert out.shape == rgb.shape and out.dtype == np.uint8
    inner = (slice(2, -2), slice(2, -2))
    assert np.abs(out[inner].astype(int) - rgb[inner]).max() <= 1
    # the famous offset: the code named after the mosaic's own top-left letters is wrong
    import cv2

    naive = cv2.cvtColor(mosaic_of(rgb, pattern), getattr(
        cv2, f"COLOR_Bayer{pattern[:2].upper()}2RGB"))
    assert np.abs(naive[inner].astype(int) - rgb[inner]).max() > 50


def test_a_16_bit_mosaic_frame_becomes_rgb8() -> None:
    rgb = _picture()
    raw = mosaic_of(rgb.astype(np.uint16) << 8, "rggb")
    frame = Frame(t_us=1, exposure_start_us=0, exposure_end_us=2, image=raw,
                  encoding="bayer_rggb16")
    out = frame_to_rgb8(frame)
    assert np.abs(out[2:-2, 2:-2].astype(int) - rgb[2:-2, 2:-2]).max() <= 1
    # a grey frame of a colour camera is a mosaic too when the layout is known
    mono = Frame(t_us=1, exposure_start_us=0, exposure_end_us=2, image=raw, encoding="mono16")
    np.testing.assert_array_equal(frame_to_rgb8(mono, ColorFilter("RGBG")), out)
    grey = frame_to_rgb8(mono)
    assert (grey[..., 0] == grey[..., 2]).all()
    np.testing.assert_array_equal(grey[..., 0], frame_to_grey8(mono))


def _events_text(path: Path) -> Path:
    ev = random_events(500, seed=3, sensor_size=(346, 260))
    path.write_bytes(b"346 260\n" + format_event_lines(ev))
    return path


def test_the_layout_round_trips_through_writer_reader_recover_and_clean(
    tmp_path: Path
) -> None:
    from evpr_dataset.cleaning import CleanOptions, clean_recording
    from evpr_dataset.recording.recover import recover

    path = tmp_path / "c.mcap"
    with RecordingWriter(path) as rec:
        assert set_color_filter(rec, "grgb") == ColorFilter("GRGB")
        rec.write_events(random_events(2_000, seed=1))
    with RecordingReader(path) as r:
        assert r.color_filter == ColorFilter("GRGB")
        assert r.metadata["evpr.sensor"] == {"color_filter": "GRGB"}
    recover(path, tmp_path / "r.mcap")
    clean_recording(path, tmp_path / "k.mcap", CleanOptions(), progress=False)
    for copy in ("r.mcap", "k.mcap"):
        with RecordingReader(tmp_path / copy) as r:
            assert r.color_filter == ColorFilter("GRGB")
    plain = tmp_path / "p.mcap"
    with RecordingWriter(plain) as rec:
        rec.write_events(random_events(100, seed=1))
        with pytest.raises(ColorFilterError, match="RGBG"):
            set_color_filter(rec, "XYZW")
    with RecordingReader(plain) as r:
        assert r.color_filter is None and "evpr.sensor" not in r.metadata
    # a file naming a layout libcaer does not have is refused when asked for it
    odd = tmp_path / "o.mcap"
    with RecordingWriter(odd) as rec:
        rec.set_metadata("evpr.sensor", {"color_filter": "XYZW"})
    with RecordingReader(odd) as r, pytest.raises(RecordingError, match=r"o\.mcap"):
        _ = r.color_filter


def test_record_stores_the_cameras_colour_filter(tmp_path: Path) -> None:
    for code, name in ((1, "RGBG"), (0, "mono")):
        out = tmp_path / f"{name}.mcap"
        result = CliRunner().invoke(cli, [
            "record", str(out), "--device", f"mock://?scene=bars&seed=1&rate=1e5&color={code}",
            "--duration", "0.2", "--no-realtime", "--frame-interval-us", "50000"])
        assert result.exit_code == 0, result.output
        with RecordingReader(out) as r:
            assert r.color_filter == ColorFilter(name)
            frames = list(r.iter_frames())
        assert frames and frames[0].encoding == ("bayer_rggb16" if code else "mono16")


def test_import_takes_the_layout_from_the_user(tmp_path: Path) -> None:
    bag = tmp_path / "in.bag"
    write_bag(bag, n_events=300, n_gps=0)
    out = tmp_path / "b.mcap"
    result = CliRunner().invoke(cli, ["import", "bag", str(bag), str(out), "--color-filter",
                                      "RGBG"])
    assert result.exit_code == 0, result.output
    with RecordingReader(out) as r:
        assert r.color_filter == ColorFilter("RGBG")
    text = _events_text(tmp_path / "ev.txt")
    out2 = tmp_path / "t.mcap"
    result = CliRunner().invoke(cli, ["import", "text", str(text), str(out2),
                                      "--color-filter", "bwrg"])
    assert result.exit_code == 0, result.output
    with RecordingReader(out2) as r:
        assert r.color_filter == ColorFilter("BWRG")
    bad = CliRunner().invoke(cli, ["import", "bag", str(bag), str(tmp_path / "x.mcap"),
                                   "--color-filter", "RGGB"])
    assert bad.exit_code == 2 and "RGGB" in bad.output and "GRGB" in bad.output
    assert "Traceback" not in bad.output and not (tmp_path / "x.mcap").exists()


def test_the_packaged_catalog_names_a_valid_layout() -> None:
    from evpr_dataset.datasets.catalog import load_catalog

    catalog = load_catalog("brisbane-event-vpr")
    assert catalog.color_filter is not None
    assert parse_color_filter(catalog.color_filter) == ColorFilter("RGBG")
