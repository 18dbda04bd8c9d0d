"""Read TensorFlow 1 checkpoints (tensor bundles, ``tf.train.Saver`` V2) without TensorFlow.

A checkpoint ``NAME`` is two files (``tensorflow/core/util/tensor_bundle``):

* ``NAME.index`` — an immutable sorted table in LevelDB's format: data blocks of
  prefix-compressed ``(key, value)`` entries with restart points, an index block whose
  values are the data blocks' handles (offset, size as varints), a metaindex block and a
  48-byte footer (the two handles, padding, then the magic number ``0xdb4775248b80fb57``).
  Each block is followed by a compression byte (0 = none, as TensorFlow writes the index)
  and the masked CRC-32C of the block and that byte.  The entry with the empty key is a
  ``BundleHeaderProto`` (``num_shards`` = 1, ``endianness`` = 2); every other key is a
  variable's name and its value a ``BundleEntryProto``: ``dtype`` = 1, ``shape`` = 2
  (``TensorShapeProto``: repeated ``dim`` = 2 with ``size`` = 1), ``shard_id`` = 3,
  ``offset`` = 4, ``size`` = 5, ``crc32c`` = 6 (fixed32, masked), ``slices`` = 7.
* ``NAME.data-00000-of-00001`` — the tensors' raw bytes, in the header's byte order.

Only what a checkpoint of plain dense tensors needs is read: numeric dtypes, one or more
shards, the CRC-32C of every tensor checked.  Partitioned (sliced) variables and string
tensors are refused by name.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import numpy.typing as npt

from evpr_dataset.vpr.torchfile import WeightsError

TABLE_MAGIC = 0xDB4775248B80FB57
FOOTER_LEN = 48
BLOCK_TRAILER_LEN = 5
CRC_MASK_DELTA = 0xA282EAD8
CRC_PIECE = 1 << 24

DTYPES: dict[int, str] = {1: "f4", 2: "f8", 3: "i4", 4: "u1", 5: "i2", 6: "i1", 9: "i8",
                          10: "?", 17: "u2", 19: "f2", 22: "u4", 23: "u8"}
"""TensorFlow ``DataType`` enum → numpy dtype (without byte order)."""

_DATA_RE = re.compile(r"^(?P<prefix>.+)\.data-\d{5}-of-\d{5}$")


class CheckpointError(WeightsError):
    """A TensorFlow checkpoint is unreadable, damaged or incomplete."""


# --- CRC-32C (Castagnoli), vectorised -----------------------------------------------------

_POLY = 0x82F63B78  # reflected


@lru_cache(maxsize=1)
def _crc_table() -> npt.NDArray[np.uint32]:
    t = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        t = np.where(t & 1, (t >> 1) ^ np.uint32(_POLY), t >> 1).astype(np.uint32)
    return t


def _zeros_operator(n_bytes: int) -> list[int]:
    """Return the linear map "run the register over ``n_bytes`` zero bytes", as 32 column images."""
    table = _crc_table()
    one = [int(table[(1 << b) & 0xFF]) ^ ((1 << b) >> 8) for b in range(32)]

    def apply(op: list[int], v: int) -> int:
        out = 0
        for b in range(32):
            if v >> b & 1:
                out ^= op[b]
        return out

    result = [1 << b for b in range(32)]  # identity
    power = one
    while n_bytes:
        if n_bytes & 1:
            result = [apply(power, c) for c in result]
        power = [apply(power, c) for c in power]
        n_bytes >>= 1
    return result


def _byte_tables(op: list[int]) -> npt.NDArray[np.uint32]:
    """``(4, 256)`` tables so that ``op(c)`` is the XOR of one lookup per byte of ``c``."""
    tables = np.zeros((4, 256), dtype=np.uint32)
    values = np.arange(256)
    for k in range(4):
        for bit in range(8):
            tables[k, (values >> bit & 1).astype(bool)] ^= np.uint32(op[8 * k + bit])
    return tables


@lru_cache(maxsize=64)
def _shift_tables(span: int) -> npt.NDArray[np.uint32]:
    return _byte_tables(_zeros_operator(span))


def _apply_tables(tables: npt.NDArray[np.uint32], c: npt.NDArray[np.uint32]
                  ) -> npt.NDArray[np.uint32]:
    out: npt.NDArray[np.uint32] = (tables[0, c & 0xFF] ^ tables[1, (c >> 8) & 0xFF]
                                   ^ tables[2, (c >> 16) & 0xFF] ^ tables[3, c >> 24])
    return out


def _crc_serial(register: int, data: bytes) -> int:
    table = _crc_table()
    for b in data:
        register = int(table[(register ^ b) & 0xFF]) ^ (register >> 8)
    return register


def _crc_update(register: int, data: npt.NDArray[np.uint8], lane: int = 1024) -> int:
    """Run the CRC register over ``data``.

    Lanes of ``lane`` bytes run in parallel, then are combined pairwise with the zero-run
    operators (the register is linear over GF(2)).
    """
    n_lanes = len(data) // lane
    if n_lanes < 2:
        return _crc_serial(register, data.tobytes())
    table = _crc_table()
    lanes = np.ascontiguousarray(data[:n_lanes * lane].reshape(n_lanes, lane).T)
    width = 1 << (n_lanes - 1).bit_length()
    regs = np.zeros(width, dtype=np.uint32)
    first = width - n_lanes  # zero lanes in front: a zero register over zeros stays zero
    regs[first] = register
    live = regs[first:]
    idx = np.empty(n_lanes, dtype=np.uint32)
    for j in range(lane):
        np.bitwise_xor(live, lanes[j], out=idx)
        np.bitwise_and(idx, 0xFF, out=idx)
        np.right_shift(live, 8, out=live)
        np.bitwise_xor(live, table.take(idx), out=live)
    span = lane
    while len(regs) > 1:
        shifted = _apply_tables(_shift_tables(span), regs[0::2])
        regs = shifted ^ regs[1::2]
        span *= 2
    return _crc_serial(int(regs[0]), data[n_lanes * lane:].tobytes())


def crc32c(data: bytes | npt.NDArray[np.uint8]) -> int:
    """CRC-32C (Castagnoli) of ``data``; ``crc32c(b"123456789") == 0xE3069283``."""
    arr = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes) else data
    flat = np.ascontiguousarray(arr).reshape(-1)
    register = 0xFFFFFFFF
    for start in range(0, len(flat), CRC_PIECE):  # pieces bound the transposed copy
        register = _crc_update(register, flat[start:start + CRC_PIECE])
    return register ^ 0xFFFFFFFF


def unmask_crc(masked: int) -> int:
    """Undo LevelDB's CRC masking (rotate right by 15 after subtracting a constant)."""
    rot = (masked - CRC_MASK_DELTA) & 0xFFFFFFFF
    return ((rot >> 17) | (rot << 15)) & 0xFFFFFFFF


