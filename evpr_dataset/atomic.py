"""Writing an output only once it is complete: a temporary beside it, then one rename.

A file written in place is half-written while it is being written; readers (and a crash)
see that.  Every output is therefore written beside its final place and renamed over it
at the end, so readers see the old output or the new one, and a write that fails or is
interrupted leaves the old one (or none) and no temporary behind:

* :func:`atomic_write_text` writes a text file (reports, landmark files, ground-truth
  tables, a bag's ``metadata.yaml``), flushed to disk before the rename;
* :func:`staged_path` gives a writer that opens its own file (the MCAP writer, HDF5,
  zip, a folder of PNG frames) a path with the target's own name inside a hidden folder
  beside the target, and moves what the writer left there over the target when the block
  succeeds.  The name is kept because a recording's bytes name its file (rosbag2's
  metadata record).

Both take the area's exception class as ``error``: an ``OSError`` of creating, writing or
renaming the temporary is then raised as that class, with one line naming the file and
the fix (:func:`write_problem`), which the command line prints like any other bad input.
Without ``error`` the ``OSError`` itself is raised.

Temporaries are created with mode 0666 (folders 0777) and the kernel applies the umask
(and a folder's default ACL), as for any file ``open`` creates.  ``tempfile.mkstemp``
would create them 0600, and the rename would carry that mode to the result: a report
nobody else in the group can read.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

AreaError = Callable[[str], Exception]
"""An area's exception class (``CleaningError``, ...): built from the one-line message."""

_TRIES = 100
_T = TypeVar("_T")


def _tag() -> str:
    """Eight random hex digits, for a temporary's name."""
    # Not ``secrets``: it loads OpenSSL (3 MB) into every process that writes a file.
    return os.urandom(4).hex()


def _beside(target: Path, make: Callable[[Path], _T]) -> _T:
    """Call ``make`` on a new hidden name in ``target``'s folder until one is not taken."""
    folder = target.parent
    for _ in range(_TRIES):
        try:
            return make(folder / f".{target.name}.{_tag()}.tmp")
        except FileExistsError:
            continue  # another writer picked the same name; draw again
    raise FileExistsError(errno.EEXIST, f"no unused temporary name in {_TRIES} tries",
                          str(folder / f".{target.name}.*.tmp"))


def create_beside(target: str | os.PathLike[str]) -> tuple[int, Path]:
    """Create a new, empty, hidden file in ``target``'s folder; return its descriptor and path.

    The name is ``.<target name>.<random>.tmp``; the mode is what the umask leaves of 0666.

    Raises:
        OSError: the folder does not exist or cannot be written.

    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    return _beside(Path(target), lambda tmp: (os.open(tmp, flags, 0o666), tmp))


def _mkdir(path: Path) -> Path:
    os.mkdir(path, 0o777)
    return path


def _folder_name(folder: Path) -> str:
    return "the current folder" if str(folder) == "." else str(folder)


def write_problem(target: str | os.PathLike[str], exc: OSError) -> str:
    """Say in one line why ``target`` could not be written (``exc``) and how to fix it."""
    t = Path(target)
    folder = t.parent
    if not folder.exists():
        return f"cannot write {t}: folder {folder} does not exist; create it first"
    if not folder.is_dir():
        return f"cannot write {t}: {folder} is a file, not a folder; choose another path"
    why = exc.strerror or str(exc) or type(exc).__name__
    if exc.errno in (errno.EACCES, errno.EPERM):
        fix = (f"choose a folder you may write to, or change the permissions of "
               f"{_folder_name(folder)}")
    elif exc.errno == errno.EROFS:
        fix = f"{_folder_name(folder)} is on a read-only file system; choose another folder"
    elif exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
        fix = "free some space or write elsewhere"
    elif t.is_dir():
        fix = f"{t} is a folder; remove it or choose another name"
    elif exc.errno == errno.ENOTDIR and t.exists():
        fix = f"{t} is a file, not a folder; remove it or choose another name"
    else:
        fix = f"check that {_folder_name(folder)} is a folder you can write to"
    return f"cannot write {t}: {why}; {fix}"


@contextlib.contextmanager
def _as_area_error(target: Path, error: AreaError | None) -> Iterator[None]:
    """Raise an ``OSError`` of the block as ``error`` (naming ``target``), if one is given."""
    try:
        yield
    except OSError as exc:
        if error is None:
            raise
        raise error(write_problem(target, exc)) from exc


def atomic_write_text(path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8",
                      newline: str | None = None, error: AreaError | None = None) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename; return the path.

    The text is flushed to disk before the rename, so after a crash ``path`` holds the
    old text or the new one.  ``newline`` is as for :func:`open` (``""``: written as is).

    Raises:
        error: (when given) the folder does not exist or cannot be written, the disk is
            full, ``path`` is a folder ...: ``path`` is untouched and no temporary file is
            left behind.
        OSError: the same, without ``error``.

    """
    target = Path(path)
    with _as_area_error(target, error):
        fd, tmp = create_beside(target)
        try:
            try:
                fh = os.fdopen(fd, "w", encoding=encoding, newline=newline)
            except BaseException:
                os.close(fd)
                raise
            with fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, target)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    return target


def _is_folder(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink()


def _move_into_place(new: Path, target: Path, aside: Path) -> None:
    if _is_folder(new) and _is_folder(target):
        # A rename replaces only an empty folder: move the old one aside first (it is
        # removed with the staging folder), and put it back if the second rename fails.
        os.replace(target, aside)
        try:
            os.replace(new, target)
        except BaseException:
            os.replace(aside, target)
            raise
    else:
        os.replace(new, target)


@contextlib.contextmanager
def staged_path(target: str | os.PathLike[str], *,
                error: AreaError | None = None) -> Iterator[Path]:
    """Yield a path to write ``target`` at; move it over ``target`` when the block succeeds.

    The path is ``<hidden folder beside target>/<target's name>``: on the same file system
    (the move is one rename) and with the same name.  The block may create a file or a
    folder there.  A file replaces a file (or a link), a folder replaces a folder (the old
    one is moved aside first and removed); a file never replaces a folder, nor a folder a
    file.  The hidden folder is removed in every case, so a block that fails or is
    interrupted leaves ``target`` as it was and nothing else.  Nothing is flushed to disk
    here: the writers of large files flush as they see fit.

    Raises:
        error: (when given) the hidden folder cannot be created (the folder does not exist
            or cannot be written) or the final rename fails.  What the block raises is
            passed on as it is.
        OSError: the same, without ``error``.

    """
    t = Path(target)
    with _as_area_error(t, error):
        stage = _beside(t, _mkdir)
    try:
        staged = stage / t.name
        yield staged
        with _as_area_error(t, error):
            _move_into_place(staged, t, stage / f"{t.name}.old")
    finally:
        shutil.rmtree(stage, ignore_errors=True)
