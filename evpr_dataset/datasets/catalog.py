"""Published datasets as data: their files, checksums, time offsets and protocol.

A catalog is a JSON file (the packaged ``brisbane_event_vpr.json``, or one a user passes to
describe a mirror or a miniature copy of a dataset).  It names, per traverse, the files a
user downloads (a ROS 1 bag, the consumer camera's NMEA log, the published hot-pixel list)
with their md5 sums where the dataset's authors published them, the later derived parquet
file, and the ``video_beginning`` offsets that align each NMEA log with the bag's clock.
Several offset tables were published for Brisbane-Event-VPR; each is kept under its source
and one is the default.  Facts and their sources: the catalog's ``checksum_source`` and
``offset_tables`` fields.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from evpr_dataset.errors import EvprError

PACKAGED = {"brisbane-event-vpr": "brisbane_event_vpr.json"}
"""Dataset name -> the catalog file shipped in this package."""


class CatalogError(EvprError):
    """A catalog that cannot be read, or a name that is not in it."""


@dataclass(frozen=True)
class DatasetFile:
    """One file of a dataset: its name and its published md5 (``None``: none published)."""

    name: str
    md5: str | None


@dataclass(frozen=True)
class TraverseEntry:
    """One traverse: its files, derived parquet name and offsets by table name."""

    name: str
    bag: DatasetFile
    nmea: DatasetFile
    hot_pixels: DatasetFile
    parquet: str | None
    video_beginning: dict[str, float | None]

    def files(self) -> tuple[DatasetFile, ...]:
        """Return the files ``dataset fetch`` downloads for this traverse."""
        return (self.bag, self.nmea, self.hot_pixels)

    def offset_s(self, table: str) -> float:
        """``video_beginning`` (Unix s on the bag's clock) from ``table``.

        Raises :class:`CatalogError` naming the tables that have a value for this traverse
        when ``table`` has none.
        """
        value = self.video_beginning.get(table)
        if value is None:
            have = sorted(k for k, v in self.video_beginning.items() if v is not None)
            raise CatalogError(
                f"offset table {table!r} has no video_beginning for traverse {self.name!r}; "
                f"tables with one: {', '.join(have) or 'none'}")
        return float(value)


@dataclass(frozen=True)
class Catalog:
    """A dataset's catalog (see the module notes)."""

    name: str
    title: str
    licence: str
    sensor_size: tuple[int, int]
    color_filter: str | None
    base_url: str
    url_suffix: str
    offset_tables: dict[str, str]
    default_offset_table: str
    reference: str
    queries: tuple[str, ...]
    checksum_source: str
    traverses: dict[str, TraverseEntry]
    source: str

    def traverse(self, name: str) -> TraverseEntry:
        """Return the traverse called ``name`` (a :class:`CatalogError` naming the valid ones)."""
        try:
            return self.traverses[name]
        except KeyError:
            raise CatalogError(
                f"traverse {name!r} is not in {self.name} ({self.source}); "
                f"its traverses: {', '.join(self.traverses)}") from None

    def offset_table(self, table: str | None) -> str:
        """``table`` checked against the catalog's tables (``None``: the default)."""
        table = self.default_offset_table if table is None else table
        if table not in self.offset_tables:
            raise CatalogError(
                f"offset table {table!r} is not in {self.name}; "
                f"choose one of: {', '.join(self.offset_tables)}")
        return table

    def url(self, file: DatasetFile, base_url: str | None = None) -> str:
        """Where ``file`` is downloaded from (``base_url`` replaces the catalog's)."""
        base = self.base_url if base_url is None else base_url
        suffix = self.url_suffix if base_url is None else ""
        return base.rstrip("/") + "/" + file.name + suffix


def _file(raw: Any, where: str) -> DatasetFile:
    if not isinstance(raw, dict) or not isinstance(raw.get("name"), str):
        raise CatalogError(f"{where}: expected an object with a 'name'")
    md5 = raw.get("md5")
    if md5 is not None and (not isinstance(md5, str) or len(md5) != 32):
        raise CatalogError(f"{where}: 'md5' must be 32 hex digits or null")
    return DatasetFile(name=raw["name"], md5=md5)


def _traverse(name: str, raw: Any, where: str) -> TraverseEntry:
    if not isinstance(raw, dict):
        raise CatalogError(f"{where}: traverse {name!r} must be an object")
    offsets = raw.get("video_beginning", {})
    if not isinstance(offsets, dict) or not all(
            v is None or isinstance(v, (int, float)) for v in offsets.values()):
        raise CatalogError(f"{where}: traverse {name!r}: 'video_beginning' must map "
                           "table names to seconds or null")
    try:
        return TraverseEntry(
            name=name,
            bag=_file(raw["bag"], f"{where}: {name}.bag"),
            nmea=_file(raw["nmea"], f"{where}: {name}.nmea"),
            hot_pixels=_file(raw["hot_pixels"], f"{where}: {name}.hot_pixels"),
            parquet=raw.get("parquet"),
            video_beginning={str(k): (None if v is None else float(v))
                             for k, v in offsets.items()},
        )
    except KeyError as exc:
        raise CatalogError(f"{where}: traverse {name!r} has no {exc.args[0]!r}") from None


def parse_catalog(raw: Any, source: str) -> Catalog:
    """Build a :class:`Catalog` from its JSON value; ``source`` names it in errors."""
    if not isinstance(raw, dict):
        raise CatalogError(f"{source}: a catalog is a JSON object")
    try:
        traverses = {str(k): _traverse(str(k), v, source) for k, v in raw["traverses"].items()}
        catalog = Catalog(
            name=str(raw["name"]),
            title=str(raw.get("title", raw["name"])),
            licence=str(raw.get("licence", "")),
            sensor_size=(int(raw["sensor_size"][0]), int(raw["sensor_size"][1])),
            color_filter=None if raw.get("color_filter") is None else str(raw["color_filter"]),
            base_url=str(raw.get("base_url", "")),
            url_suffix=str(raw.get("url_suffix", "")),
            offset_tables={str(k): str(v) for k, v in raw["offset_tables"].items()},
            default_offset_table=str(raw["default_offset_table"]),
            reference=str(raw["reference"]),
            queries=tuple(str(q) for q in raw["queries"]),
            checksum_source=str(raw.get("checksum_source", "")),
            traverses=traverses,
            source=source,
        )
    except KeyError as exc:
        raise CatalogError(f"{source}: the catalog has no {exc.args[0]!r}") from None
    except (TypeError, ValueError, IndexError) as exc:
        raise CatalogError(f"{source}: {exc}") from None
    catalog.offset_table(None)
    for name in (catalog.reference, *catalog.queries):
        catalog.traverse(name)
    return catalog


def load_catalog(name_or_path: str | os.PathLike[str]) -> Catalog:
    """Load a packaged catalog by dataset name, or a catalog JSON file by path."""
    key = os.fspath(name_or_path)
    if key in PACKAGED:
        text = resources.files(__package__).joinpath(PACKAGED[key]).read_text("utf-8")
        return parse_catalog(json.loads(text), f"the packaged {key} catalog")
    path = Path(key)
    if not path.is_file():
        raise CatalogError(
            f"{key!r} is neither a known dataset ({', '.join(PACKAGED)}) nor a catalog file")
    try:
        raw = json.loads(path.read_text("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CatalogError(f"{path}: not a readable JSON catalog ({exc})") from None
    return parse_catalog(raw, str(path))
