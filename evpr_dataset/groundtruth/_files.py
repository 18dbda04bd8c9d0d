"""File helpers shared by the ground-truth formats: atomic writes, schemas, CSV headers."""

from __future__ import annotations

import functools
import json
import os
import re
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema

from evpr_dataset.atomic import atomic_write_text as _write_and_rename
from evpr_dataset.errors import AnnotationError

LANDMARKS_SCHEMA = "landmarks.schema.json"
GROUND_TRUTH_SCHEMA = "ground_truth.schema.json"
LANDMARKS_FORMAT = "evpr-landmarks"
GROUND_TRUTH_FORMAT = "evpr-ground-truth"

# "# key: value" header lines of our CSV files; any other "#" line is a comment.
_HEADER = re.compile(r"^#\s*([a-z][a-z0-9_]*)\s*:(.*)$")


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write a landmark file or table whole, as is (``newline=""``: the text has its line ends).

    Readers see the old file or the new one, never half, and the file gets the mode any
    other new file gets (see :mod:`evpr_dataset.atomic`); a failure is an
    :class:`AnnotationError` naming the file and the fix.
    """
    return _write_and_rename(path, text, newline="", error=AnnotationError)


def read_text(path: str | os.PathLike[str], what: str) -> str:
    """Read a UTF-8 text file (a leading byte-order mark, as spreadsheets write, is dropped)."""
    p = Path(path)
    if not p.is_file():
        raise AnnotationError(f"{what} {p} does not exist or is not a file")
    try:
        return p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise AnnotationError(
            f"{p} is not UTF-8 text (byte {exc.start}); save it as UTF-8 CSV or JSON"
        ) from exc
    except OSError as exc:
        raise AnnotationError(f"cannot read {p}: {exc.strerror or exc}") from exc


@functools.cache
def load_schema(name: str) -> dict[str, Any]:
    """Return the JSON Schema ``name`` shipped in ``evpr_dataset.schemas``."""
    text = resources.files("evpr_dataset.schemas").joinpath(name).read_text(encoding="utf-8")
    schema: dict[str, Any] = json.loads(text)
    return schema


@functools.cache
def _validator(name: str) -> jsonschema.protocols.Validator:
    schema = load_schema(name)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    validator: jsonschema.protocols.Validator = cls(schema)
    return validator


def schema_errors(document: Any, name: str) -> list[tuple[list[str | int], str]]:
    """Validate ``document`` against schema ``name``; return ``(path, message)`` per error."""
    out: list[tuple[list[str | int], str]] = []
    errors = sorted(_validator(name).iter_errors(document), key=lambda e: list(map(str, e.path)))
    for err in errors:
        out.append((list(err.absolute_path), err.message))
    return out


def json_path(path: list[str | int]) -> str:
    """Render a JSON path like ``landmarks[3].t_us``."""
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else part)
    return text or "(top level)"


def split_header(line: str) -> tuple[str, str] | None:
    """Return ``(key, value)`` of a ``# key: value`` header line, or None for a comment."""
    m = _HEADER.match(line)
    if m is None:
        return None
    return m.group(1), m.group(2).strip()


def csv_header_line(raw: str) -> str | None:
    """Return a ``#`` line's text if ``raw`` is a header/comment line, else None.

    Spreadsheets re-save ``# key: value`` lines as a first cell padded with commas, and
    quote the cell when the value holds a comma; both forms are undone here.
    """
    stripped = raw.strip()
    if stripped.startswith('"#'):
        end = stripped.find('"', 1)
        while end != -1 and stripped[end + 1 : end + 2] == '"':  # doubled quote inside
            end = stripped.find('"', end + 2)
        if end == -1:
            return None
        return stripped[1:end].replace('""', '"')
    if stripped.startswith("#"):
        return stripped.rstrip(",").rstrip()
    return None


def declared_format(text: str) -> str | None:
    """Return the format name a file says it is in (``evpr-landmarks``, ...), or None.

    CSV: the ``# format: NAME VERSION`` header line; JSON: the top-level ``"format"``.
    Only for telling the user which kind of file they passed: the readers still check.
    """
    if text.lstrip().startswith("{"):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError:
            return None
        value = doc.get("format") if isinstance(doc, dict) else None
        return value if isinstance(value, str) else None
    for raw in text.splitlines():
        if not raw.strip():
            continue
        hline = csv_header_line(raw)
        if hline is None:
            return None  # the "#" header lines are over
        kv = split_header(hline)
        if kv is not None and kv[0] == "format":
            words = kv[1].split()
            return words[0] if words else None
    return None
