"""The localisation worker process runs OpenBLAS on one thread and keeps its heap."""

from __future__ import annotations

import multiprocessing as mp
import os

import pytest

from evpr_dataset.localize.live import WORKER_ENV, _worker_env


def test_a_worker_started_in_the_env_gets_one_blas_thread(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    for name in WORKER_ENV:
        monkeypatch.delenv(name, raising=False)
    with _worker_env(), mp.get_context("spawn").Pool(1) as pool:
        got = pool.apply(os.getenv, ("OPENBLAS_NUM_THREADS",))
        # Big temporaries stay on the heap instead of being mapped afresh each time.
        mmap = pool.apply(os.getenv, ("MALLOC_MMAP_THRESHOLD_",))
        trim = pool.apply(os.getenv, ("MALLOC_TRIM_THRESHOLD_",))
    assert got == WORKER_ENV["OPENBLAS_NUM_THREADS"] == "1"
    assert mmap is not None and int(mmap) >= 8 << 20
    assert trim is not None and int(trim) >= int(mmap)
    assert "OPENBLAS_NUM_THREADS" not in os.environ  # the recording process keeps its own
    assert "MALLOC_MMAP_THRESHOLD_" not in os.environ
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")  # a user's choice wins
    with _worker_env():
        assert os.environ["OPENBLAS_NUM_THREADS"] == "3"