# --- protobuf and table decoding ----------------------------------------------------------


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= len(buf) or shift > 63:
            raise ValueError("truncated varint")
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7


def _fields(buf: bytes) -> Iterator[tuple[int, int | bytes]]:
    """``(field number, value)`` of a protobuf message: ints for varint/fixed, bytes else."""
    pos = 0
    while pos < len(buf):
        tag, pos = _varint(buf, pos)
        field, wire = tag >> 3, tag & 7
        value: int | bytes
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            value = struct.unpack_from("<Q", buf, pos)[0]
            pos += 8
        elif wire == 5:
            value = struct.unpack_from("<I", buf, pos)[0]
            pos += 4
        elif wire == 2:
            n, pos = _varint(buf, pos)
            value = buf[pos:pos + n]
            if len(value) != n:
                raise ValueError("truncated field")
            pos += n
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        yield field, value


@dataclass(frozen=True)
class BundleEntry:
    """Where one tensor lies: dtype enum, shape, shard, byte offset and size, CRC."""

    name: str
    dtype: int
    shape: tuple[int, ...]
    shard_id: int
    offset: int
    size: int
    crc32c: int | None
    sliced: bool


def _shape(buf: bytes) -> tuple[int, ...]:
    dims = []
    for field, value in _fields(buf):
        if field == 2 and isinstance(value, bytes):
            size = next((v for f, v in _fields(value) if f == 1 and isinstance(v, int)), 0)
            dims.append(size - (1 << 64) if size >= 1 << 63 else size)  # int64: -1 unknown
    return tuple(dims)


