"""Downloading one file over HTTP(S): resumable, its md5 computed as the bytes arrive.

The file is written as ``NAME.part`` beside its final place.  A part left by an earlier
run is hashed and continued with an HTTP ``Range: bytes=N-`` request; a server that
ignores the range (it answers 200 with the whole file) is read from the start again, and
one that answers 416 (range not satisfiable) to a part that is already whole ends the
transfer.  The part becomes ``NAME`` by one rename, and only once its md5 matches the
published one: a file under the final name is always a verified one (or one with no
published checksum).  A part whose md5 does not match is renamed ``NAME.bad`` and the
error says so; a rerun then downloads afresh.

A connection that drops mid-transfer (or a server error 5xx) is retried a few times,
each time resuming where the part ends; if it keeps failing the part is kept and the
error says that a rerun resumes it.  Free disk space is checked against the length the
server announces before the first byte is written and again every
:data:`DISK_CHECK_BYTES` while writing, and a full disk (``ENOSPC``) is one clear line.
Only the standard library is used (``urllib``).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import http.client
import os
import re
import shutil
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from evpr_dataset._version import __version__
from evpr_dataset.errors import EvprError
from evpr_dataset.progress import Progress

CHUNK_BYTES = 1 << 20
"""Bytes read from the connection (and from a part being hashed) at a time."""
DISK_CHECK_BYTES = 256 << 20
"""Bytes written between two checks of the free disk space."""
USER_AGENT = f"evpr-dataset/{__version__} (python urllib)"
_RETRY_STATUS = frozenset({408, 429, 500, 502, 503, 504})
_CONTENT_RANGE = re.compile(r"bytes\s+(?:(\d+)-(\d+)|\*)/(\d+|\*)", re.IGNORECASE)


class DownloadError(EvprError):
    """A dataset file cannot be downloaded, copied or verified."""


class _RetryError(Exception):
    """A transient failure (dropped connection, timeout, 5xx): resume and try again."""


@dataclass(frozen=True)
class Downloaded:
    """A finished transfer: the final file, its size and md5, and where it resumed from."""

    path: Path
    size: int
    md5: str
    resumed_from: int


def part_path(final: Path) -> Path:
    """Where ``final`` is written while it is downloaded: ``NAME.part`` beside it."""
    return final.with_name(final.name + ".part")


def bad_path(final: Path) -> Path:
    """Where a download whose md5 did not match is kept: ``NAME.bad`` beside it."""
    return final.with_name(final.name + ".bad")


def size_text(n: float) -> str:
    """Format a byte count for people: ``1.93 GB``, ``395 kB``, ``12 B`` (SI units)."""
    for factor, unit in ((1e12, "TB"), (1e9, "GB"), (1e6, "MB"), (1e3, "kB")):
        if abs(n) >= factor:
            return f"{n / factor:.3g} {unit}"
    return f"{n:.0f} B"


def hash_stream(fh: IO[bytes], digest: Any, *, bar: Progress | None = None) -> int:
    """Feed the rest of ``fh`` into ``digest``; return the number of bytes read."""
    n = 0
    while block := fh.read(CHUNK_BYTES):
        digest.update(block)
        n += len(block)
        if bar is not None:
            bar.update(len(block))
    return n


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[IO[bytes]]:
    """Open ``path`` for reading and appending, holding an exclusive lock on it."""
    try:
        fh = open(path, "a+b")  # noqa: SIM115 (closed below, after the lock)
    except OSError as exc:
        raise DownloadError(file_write_problem(path, exc)) from None
    try:
        try:
            import fcntl
        except ImportError:  # not on POSIX: no lock, two fetches must not share a folder
            pass
        else:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise DownloadError(
                    f"{path} is being written by another download (another fetch into "
                    f"{path.parent} is running); wait for it to finish") from None
        yield fh
    finally:
        fh.close()


def file_write_problem(path: Path, exc: OSError) -> str:
    """One line saying why ``path`` could not be written (a full disk: the part is kept)."""
    if exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
        kept = ": the part is kept and a rerun resumes it" if path.suffix == ".part" else ""
        return (f"the disk is full while writing {path}; free some space (or fetch into "
                f"another folder) and run again{kept}")
    from evpr_dataset.atomic import write_problem

    return write_problem(path, exc)


def _content_range(value: str | None) -> tuple[int | None, int | None]:
    """``(first byte, total size)`` of a ``Content-Range`` header (``None`` where unknown)."""
    m = _CONTENT_RANGE.match(value.strip()) if value else None
    if m is None:
        return None, None
    first = int(m.group(1)) if m.group(1) is not None else None
    total = int(m.group(3)) if m.group(3) != "*" else None
    return first, total


def _length(value: str | None) -> int | None:
    try:
        return int(value) if value is not None else None
    except ValueError:
        return None


class _Transfer:
    """One file's download into its part (see the module notes)."""

    def __init__(self, url: str, final: Path, fh: IO[bytes], *, timeout_s: float,
                 show_progress: bool) -> None:
        self.url = url
        self.final = final
        self.part = part_path(final)
        self.fh = fh
        self.timeout_s = timeout_s
        self.show_progress = show_progress
        self.digest: Any = hashlib.md5(usedforsecurity=False)
        self.have = 0
        self.total: int | None = None
        self.bar: Progress | None = None

    def hash_part(self) -> int:
        """Hash what an earlier run left in the part; return its size."""
        size = os.fstat(self.fh.fileno()).st_size
        if size:
            self.fh.seek(0)
            with Progress(f"checking {self.part.name}", total=size, unit="B", unit_scale=True,
                          enabled=self.show_progress) as bar:
                self.have = hash_stream(self.fh, self.digest, bar=bar)
        return self.have

    def restart(self) -> None:
        """Throw away the part (the server sends the file from its start)."""
        self.fh.seek(0)
        self.fh.truncate()
        self.digest = hashlib.md5(usedforsecurity=False)
        self.have = 0
        if self.bar is not None:
            self.bar.update_to(0)

    def request(self) -> bool:
        """Ask for the bytes the part lacks and write them; False: ask again at once."""
        headers = {"User-Agent": USER_AGENT, "Accept-Encoding": "identity"}
        if self.have:
            headers["Range"] = f"bytes={self.have}-"
        req = urllib.request.Request(self.url, headers=headers)
        try:
            resp = urllib.request.urlopen(req, timeout=self.timeout_s)
        except urllib.error.HTTPError as exc:
            with exc:
                return self._refused(exc)
        except (OSError, http.client.HTTPException) as exc:  # refused, DNS, timeout, TLS
            reason = getattr(exc, "reason", None) or exc
            raise _RetryError(f"cannot connect ({reason})") from None
        with resp:
            status = int(resp.status)
            if status == 206:
                first, total = _content_range(resp.headers.get("Content-Range"))
                if first != self.have:  # not the range asked for: take the whole file
                    self.restart()
                    return False
            elif status == 200:
                total = None
                if self.have:  # the server ignored the range: it sends the whole file
                    self.restart()
            else:
                raise DownloadError(f"{self.url}: unexpected HTTP status {status} "
                                    f"{resp.reason}; check the address (--base-url)")
            length = _length(resp.headers.get("Content-Length"))
            if length is not None:
                total = self.have + length
            self.total = total
            self._check_space(length)
            self._receive(resp, length)
        return True

    def _refused(self, exc: urllib.error.HTTPError) -> bool:
        """Handle an HTTP error status; True when the part is already the whole file."""
        if exc.code == 416 and self.have:
            _, total = _content_range(exc.headers.get("Content-Range"))
            if total == self.have:
                self.total = total
                return True
            self.restart()  # the part is longer than the file, or the size is unknown
            return False
        if exc.code in _RETRY_STATUS:
            raise _RetryError(f"HTTP {exc.code} {exc.reason}")
        if exc.code == 404:
            hint = ("the file is not at this address; check --base-url (a mirror must "
                    "hold the dataset's files under their published names)")
        elif exc.code in (401, 403):
            hint = "the server refuses access; check the address or download it by hand"
        else:
            hint = "check the address (--base-url) or try again later"
        raise DownloadError(f"{self.url}: HTTP {exc.code} {exc.reason}; {hint}") from None

    def _check_space(self, needed: int | None) -> None:
        if needed is None:
            return
        free = shutil.disk_usage(self.part.parent).free
        if free < needed:
            raise DownloadError(
                f"not enough disk space for {self.final.name}: it needs {size_text(needed)} "
                f"more, {self.part.parent} has {size_text(free)} free; free some space or "
                "fetch into another folder"
                + (" (the part is kept and a rerun resumes it)" if self.have else ""))

    def _write(self, block: bytes) -> None:
        try:
            self.fh.write(block)
        except OSError as exc:
            raise DownloadError(file_write_problem(self.part, exc)) from None

    def _receive(self, resp: Any, length: int | None) -> None:
        if self.bar is None:
            self.bar = Progress(f"fetch {self.final.name}", total=self.total, unit="B",
                                unit_scale=True, enabled=self.show_progress)
            self.bar.update_to(self.have)
        got = 0
        next_check = DISK_CHECK_BYTES
        while True:
            try:
                block = resp.read(CHUNK_BYTES)
            except (OSError, http.client.HTTPException) as exc:
                self._flush()
                raise _RetryError(f"the connection dropped ({exc or type(exc).__name__})") from None
            if not block:
                break
            self._write(block)
            self.digest.update(block)
            self.have += len(block)
            got += len(block)
            self.bar.update(len(block))
            if got >= next_check:
                next_check += DISK_CHECK_BYTES
                self._flush()
                self._check_space(None if length is None else length - got)
        self._flush()
        if length is not None and got < length:
            raise _RetryError(f"the connection closed after {got} of {length} bytes")

    def _flush(self) -> None:
        try:
            self.fh.flush()
        except OSError as exc:
            raise DownloadError(file_write_problem(self.part, exc)) from None

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _fetch_into(job: _Transfer, url: str, *, retries: int, retry_wait_s: float) -> int:
    """Fill the part, resuming after transient failures; return where it resumed from."""
    resumed_from = job.hash_part()
    failures = 0
    while True:
        try:
            if job.request():
                break
        except _RetryError as exc:
            failures += 1
            if failures > retries:
                kept = (f"the part {job.part} ({size_text(job.have)}) is kept and a rerun "
                        "resumes it" if job.have else "nothing was kept")
                times = f"{failures} time{'s' if failures != 1 else ''}"
                raise DownloadError(f"{url}: {exc} (tried {times}); {kept}; check the "
                                    "network and run the command again") from None
            time.sleep(retry_wait_s * failures)
    try:
        os.fsync(job.fh.fileno())
    except OSError as exc:
        raise DownloadError(file_write_problem(job.part, exc)) from None
    return resumed_from


