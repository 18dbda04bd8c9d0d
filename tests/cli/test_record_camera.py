"""``record --mask-hot-pixels`` and ``record --auto-exposure``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.mock import make_scene
from evpr_dataset.recording import RecordingReader

HOT = "mock://?scene=noise&seed=3&rate=2e4&hot_pixels=3&hot_rate=2000&frames=0"


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, ["record", *args])
    return result.exit_code, result.stdout, result.stderr


def test_mask_hot_pixels_silences_the_listed_pixels(tmp_path: Path) -> None:
    scene = make_scene("noise", {"rate": "2e4", "hot_pixels": "3", "hot_rate": "2000",
                                 "frames": "0"}, seed=3)
    hot = [tuple(p) for p in scene._hot.tolist()]  # type: ignore[attr-defined]
    listing = tmp_path / "hot_pixels.txt"
    listing.write_text("".join(f"{x}, {y}\n" for x, y in hot[:2]), encoding="ascii")
    out = tmp_path / "masked.mcap"
    code, _, stderr = run(str(out), "--device", HOT, "--duration", "0.5", "--no-realtime",
                          "--mask-hot-pixels", str(listing))
    assert code == 0, stderr
    with RecordingReader(out) as r:
        ev = r.read_events()
        meta = r.metadata["evpr.device"]
    counts = [int(np.count_nonzero((ev["x"] == x) & (ev["y"] == y))) for x, y in hot]
    assert counts[:2] == [0, 0] and counts[2] > 500
    assert meta["config"]["pixel_mask"] == [list(p) for p in hot[:2]]


def test_a_bad_hot_pixel_list_records_nothing(tmp_path: Path) -> None:
    out = tmp_path / "bad.mcap"
    outside = tmp_path / "outside.txt"
    outside.write_text("3, 4\n400, 10\n", encoding="ascii")
    code, _, stderr = run(str(out), "--device", HOT, "--duration", "0.2", "--no-realtime",
                          "--mask-hot-pixels", str(outside))
    assert code == 1 and not out.exists()
    assert stderr.strip().splitlines() == [
        f"error: {outside}:2: pixel (400, 10) lies outside the 346x260 sensor; the list "
        "belongs to another camera"]
    missing = tmp_path / "missing.txt"
    code, _, stderr = run(str(out), "--device", HOT, "--mask-hot-pixels", str(missing))
    assert code == 1 and not out.exists()
    assert len(stderr.strip().splitlines()) == 1 and f"cannot read hot-pixel list {missing}" \
        in stderr and "Traceback" not in stderr


def test_a_long_list_masks_the_first_eight(tmp_path: Path) -> None:
    listing = tmp_path / "hot_pixels.txt"
    listing.write_text("".join(f"{i}, {i}\n" for i in range(12)), encoding="ascii")
    out = tmp_path / "long.mcap"
    code, _, stderr = run(str(out), "--device", HOT, "--duration", "0.1", "--no-realtime",
                          "--mask-hot-pixels", str(listing))
    assert code == 0
    assert "masking the first 8 of the 12" in stderr
    with RecordingReader(out) as r:
        assert r.metadata["evpr.device"]["config"]["pixel_mask"] == [[i, i] for i in range(8)]


def test_auto_exposure_records_its_changes(tmp_path: Path) -> None:
    out = tmp_path / "ae.mcap"
    code, _, stderr = run(str(out), "--device", "mock://?scene=bars&seed=1&rate=1e4",
                          "--duration", "0.6", "--no-realtime", "--auto-exposure")
    assert code == 0, stderr
    with RecordingReader(out) as r:
        meta = r.metadata["evpr.autoexposure"]
        frames = list(r.iter_frames())
    # The bars are darker than mid-grey at 4 ms: the controller opened up.
    assert meta["initial_exposure_us"] == 4000 and meta["changes_total"] >= 1
    assert meta["final_exposure_us"] > 4000
    # Frames show the exposures that were set, in order; the last value set may have come
    # after the last frame had started (a loaded machine, a short recording), so the last
    # frame holds the final value or the one before it.
    set_us = [4000] + [c["to_us"] for c in meta["changes"]]
    assert set_us[-1] == meta["final_exposure_us"]
    assert any(abs(frames[-1].exposure_us - v) <= max(2, v // 100) for v in set_us[-2:])
    code, _, stderr = run(str(tmp_path / "no.mcap"), "--device", "mock://", "--no-aps",
                          "--auto-exposure")
    assert code == 2 and "--auto-exposure steers the APS frames" in stderr
