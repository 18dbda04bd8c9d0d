"""The scene registry: names usable in ``mock://?scene=NAME`` URLs.

Other packages plug their scenes in without touching the mock::

    from evpr_dataset.mock import SceneOptions, register_scene

    def route_scene(opts: SceneOptions) -> Scene:
        condition = opts.get_choice("condition", ["day", "sunset", "night"], "day")
        return RouteScene(condition=condition, seed=opts.seed)

    register_scene("route", route_scene, "a simulated traverse")
    # now mock://?scene=route&condition=sunset&seed=3 streams it

A module ``evpr_dataset/mock/<name>_scene.py`` that registers ``<name>`` on import is
loaded the first time a URL asks for that scene, so a plug-in needs no import elsewhere;
:func:`available_scenes` (and the error for an unknown name, which lists them) loads
every such module first, so it names every scene a URL can ask for.

A factory receives the URL's query options it has not consumed yet in a
:class:`SceneOptions` and must read every option it accepts through its typed getters;
options left unread are an error that lists the ones the scene knows.
"""

from __future__ import annotations

import importlib
import importlib.util
import pkgutil
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from evpr_dataset.errors import EvprError
from evpr_dataset.samples import Scene

_PLUGIN_SUFFIX = "_scene"
"""Modules of this package named ``<name>_scene`` are scene plug-ins."""


class MockError(EvprError, ValueError):
    """A mock device URL, scene name or scene option is invalid.

    A configuration error, so a ``ValueError``: the camera is not at fault and trying
    again will not help (a :class:`~evpr_dataset.errors.DriverError` says the opposite).
    """


class SceneOptions:
    """String options from a ``mock://`` URL, read with typed getters.

    ``seed`` (int) and ``sensor_size`` (``(width, height)``) are always there.  Each getter
    removes its key; :meth:`finish` raises :class:`MockError` for any key nobody read.
    """

    def __init__(self, scene: str, options: Mapping[str, str], *, seed: int = 0,
                 sensor_size: tuple[int, int] = (346, 260)) -> None:
        self.scene = scene
        self.seed = int(seed)
        self.sensor_size = sensor_size
        self._left = dict(options)
        self._known: list[str] = []

    def _take(self, key: str) -> str | None:
        self._known.append(key)
        return self._left.pop(key, None)

    def _bad(self, key: str, raw: str, what: str) -> MockError:
        # The device options of a mock:// URL are read under the name "mock://".
        where = (f"{self.scene} URL" if self.scene.endswith("://")
                 else f"scene {self.scene!r}")
        return MockError(f"{where}: option {key}={raw!r} is not {what}")

    def get_float(self, key: str, default: float, *, unit: str = "", minimum: float | None = None,
              maximum: float | None = None) -> float:
        """Read a float option (``unit`` only names it in error messages)."""
        raw = self._take(key)
        if raw is None:
            return float(default)
        try:
            value = float(raw)
        except ValueError:
            raise self._bad(key, raw, f"a number{' in ' + unit if unit else ''}") from None
        if value != value or (minimum is not None and value < minimum) or (
                maximum is not None and value > maximum):
            rng = f"[{minimum if minimum is not None else '-inf'}, " \
                  f"{maximum if maximum is not None else 'inf'}]"
            raise self._bad(key, raw, f"in {rng}{' ' + unit if unit else ''}")
        return value

    def get_int(self, key: str, default: int, *, minimum: int | None = None,
            maximum: int | None = None) -> int:
        """Read an integer option."""
        raw = self._take(key)
        if raw is None:
            return int(default)
        try:
            value = int(float(raw)) if raw.lower().count("e") else int(raw)
        except ValueError:
            raise self._bad(key, raw, "an integer") from None
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise self._bad(key, raw, f"in [{minimum}, {maximum}]")
        return value

    def get_str(self, key: str, default: str) -> str:
        """Read a free-form string option."""
        raw = self._take(key)
        return default if raw is None else raw

    def get_choice(self, key: str, choices: Iterable[str], default: str) -> str:
        """Read an option that must be one of ``choices``."""
        options = list(choices)
        raw = self._take(key)
        if raw is None:
            return default
        if raw not in options:
            raise self._bad(key, raw, f"one of {', '.join(options)}")
        return raw

    def get_bool(self, key: str, default: bool) -> bool:
        """Read a boolean option (1/0, true/false, yes/no, on/off)."""
        raw = self._take(key)
        if raw is None:
            return default
        low = raw.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise self._bad(key, raw, "a boolean (1/0, true/false)")

    def finish(self) -> None:
        """Raise :class:`MockError` if an option was given that the scene never read."""
        if self._left:
            raise MockError(
                f"scene {self.scene!r} has no option(s) {', '.join(sorted(self._left))}; "
                f"it accepts {', '.join(sorted(set(self._known))) or 'none'} (plus the "
                "device options of every mock:// URL)"
            )


SceneFactory = Callable[[SceneOptions], Scene]


@dataclass(frozen=True)
class _Entry:
    factory: SceneFactory
    description: str


_SCENES: dict[str, _Entry] = {}


def register_scene(name: str, factory: SceneFactory, description: str = "", *,
                   replace: bool = False) -> None:
    """Make ``mock://?scene=NAME`` build its scene with ``factory``.

    Registering a name twice is an error unless ``replace`` is true.
    """
    if not name or not name.replace("_", "").replace("-", "").isalnum():
        raise MockError(f"scene name {name!r} must be letters, digits, '-' or '_'")
    if name in _SCENES and not replace:
        raise MockError(f"scene {name!r} is already registered; pass replace=True to change it")
    _SCENES[name] = _Entry(factory, description)


def _load_plugins() -> None:
    """Import every plug-in scene module of this package, so that each registers."""
    for info in pkgutil.iter_modules([str(Path(__file__).parent)]):
        if info.name.endswith(_PLUGIN_SUFFIX):
            try:
                importlib.import_module(f"{__package__}.{info.name}")
            except ImportError:
                # A plug-in whose dependencies are missing offers no scene that works;
                # asking for it by name still reports why.
                continue


def available_scenes() -> dict[str, str]:
    """Return every scene a URL can ask for, with its description (plug-ins included)."""
    _load_plugins()
    return {name: entry.description for name, entry in sorted(_SCENES.items())}


def make_scene(name: str, options: Mapping[str, str] | None = None, *, seed: int = 0,
               sensor_size: tuple[int, int] = (346, 260)) -> Scene:
    """Build the scene registered as ``name`` from string options (as in a URL)."""
    entry = _SCENES.get(name)
    if entry is None and name.replace("_", "").isalnum():
        # Plug-in scenes living in ``evpr_dataset.mock.<name>_scene`` register themselves
        # when imported; load one on first use, as pyserial loads its URL handlers.
        module = f"{__package__}.{name}{_PLUGIN_SUFFIX}"
        if importlib.util.find_spec(module) is not None:
            importlib.import_module(module)
            entry = _SCENES.get(name)
    if entry is None:
        raise MockError(f"unknown mock scene {name!r}; registered scenes are "
                        f"{', '.join(available_scenes()) or 'none'}")
    opts = SceneOptions(name, options or {}, seed=seed, sensor_size=sensor_size)
    scene = entry.factory(opts)
    opts.finish()
    return scene
