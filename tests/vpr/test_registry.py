"""The one registry behind the reconstructions and the descriptors."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import pytest

from evpr_dataset.errors import EvalConfigError, EvalError, EvprError
from evpr_dataset.events import SensorSize
from evpr_dataset.vpr import descriptors, reconstruction
from evpr_dataset.vpr.descriptors import Descriptor, make_descriptor
from evpr_dataset.vpr.reconstruction import make_reconstruction
from evpr_dataset.vpr.registry import Registry, make_config


@dataclass(frozen=True)
class ToyConfig:
    size: int = 2
    mode: Literal["a", "b"] = "a"
    pair: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if self.size < 1:
            raise EvalError(f"toy size {self.size} must be at least 1")


class Toy:
    name: ClassVar[str] = "toy"
    config_type: ClassVar[type[Any]] = ToyConfig

    def __init__(self, config: ToyConfig, size: SensorSize) -> None:
        self.config = config
        self.size = size


class Other(Toy):
    name = "other"


def _registry() -> Registry[Toy]:
    return Registry("toy method", Toy, {"toy": lambda: Toy})


def _config_error(call: Any, *args: Any, **kwargs: Any) -> EvalConfigError:
    with pytest.raises(EvalConfigError) as err:
        call(*args, **kwargs)
    # a configuration error is the benchmark's error and a ValueError at once
    assert isinstance(err.value, EvalError) and isinstance(err.value, EvprError)
    assert isinstance(err.value, ValueError)
    return err.value


def test_names_lookup_and_make() -> None:
    reg = _registry()
    assert reg.names() == ["toy"]
    assert reg.get("toy") is Toy
    toy = reg.make("toy", {"size": 3, "pair": [1, 2]}, (4, 5))
    assert isinstance(toy, Toy) and toy.size == (4, 5)
    assert toy.config == ToyConfig(size=3, pair=(1, 2))  # lists become tuples
    assert reg.make("toy", ToyConfig(size=7), (1, 1)).config.size == 7
    assert reg.make("toy", None, (1, 1)).config == ToyConfig()


def test_errors_name_the_method_and_the_choices() -> None:
    reg = _registry()
    err = _config_error(reg.get, "toi")
    assert str(err) == "unknown toy method 'toi'; valid toy methods: toy"
    err = _config_error(reg.make, "toy", {"sise": 3}, (1, 1))
    assert str(err) == ("toy method 'toy' has no option(s) ['sise']; valid options: "
                        "['mode', 'pair', 'size']")
    err = _config_error(reg.make, "toy", {"mode": "c"}, (1, 1))
    assert str(err) == "toy method 'toy' option 'mode' is 'c'; valid values: 'a' or 'b'"
    err = _config_error(reg.make, "toy", {"size": 1.5}, (1, 1))
    assert "option 'size' is 1.5; expected an integer" in str(err)
    # the dataclass's own range check, in its own words
    err = _config_error(reg.make, "toy", {"size": 0}, (1, 1))
    assert str(err) == "toy size 0 must be at least 1"
    assert isinstance(err.__cause__, EvalError)


def test_register_and_copy() -> None:
    reg = _registry()
    scratch = reg.copy()
    scratch.register(Other)
    assert scratch.names() == ["other", "toy"] and reg.names() == ["toy"]
    with pytest.raises(EvalError, match="is not a Toy subclass"):
        scratch.register(int)  # type: ignore[arg-type]


def test_make_config_alone() -> None:
    assert make_config(ToyConfig, {"mode": "b"}, what="toy").mode == "b"
    err = _config_error(make_config, ToyConfig, {"pair": [1]}, what="toy")
    assert "option 'pair' is [1]; expected 2 values" in str(err)


def test_both_registries_raise_configuration_errors() -> None:
    err = _config_error(make_reconstruction, "e2vid2", sensor_size=(32, 24))
    assert str(err).startswith("unknown reconstruction 'e2vid2'; valid reconstructions: ")
    err = _config_error(make_descriptor, "delf", image_size=(32, 24))
    assert str(err).startswith("unknown descriptor 'delf'; valid descriptors: ")
    _config_error(make_reconstruction, "highpass", {"cutoff_hz": "fast"}, sensor_size=(32, 24))
    _config_error(make_descriptor, "sad", {"patch": 0}, image_size=(32, 24))


def test_weight_files_are_configuration(tmp_path: Path) -> None:
    err = _config_error(make_reconstruction, "firenet", sensor_size=(32, 24))
    assert "needs user-supplied weights: pass the 'weights' option" in str(err)
    err = _config_error(make_reconstruction, "firenet", {"weights": str(tmp_path / "no.pth")},
                        sensor_size=(32, 24))
    assert "does not exist" in str(err)


def test_a_registered_descriptor_is_used(monkeypatch: pytest.MonkeyPatch) -> None:
    class Ones(Descriptor):
        name = "ones_test"
        config_type = ToyConfig

        @property
        def dim(self) -> int:
            return 3

        def describe(self, images: np.ndarray) -> np.ndarray:
            return np.ones((len(images), 3), dtype=np.float32)

    monkeypatch.setattr(descriptors, "_REGISTRY", descriptors._REGISTRY.copy())
    descriptors.register_descriptor(Ones)
    assert "ones_test" in descriptors.descriptor_names()
    d = make_descriptor("ones_test", {"size": 4}, image_size=(8, 6))
    assert d.describe(np.zeros((2, 6, 8), dtype=np.uint8)).shape == (2, 3)
    monkeypatch.undo()
    assert "ones_test" not in descriptors.descriptor_names()
    assert "ones_test" not in reconstruction.reconstruction_names()
