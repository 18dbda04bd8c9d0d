from __future__ import annotations

import platform

import pytest

from evpr_dataset import allocator


def test_tuning_applies_on_glibc_once(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(allocator, "_tuned", False)
    for name in allocator._ENV:
        monkeypatch.delenv(name, raising=False)
    expected = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    assert allocator.tune_for_streaming() is expected
    assert allocator.tune_for_streaming() is expected  # a second call changes nothing


def test_the_users_environment_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(allocator, "_tuned", False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert allocator.tune_for_streaming() is False
    assert allocator._tuned is False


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
