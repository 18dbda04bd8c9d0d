"""Test-side writers of NetVLAD weight files in their published layouts, and a reference
forward pass in plain numpy (NHWC, HWIO kernels, as netvlad_tf_open's graph computes it).

The writers follow the formats' specifications, not the readers' code: a TensorFlow V2
checkpoint is a LevelDB-format table (``NAME.index``) of ``BundleEntryProto`` values plus
a raw data shard; a MATLAB v7.3 file is HDF5 behind a 512-byte header, arrays stored with
their dimensions reversed, cells as object references, class objects as uint32 handles
into ``#subsystem#/MCOS``.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

TF_CONVS = ("conv1_1", "conv1_2", "conv2_1", "conv2_2", "conv3_1", "conv3_2", "conv3_3",
            "conv4_1", "conv4_2", "conv4_3", "conv5_1", "conv5_2", "conv5_3")
POOL_AFTER = {"conv1_2", "conv2_2", "conv3_3", "conv4_3"}
VGG = [(3, 64), (64, 64), (64, 128), (128, 128), (128, 256), (256, 256), (256, 256),
       (256, 512), (512, 512), (512, 512), (512, 512), (512, 512), (512, 512)]


def crc32c_bitwise(data: bytes) -> int:
    """CRC-32C one bit at a time (slow; the definition, for short inputs)."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def mask(crc: int) -> int:
    """LevelDB's masked CRC: rotate right by 15 bits and add 0xa282ead8."""
    return ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF


# --- a synthetic network ---------------------------------------------------------------------


def make_network(k: int, out: int, seed: int = 0) -> dict[str, Any]:
    """VGG16 kernels in HWIO, VLAD weights D×K (assignment, minus centroids), WPCA."""
    rng = np.random.default_rng(seed)
    convs = [((rng.standard_normal((3, 3, c, o)) * np.sqrt(2 / (9 * c))).astype(np.float32),
              (rng.standard_normal(o) * 0.01).astype(np.float32)) for c, o in VGG]
    return {
        "convs": convs,
        "assign": rng.standard_normal((512, k)).astype(np.float32),           # D x K
        "minus_centres": (rng.standard_normal((512, k)) * 0.05).astype(np.float32),
        "wpca": (rng.standard_normal((512 * k, out)) * 0.05).astype(np.float32),  # (D·K) x out
        "wpca_b": rng.standard_normal(out).astype(np.float32),
        "average": np.array([123.7, 116.8, 103.9], dtype=np.float32),
    }


