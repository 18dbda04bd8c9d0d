"""``dataset fetch``: a catalog's files into a folder, downloaded or taken from the user's.

For each traverse asked for, the files its catalog entry names (the bag, the NMEA log, the
hot-pixel list; :meth:`~evpr_dataset.datasets.TraverseEntry.files`) are made present in
the folder, each under its published name and checked against its published md5:

* a file already there is hashed once and skipped when it matches; its md5 is kept in a
  small sidecar (:data:`MD5_CACHE`, keyed by size and modification time), so a second run
  does not read 90 GB again.  A file there whose md5 does not match is refused, not
  replaced: it is the user's, and the error says how to get it out of the way;
* otherwise it is downloaded (:func:`evpr_dataset.datasets.transfer.download`: resumable,
  md5 computed on the fly, renamed into place only when it matches);
* or, with ``from_dir``, taken from a folder the user already has: hard-linked when both
  folders are on one file system, else copied, and in both cases hashed and renamed into
  place only when it matches.  A file missing there is an error, not a download.

Files with no published md5 (the hot-pixel lists) are taken as they are and reported as
not verified.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from evpr_dataset.atomic import atomic_write_text
from evpr_dataset.datasets.catalog import Catalog, DatasetFile
from evpr_dataset.datasets.transfer import (
    DownloadError,
    download,
    file_write_problem,
    hash_stream,
    size_text,
)
from evpr_dataset.progress import Progress

MD5_CACHE = ".evpr-dataset-md5.json"
"""The sidecar, in the fetched folder, of md5 sums already computed (by size and mtime)."""
NOT_VERIFIED = "not verified (no published checksum)"


@dataclass(frozen=True)
class FetchedFile:
    """A file ``fetch_dataset`` made present, and how.

    ``how`` is ``"downloaded"``, ``"resumed"`` (a part left by an earlier run was
    continued), ``"present"`` (it was there and matched), ``"linked"`` or ``"copied"``
    (from ``from_dir``).
    """

    traverse: str
    role: str
    path: Path
    size: int
    md5: str
    published_md5: str | None
    how: str

    @property
    def verified(self) -> bool:
        """True when the file's md5 equals a published one (False: none was published)."""
        return self.published_md5 is not None

    @property
    def status(self) -> str:
        """``"verified (md5)"`` or ``"not verified (no published checksum)"``."""
        return "verified (md5)" if self.verified else NOT_VERIFIED

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready view."""
        return {"traverse": self.traverse, "role": self.role, "path": str(self.path),
                "size": self.size, "md5": self.md5, "published_md5": self.published_md5,
                "verified": self.verified, "how": self.how}


class Md5Cache:
    """md5 sums of the files in one folder, remembered by size and mtime (:data:`MD5_CACHE`).

    A file whose size or modification time changed is hashed again.  The sidecar is a
    convenience: one that cannot be read is ignored, one that cannot be written is not
    an error (the next run hashes again).
    """

    def __init__(self, folder: Path) -> None:
        self.path = folder / MD5_CACHE
        self.entries: dict[str, dict[str, Any]] = {}
        with contextlib.suppress(OSError, ValueError):
            raw = json.loads(self.path.read_text("utf-8"))
            if isinstance(raw, dict):
                self.entries = {str(k): v for k, v in raw.items() if isinstance(v, dict)}

    @staticmethod
    def _key(path: Path) -> dict[str, int]:
        st = path.stat()
        return {"size": st.st_size, "mtime_ns": st.st_mtime_ns}

    def get(self, path: Path) -> str | None:
        """Return the remembered md5 of ``path`` if its size and mtime are unchanged."""
        entry = self.entries.get(path.name)
        if entry is None or {k: entry.get(k) for k in ("size", "mtime_ns")} != self._key(path):
            return None
        md5 = entry.get("md5")
        return md5 if isinstance(md5, str) else None

    def put(self, path: Path, md5: str) -> None:
        """Remember ``md5`` for ``path`` as it is now, and save the sidecar."""
        self.entries[path.name] = {**self._key(path), "md5": md5}
        with contextlib.suppress(OSError):
            atomic_write_text(self.path, json.dumps(self.entries, indent=1, sort_keys=True))


def _hash_file(path: Path, show_progress: bool) -> str:
    digest = hashlib.md5(usedforsecurity=False)
    try:
        with open(path, "rb") as fh, Progress(
                f"checking {path.name}", total=path.stat().st_size, unit="B", unit_scale=True,
                enabled=show_progress) as bar:
            hash_stream(fh, digest, bar=bar)
    except OSError as exc:
        raise DownloadError(f"cannot read {path}: {exc.strerror or exc}") from None
    return str(digest.hexdigest())


def _tmp_beside(final: Path) -> Path:
    tmp = final.with_name(f".{final.name}.from.tmp")
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()  # left by an interrupted run: never a user's file (hidden, ours)
    return tmp


def _copy_hashing(src: Path, dst: Path, show_progress: bool) -> str:
    digest = hashlib.md5(usedforsecurity=False)
    size = src.stat().st_size
    free = shutil.disk_usage(dst.parent).free
    if free < size:
        raise DownloadError(
            f"not enough disk space to copy {src.name}: it needs {size_text(size)}, "
            f"{dst.parent} has {size_text(free)} free; free some space, fetch into another "
            "folder, or into one on the same file system as --from (files are then "
            "hard-linked, which takes no space)")
    with open(src, "rb") as fi, open(dst, "wb") as fo, Progress(
            f"copying {src.name}", total=size, unit="B", unit_scale=True,
            enabled=show_progress) as bar:
        while block := fi.read(1 << 20):
            try:
                fo.write(block)
            except OSError as exc:
                raise DownloadError(file_write_problem(dst, exc)) from None
            digest.update(block)
            bar.update(len(block))
        fo.flush()
        os.fsync(fo.fileno())
    return str(digest.hexdigest())


def _take_from(src: Path, final: Path, file: DatasetFile, md5_source: str,
               show_progress: bool) -> tuple[str, str]:
    """Hard-link (else copy) ``src`` to ``final`` once its md5 matches; ``(md5, how)``."""
    tmp = _tmp_beside(final)
    try:
        try:
            os.link(src, tmp)
        except OSError:  # another file system, or links not allowed: copy
            how = "copied"
            try:
                got = _copy_hashing(src, tmp, show_progress)
            except OSError as exc:
                raise DownloadError(f"cannot copy {src} to {final.parent}: "
                                    f"{exc.strerror or exc}") from None
        else:
            how = "linked"
            got = _hash_file(tmp, show_progress)
        if file.md5 is not None and got != file.md5.lower():
            raise DownloadError(
                f"{src}: md5 {got} does not match the published {file.md5} ({md5_source}); "
                "it is not the published file or it is damaged; replace it, or fetch "
                "without --from to download it (nothing was written)")
        os.replace(tmp, final)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    return got, how


def _present(final: Path, file: DatasetFile, cache: Md5Cache, md5_source: str,
             show_progress: bool) -> str | None:
    """Return the md5 of ``final`` when it is there and matches; None when it is not."""
    if not final.exists():
        return None
    if not final.is_file():
        raise DownloadError(f"{final} is not a file; move it away and run again")
    got = cache.get(final) or _hash_file(final, show_progress)
    if file.md5 is not None and got != file.md5.lower():
        raise DownloadError(
            f"{final} is there but its md5 {got} does not match the published {file.md5} "
            f"({md5_source}); it was changed or is another version: move it away (or "
            "delete it) and run again to fetch it")
    cache.put(final, got)
    return got


def check_base_url(url: str) -> str:
    """Return ``url`` if it is an ``http(s)://host/...`` address, else raise DownloadError."""
    parsed = urlparse(url)
    if parsed.scheme not in ("http", "https") or not parsed.netloc:
        raise DownloadError(f"{url!r} is not an http:// or https:// address; give the "
                            "folder URL of a mirror, e.g. https://example.org/brisbane/")
    return url


