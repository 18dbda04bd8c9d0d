"""Rig files: what ``record --rig FILE`` records with, in one validated YAML file.

A rig file names the cameras (with their timestamp roles), the biases, the frame and IMU
settings, the GPS receiver and how to split a long recording; ``schemas/rig.schema.json``
is its definition.  :func:`load_rig` checks a file against it and against what the
schema cannot say (one master among several cameras, a bias preset or file that loads, a
GPS URL that parses, an exposure the camera can set) and reports **every** problem, one
line each: the file, the field's path and what is allowed there.

:meth:`Rig.options` turns the file into ``record``'s options (the ``--rig`` callback in
:mod:`evpr_dataset.cli.record_options` makes them the command's defaults, so options
given on the command line still win).  The file, as read, is stored in the recording as the
``evpr.rig`` metadata record (:meth:`Rig.metadata`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import yaml

from evpr_dataset.davis.biases import available_presets, load_preset
from evpr_dataset.davis.config import EXPOSURE_US_RANGE, FRAME_INTERVAL_US_MAX
from evpr_dataset.errors import EvprError, RigError, yaml_problem

RIG_SCHEMA = "rig.schema.json"
RIG_METADATA = "evpr.rig"
"""Metadata record: the rig file's path, SHA-256, text and the settings read from it."""

OPTION_FIELDS = {
    "urls": ("devices", "--device"),
    "biases": ("biases", "--biases"),
    "no_aps": ("frames.enabled", "--no-aps"),
    "exposure_us": ("frames.exposure_us", "--exposure-us"),
    "frame_interval_us": ("frames.interval_us", "--frame-interval-us"),
    "no_imu": ("imu.enabled", "--no-imu"),
    "gps_url": ("gps.url", "--gps"),
    "split_bytes": ("split.size", "--split-size"),
    "split_us": ("split.duration", "--split-duration"),
    "duration": ("duration_s", "--duration"),
}
"""Each ``record`` parameter a rig file can set: the rig field and the option's name."""


@dataclass(frozen=True)
class Rig:
    """A validated rig file: its path, text and document (bias files made absolute)."""

    path: Path
    text: str
    document: dict[str, Any]

    @property
    def devices(self) -> list[dict[str, str]]:
        """The cameras, master first, each with its ``url`` and ``role``."""
        devices = [{"url": d["url"], "role": d.get("role", "master")}
                   for d in self.document["devices"]]
        return sorted(devices, key=lambda d: d["role"] != "master")

    def options(self) -> dict[str, Any]:
        """Return ``record``'s parameters this file sets, by parameter name.

        ``urls`` is one URL for one camera, else the list, master first; split size and
        duration are given as on the command line (``4GiB``, ``10m``; bare numbers are
        bytes and seconds).
        """
        doc = self.document
        urls = [d["url"] for d in self.devices]
        out: dict[str, Any] = {"urls": urls[0] if len(urls) == 1 else urls}
        if "biases" in doc:
            out["biases"] = doc["biases"]
        frames, imu = doc.get("frames", {}), doc.get("imu", {})
        if "enabled" in frames:
            out["no_aps"] = not frames["enabled"]
        if "exposure_us" in frames:
            out["exposure_us"] = frames["exposure_us"]
        if "interval_us" in frames:
            out["frame_interval_us"] = frames["interval_us"]
        if "enabled" in imu:
            out["no_imu"] = not imu["enabled"]
        if "gps" in doc:
            out["gps_url"] = doc["gps"]["url"]
        split = doc.get("split", {})
        if "size" in split:
            out["split_bytes"] = str(split["size"])
        if "duration" in split:
            value = split["duration"]
            out["split_us"] = f"{value}s" if not isinstance(value, str) else value
        if "duration_s" in doc:
            out["duration"] = doc["duration_s"]
        return out

    def metadata(self) -> dict[str, Any]:
        """Return the ``evpr.rig`` record: the file's path, hash and text, what it set."""
        return {"path": str(self.path), "sha256": hashlib.sha256(self.text.encode()).hexdigest(),
                "text": self.text, "rig": self.document, "options": self.options()}


def _schema() -> dict[str, Any]:
    text = resources.files("evpr_dataset.schemas").joinpath(RIG_SCHEMA).read_text("utf-8")
    schema: dict[str, Any] = json.loads(text)
    return schema


