"""One miniature Brisbane-Event-VPR for the dataset tests (built once a session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from evpr_dataset.datasets.brisbane_fixture import Fixture, build_fixture

SHARED_BAG = (Path(__file__).resolve().parents[2] / ".." / "shared" / "event_data" / "derived"
              / "davis346_emlb_demo-01_first200ms_dvs_msgs.bag")
FIXTURE_SECONDS = 14.0


@pytest.fixture(scope="session")
def brisbane_fixture(tmp_path_factory: pytest.TempPathFactory) -> Fixture:
    """The fixture's files (read only: tests that change files link them elsewhere)."""
    folder = tmp_path_factory.mktemp("brisbane_fixture")
    return build_fixture(folder, seconds=FIXTURE_SECONDS,
                         real_bag=SHARED_BAG if SHARED_BAG.is_file() else None)


def link_fixture(fixture: Fixture, target: Path, *, leave_out: tuple[str, ...] = ()) -> Path:
    """``target`` holding links to the fixture's files (but ``leave_out``); returns it."""
    target.mkdir(parents=True, exist_ok=True)
    for path in sorted(fixture.directory.iterdir()):
        if path.is_file() and path.name not in leave_out:
            (target / path.name).symlink_to(path)
    return target
