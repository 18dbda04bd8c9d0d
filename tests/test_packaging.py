"""The package layout promises of DESIGN §2: sub-packages shipped, layering kept."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "evpr_dataset"

# Which package areas may import which (DESIGN §2); base modules are importable by all.
# Data flows in through the importers and out through the exporters, both over recording:
# importers → recording → events, exporters → recording → events; neither knows the other.
BASE = {"events", "samples", "errors", "_version", "runtime", "atomic", "progress",
        "color_filter", "labels", "localweb", "pictures"}
ALLOWED: dict[str, set[str]] = {
    "recording": set(),
    "davis": set(),
    "mock": {"davis", "sim"},
    "sim": set(),
    "importers": {"recording"},
    "exporters": {"recording"},
    "cleaning": {"recording"},
    "groundtruth": {"recording"},
    "vpr": {"recording", "groundtruth"},
    "annotation": {"recording", "groundtruth", "vpr"},
    # The recorder's live view rides along the driver's capture; frames drawn as vpr does.
    "liveview": {"davis", "vpr", "recording"},
    # Published datasets: fetched, imported, cleaned, given ground truth and evaluated;
    # the miniature copy for the tests is simulated.  Nothing below imports it.
    "datasets": {"recording", "importers", "cleaning", "groundtruth", "vpr", "sim"},
    # A GPS receiver rides along a camera's capture into a recording; its tracks are read
    # as ground truth.  A rig file names cameras, biases and a GPS receiver.
    "gps": {"davis", "recording", "groundtruth"},
    "rig": {"davis", "gps"},
    # Live place recognition: the benchmark's own windows, descriptors and matching on the
    # events a capture hands over (an observer by shape, so not the driver) or a replay reads.
    "localize": {"recording", "groundtruth", "vpr"},
    # `render`: a recording's events and frames into a video, drawn as the live view does.
    "video": {"recording", "vpr"},
}
# Areas above every other: only they may import anything.
TOP = {"cli", "demo"}
# Which driver modules the mock may use (DESIGN §2: mock → davis constants and encoder):
# the word formats and the encoder it streams with, the driver errors it raises, and what
# opens a mocked camera the way a real one is opened.  Never the decoder: the mock must not
# grade its own homework.
MOCK_USES_OF_DAVIS = {"constants", "errors", "words", "encoder", "device", "transport", "urls"}
# Only these modules may import the hardware / file-format libraries.
SOLE_IMPORTERS = {"usb": {"davis", "mock"}, "mcap": {"recording"}, "click": {"cli"}}


def _area(path: Path) -> str:
    rel = path.relative_to(PKG)
    return rel.parts[0].removesuffix(".py") if rel.parts else ""


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_every_subpackage_is_listed_in_pyproject() -> None:
    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in PKG.rglob("__init__.py")}
    assert found - listed == set(), "add these sub-packages to [tool.setuptools] packages"
    assert "evpr_dataset.schemas" in listed


def test_every_area_has_its_layering_rule() -> None:
    areas = {_area(path) for path in PKG.rglob("*.py")} - {"__init__"}
    assert areas - BASE - set(ALLOWED) - TOP == set(), "say in ALLOWED what these may import"


def test_layering() -> None:
    problems = []
    for path in PKG.rglob("*.py"):
        area = _area(path)
        for name in _imports(path):
            parts = name.split(".")
            if parts[0] == "evpr_dataset" and len(parts) > 1:
                target = parts[1]
                if target == "cli" and area != "cli":
                    problems.append(f"{path.relative_to(ROOT)} imports the CLI")
                if area in ALLOWED and target not in BASE | {area} | ALLOWED[area]:
                    problems.append(f"{path.relative_to(ROOT)} ({area}) imports {name}")
                if area in BASE and target not in BASE:
                    problems.append(f"base module {path.relative_to(ROOT)} imports {name}")
            lib = parts[0]
            if lib in SOLE_IMPORTERS and area not in SOLE_IMPORTERS[lib]:
                problems.append(f"{path.relative_to(ROOT)} imports {lib}")
    assert problems == []


def _davis_modules(path: Path) -> set[str]:
    """The ``evpr_dataset.davis`` modules a file imports (``from evpr_dataset.davis import
    constants`` counts as ``constants``; the package itself as ``__init__``)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            modules = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            modules = [node.module]
            if node.module == "evpr_dataset.davis":
                found.update(a.name if (PKG / "davis" / f"{a.name}.py").is_file()
                             else "__init__" for a in node.names)
                continue
        else:
            continue
        found.update(m.split(".")[2] for m in modules
                     if m.startswith("evpr_dataset.davis.") and m.count(".") >= 2)
    return found


def test_the_mock_uses_the_encoder_never_the_decoder() -> None:
    used = {path.name: _davis_modules(path) for path in (PKG / "mock").rglob("*.py")}
    wrong = {name: sorted(mods - MOCK_USES_OF_DAVIS) for name, mods in used.items()
             if mods - MOCK_USES_OF_DAVIS}
    assert wrong == {}
    assert any("encoder" in mods for mods in used.values())


def test_schemas_ship_as_package_data() -> None:
    from importlib import resources

    root = resources.files("evpr_dataset.schemas")
    assert root.joinpath("ros2", "event_camera_msgs", "EventPacket.msg").is_file()