def _wanted(catalog: Catalog, traverses: Sequence[str] | None
            ) -> list[tuple[str, str, DatasetFile]]:
    names = list(catalog.traverses) if not traverses else list(dict.fromkeys(traverses))
    entries = [catalog.traverse(n) for n in names]  # an unknown name: CatalogError first
    seen: set[str] = set()
    out = []
    for entry in entries:
        for role, file in zip(("bag", "nmea", "hot_pixels"), entry.files(), strict=True):
            if file.name not in seen:
                seen.add(file.name)
                out.append((entry.name, role, file))
    return out


def _prepare_folder(dest: Path) -> None:
    if dest.exists() and not dest.is_dir():
        raise DownloadError(f"{dest} is a file, not a folder; choose another folder")
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DownloadError(f"cannot create the folder {dest}: {exc.strerror or exc}; "
                            "choose a folder you may write to") from None


def fetch_dataset(
    catalog: Catalog, dest: str | os.PathLike[str], *, traverses: Sequence[str] | None = None,
    base_url: str | None = None, from_dir: str | os.PathLike[str] | None = None,
    timeout_s: float = 60.0, retries: int = 3, retry_wait_s: float = 2.0,
    show_progress: bool = False,
) -> list[FetchedFile]:
    """Make the files of ``traverses`` (default: all) present and verified in ``dest``.

    Args:
        catalog: the dataset's catalog (:func:`~evpr_dataset.datasets.load_catalog`).
        dest: the folder to fill (created if missing).
        traverses: names of traverses; ``None`` or empty: every traverse of the catalog.
        base_url: download from this folder URL (a mirror) instead of the catalog's.
        from_dir: take the files from this folder instead of downloading them.
        timeout_s: seconds a connection may stay silent before it counts as dropped.
        retries: times a dropped connection (or a 5xx answer) is resumed before giving up.
        retry_wait_s: seconds before the first retry (twice that before the second ...).
        show_progress: progress bars over bytes (downloads, hashing, copies).

    Returns:
        One :class:`FetchedFile` per file, in catalog order.

    Raises:
        CatalogError: a traverse is not in the catalog (the error names the valid ones).
        DownloadError: a file cannot be downloaded, taken from ``from_dir`` or verified;
            the files finished before it stay, verified, and a rerun skips them.

    """
    wanted = _wanted(catalog, traverses)
    if base_url is not None:
        check_base_url(base_url)
    source_dir = None if from_dir is None else Path(from_dir)
    if source_dir is not None and not source_dir.is_dir():
        raise DownloadError(f"--from {source_dir} is not a folder; give the folder that "
                            "holds the dataset's files")
    folder = Path(dest)
    _prepare_folder(folder)
    cache = Md5Cache(folder)
    md5_source = catalog.checksum_source or catalog.source
    done = []
    for traverse, role, file in wanted:
        final = folder / file.name
        got = _present(final, file, cache, md5_source, show_progress)
        how = "present"
        if got is None and source_dir is not None:
            src = source_dir / file.name
            if not src.is_file():
                raise DownloadError(
                    f"{file.name} ({traverse}'s {role.replace('_', '-')} file) is not in "
                    f"{source_dir}; put it there, or fetch without --from to download it")
            got, how = _take_from(src, final, file, md5_source, show_progress)
        elif got is None:
            url = catalog.url(file, base_url)
            result = download(url, final, md5=file.md5, md5_source=md5_source,
                              timeout_s=timeout_s, retries=retries,
                              retry_wait_s=retry_wait_s, show_progress=show_progress)
            got = result.md5
            how = "resumed" if result.resumed_from else "downloaded"
        if how != "present":
            cache.put(final, got)
        done.append(FetchedFile(traverse=traverse, role=role, path=final,
                                size=final.stat().st_size, md5=got,
                                published_md5=file.md5, how=how))
    return done
