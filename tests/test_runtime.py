from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

from evpr_dataset import runtime


def test_tuning_applies_on_glibc_once() -> None:
    # In a process of its own: tuned, the test process would keep every later test's peak.
    code = ("from evpr_dataset import runtime; "
            "print(runtime.tune_for_streaming(), runtime.tune_for_streaming())")
    env = {k: v for k, v in os.environ.items() if k not in runtime._ENV}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env).stdout.split()
    expected = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    assert out == [str(expected)] * 2  # a second call changes nothing


def test_the_users_environment_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runtime, "_tuned", False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert runtime.tune_for_streaming() is False
    assert runtime._tuned is False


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
