"""Helpers shared by the registries: typed configs, config hashes, torch."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import types
import typing
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, cast, get_args, get_origin

from evpr_dataset.errors import EvalError

C = TypeVar("C")
T = TypeVar("T")


def _describe(hint: Any) -> str:
    if get_origin(hint) is Literal:
        return " or ".join(repr(a) for a in get_args(hint))
    return getattr(hint, "__name__", str(hint))


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` against a field's type hint, converting lists to tuples."""
    origin = get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except EvalError as exc:
                errors.append(str(exc))
        raise EvalError(errors[0] if errors else f"{where} must not be None")
    if origin is Literal:
        if value not in get_args(hint):
            raise EvalError(f"{where} is {value!r}; valid values: {_describe(hint)}")
        return value
    if origin is tuple:
        args = get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise EvalError(f"{where} is {value!r}; expected a list of {len(args)} values")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], where) for v in value)
        if len(value) != len(args):
            raise EvalError(f"{where} is {value!r}; expected {len(args)} values")
        return tuple(_coerce(v, a, where) for v, a in zip(value, args, strict=True))
    if hint is bool:
        if not isinstance(value, bool):
            raise EvalError(f"{where} is {value!r}; expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise EvalError(f"{where} is {value!r}; expected an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise EvalError(f"{where} is {value!r}; expected a number")
        return float(value)
    if hint is str:
        if isinstance(value, os.PathLike):
            return os.fspath(value)
        if not isinstance(value, str):
            raise EvalError(f"{where} is {value!r}; expected a string")
        return value
    return value


def make_config(cls: type[C], values: Mapping[str, Any] | C | None, *, what: str) -> C:
    """Build the frozen config dataclass ``cls`` from a mapping, checking names and types.

    Raises:
        EvalError: an unknown option (the valid ones are listed) or a value of the wrong
            type or range.

    """
    if isinstance(values, cls):
        return values
    given: dict[str, Any] = dict(cast(Mapping[str, Any], values or {}))
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(given) - set(fields))
    if unknown:
        raise EvalError(
            f"{what} has no option(s) {unknown}; valid options: {sorted(fields) or 'none'}"
        )
    hints = typing.get_type_hints(cls)  # each base resolved in its own module
    checked = {k: _coerce(v, hints[k], f"{what} option {k!r}") for k, v in given.items()}
    try:
        return cls(**checked)
    except TypeError as exc:
        raise EvalError(f"{what}: {exc}") from exc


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
    """Return ``path`` as a Path if it names a file, else raise a clear EvalError."""
    if not path:
        raise EvalError(
            f"{what} needs user-supplied weights: pass the {option!r} option with the path of "
            "the weight file (nothing is downloaded)"
        )
    p = Path(path).expanduser()
    if not p.is_file():
        raise EvalError(f"{what} weight file {str(p)!r} does not exist or is not a file")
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