def _entry(name: str, buf: bytes) -> BundleEntry:
    vals: dict[int, int | bytes] = {}
    sliced = False
    for field, value in _fields(buf):
        sliced |= field == 7
        vals[field] = value
    shape = vals.get(2, b"")
    crc = vals.get(6)
    return BundleEntry(
        name=name, dtype=int(vals.get(1, 0)), shape=_shape(shape if isinstance(shape, bytes)
                                                            else b""),
        shard_id=int(vals.get(3, 0)), offset=int(vals.get(4, 0)), size=int(vals.get(5, 0)),
        crc32c=int(crc) if isinstance(crc, int) else None, sliced=sliced)


def _block(data: bytes, handle: bytes, what: str) -> bytes:
    offset, pos = _varint(handle, 0)
    size, _ = _varint(handle, pos)
    raw = data[offset:offset + size + BLOCK_TRAILER_LEN]
    if len(raw) != size + BLOCK_TRAILER_LEN:
        raise CheckpointError(f"{what}: a table block runs past the end of the file "
                              "(truncated download?)")
    kind, crc = raw[size], struct.unpack_from("<I", raw, size + 1)[0]
    if kind != 0:
        raise CheckpointError(f"{what}: compressed table block (type {kind}); TensorFlow "
                              "writes checkpoint indexes uncompressed")
    if crc32c(raw[:size + 1]) != unmask_crc(crc):
        raise CheckpointError(f"{what}: a table block fails its CRC-32C check (damaged file)")
    return raw[:size]


def _block_entries(block: bytes) -> Iterator[tuple[bytes, bytes]]:
    n_restarts = struct.unpack_from("<I", block, len(block) - 4)[0]
    end = len(block) - 4 - 4 * n_restarts
    pos, key = 0, b""
    while pos < end:
        shared, pos = _varint(block, pos)
        unshared, pos = _varint(block, pos)
        n_value, pos = _varint(block, pos)
        key = key[:shared] + block[pos:pos + unshared]
        pos += unshared
        yield key, block[pos:pos + n_value]
        pos += n_value


def read_table(path: Path) -> dict[bytes, bytes]:
    """All ``(key, value)`` pairs of a LevelDB-format table file."""
    what = f"TensorFlow checkpoint index {str(path)!r}"
    data = path.read_bytes()
    if len(data) < FOOTER_LEN or struct.unpack_from("<Q", data, len(data) - 8)[0] != TABLE_MAGIC:
        raise CheckpointError(f"{what} is not a TensorFlow checkpoint index (no table footer)")
    footer = data[-FOOTER_LEN:]
    try:
        _, pos = _varint(footer, 0)  # the metaindex handle: nothing in it is needed
        _, pos = _varint(footer, pos)
        index = _block(data, footer[pos:], what)
        out: dict[bytes, bytes] = {}
        for _, handle in _block_entries(index):
            out.update(_block_entries(_block(data, handle, what)))
    except (ValueError, IndexError, struct.error) as exc:
        raise CheckpointError(f"{what} is damaged: {exc}") from exc
    return out


# --- checkpoints --------------------------------------------------------------------------


def checkpoint_prefix(path: str | Path) -> Path | None:
    """Return the checkpoint prefix ``path`` names, or None if it names no checkpoint.

    Accepted: the prefix itself, its ``.index`` or a ``.data-NNNNN-of-NNNNN`` file, or a
    directory holding exactly one ``*.index`` (or a ``checkpoint`` file naming one).
    """
    p = Path(path).expanduser()
    if p.is_dir():
        state = p / "checkpoint"
        if state.is_file():
            m = re.search(r'^model_checkpoint_path:\s*"([^"]+)"', state.read_text(errors="replace"),
                          re.MULTILINE)
            if m:
                named = Path(m.group(1))
                cand = named if named.is_absolute() else p / named
                if cand.with_name(cand.name + ".index").is_file():
                    return cand
        indexes = sorted(p.glob("*.index"))
        return indexes[0].with_suffix("") if len(indexes) == 1 else None
    if p.name.endswith(".index") and p.is_file():
        return p.with_suffix("")
    m = _DATA_RE.match(p.name)
    if m:
        return p.with_name(m.group("prefix"))
    if p.with_name(p.name + ".index").is_file():
        return p
    return None


