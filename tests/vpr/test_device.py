"""The torch engines' ``device`` option: cpu everywhere, cuda where a GPU is."""

from __future__ import annotations

import numpy as np
import pytest

from evpr_dataset.errors import EvalError
from evpr_dataset.vpr.firenet import FireNetConfig, make_engine
from tests.vpr.test_firenet import random_weights

torch = pytest.importorskip("torch")

from evpr_dataset.vpr.firenet import TorchFireNet  # noqa: E402

no_gpu = pytest.mark.skipif(not torch.cuda.is_available(),
                            reason="no CUDA GPU here: the cuda path runs only on a GPU worker")


def _steps(net: TorchFireNet) -> np.ndarray:
    rng = np.random.default_rng(1)
    state = None
    out = None
    for _ in range(3):
        out, state = net.forward_batch(rng.standard_normal((2, 5, 32, 48)).astype(np.float32),
                                       state)
    assert out is not None
    return out


def test_cpu_device_is_the_default_engine() -> None:
    w = random_weights(2)
    explicit = make_engine(w, "torch", "cpu")
    assert isinstance(explicit, TorchFireNet) and explicit.device.type == "cpu"
    assert np.array_equal(_steps(explicit), _steps(TorchFireNet(w)))


def test_bad_devices_are_refused_by_name() -> None:
    w = random_weights(2)
    with pytest.raises(EvalError, match="'tpu:0'"):
        make_engine(w, "torch", "tpu:0")
    with pytest.raises(EvalError, match="needs engine torch"):
        make_engine(w, "numpy", "cuda")
    if not torch.cuda.is_available():
        with pytest.raises(EvalError, match="no CUDA GPU"):
            make_engine(w, "torch", "cuda:1")


def test_device_is_not_part_of_what_is_computed() -> None:
    assert FireNetConfig().device == "cpu"
    assert FireNetConfig(device="cuda:1").device == "cuda:1"


@no_gpu
def test_cuda_engine_agrees_with_cpu() -> None:
    w = random_weights(2)
    gpu = make_engine(w, "torch", "cuda")
    assert isinstance(gpu, TorchFireNet) and gpu.device.type == "cuda"
    assert np.abs(_steps(gpu) - _steps(TorchFireNet(w))).max() <= 1e-4
