"""Files replaced through a temporary file: whole, and with the umask's mode."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from evpr_dataset.atomic import atomic_write_text, create_beside
from evpr_dataset.groundtruth._files import atomic_write_text as write_ground_truth_text


@pytest.mark.parametrize("umask", [0o002, 0o022, 0o027])
def test_new_and_replaced_files_get_the_umask_mode(tmp_path: Path, umask: int) -> None:
    target = tmp_path / "a.txt"
    old = os.umask(umask)
    try:
        atomic_write_text(target, "one\n")
        assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
        target.chmod(0o600)  # a replacement is a new file: it gets the umask's mode again
        atomic_write_text(target, "two\n")
        write_ground_truth_text(tmp_path / "gt.csv", "x\n")
    finally:
        os.umask(old)
    assert target.read_text() == "two\n"
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    assert stat.S_IMODE((tmp_path / "gt.csv").stat().st_mode) == 0o666 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "gt.csv"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(UnicodeEncodeError):
        atomic_write_text(target, "\udcff", encoding="utf-8")  # not encodable
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
    with pytest.raises(FileNotFoundError):
        atomic_write_text(tmp_path / "no" / "b.txt", "x")


def test_temporary_names_are_hidden_and_distinct(tmp_path: Path) -> None:
    made = [create_beside(tmp_path / "r.json") for _ in range(20)]
    for fd, _ in made:
        os.close(fd)
    names = {p.name for _, p in made}
    assert len(names) == 20
    assert all(n.startswith(".r.json.") and n.endswith(".tmp") for n in names)
