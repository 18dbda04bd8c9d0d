"""Files replaced through a temporary file: whole, and with the umask's mode."""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

import pytest

from evpr_dataset.atomic import atomic_write_text, create_beside, staged_path
from evpr_dataset.groundtruth._files import atomic_write_text as write_ground_truth_text
from tests.folders import unwritable_folder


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


class AreaError(Exception):
    """Stands for an area's error class (CleaningError, ...)."""


def test_an_os_error_becomes_the_areas_error_naming_the_file_and_the_fix(
        tmp_path: Path) -> None:
    with pytest.raises(AreaError, match=r"cannot write .*b\.txt: folder .*no does not exist; "
                                        "create it first$"):
        atomic_write_text(tmp_path / "no" / "b.txt", "x", error=AreaError)
    (tmp_path / "file").write_text("")
    with pytest.raises(AreaError, match=r"cannot write .*b\.txt: .*file is a file, not a folder"):
        atomic_write_text(tmp_path / "file" / "b.txt", "x", error=AreaError)
    (tmp_path / "taken").mkdir()
    with pytest.raises(AreaError, match=r"cannot write .*taken: .*; .*taken is a folder; remove "
                                        "it or choose another name$"):
        atomic_write_text(tmp_path / "taken", "x", error=AreaError)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "taken"]
    assert list((tmp_path / "taken").iterdir()) == []


def test_a_folder_that_cannot_be_written_is_named_with_the_fix(tmp_path: Path) -> None:
    with unwritable_folder(tmp_path) as locked:
        with pytest.raises(AreaError, match=r"cannot write .*a\.txt: Permission denied; "
                                            "choose a folder you may write to"):
            atomic_write_text(locked / "a.txt", "x", error=AreaError)
        with pytest.raises(AreaError, match=r"cannot write .*out\.mcap: Permission denied"), \
                staged_path(locked / "out.mcap", error=AreaError):
            pytest.fail("the block runs only when the output can be staged")
        assert list(locked.iterdir()) == []


def test_a_staged_file_keeps_its_name_and_appears_only_on_success(tmp_path: Path) -> None:
    target = tmp_path / "out.mcap"
    with staged_path(target) as path:
        assert path.name == "out.mcap" and path.parent.parent == tmp_path
        assert path.parent.name.startswith(".out.mcap.")  # hidden, beside the target
        path.write_bytes(b"one")
        assert not target.exists()
    assert target.read_bytes() == b"one"
    with pytest.raises(RuntimeError, match="half"), staged_path(target) as path:
        path.write_bytes(b"half")
        raise RuntimeError("half written")
    assert target.read_bytes() == b"one"
    with staged_path(target) as path:
        path.write_bytes(b"two")
    assert target.read_bytes() == b"two"
    assert [p.name for p in tmp_path.iterdir()] == ["out.mcap"]


def test_a_staged_folder_replaces_a_folder_but_never_a_file(tmp_path: Path) -> None:
    target = tmp_path / "frames"
    target.mkdir()
    (target / "old.png").write_bytes(b"old")
    with staged_path(target) as path:
        path.mkdir()
        (path / "new.png").write_bytes(b"new")
    assert [p.name for p in target.iterdir()] == ["new.png"]
    # A file where a folder is, or a folder where a file is, is refused: both stay.
    with pytest.raises(AreaError, match=r"frames is a folder; remove it or choose another"), \
            staged_path(target, error=AreaError) as path:
        path.write_bytes(b"a file")
    (tmp_path / "f.txt").write_text("keep")
    with pytest.raises(AreaError, match=r"f\.txt is a file, not a folder; remove it"), \
            staged_path(tmp_path / "f.txt", error=AreaError) as path:
        path.mkdir()
    assert [p.name for p in target.iterdir()] == ["new.png"]
    assert (tmp_path / "f.txt").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt", "frames"]


def test_a_failed_rename_puts_the_old_folder_back(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "frames"
    target.mkdir()
    (target / "old.png").write_bytes(b"old")
    real = os.replace

    def replace(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        if Path(dst) == target and Path(src).name == "frames":  # the new folder, not the old
            raise OSError(errno.EXDEV, "Invalid cross-device link")
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(AreaError, match=r"cannot write .*frames: Invalid cross-device link"), \
            staged_path(target, error=AreaError) as path:
        path.mkdir()
    assert [p.name for p in target.iterdir()] == ["old.png"]
    assert [p.name for p in tmp_path.iterdir()] == ["frames"]


def test_staging_into_a_missing_folder_is_refused_before_the_block(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError), staged_path(tmp_path / "no" / "x"):
        pytest.fail("not reached")
    with pytest.raises(AreaError, match=r"folder .*no does not exist; create it first$"), \
            staged_path(tmp_path / "no" / "x", error=AreaError):
        pytest.fail("not reached")


def test_a_temporary_name_that_stays_taken_is_an_error(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    # Root ignores permissions; a folder at every name the temporary could get fails for all.
    monkeypatch.setattr("evpr_dataset.atomic._tag", lambda: "00000000")
    (tmp_path / ".r.json.00000000.tmp").mkdir()
    (tmp_path / ".out.mcap.00000000.tmp").write_text("")
    with pytest.raises(AreaError, match=r"cannot write .*r\.json: no unused temporary name"):
        atomic_write_text(tmp_path / "r.json", "{}", error=AreaError)
    with pytest.raises(AreaError, match=r"cannot write .*out\.mcap: no unused temporary name"), \
            staged_path(tmp_path / "out.mcap", error=AreaError):
        pytest.fail("not reached")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.mcap.00000000.tmp",
                                                         ".r.json.00000000.tmp"]
