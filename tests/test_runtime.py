from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

from evpr_dataset import runtime

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


def _no_malloc_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in runtime._ENV}


class _FakeMallopt:
    """Stands in for glibc's mallopt, so that this process's allocator stays as it is."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, int]] = []

    def __call__(self, param: int, value: int) -> int:
        self.calls.append((param, value))
        return 1


@pytest.fixture
def mallopt(monkeypatch: pytest.MonkeyPatch) -> _FakeMallopt:
    fake = _FakeMallopt()
    monkeypatch.setattr(runtime, "_mallopt", lambda: fake)
    monkeypatch.setattr(runtime, "_tuned", False)
    for name in runtime._ENV:
        monkeypatch.delenv(name, raising=False)
    return fake


def test_tuning_sets_both_thresholds_once(mallopt: _FakeMallopt) -> None:
    assert runtime.tune_for_streaming() is GLIBC
    assert runtime.tune_for_streaming() is GLIBC  # a second call changes nothing
    expected = [(runtime._M_MMAP_THRESHOLD, runtime.MMAP_THRESHOLD),
                (runtime._M_TRIM_THRESHOLD, runtime.TRIM_THRESHOLD)]
    assert mallopt.calls == (expected if GLIBC else [])


def test_tuning_applies_to_the_real_allocator() -> None:
    # In a child process: the tests' own process keeps glibc's default settings.
    code = ("from evpr_dataset import runtime; "
            "print(runtime.tune_for_streaming(), runtime.tune_for_streaming())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=_no_malloc_env()).stdout.split()
    assert out == [str(GLIBC)] * 2


def test_the_users_environment_wins(mallopt: _FakeMallopt,
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert runtime.tune_for_streaming() is False
    assert runtime._tuned is False and mallopt.calls == []


def test_the_command_tunes_before_any_subcommand(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    from click.testing import CliRunner

    main_module = importlib.import_module("evpr_dataset.cli.main")
    calls: list[bool] = []

    def fake() -> bool:
        calls.append(True)
        return True

    monkeypatch.setattr(main_module, "tune_for_streaming", fake)
    cli = main_module.cli
    result = CliRunner().invoke(cli, ["info", "/nonexistent/recording.mcap"])
    assert result.exit_code != 0 and calls == [True]


def test_the_command_sets_its_environment_defaults_before_numpy() -> None:
    code = ("import os, sys; import evpr_dataset.cli.main; "
            "print(os.environ.get('OPENBLAS_THREAD_TIMEOUT'), 'numpy' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_THREAD_TIMEOUT"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env).stdout.split()
    assert out == [runtime.PROCESS_ENV["OPENBLAS_THREAD_TIMEOUT"], "False"]