def download(url: str, final: Path, *, md5: str | None, md5_source: str = "the catalog",
             timeout_s: float = 60.0, retries: int = 3, retry_wait_s: float = 2.0,
             show_progress: bool = False) -> Downloaded:
    """Download ``url`` to ``final`` through ``final.part`` (see the module notes).

    Args:
        url: an ``http://`` or ``https://`` address.
        final: the file to write; its folder must exist.
        md5: the published md5 (hex); ``None``: none was published, the file is taken
            as it comes.
        md5_source: where ``md5`` was published, for the error on a mismatch.
        timeout_s: seconds a connection may stay silent before it counts as dropped.
        retries: how many times a dropped connection (or a 5xx answer) is resumed
            before giving up.
        retry_wait_s: seconds before the first retry (twice that before the second ...).
        show_progress: a progress bar over the bytes.

    Raises:
        DownloadError: an HTTP error status, a connection that kept dropping (the part
            is kept), too little disk space, or an md5 mismatch (the file is kept as
            ``NAME.bad``, never as ``NAME``).

    """
    part = part_path(final)
    with _locked(part) as fh:
        job = _Transfer(url, final, fh, timeout_s=timeout_s, show_progress=show_progress)
        try:
            resumed_from = _fetch_into(job, url, retries=retries, retry_wait_s=retry_wait_s)
        except BaseException:
            if job.have == 0:  # nothing received: leave no empty part behind
                with contextlib.suppress(OSError):
                    part.unlink()
            raise
        finally:
            job.close()
        got = job.digest.hexdigest()
        size = job.have
        if md5 is not None and got != md5.lower():
            bad = bad_path(final)
            os.replace(part, bad)
            raise DownloadError(
                f"{final.name}: md5 {got} does not match the published {md5} "
                f"({md5_source}); the download is kept as {bad}, not as {final.name}; "
                "delete it and run again to download it afresh (if it fails again, the "
                "server holds another version of the file)")
        os.replace(part, final)
    return Downloaded(path=final, size=size, md5=got, resumed_from=resumed_from)
