"""Event labels: what made each event of a recording, kept beside it in a sidecar file.

The simulator knows the cause of every event it emits (:data:`LABELS`: a brightness
change of the scene — the signal — or one of the sensor's noise sources), so a
simulated recording can carry the truth against which noise filters are scored
(``evpr-dataset clean --score``).

**Sidecar format.** ``REC.labels.npy`` beside ``REC.mcap``: a NumPy ``.npy`` file
holding one 1-D ``uint8`` array with one label code per event, in the order the
recording stores its events (the order ``RecordingReader.iter_events`` yields them);
the code is the index into :data:`LABELS`::

    0 signal   1 background_activity   2 hot_pixel   3 burst   4 flicker

It is written while the recording is written (:class:`LabelWriter`: the codes go to a
temporary file and the ``.npy`` header is put in front at the end, so memory stays
bounded) and read as a memory map (:func:`read_labels`), so scoring a long recording
holds only the pieces it compares.  Any tool can read it: ``numpy.load(path,
mmap_mode="r")``.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from types import TracebackType

import numpy as np
import numpy.typing as npt

from evpr_dataset.atomic import staged_path
from evpr_dataset.errors import EvprError

LABELS: tuple[str, ...] = ("signal", "background_activity", "hot_pixel", "burst", "flicker")
"""Label names by code (the code is the index)."""
SIGNAL, BACKGROUND_ACTIVITY, HOT_PIXEL, BURST, FLICKER = range(len(LABELS))
NOISE_KINDS: tuple[str, ...] = LABELS[1:]
"""Every label but the signal."""
SUFFIX = ".labels.npy"


class LabelError(EvprError, ValueError):
    """A labels file is missing, malformed or does not match its recording."""


def labels_path(recording: str | os.PathLike[str]) -> Path:
    """Return the sidecar path of a recording: ``drive.mcap`` -> ``drive.labels.npy``."""
    path = Path(recording)
    return path.with_name(path.stem + SUFFIX) if path.suffix == ".mcap" else path.with_name(
        path.name + SUFFIX)


def read_labels(path: str | os.PathLike[str], n_events: int | None = None
                ) -> npt.NDArray[np.uint8]:
    """Map a labels file; check its form, its codes and (given) its length.

    Raises :class:`LabelError` with one line naming the file and what is wrong.
    """
    p = Path(path)
    try:
        labels = np.load(p, mmap_mode="r", allow_pickle=False)
    except FileNotFoundError as exc:
        raise LabelError(f"labels file {p} does not exist; give the REC{SUFFIX} written "
                         "beside the simulated recording") from exc
    except (OSError, ValueError) as exc:
        raise LabelError(f"{p} is not a labels file (a .npy array of uint8 codes): "
                         f"{exc}") from exc
    if not isinstance(labels, np.ndarray) or labels.dtype != np.uint8 or labels.ndim != 1:
        raise LabelError(f"{p} holds {getattr(labels, 'dtype', '?')} "
                         f"{getattr(labels, 'shape', '?')}, not a 1-D uint8 array of labels")
    if n_events is not None and labels.size != n_events:
        raise LabelError(f"{p} labels {labels.size:,} events but the recording holds "
                         f"{n_events:,}; give the labels written with this recording")
    top = _max_code(labels)
    if top >= len(LABELS):
        raise LabelError(f"{p} holds label code {top}; codes are 0..{len(LABELS) - 1} "
                         f"({', '.join(LABELS)})")
    out: npt.NDArray[np.uint8] = labels
    return out


def _max_code(labels: npt.NDArray[np.uint8], piece: int = 1 << 24) -> int:
    """Return the largest code, read a piece at a time (a memory map is never read whole)."""
    top = 0
    for start in range(0, labels.size, piece):
        top = max(top, int(labels[start : start + piece].max()))
    return top


class LabelWriter:
    """Write a labels file piece by piece (bounded memory); it appears when closed.

    Use as a context manager; on an exception nothing is left behind.
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise LabelError(f"{self.path} exists; pass overwrite to replace it")
        self._raw_path = self.path.with_name(f".{self.path.name}.part")
        self._raw = open(self._raw_path, "wb")  # noqa: SIM115 - closed in close()/abort()
        self.count = 0

    def write(self, labels: npt.ArrayLike) -> None:
        """Append the labels of the next events."""
        codes = np.ascontiguousarray(labels, dtype=np.uint8)
        self._raw.write(codes.tobytes())
        self.count += int(codes.size)

    def close(self) -> None:
        """Finish the file: header, then the codes copied from the temporary."""
        self._raw.close()
        try:
            with staged_path(self.path, error=LabelError) as tmp, open(tmp, "wb") as out, \
                    open(self._raw_path, "rb") as raw:
                np.lib.format.write_array_header_1_0(out, {
                    "descr": "|u1", "fortran_order": False, "shape": (self.count,)})
                shutil.copyfileobj(raw, out, 1 << 22)
        finally:
            self._raw_path.unlink(missing_ok=True)

    def abort(self) -> None:
        """Drop what was written."""
        self._raw.close()
        self._raw_path.unlink(missing_ok=True)

    def __enter__(self) -> LabelWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()
