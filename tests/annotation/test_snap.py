"""G snaps the predicted reference time to the frame most like the query's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.annotation import Traverse, Workbench
from evpr_dataset.annotation import match as match_mod
from evpr_dataset.annotation.snap import descriptor, snap
from tests.annotation.scenes import frame_image, write_traverse

Q_SPEED, R_SPEED = 60.0, 45.0
SIGN_PX = 120.0


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    folder = tmp_path_factory.mktemp("snap")
    # One street: the sign at the same place, passed at 2 s in the query, 2.67 s in the
    # reference; a copy of the reference without frames.
    q = write_traverse(folder / "q.mcap", duration_s=5.0, speed_px_s=Q_SPEED,
                       sign_s=SIGN_PX / Q_SPEED, rate_hz=2_000, seed=1)
    r = write_traverse(folder / "r.mcap", duration_s=6.0, speed_px_s=R_SPEED,
                       sign_s=SIGN_PX / R_SPEED, rate_hz=2_000, seed=2,
                       start_offset_us=9_000_000)
    e = write_traverse(folder / "e.mcap", frames=False, duration_s=6.0, speed_px_s=R_SPEED,
                       rate_hz=2_000, seed=3, start_offset_us=9_000_000)
    return q, r, e


def test_the_descriptor_ignores_exposure_and_sees_the_scene() -> None:
    img = (frame_image(30.0, 1.0, 200.0) >> 8).astype(np.uint8)
    darker = (img // 3).astype(np.uint8)
    moved = (frame_image(42.0, 1.0, 200.0) >> 8).astype(np.uint8)
    d = descriptor(img)
    assert float(d @ d) == pytest.approx(1.0, abs=1e-4)
    assert float(d @ descriptor(darker)) > 0.9
    assert float(d @ descriptor(moved)) < float(d @ descriptor(darker)) - 0.2


def test_a_prediction_seconds_off_snaps_to_the_frame_of_the_landmark(
        drives: tuple[Path, Path, Path]) -> None:
    with Traverse(drives[0], role="query", use_index=False) as q, \
            Traverse(drives[1], role="reference", use_index=False) as r:
        q_t = q.start_us + round(SIGN_PX / Q_SPEED * 1e6)
        truth = r.start_us + round(SIGN_PX / R_SPEED * 1e6)
        for off_us in (-700_000, 900_000):
            found = snap(q, r, q_t, truth + off_us, 500_000)
            # One of the two frames either side of the sign (0.75 and 1.5 px from it).
            assert found is not None and abs(found.t_us - truth) <= 50_000, (off_us, found)
        # Only the frames near the prediction are searched: none near the sign.
        far = snap(q, r, q_t, truth + 5_500_000, 100_000)
        assert far is None or abs(far.t_us - truth) > 1_000_000


def test_without_frames_the_prediction_is_kept(drives: tuple[Path, Path, Path],
                                               tmp_path: Path) -> None:
    with Traverse(drives[0], role="query", use_index=False) as q, \
            Traverse(drives[2], role="reference", use_index=False) as r:
        assert snap(q, r, q.start_us + 2_000_000, r.start_us + 2_000_000, 500_000) is None
        bench = Workbench(q, r, tmp_path / "q.csv", tmp_path / "r.csv")
        bench.update(0, {"query": [{"id": "A", "t_us": int(q.frame_times[10])}],
                         "reference": [{"id": "A", "t_us": r.start_us + 1_000_000}]})
        m = match_mod.preview(bench, int(q.frame_times[40]))
        assert m["snapped"] is False and m["go_t_us"] == m["predicted_t_us"]


def test_g_goes_to_the_snapped_frame(drives: tuple[Path, Path, Path], tmp_path: Path) -> None:
    with Traverse(drives[0], role="query", use_index=False) as q, \
            Traverse(drives[1], role="reference", use_index=False) as r:
        bench = Workbench(q, r, tmp_path / "q.csv", tmp_path / "r.csv")
        # One pair at the start: the prediction assumes the same speed, 0.67 s early here.
        bench.update(0, {"query": [{"id": "A", "t_us": int(q.frame_times[0])}],
                         "reference": [{"id": "A", "t_us": int(r.frame_times[0])}]})
        q_t = int(q.frame_times[40])  # the sign, 2 s in
        truth = r.start_us + round(SIGN_PX / R_SPEED * 1e6)
        m = match_mod.preview(bench, q_t)
        assert abs(m["predicted_t_us"] - truth) > 500_000
        assert m["snapped"] is True
        assert abs(m["go_t_us"] - truth) <= 50_000
