"""Helpers shared by the methods: config hashes, weight files, torch."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeVar

from evpr_dataset.errors import EvalConfigError, EvalError

T = TypeVar("T")


def config_dict(config: Any) -> dict[str, Any]:
    """Return a JSON-ready dict of a config dataclass."""
    return {k: (list(v) if isinstance(v, tuple) else v)
            for k, v in dataclasses.asdict(config).items()}


def stable_hash(obj: Any, length: int = 16) -> str:
    """Hex digest of the canonical JSON of ``obj`` (keys sorted)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:length]


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes (weights enter config hashes by content, not by path)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def require_file(path: str | None, what: str, option: str = "weights") -> Path:
    """Return ``path`` as a Path if it names a file, else raise a clear EvalConfigError."""
    if not path:
        raise EvalConfigError(
            f"{what} needs user-supplied weights: pass the {option!r} option with the path of "
            "the weight file (nothing is downloaded)"
        )
    p = Path(path).expanduser()
    if not p.is_file():
        raise EvalConfigError(f"{what} weight file {str(p)!r} does not exist or is not a file")
    return p


def torch_available() -> bool:
    """Whether ``torch`` can be imported (the ``learned`` extra)."""
    try:
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


def require_torch(feature: str) -> Any:
    """Import and return ``torch``, or say clearly that ``feature`` needs it."""
    try:
        import torch
    except ImportError as exc:
        raise EvalError(
            f"{feature} needs PyTorch, which is not installed; install the optional extra "
            "with `pip install 'evpr-dataset[learned]'` (CPU build: pip install torch==2.13.0)"
        ) from exc
    return torch


def chunks(items: list[T], size: int) -> Iterator[list[T]]:
    """Consecutive slices of ``items`` of at most ``size`` items."""
    for i in range(0, len(items), size):
        yield items[i:i + size]
