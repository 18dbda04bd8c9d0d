"""A small reader of MATLAB v7.3 MAT-files (HDF5), enough for MatConvNet networks.

MATLAB's ``save -v7.3`` writes HDF5 behind a 512-byte text header.  Each variable is a
dataset or group whose ``MATLAB_class`` attribute names its MATLAB type:

* numeric and ``logical`` arrays are datasets stored in column-major order, so HDF5
  shows the dimensions reversed; they are returned with the axes put back (MATLAB's
  ``a(i, j, k)`` is ``out[i, j, k]``);
* ``char`` is uint16 code units; ``cell`` a dataset of object references (into
  ``#refs#``); a scalar ``struct`` a group with one member per field; an empty value has
  ``MATLAB_empty`` set and stores its dimensions as data;
* class objects (``classdef``; ``MATLAB_object_decode`` = 3) are a uint32 handle into the
  MCOS subsystem ``#subsystem#/MCOS``, whose property values are a ``FileWrapper__`` cell
  array; they are returned as :class:`MatObject` (class name only), and
  :func:`read_mat73_subsystem` returns the subsystem's cells decoded as values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

HEADER_LEN = 512


@dataclass(frozen=True)
class MatObject:
    """A MATLAB class object whose properties live in the MCOS subsystem."""

    class_name: str


def _attr_text(obj: Any, name: str) -> str:
    value = obj.attrs.get(name)
    if value is None:
        return ""
    if isinstance(value, bytes | np.bytes_):
        return value.decode("ascii", "replace")
    return str(value)


def _decode(h5: Any, obj: Any, depth: int = 0) -> Any:
    import h5py

    if depth > 32:
        raise ValueError("MAT-file nesting deeper than 32 levels")
    cls = _attr_text(obj, "MATLAB_class")
    if isinstance(obj, h5py.Group):
        # a scalar struct (a struct array stores references per field; not needed here)
        return {k: _decode(h5, obj[k], depth + 1) for k in obj if not k.startswith("#")}
    if int(obj.attrs.get("MATLAB_object_decode", 0)) == 3 and cls not in ("", "cell"):
        return MatObject(cls)
    if int(obj.attrs.get("MATLAB_empty", 0)):
        dims = tuple(int(d) for d in np.asarray(obj[()]).reshape(-1))[::-1]
        return np.zeros(dims or (0,), dtype=np.float64)
    data = obj[()]
    if cls == "cell" or obj.dtype == h5py.ref_dtype:
        refs = np.asarray(data).T
        out = np.empty(refs.shape, dtype=object)
        for idx in np.ndindex(refs.shape):
            out[idx] = _decode(h5, h5[refs[idx]], depth + 1)
        return out
    arr = np.asarray(data).T
    if cls == "char":
        return "".join(chr(c) for c in arr.T.reshape(-1))
    if cls == "logical":
        return arr.astype(bool)
    return arr


def is_mat73(path: str | Path) -> bool:
    """Whether ``path`` is a MATLAB v7.3 (HDF5) MAT-file."""
    with open(path, "rb") as f:
        head = f.read(HEADER_LEN + 8)
    return head.startswith(b"MATLAB 7.3 MAT-file") or head[HEADER_LEN:].startswith(
        b"\x89HDF\r\n\x1a\n")


def read_mat73(path: str | Path, name: str) -> Any:
    """Return variable ``name`` of a v7.3 MAT-file, decoded.

    Structs become dicts, cells object arrays, class objects :class:`MatObject`.

    Raises:
        KeyError: no such variable.
        OSError: not an HDF5 file.

    """
    import h5py

    with h5py.File(path, "r") as h5:
        return _decode(h5, h5[name])


def read_mat73_subsystem(path: str | Path) -> list[Any]:
    """Return the decoded cells of the MCOS subsystem (``#subsystem#/MCOS``), or ``[]``.

    The first cell is MATLAB's undocumented object metadata (uint8); the others hold the
    objects' property values.
    """
    import h5py

    with h5py.File(path, "r") as h5:
        node = h5.get("#subsystem#/MCOS")
        if node is None or not isinstance(node, h5py.Dataset) or node.dtype != h5py.ref_dtype:
            return []
        return [_decode(h5, h5[ref], 1) for ref in np.asarray(node[()]).T.reshape(-1)]
