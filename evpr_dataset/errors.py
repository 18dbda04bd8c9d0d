"""The exception hierarchy: one root, one class per package area.

Every message names the bad value, its unit and how to fix it; the CLI prints the
message on one line and exits non-zero.
"""

from __future__ import annotations

import os
from pathlib import Path


class EvprError(Exception):
    """Root of every error this package raises on purpose."""


class OutputExistsError(EvprError):
    """An output file or folder exists and replacing it was not asked for.

    Each area raises its own subclass (:class:`RecordingExistsError`, ...), so callers that
    catch the area's error still catch this one.  ``str()`` speaks to library callers
    (``overwrite=True``); :attr:`cli_message` says the same for the command line
    (``--overwrite``), and the CLI prints that instead.

    Args:
        path: the output that exists.
        state: what is true of it (``"already exists"``).
        instead: the other way out, in the library's words (``"choose another name"``).
        cli_instead: the same in the command line's words (default: ``instead``).

    """

    def __init__(self, path: str | os.PathLike[str], *, state: str = "already exists",
                 instead: str = "choose another name", cli_instead: str | None = None) -> None:
        self.path = Path(path)
        self.state = state
        self.instead = instead
        self.cli_instead = instead if cli_instead is None else cli_instead
        super().__init__(f"{self.path} {state}; {instead} or pass overwrite=True")

    @property
    def cli_message(self) -> str:
        """The message for command-line users: names ``--overwrite``."""
        return f"{self.path} {self.state}; {self.cli_instead} or pass --overwrite"

    def __reduce__(self) -> tuple[object, ...]:
        # The default pickles only args (the message); keep the fields (process pools).
        return (_rebuild_output_exists, (type(self), self.path, self.state, self.instead,
                                         self.cli_instead))


def _rebuild_output_exists(cls: type[OutputExistsError], path: Path, state: str, instead: str,
                           cli_instead: str) -> OutputExistsError:
    return cls(path, state=state, instead=instead, cli_instead=cli_instead)


class EventError(EvprError, ValueError):
    """An event array is malformed: wrong fields, unsorted, or outside the sensor."""


class RecordingError(EvprError):
    """A recording cannot be written or read: not an MCAP, truncated, foreign or corrupt."""


class RecordingExistsError(OutputExistsError, RecordingError):
    """The recording (or folder) to write exists; pass ``overwrite=True`` to replace it."""


class DriverError(EvprError, OSError):
    """The camera cannot be reached or misbehaves (USB errors keep their errno)."""


class AnnotationError(EvprError, ValueError):
    """A landmark or ground-truth file is invalid."""


class AnnotationExistsError(OutputExistsError, AnnotationError):
    """The landmark file or ground-truth table to write exists."""


class EvalError(EvprError):
    """The benchmark cannot run with the given inputs or configuration."""


class EvalConfigError(EvalError, ValueError):
    """The benchmark's configuration is invalid.

    An eval config file or document, a window set, a method name or one of its options is
    unknown, of the wrong type or out of range, or names a weight file that is not there.
    A ``ValueError`` too, as bad values given to a library call are; what goes wrong while
    running on valid settings (a recording that cannot be read, descriptors that do not
    fit) stays a plain :class:`EvalError`.
    """


class DemoError(EvprError):
    """The demo cannot run with these options, or a stage did not do what it must."""


class DemoConfigError(DemoError, ValueError):
    """The demo's options, or the results a demo call is handed, are invalid."""


def yaml_problem(exc: BaseException) -> str:
    """One line saying where a YAML (PyYAML) parse error is and what it is.

    PyYAML's own message spans several lines with the offending line drawn under a caret;
    this keeps the position (1-based line and column) and the problem, e.g.
    ``line 3, column 6: expected ',' or ']', but got ':' (while parsing a flow sequence
    at line 2, column 9)``.  Duck-typed, so this module need not import yaml.
    """
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    if mark is not None and problem:
        text = f"line {mark.line + 1}, column {mark.column + 1}: {problem}"
        context, cmark = getattr(exc, "context", None), getattr(exc, "context_mark", None)
        if context:
            at = (f" at line {cmark.line + 1}, column {cmark.column + 1}"
                  if cmark is not None and (cmark.line, cmark.column) != (mark.line, mark.column)
                  else "")
            text += f" ({context}{at})"
        return text
    position, character = getattr(exc, "position", None), getattr(exc, "character", None)
    if position is not None and character is not None:  # the reader: a control character
        code = character if isinstance(character, int) else ord(character)
        return f"character {position + 1}: #x{code:04x} is not allowed in YAML (binary data?)"
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


class GpsError(EvprError, ValueError):
    """A GPS receiver URL or setting is invalid, or the receiver cannot be used at all."""


class RigError(EvprError, ValueError):
    """A rig file is invalid: each problem is one line naming the file and the field."""