def _path(parts: list[str | int]) -> str:
    out = ""
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _schema_problem(error: jsonschema.ValidationError) -> str:
    """One line for one schema error: the field's path and what is allowed there."""
    path = list(error.absolute_path)
    schema = error.schema if isinstance(error.schema, dict) else {}
    v, got = error.validator, error.instance
    value: Any = error.validator_value
    if v == "required":
        missing = error.message.split("'")[1] if "'" in error.message else "?"
        return f"{_path([*path, missing])}: is required but missing"
    if v == "additionalProperties":
        allowed = sorted(schema.get("properties", {}))
        extra = sorted(set(got) - set(allowed)) if isinstance(got, dict) else []
        where = _path([*path, extra[0]]) if extra else _path(path)
        return f"{where}: unknown field; allowed here: {', '.join(allowed)}"
    if v == "enum":
        return f"{_path(path)}: {got!r} is not allowed; use one of: {', '.join(map(str, value))}"
    if v == "const":
        return f"{_path(path)}: {got!r} is not allowed; the only value is {value!r}"
    if v == "type":
        kinds = value if isinstance(value, list) else [value]
        return f"{_path(path)}: {got!r} is not {' or '.join(f'a {k}' for k in kinds)}"
    if v in ("minimum", "exclusiveMinimum"):
        word = "at least" if v == "minimum" else "more than"
        return f"{_path(path)}: {got!r} is too small; it must be {word} {value}"
    if v == "minItems":
        return f"{_path(path)}: must list at least {value} item(s)"
    desc = schema.get("description", "")
    return f"{_path(path)}: {got!r} is not allowed" + (f"; use {desc}" if desc else "")


def _resolve_biases(doc: dict[str, Any], base: Path, problems: list[str]) -> None:
    """Make a bias file name absolute (relative to the rig file) and check that it loads."""
    name = doc.get("biases")
    if not isinstance(name, str) or not name:
        return
    # A name like a preset's stays one (load_preset says which exist); a file name is
    # read from beside the rig file, wherever record runs.
    path_like = name.endswith((".yaml", ".yml")) or "/" in name
    if path_like and name.replace("-", "_").lower() not in available_presets():
        path = Path(name).expanduser()
        doc["biases"] = name = str(path if path.is_absolute() else (base / path).resolve())
    try:
        load_preset(name)
    except EvprError as exc:
        problems.append(f"biases: {exc}")


def _check_devices(doc: dict[str, Any], problems: list[str]) -> None:
    devices = doc.get("devices")
    if not isinstance(devices, list) or not all(isinstance(d, dict) for d in devices):
        return
    roles = [d.get("role", "master" if len(devices) == 1 else None) for d in devices]
    if len(devices) > 1:
        for i, role in enumerate(roles):
            if role is None:
                problems.append(f"devices[{i}].role: is required with several cameras; use "
                                "master (one camera) or slave (the others)")
        if roles.count("master") != 1:
            problems.append(f"devices: {roles.count('master')} cameras are master; exactly one "
                            "must be the timestamp master, the others slave")
    elif roles == ["slave"]:
        problems.append("devices[0].role: a single camera is its own timestamp master; use "
                        "master (or leave role out)")
    urls = [d.get("url") for d in devices]
    for i, url in enumerate(urls):
        if url is not None and urls.index(url) != i:
            problems.append(f"devices[{i}].url: {url!r} is listed twice; name each camera once")


def _check_values(doc: dict[str, Any], problems: list[str]) -> None:
    from evpr_dataset.gps.sources import parse_gps_url

    frames = doc.get("frames")
    if isinstance(frames, dict):
        lo, hi = EXPOSURE_US_RANGE
        exposure = frames.get("exposure_us")
        if isinstance(exposure, int) and not lo <= exposure <= hi:
            problems.append(f"frames.exposure_us: {exposure} µs is outside the camera's "
                            f"range; use {lo}..{hi}")
        interval = frames.get("interval_us")
        if isinstance(interval, int) and interval > FRAME_INTERVAL_US_MAX:
            problems.append(f"frames.interval_us: {interval} µs is over the camera's longest "
                            f"interval; use 1..{FRAME_INTERVAL_US_MAX} (40000 = 25 fps)")
    gps = doc.get("gps")
    if isinstance(gps, dict) and isinstance(gps.get("url"), str):
        try:
            parse_gps_url(gps["url"])
        except EvprError as exc:
            problems.append(f"gps.url: {exc}")


def rig_problems(document: Any, base: Path) -> list[str]:
    """Every problem of a rig document, one line each (``path: what is allowed``).

    Bias file names in ``document`` are made absolute, relative to ``base``.
    """
    validator = jsonschema.Draft202012Validator(_schema())
    errors = sorted(validator.iter_errors(document),
                    key=lambda e: [str(p) for p in e.absolute_path])
    problems = [_schema_problem(e) for e in errors]
    if isinstance(document, dict):
        _check_devices(document, problems)
        _check_values(document, problems)
        _resolve_biases(document, base, problems)
    return problems


def load_rig(path: str | Path) -> Rig:
    """Read and check a rig file; :class:`RigError` lists every problem, one per line."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise RigError(f"rig file {p} is not UTF-8 text (byte {exc.start}); save it as a "
                       "YAML file") from None
    except OSError as exc:
        raise RigError(f"cannot read rig file {p}: {exc.strerror or exc}") from None
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RigError(f"rig file {p} is not valid YAML at {yaml_problem(exc)}") from None
    if not isinstance(document, dict):
        raise RigError(f"rig file {p}: must be a YAML mapping with at least 'devices' (see "
                       "schemas/rig.schema.json)")
    problems = rig_problems(document, p.parent)
    if problems:
        raise RigError("\n".join(f"rig file {p}: {problem}" for problem in problems))
    return Rig(p, text, document)
