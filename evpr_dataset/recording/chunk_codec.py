"""Chunk compression for :class:`~evpr_dataset.recording.mcap_writer.McapFileWriter`.

The codecs MCAP defines for chunks (``zstd``, ``lz4``, none), the names a writer takes
for them (``zstd:LEVEL`` chooses one of zstd's standard levels; plain ``zstd`` is the
tuned fast setting below) and the function the writer's worker threads compress each
chunk with.  The level is the writer's business only: any reader decompresses each.
"""

from __future__ import annotations

import threading
import zlib

import zstandard

_local = threading.local()


def _zstd_params() -> zstandard.ZstdCompressionParameters:
    # Measured on libcaer payloads of synthetic street scenes (benchmarks/recording_io.py):
    # smaller and faster than the default level 3; see the module docstring.
    return zstandard.ZstdCompressionParameters(
        write_checksum=True,
        window_log=20,
        hash_log=11,
        chain_log=13,
        search_log=1,
        min_match=5,
        target_length=0,
        strategy=zstandard.STRATEGY_FAST,
    )




ZSTD_LEVELS = range(-7, 23)
"""The zstd levels ``compression="zstd:LEVEL"`` takes (negative: faster, larger)."""


def parse_compression(compression: str) -> tuple[str, int | None]:
    """Split a compression name into the chunk codec and the zstd level (None: the default).

    ``"zstd"`` is this writer's tuned fast setting (see the module docstring),
    ``"zstd:LEVEL"`` zstd at one of its standard levels (:data:`ZSTD_LEVELS`; lower is
    faster and larger), ``"lz4"`` LZ4 frames and ``"none"`` no compression.  Any MCAP
    reader reads each of them: the level is the writer's business only.  Raises
    ``ValueError`` with the accepted names for anything else.
    """
    codec, sep, level = compression.partition(":")
    if codec in ("zstd", "lz4", "none") and not sep:
        return codec, None
    if codec == "zstd" and sep:
        try:
            value = int(level)
        except ValueError:
            value = None
        if value is not None and value in ZSTD_LEVELS:
            return codec, value
    raise ValueError(
        f"compression {compression!r} is unknown; use zstd, zstd:LEVEL (LEVEL "
        f"{ZSTD_LEVELS.start}..{ZSTD_LEVELS.stop - 1}), lz4 or none"
    )


def _zstd_compressor(level: int | None) -> zstandard.ZstdCompressor:
    """Return this thread's compressor for ``level`` (None: the tuned default)."""
    cache: dict[int | None, zstandard.ZstdCompressor] | None = getattr(_local, "cctx", None)
    if cache is None:
        cache = _local.cctx = {}
    cctx = cache.get(level)
    if cctx is None:
        cctx = cache[level] = (
            zstandard.ZstdCompressor(compression_params=_zstd_params()) if level is None
            else zstandard.ZstdCompressor(level=level, write_checksum=True))
    return cctx


def compress(parts: list[bytes | memoryview], compression: str,
              level: int | None = None) -> tuple[bytes, int]:
    """Join and compress one chunk's records; returns ``(data, crc32 of the records or 0)``.

    The records arrive as the list of buffers they were added as (message headers and
    payload views), so the one copy that assembles the chunk happens here, on the worker.

    zstd chunks carry zstd's own content checksum (XXH64, checked by every zstd decoder
    and several times cheaper than CRC-32), so their MCAP CRC is left at 0, which the
    format defines as "not computed". Other chunks get the CRC-32.
    """
    records = b"".join(parts)
    if compression == "zstd":
        return _zstd_compressor(level).compress(records), 0
    crc = zlib.crc32(records)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress(records), crc
    return records, crc
