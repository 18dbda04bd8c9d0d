"""``evpr-dataset render``, checked frame by frame against a recording of a known scene."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from click.testing import CliRunner

from evpr_dataset.cli.main import cli
from evpr_dataset.events import make_events
from evpr_dataset.pictures import BACKGROUND_RGB, OFF_RGB, ON_RGB, POLARITY_RGB
from evpr_dataset.recording import RecordingWriter
from evpr_dataset.video import RenderOptions, render

T0 = 1_700_000_000_000_000
W, H = 346, 260
STEP = 100_000  # 10 fps at speed 1
FRAME_TIMES = (T0, T0 + 450_000)
FRAME_LEVELS = (50, 150)


def scene_events(k: int) -> tuple[list[int], list[int], list[int], list[int]]:
    """Window k's events: ON at (10 + k, 20), OFF at (30, 40 + k), ON, OFF, ON at (5, 5)."""
    base = T0 + k * STEP
    return ([base, base + 10, base + 20, base + 30, base + 99_999],
            [10 + k, 30, 5, 5, 5], [20, 40 + k, 5, 5, 5], [1, 0, 1, 0, 1])


def expected_panel(ks: list[int]) -> npt.NDArray[np.uint8]:
    """The event panel of the windows ``ks`` (net polarity per pixel)."""
    net = np.zeros((H, W), np.int64)
    for k in ks:
        _t, x, y, p = scene_events(k)
        for xi, yi, pi in zip(x, y, p, strict=True):
            net[yi, xi] += 1 if pi else -1
    codes = np.where(net > 0, 2, np.where(net < 0, 1, 0))
    out: npt.NDArray[np.uint8] = POLARITY_RGB[codes]
    return out


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One second: ten 100 ms windows of known events, two APS frames of known levels."""
    path = tmp_path_factory.mktemp("render") / "scene.mcap"
    with RecordingWriter(path) as rec:
        for k in range(10):
            t, x, y, p = scene_events(k)
            if k * STEP <= 0 < (k + 1) * STEP:
                rec.write_frame(np.full((H, W), FRAME_LEVELS[0] << 8, np.uint16), t_us=T0)
            if k * STEP <= 450_000 < (k + 1) * STEP:
                rec.write_frame(np.full((H, W), FRAME_LEVELS[1] << 8, np.uint16),
                                t_us=FRAME_TIMES[1])
            rec.write_events(make_events(t, x, y, p))
    return path


def rgb(path: Path) -> npt.NDArray[np.uint8]:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, path
    return np.ascontiguousarray(bgr[..., ::-1])


def table(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def aps_level(k_end_us: int) -> int:
    return FRAME_LEVELS[1] if k_end_us >= FRAME_TIMES[1] else FRAME_LEVELS[0]


def test_png_frames_match_the_scene_exactly(recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "frames"
    result = render(recording, out, RenderOptions(fps=10, scale=1))
    assert result.fmt == "png" and result.frames == 10 and (result.width, result.height) == (
        2 * W, H + 20)
    names = sorted(p.name for p in out.iterdir())
    assert names == [f"{k:06d}.png" for k in range(10)] + ["frames.csv"]
    rows = table(out / "frames.csv")
    assert [int(r["t_us"]) for r in rows] == [T0 + (k + 1) * STEP for k in range(10)]
    assert [int(r["window_start_us"]) for r in rows] == [T0 + k * STEP for k in range(10)]
    assert [int(r["events"]) for r in rows] == [5] * 10
    for k, row in enumerate(rows):
        img = rgb(out / f"{k:06d}.png")
        assert img.shape == (H + 20, 2 * W, 3)
        assert (img[:H, :W] == expected_panel([k])).all(), k
        assert tuple(img[20, 10 + k]) == ON_RGB and tuple(img[40 + k, 30]) == OFF_RGB
        assert tuple(img[5, 5]) == ON_RGB and tuple(img[0, 0]) == BACKGROUND_RGB
        t = int(row["t_us"])
        assert (img[:H, W:] == aps_level(t)).all(), k
        assert int(row["aps_t_us"]) == (FRAME_TIMES[1] if t >= FRAME_TIMES[1] else T0)
        assert img[H:].max() > 200  # the text strip has text


def test_a_range_a_longer_window_and_scale(recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "part"
    result = render(recording, out, RenderOptions(fps=10, from_s=0.2, to_s=0.5,
                                                  window_us=2 * STEP, scale=2, frames=False))
    assert result.frames == 3 and result.width == W * 2  # events only, scale 2
    rows = table(out / "frames.csv")
    assert [int(r["t_us"]) for r in rows] == [T0 + 300_000, T0 + 400_000, T0 + 500_000]
    assert [int(r["events"]) for r in rows] == [10, 10, 10]
    assert all(r["aps_t_us"] == "" for r in rows)
    for i, k in enumerate((2, 3, 4)):
        img = rgb(out / f"{i:06d}.png")
        assert img.shape == (2 * H + 40, 2 * W, 3)
        panel = expected_panel([k - 1, k])
        assert (img[: 2 * H : 2, ::2] == panel).all() and (img[1 : 2 * H : 2, 1::2] == panel).all()


def test_mp4_matches_the_png_frames_approximately(recording: Path, tmp_path: Path) -> None:
    code = CliRunner().invoke(cli, ["render", str(recording), str(tmp_path / "v.mp4"),
                                    "--fps", "10", "--scale", "1", "--json"])
    assert code.exit_code == 0, code.stderr
    render(recording, tmp_path / "ref", RenderOptions(fps=10, scale=1))
    video = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    assert video.get(cv2.CAP_PROP_FRAME_COUNT) == 10
    assert video.get(cv2.CAP_PROP_FPS) == 10
    rows = table(tmp_path / "v.frames.csv")
    assert rows == table(tmp_path / "ref" / "frames.csv")
    n = 0
    while True:
        ok, bgr = video.read()
        if not ok:
            break
        img = bgr[..., ::-1].astype(np.int64)
        ref = rgb(tmp_path / "ref" / f"{n:06d}.png").astype(np.int64)
        assert img.shape == ref.shape
        assert np.abs(img - ref).mean() < 6, n  # lossy, but the same pictures
        aps = img[:H, W:].mean()
        assert abs(aps - aps_level(int(rows[n]["t_us"]))) < 8, n  # the right APS frame
        n += 1
    assert n == 10


def test_gif(recording: Path, tmp_path: Path) -> None:
    from PIL import Image, ImageSequence

    result = render(recording, tmp_path / "v.gif", RenderOptions(fps=10, speed=2, scale=1))
    assert result.frames == 5 and result.step_us == 2 * STEP
    with Image.open(tmp_path / "v.gif") as gif:
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]
    assert len(frames) == 5
    for k, img in enumerate(frames):  # few colours: the palette keeps them exactly
        assert (img[:H, :W] == expected_panel([2 * k, 2 * k + 1])).all(), k
        assert (img[:H, W:] == aps_level(T0 + (k + 1) * 2 * STEP)).all(), k


def cli_error(*args: str) -> str:
    res = CliRunner().invoke(cli, ["render", *args])
    assert res.exit_code == 1, (res.exit_code, res.stderr, res.exception)
    assert res.stderr.count("\n") == 1, res.stderr
    return str(res.stderr)


def test_bad_requests_are_one_line(recording: Path, tmp_path: Path) -> None:
    (tmp_path / "old.mp4").write_bytes(b"keep")
    assert "--overwrite" in cli_error(str(recording), str(tmp_path / "old.mp4"))
    assert (tmp_path / "old.mp4").read_bytes() == b"keep"
    assert ".mp4, .avi, .gif" in cli_error(str(recording), str(tmp_path / "v.webm"))
    assert "outside scene.mcap" in cli_error(str(recording), str(tmp_path / "a"), "--from", "5")
    assert "after --from" in cli_error(str(recording), str(tmp_path / "a"), "--from", "0.5",
                                       "--to", "0.2")
    assert "at most 1000" in cli_error(str(recording), str(tmp_path / "a.gif"), "--fps",
                                       "2000")
    assert not any(p.name.startswith("a") for p in tmp_path.iterdir())


def test_memory_holds_one_window_not_the_recording(recording: Path) -> None:
    from evpr_dataset.recording import RecordingReader
    from evpr_dataset.video import _EventWindows, _plan

    with RecordingReader(recording) as reader:
        plan = _plan(reader, RenderOptions(fps=10))
        windows = _EventWindows(reader, plan)
        held = []
        for k in range(plan.n):
            t = plan.start_us + (k + 1) * plan.step_us
            assert windows.take(t - plan.window_us, t).size == 5
            held.append(windows._buf.size)
    assert max(held) <= 2 * 5  # this window and at most the next one's batch
