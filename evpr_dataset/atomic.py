"""Replacing a file in one step, with the permissions any other new file gets.

A file written in place is half-written while it is being written; readers (and a crash)
see that.  :func:`atomic_write_text` writes a temporary file beside the target and
renames it over the target, so readers see the old file or the new one.

The temporary file is created by :func:`create_beside` with mode 0666 and the kernel
applies the umask (and a folder's default ACL), as for any file ``open`` creates.
``tempfile.mkstemp`` would create it 0600, and the rename would carry that mode to the
result: a report nobody else in the group can read.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path

_TRIES = 100


def create_beside(target: str | os.PathLike[str]) -> tuple[int, Path]:
    """Create a new, empty, hidden file in ``target``'s folder; return its descriptor and path.

    The name is ``.<target name>.<random>.tmp``; the mode is what the umask leaves of 0666.

    Raises:
        OSError: the folder does not exist or cannot be written.

    """
    t = Path(target)
    folder = t.parent if str(t.parent) else Path(".")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(_TRIES):
        tmp = folder / f".{t.name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue  # another writer picked the same name; draw again
    raise FileExistsError(f"no unused temporary name for {t} in {_TRIES} tries")


def atomic_write_text(path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8",
                      newline: str | None = None) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename; return the path.

    The text is flushed to disk before the rename, so after a crash ``path`` holds the
    old text or the new one.  ``newline`` is as for :func:`open` (``""``: written as is).

    Raises:
        OSError: the folder does not exist or cannot be written (``path`` is untouched
            and no temporary file is left behind).

    """
    target = Path(path)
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
