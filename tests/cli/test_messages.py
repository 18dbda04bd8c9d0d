"""Bad input to ``record`` is named in one line: the file, where in it, and the fix."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from evpr_dataset.cli import cli

MOCK = "mock://?scene=bars&seed=1&rate=3e5"


def _record_error(tmp_path: Path, *args: str) -> str:
    out = tmp_path / "x.mcap"
    result = CliRunner().invoke(cli, ["record", str(out), "--duration", "0.1", "--no-realtime",
                                      *args])
    assert result.exit_code == 1, result.output
    assert result.stdout == "" and "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert not out.exists()
    return lines[0]


@pytest.mark.parametrize(("content", "message"), [
    (b"biases:\n  PrBp: [2, 58\n  Foo: 1\n",
     "is not valid YAML at line 3, column 6: expected ',' or ']', but got ':' (while parsing "
     "a flow sequence at line 2, column 9)"),
    (b"PrBp_coarse: 2\nPrBp_fine: 58: 3\n",
     "is not valid YAML at line 2, column 14: mapping values are not allowed here"),
    (b"PrBp_coarse: \x01\n", "is not valid YAML at character 14: #x0001 is not allowed in YAML"),
    (b"\xff\xfe\x00junk", "is not UTF-8 text (byte 0)"),
    (b"", "a bias preset must be a YAML mapping of bias keys ('<bias>_<field>: value' "
          "lines), got nothing (the file is empty)"),
    (b"- 1\n- 2\n", "got a list"),
])
def test_a_broken_bias_file_is_one_line(tmp_path: Path, content: bytes, message: str) -> None:
    biases = tmp_path / "mine.yaml"
    biases.write_bytes(content)
    line = _record_error(tmp_path, "--device", MOCK, "--biases", str(biases))
    assert str(biases) in line and message in line, line


def test_access_denied_names_no_serial_nobody_gave(tmp_path: Path) -> None:
    line = _record_error(tmp_path, "--device", MOCK + "&access_denied=1")
    assert line.startswith("error: no permission to open the camera;"), line
    assert "serial" not in line and "setup-udev" in line
    # A serial the user did give is named, and the permission fix still follows.
    line = _record_error(tmp_path, "--device", "mock://00000391?scene=bars&access_denied=1")
    assert line.startswith("error: serial '00000391' may be on a camera that could not be "
                           "read (serials read: none): no permission"), line


def test_a_binary_hot_pixel_list_is_not_echoed(tmp_path: Path) -> None:
    import numpy as np

    from tests.exporters.test_exporters import _recording

    src = tmp_path / "in.mcap"
    _recording(src, n=200, frames=False)
    hot = tmp_path / "hot.txt"
    hot.write_bytes(b"1, 2\n" + np.random.default_rng(3).bytes(2000))
    result = CliRunner().invoke(cli, ["clean", str(src), str(tmp_path / "out.mcap"),
                                      "--hot-pixels-file", str(hot)])
    assert result.exit_code == 1, result.output
    assert result.stderr.startswith(f"error: {hot} is not a text file (line ")
    assert result.stderr.endswith("holds non-text bytes); a hot-pixel list holds 'x, y' per "
                                  "line\n")
    assert result.stderr[:-1].isprintable()  # one line, no bytes of the file
    assert not (tmp_path / "out.mcap").exists()


def test_a_bad_device_option_names_the_url_not_a_scene(tmp_path: Path) -> None:
    line = _record_error(tmp_path, "--device", "mock://?scene=bars&seed=x")
    assert line == "error: mock:// URL: option seed='x' is not an integer"
    line = _record_error(tmp_path, "--device", "mock://?scene=bars&rate=-1")
    assert line.startswith("error: scene 'bars': option rate='-1' is not in [0, ")
