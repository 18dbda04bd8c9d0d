"""The HDF5 cache of the benchmark's expensive steps, resumable after an interruption.

One file per traverse, ``<cache_dir>/<recording stem>-<fingerprint>.h5``, the
fingerprint hashing the recording's size, time span and event count (so an edited
recording gets a new file).  Inside::

    /windows/<window set>                                   the window table
    /images/<method>-<config hash>/<window set>/<places hash>
        images  (n_places, H, W) uint8     window  (n_places,) int64
                (n_places, H, W, 3) RGB in colour mode
        done    (n_places,) bool           attrs: method, config (JSON)
    /descriptors/<method>-<hash>/<window set>/<places hash>/<descriptor>-<hash>
        data    (n_places, d) float32      done    (n_places,) bool

Images are stored as the reference pipeline writes them (uint8, ``floor(255·x)``) and
descriptors are always computed from the stored images, so a resumed run gives exactly
the descriptors of an uninterrupted one.  Rows are written as they are produced and the
file is flushed every few rows; a run stopped by Ctrl-C (or an error) closes the file
cleanly and the next run continues from the rows marked done.  A file left unreadable by
a hard kill is moved aside to ``*.h5.corrupt`` and rebuilt.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError
from evpr_dataset.vpr._common import stable_hash
from evpr_dataset.vpr.windows import WindowSpec, WindowTable

_FLUSH_EVERY = 16
_TABLE_FIELDS = ("start", "stop", "t_first_us", "t_last_us", "lead")
FORMAT_VERSION = 1


def places_hash(place_times_us: npt.NDArray[np.int64]) -> str:
    """Short hash of a place-time array (its values and order)."""
    return stable_hash([int(place_times_us.size), place_times_us.astype("<i8").tobytes().hex()])


class FeatureCache:
    """One traverse's cache file (a context manager).

    Args:
        path: the ``.h5`` file, or None for a cache held in memory only.
        fingerprint: what identifies the traverse; stored and checked on reopening.

    """

    def __init__(self, path: str | os.PathLike[str] | None, fingerprint: dict[str, Any]) -> None:
        self.path = None if path is None else Path(path)
        self.fingerprint = fingerprint
        self._pending = 0
        if self.path is None:
            self._h5 = h5py.File(f"evpr-cache-{id(self)}", "w", driver="core",
                                 backing_store=False)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._h5 = self._open(self.path)
        stored = self._h5.attrs.get("fingerprint")
        text = json.dumps(fingerprint, sort_keys=True)
        if stored is None:
            self._h5.attrs["fingerprint"] = text
            self._h5.attrs["format_version"] = FORMAT_VERSION
        elif stored != text:
            self._h5.close()
            raise EvalError(
                f"cache file {self.path} belongs to another recording ({stored}, not {text}); "
                "delete it or use another cache directory"
            )

    @staticmethod
    def _open(path: Path) -> h5py.File:
        try:
            return h5py.File(path, "a")
        except OSError as exc:
            if not path.exists():
                raise EvalError(f"cannot create cache file {path}: {exc}") from exc
            aside = path.with_name(path.name + ".corrupt")
            os.replace(path, aside)
            warnings.warn(
                f"cache file {path} could not be opened ({exc}); moved it to {aside} and "
                "started a new one", stacklevel=3,
            )
            return h5py.File(path, "a")

    def __enter__(self) -> FeatureCache:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        if self._h5.id.valid:
            self._h5.flush()
            self._h5.close()

    def flush(self) -> None:
        """Write buffered rows to disk."""
        self._h5.flush()
        self._pending = 0

    def _tick(self) -> None:
        self._pending += 1
        if self._pending >= _FLUSH_EVERY:
            self.flush()

    # --- window tables ------------------------------------------------------------------

    def load_table(self, spec: WindowSpec) -> WindowTable | None:
        """Return the stored table of ``spec``, or None."""
        g = self._h5.get(f"windows/{spec.name}")
        if g is None or not g.attrs.get("complete", False):
            return None
        arrays = {k: np.asarray(g[k][...], dtype=np.int64) for k in _TABLE_FIELDS}
        return WindowTable(spec, total_events=int(g.attrs["total_events"]),
                           dropped_events=int(g.attrs["dropped_events"]), **arrays)

    def store_table(self, table: WindowTable) -> None:
        """Store a window table."""
        name = f"windows/{table.spec.name}"
        if name in self._h5:
            del self._h5[name]
        g = self._h5.create_group(name)
        for k in _TABLE_FIELDS:
            g.create_dataset(k, data=getattr(table, k))
        g.attrs["total_events"] = table.total_events
        g.attrs["dropped_events"] = table.dropped_events
        g.attrs["complete"] = True
        self.flush()

    # --- rows of images and descriptors -------------------------------------------------

    def images(
        self, method_key: str, spec: WindowSpec, places: str, n: int, shape: tuple[int, ...],
        attrs: dict[str, Any],
    ) -> Rows:
        """Open the image rows of one traverse × window set × method × config × place set."""
        return self._rows(f"images/{method_key}/{spec.name}/{places}", "images",
                          (n, *shape), np.uint8, attrs)

    def descriptors(
        self, method_key: str, spec: WindowSpec, places: str, descriptor_key: str, n: int,
        dim: int, attrs: dict[str, Any],
    ) -> Rows:
        """Open the descriptor rows of an image set under one descriptor config."""
        return self._rows(f"descriptors/{method_key}/{spec.name}/{places}/{descriptor_key}",
                          "data", (n, dim), np.float32, attrs)

    def _rows(
        self, name: str, field: str, shape: tuple[int, ...], dtype: Any, attrs: dict[str, Any],
    ) -> Rows:
        g = self._h5.get(name)
        if g is not None and (g[field].shape != shape or g[field].dtype != dtype):
            del self._h5[name]  # written by another version: start again
            g = None
        if g is None:
            g = self._h5.create_group(name)
            image = len(shape) >= 3  # (n, H, W) or (n, H, W, 3) images; else (n, d) rows
            chunks = (1, *shape[1:]) if image else (min(max(shape[0], 1), 256), shape[1])
            g.create_dataset(field, shape=shape, dtype=dtype, chunks=chunks if shape[0] else None,
                             compression="gzip" if image else None,
                             compression_opts=1 if image else None)
            g.create_dataset("done", shape=(shape[0],), dtype=bool)
            for k, v in attrs.items():
                g.attrs[k] = json.dumps(v, sort_keys=True) if not isinstance(v, str) else v
        return Rows(self, g, field)


class Rows:
    """Rows of one cached array with their ``done`` mask."""

    def __init__(self, cache: FeatureCache, group: h5py.Group, field: str) -> None:
        self._cache = cache
        self._group = group
        self._data = group[field]
        self._done = group["done"]

    @property
    def done(self) -> npt.NDArray[np.bool_]:
        """Which rows are written."""
        return np.asarray(self._done[...], dtype=bool)

    @property
    def complete(self) -> bool:
        """Whether every row is written."""
        return bool(self.done.all())

    def write(self, index: int | npt.NDArray[np.int64], values: npt.NDArray[Any]) -> None:
        """Write row(s) ``index`` and mark them done."""
        idx = np.atleast_1d(np.asarray(index, dtype=np.int64))
        vals = np.asarray(values).reshape(idx.size, *self._data.shape[1:])
        order = np.argsort(idx, kind="stable")
        idx, vals = idx[order], vals[order]
        if idx.size and idx[-1] - idx[0] == idx.size - 1 and np.all(np.diff(idx) == 1):
            self._data[int(idx[0]):int(idx[-1]) + 1] = vals  # one contiguous block
        elif idx.size and np.all(np.diff(idx) > 0):
            self._data[idx.tolist()] = vals  # one selection of increasing rows
        else:  # repeated rows: the last value written wins, as before
            for i, v in zip(idx.tolist(), vals, strict=True):
                self._data[i] = v
        done = self._done[...]
        done[idx] = True
        self._done[...] = done
        self._cache._tick()

    def set_column(self, name: str, values: npt.NDArray[Any]) -> None:
        """Store a per-row side array (e.g. the window index of each place)."""
        if name in self._group:
            del self._group[name]
        self._group.create_dataset(name, data=values)

    def read(self, index: slice | npt.NDArray[np.int64] | None = None) -> npt.NDArray[Any]:
        """Rows (all, a slice, or sorted indices)."""
        if index is None:
            return np.asarray(self._data[...])
        return np.asarray(self._data[index])