class TfCheckpoint:
    """A TensorFlow V2 checkpoint opened for reading tensors by name.

    Args:
        path: the prefix, the ``.index`` file, a data shard or the checkpoint's folder.

    Raises:
        CheckpointError: not a checkpoint, a damaged index, or a header it cannot read.

    """

    def __init__(self, path: str | Path) -> None:
        prefix = checkpoint_prefix(path)
        if prefix is None:
            raise CheckpointError(
                f"{str(path)!r} is not a TensorFlow checkpoint: expected NAME.index next to "
                "NAME.data-00000-of-00001 (pass NAME, either file, or their folder)")
        self.prefix = prefix
        self.index_path = prefix.with_name(prefix.name + ".index")
        table = read_table(self.index_path)
        header = dict(_fields(table.pop(b"", b"")))
        self.num_shards = int(header.get(1, 1)) or 1
        self.byte_order = ">" if header.get(2, 0) == 1 else "<"
        self.entries = {k.decode("utf-8", "replace"): _entry(k.decode("utf-8", "replace"), v)
                        for k, v in table.items()}

    def shard_path(self, shard: int) -> Path:
        """File of data shard ``shard``."""
        return self.prefix.with_name(
            f"{self.prefix.name}.data-{shard:05d}-of-{self.num_shards:05d}")

    def shard_paths(self) -> list[Path]:
        """All data shard files (they need not exist)."""
        return [self.shard_path(i) for i in range(self.num_shards)]

    def tensor(self, name: str, check_crc: bool = True) -> npt.NDArray[np.generic]:
        """Return the tensor stored under ``name``.

        Raises:
            CheckpointError: no such variable, an unsupported dtype or sliced variable, a
                missing or short data shard, or a CRC mismatch (each named).

        """
        what = f"TensorFlow checkpoint {str(self.prefix)!r}"
        entry = self.entries.get(name)
        if entry is None:
            raise CheckpointError(f"{what} has no variable {name!r}")
        if entry.sliced:
            raise CheckpointError(f"{what}: variable {name!r} is partitioned (sliced); only "
                                  "whole tensors are read")
        code = DTYPES.get(entry.dtype)
        if code is None:
            raise CheckpointError(f"{what}: variable {name!r} has TensorFlow dtype "
                                  f"{entry.dtype}, which is not a supported numeric type")
        dtype = np.dtype(self.byte_order + code) if code not in ("u1", "i1", "?") else \
            np.dtype(code)
        count = int(np.prod(entry.shape, dtype=np.int64))
        if min(entry.shape, default=0) < 0 or count * dtype.itemsize != entry.size:
            raise CheckpointError(f"{what}: variable {name!r} has shape {entry.shape} but "
                                  f"{entry.size} bytes")
        shard = self.shard_path(entry.shard_id)
        if not shard.is_file():
            raise CheckpointError(f"{what}: data shard {str(shard)!r} is missing (variable "
                                  f"{name!r} lies in it); copy it next to the .index file")
        with open(shard, "rb") as f:
            f.seek(entry.offset)
            raw = np.fromfile(f, dtype=np.uint8, count=entry.size)
        if len(raw) != entry.size:
            raise CheckpointError(f"{what}: data shard {str(shard)!r} ends before variable "
                                  f"{name!r} (truncated download?)")
        if check_crc and entry.crc32c is not None and crc32c(raw) != unmask_crc(entry.crc32c):
            raise CheckpointError(f"{what}: variable {name!r} fails its CRC-32C check in "
                                  f"{str(shard)!r} (damaged file)")
        return raw.view(dtype).reshape(entry.shape)
