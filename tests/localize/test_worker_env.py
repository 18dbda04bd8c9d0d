"""The localisation worker process runs OpenBLAS on one thread."""

from __future__ import annotations

import multiprocessing as mp
import os

import pytest

from evpr_dataset.localize.live import WORKER_ENV, _worker_env


def test_a_worker_started_in_the_env_gets_one_blas_thread(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    with _worker_env(), mp.get_context("spawn").Pool(1) as pool:
        got = pool.apply(os.getenv, ("OPENBLAS_NUM_THREADS",))
    assert got == WORKER_ENV["OPENBLAS_NUM_THREADS"] == "1"
    assert "OPENBLAS_NUM_THREADS" not in os.environ  # the recording process keeps its own
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")  # a user's choice wins
    with _worker_env():
        assert os.environ["OPENBLAS_NUM_THREADS"] == "3"
