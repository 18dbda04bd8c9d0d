"""An existing folder that cannot be written, for the tests of what a failed write says."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import pytest


@contextlib.contextmanager
def unwritable_folder(parent: Path) -> Iterator[Path]:
    """Yield ``parent/locked``, mode 0500; skip the test where that does not stop writes.

    Root ignores permissions (unless it runs without CAP_DAC_OVERRIDE, e.g. under
    ``setpriv --bounding-set=-all``), and so do some file systems: the folder is probed.
    """
    folder = parent / "locked"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        probe = folder / ".probe"
        try:
            probe.touch()
        except PermissionError:
            pass
        else:
            probe.unlink()
            pytest.skip("writes into a mode 0500 folder succeed here (root ignores permissions)")
        yield folder
    finally:
        folder.chmod(0o700)