def _conv_nhwc(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    xp = np.pad(x, ((1, 1), (1, 1), (0, 0)))
    win = np.lib.stride_tricks.sliding_window_view(xp, (3, 3), axis=(0, 1))  # H W C 3 3
    out: np.ndarray = np.einsum("hwcij,ijco->hwo", win, w, optimize=True) + b
    return out


def _pool(x: np.ndarray) -> np.ndarray:
    h, w = x.shape[0] // 2 * 2, x.shape[1] // 2 * 2
    out: np.ndarray = x[:h, :w].reshape(h // 2, 2, w // 2, 2, -1).max(axis=(1, 3))
    return out


def _l2(v: np.ndarray, axis: int = -1) -> np.ndarray:
    out: np.ndarray = v / np.sqrt((v ** 2).sum(axis=axis, keepdims=True) + 1e-12)
    return out


def reference_descriptor(grey: np.ndarray, net: Mapping[str, Any], whiten: bool = True
                         ) -> np.ndarray:
    """netvlad_tf_open's ``vgg16NetvladPca`` on one grey image (float64, NHWC)."""
    x = np.repeat(grey.astype(np.float64)[:, :, None], 3, axis=2) - net["average"]
    for name, (w, b) in zip(TF_CONVS, net["convs"], strict=True):
        x = _conv_nhwc(x, w.astype(np.float64), b.astype(np.float64))
        if name in POOL_AFTER:
            x = np.maximum(_pool(x), 0)
        elif name != "conv5_3":
            x = np.maximum(x, 0)
    x = _l2(x.reshape(-1, 512))                       # (L, D)
    s = x @ net["assign"].astype(np.float64)         # (L, K)
    a = np.exp(s - s.max(axis=1, keepdims=True))
    a /= a.sum(axis=1, keepdims=True)
    c = net["minus_centres"].astype(np.float64)      # D x K
    v = np.einsum("lk,ldk->dk", a, x[:, :, None] + c[None])  # (D, K)
    v = _l2(v, axis=0)                                 # intra-normalisation over D
    flat = _l2(v.reshape(-1))                          # d·K + k
    if not whiten:
        return flat
    return _l2(flat @ net["wpca"].astype(np.float64) + net["wpca_b"])


# --- TensorFlow checkpoint ---------------------------------------------------------------------

DT = {np.dtype("float32"): 1, np.dtype("float64"): 2, np.dtype("int32"): 3,
      np.dtype("int64"): 9}


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _field_varint(field: int, value: int) -> bytes:
    return _varint(field << 3) + _varint(value) if value else b""


def _field_bytes(field: int, value: bytes) -> bytes:
    return _varint(field << 3 | 2) + _varint(len(value)) + value


def _entry_proto(dtype: int, shape: Sequence[int], offset: int, size: int, crc: int) -> bytes:
    dims = b"".join(_field_bytes(2, _field_varint(1, d) if d else b"") for d in shape)
    return (_field_varint(1, dtype) + _field_bytes(2, dims) + _field_varint(4, offset)
            + _field_varint(5, size) + _varint(6 << 3 | 5) + struct.pack("<I", mask(crc)))


def _block(entries: Sequence[tuple[bytes, bytes]], restart_every: int) -> bytes:
    out, restarts, prev = bytearray(), [], b""
    for i, (key, value) in enumerate(entries):
        shared = 0
        if i % restart_every == 0:
            restarts.append(len(out))
        else:
            while shared < min(len(key), len(prev)) and key[shared] == prev[shared]:
                shared += 1
        out += _varint(shared) + _varint(len(key) - shared) + _varint(len(value))
        out += key[shared:] + value
        prev = key
    out += b"".join(struct.pack("<I", r) for r in restarts) + struct.pack("<I", len(restarts))
    return bytes(out)


def write_tf_checkpoint(prefix: Path, tensors: Mapping[str, np.ndarray],
                        crc: Any = crc32c_bitwise, entries_per_block: int = 5) -> None:
    """Write ``prefix.index`` + ``prefix.data-00000-of-00001`` (tensor bundle V2).

    ``crc`` computes CRC-32C of the tensor bytes (pass a fast one for large tensors).
    """
    data = bytearray()
    entries: list[tuple[bytes, bytes]] = []
    for name in sorted(tensors):
        arr = np.ascontiguousarray(tensors[name])
        raw = arr.astype(arr.dtype.newbyteorder("<")).tobytes()
        entries.append((name.encode(), _entry_proto(DT[arr.dtype], arr.shape, len(data),
                                                    len(raw), crc(raw))))
        data += raw
    header = _field_varint(1, 1) + _field_bytes(3, _field_varint(1, 1))  # 1 shard, VersionDef
    entries.insert(0, (b"", header))
    (prefix.parent / (prefix.name + ".data-00000-of-00001")).write_bytes(bytes(data))
    table = bytearray()
    index: list[tuple[bytes, bytes]] = []

    def put(block: bytes) -> bytes:
        handle = _varint(len(table)) + _varint(len(block))
        trailer = b"\x00" + struct.pack("<I", mask(crc32c_bitwise(block + b"\x00")))
        table.extend(block + trailer)
        return handle

    for i in range(0, len(entries), entries_per_block):
        chunk = entries[i:i + entries_per_block]
        index.append((chunk[-1][0], put(_block(chunk, restart_every=2))))
    meta = put(_block([], 1))
    idx = put(_block(index, 1))
    footer = (meta + idx).ljust(40, b"\x00") + struct.pack("<Q", 0xDB4775248B80FB57)
    (prefix.parent / (prefix.name + ".index")).write_bytes(bytes(table) + footer)


def tf_tensors(net: Mapping[str, Any], scope: str = "vgg16_netvlad_pca/") -> dict[str, Any]:
    """netvlad_tf_open's variables for ``net``."""
    k = net["assign"].shape[1]
    out: dict[str, Any] = {f"{scope}average_rgb": net["average"]}
    for name, (w, b) in zip(TF_CONVS, net["convs"], strict=True):
        out[f"{scope}{name}/kernel"] = w
        out[f"{scope}{name}/bias"] = b
    out[f"{scope}assignment/kernel"] = net["assign"].reshape(1, 1, 512, k)
    out[f"{scope}cluster_centers"] = net["minus_centres"].reshape(1, 1, 1, 512, k)
    out[f"{scope}WPCA/kernel"] = net["wpca"].reshape(1, 1, 512 * k, -1)
    out[f"{scope}WPCA/bias"] = net["wpca_b"]
    out["global_step"] = np.array(1000, dtype=np.int64)  # other variables are ignored
    return out


# --- MATLAB v7.3 (HDF5) --------------------------------------------------------------------------


class Mat73Writer:
    """Writes MATLAB v7.3 values: ``put`` returns the HDF5 object holding one."""

    def __init__(self, h5: Any) -> None:
        self.h5 = h5
        self.refs = h5.require_group("#refs#")
        self.n = 0

    def _name(self) -> str:
        self.n += 1
        return f"r{self.n}"

    def put(self, parent: Any, name: str, value: Any) -> Any:
        import h5py

        if isinstance(value, dict):
            g = parent.create_group(name)
            g.attrs["MATLAB_class"] = np.bytes_("struct")
            for k, v in value.items():
                self.put(g, k, v)
            return g
        if isinstance(value, list) and not value:  # {}: MATLAB writes its dimensions
            ds = parent.create_dataset(name, data=np.array([0, 0], dtype=np.uint64))
            ds.attrs["MATLAB_class"] = np.bytes_("cell")
            ds.attrs["MATLAB_empty"] = np.uint8(1)
            return ds
        if isinstance(value, list):  # a 1×N cell
            refs = [self.put(self.refs, self._name(), v).ref for v in value]
            ds = parent.create_dataset(name, data=np.array(refs, dtype=h5py.ref_dtype)
                                       .reshape(len(refs), 1))
            ds.attrs["MATLAB_class"] = np.bytes_("cell")
            return ds
        if isinstance(value, str):
            ds = parent.create_dataset(name, data=np.array([ord(c) for c in value],
                                                           dtype=np.uint16).reshape(-1, 1))
            ds.attrs["MATLAB_class"] = np.bytes_("char")
            ds.attrs["MATLAB_int_decode"] = np.int32(2)
            return ds
        if isinstance(value, tuple) and value[0] == "object":  # ("object", class, id)
            ds = parent.create_dataset(name, data=np.array(
                [[0xDD000000, 2, 1, 1, value[2], 1]], dtype=np.uint32))
            ds.attrs["MATLAB_class"] = np.bytes_(value[1])
            ds.attrs["MATLAB_object_decode"] = np.int32(3)
            return ds
        arr = np.asarray(value)
        if arr.size == 0:
            ds = parent.create_dataset(name, data=np.array(arr.shape[::-1] or (0, 0),
                                                           dtype=np.uint64))
            ds.attrs["MATLAB_class"] = np.bytes_("double")
            ds.attrs["MATLAB_empty"] = np.uint8(1)
            return ds
        if arr.ndim < 2:
            arr = arr.reshape(-1, 1)  # MATLAB has no 1-D arrays: a column
        ds = parent.create_dataset(name, data=np.ascontiguousarray(arr.T))  # dims reversed
        ds.attrs["MATLAB_class"] = np.bytes_("single" if arr.dtype == np.float32 else "double")
        return ds


def matconvnet_layers(net: Mapping[str, Any], vlad: Any, l2: Any) -> list[Any]:
    """``net.layers`` of Relja's Pitts30k model: VGG16 to conv5_3, preL2, VLAD, intra-norm,
    postL2, WPCA, finalL2 (``vlad``/``l2``: what to put for the custom layers)."""
    layers: list[Any] = []
    for name, (w, b) in zip(TF_CONVS, net["convs"], strict=True):
        layers.append({"type": "conv", "name": name, "weights": [w, b.reshape(-1, 1)],
                       "pad": np.ones((1, 4)), "stride": np.ones((1, 2))})
        if name != "conv5_3":
            layers.append({"type": "relu", "name": "relu" + name[4:], "weights": []})
        if name in POOL_AFTER:
            layers.append({"type": "pool", "name": "pool" + name[4], "weights": []})
    layers.append({"type": "normalize", "name": "preL2", "weights": [],
                   "param": np.array([[1024, 1e-12, 1, 0.5]])})
    layers.append(vlad)
    layers.append({"type": "normalize", "name": "intranorm", "weights": [],
                   "param": np.array([[1024, 1e-12, 1, 0.5]])})
    layers.append(l2("postL2"))
    k = net["assign"].shape[1]
    layers.append({"type": "conv", "name": "WPCA", "weights": [
        net["wpca"].reshape(1, 1, 512 * k, -1), net["wpca_b"].reshape(-1, 1)],
        "pad": np.zeros((1, 1)), "stride": np.ones((1, 1))})
    layers.append(l2("finalL2"))
    return layers


def write_mat73(path: Path, net: Mapping[str, Any], original: bool,
                extra_subsystem: Sequence[Any] = ()) -> None:
    """Write ``net`` as MatConvNet's ``net`` in a v7.3 MAT-file.

    ``original``: the custom layers are class objects with their properties in the MCOS
    subsystem (as MATLAB saves Relja's ``layerVLAD``); else plain structs, as
    ``net_class2struct.m`` makes them.
    """
    import h5py

    k = net["assign"].shape[1]
    vlad_weights = [net["assign"].reshape(1, 1, 512, k),
                    net["minus_centres"].reshape(1, 1, 512, k)]
    if original:
        vlad: Any = ("object", "layerVLAD", 1)
        ids = iter(range(2, 10))

        def l2(name: str) -> Any:
            return ("object", "layerWholeL2Normalize", next(ids))
    else:
        vlad = {"type": "custom", "name": "vlad_core", "K": float(k), "D": 512.0,
                "weights": vlad_weights}

        def l2(name: str) -> Any:
            return {"type": "custom", "name": name, "weights": []}
    layers = matconvnet_layers(net, vlad, l2)
    with h5py.File(path, "w", userblock_size=512) as h5:
        w = Mat73Writer(h5)
        w.put(h5, "net", {"layers": layers, "meta": {"normalization": {
            "averageImage": net["average"].astype(np.float64).reshape(1, 1, 3)}}})
        if original:
            sub = h5.create_group("#subsystem#")
            cells = [np.frombuffer(b"\x04\x00\x00\x00metadata", dtype=np.uint8), [],
                     "custom", "vlad_core", float(k), 512.0, float(512 * k), vlad_weights,
                     [0.9, 0.9], [1.0, 1.0], [1.0, 1.0], "custom", "postL2", "custom",
                     "finalL2", *extra_subsystem]
            w.put(sub, "MCOS", cells).attrs["MATLAB_class"] = np.bytes_("FileWrapper__")
            sub["MCOS"].attrs["MATLAB_object_decode"] = np.int32(3)
    header = (b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Feb 29 12:00:00 2016 "
              b"HDF5 schema 1.00 .").ljust(116, b" ")
    with open(path, "r+b") as f:
        f.write(header + b"\x00" * 8 + struct.pack("<H", 0x0200) + b"IM")
