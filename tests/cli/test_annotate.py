"""``evpr-dataset annotate``: start-up, its messages, and the inputs it refuses."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from evpr_dataset.annotation import AnnotationServer
from evpr_dataset.cli import cli
from evpr_dataset.cli.annotate import default_landmarks_path
from evpr_dataset.groundtruth import landmark_template, recording_identity, write_landmarks
from tests.annotation.scenes import write_traverse


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("annotate_cli")
    return (write_traverse(folder / "q.mcap", duration_s=1.0),
            write_traverse(folder / "r.mcap", frames=False, duration_s=1.0, seed=3,
                           start_offset_us=5_000_000))


@pytest.fixture
def pair(recordings: tuple[Path, Path], tmp_path: Path) -> tuple[Path, Path]:
    return (Path(shutil.copy(recordings[0], tmp_path / "q.mcap")),
            Path(shutil.copy(recordings[1], tmp_path / "r.mcap")))


def test_starts_prints_the_url_and_stops_on_ctrl_c(
    pair: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    served: list[str] = []

    def serve(self: AnnotationServer) -> None:
        served.append(self.url)
        raise KeyboardInterrupt

    monkeypatch.setattr(AnnotationServer, "serve_forever", serve)
    result = CliRunner().invoke(cli, ["annotate", "--query", str(pair[0]),
                                      "--reference", str(pair[1])])
    assert result.exit_code == 0, result.output
    assert served and served[0].startswith("http://127.0.0.1:")
    assert f"open {served[0]}" in result.output
    assert "20 frames" in result.output and "no frames: event images" in result.output
    assert str(default_landmarks_path(pair[0])) in result.output
    assert "new, written on the first mark" in result.output
    assert "stopped; landmarks are in" in result.output
    assert not default_landmarks_path(pair[0]).exists()  # nothing marked, nothing written


def test_default_landmark_files_sit_next_to_the_recordings() -> None:
    assert default_landmarks_path(Path("/data/sunset1.mcap")) == Path(
        "/data/sunset1.landmarks.csv")


def test_existing_files_are_loaded(pair: tuple[Path, Path], tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    qfile = tmp_path / "mine.json"
    write_landmarks(landmark_template(recording_identity(pair[0])), qfile)
    monkeypatch.setattr(AnnotationServer, "serve_forever", lambda self: None)
    result = CliRunner().invoke(cli, ["annotate", "--query", str(pair[0]), "--reference",
                                      str(pair[1]), "--query-landmarks", str(qfile)])
    assert result.exit_code == 0, result.output
    assert f"landmarks {qfile} (loaded)" in result.output


def test_a_recording_with_no_frames_and_no_events(pair: tuple[Path, Path],
                                                  tmp_path: Path) -> None:
    empty = write_traverse(tmp_path / "imu_only.mcap", frames=False, events=False)
    result = CliRunner().invoke(cli, ["annotate", "--query", str(pair[0]),
                                      "--reference", str(empty)])
    assert result.exit_code == 1
    assert result.output.startswith("error: the reference recording")
    assert "no APS frames and no events" in result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1


def test_a_corrupt_landmark_file(pair: tuple[Path, Path]) -> None:
    qfile = default_landmarks_path(pair[0])
    qfile.write_text("# recording_start_us: 1700000000000000\nlandmark_id,t_s\nL001,1.0\n,2.0\n")
    before = qfile.read_bytes()
    result = CliRunner().invoke(cli, ["annotate", "--query", str(pair[0]),
                                      "--reference", str(pair[1])])
    assert result.exit_code == 1
    assert "error: query landmark file:" in result.output
    assert "line 4" in result.output and "landmark_id is empty" in result.output
    assert qfile.read_bytes() == before


def test_a_landmark_file_for_another_recording(pair: tuple[Path, Path], tmp_path: Path) -> None:
    rfile = tmp_path / "other.csv"
    write_landmarks(landmark_template(recording_identity(pair[0])), rfile)
    result = CliRunner().invoke(cli, ["annotate", "--query", str(pair[0]), "--reference",
                                      str(pair[1]), "--reference-landmarks", str(rfile)])
    assert result.exit_code == 1
    assert "error: reference landmark file:" in result.output
    assert "belongs to another recording" in result.output


def test_usage_errors(pair: tuple[Path, Path], tmp_path: Path) -> None:
    runner = CliRunner()
    missing = runner.invoke(cli, ["annotate", "--query", str(pair[0])])
    assert missing.exit_code == 2 and "--reference" in missing.output
    nofile = runner.invoke(cli, ["annotate", "--query", str(tmp_path / "nope.mcap"),
                                 "--reference", str(pair[1])])
    assert nofile.exit_code == 2 and "does not exist" in nofile.output
    port = runner.invoke(cli, ["annotate", "--query", str(pair[0]), "--reference",
                               str(pair[1]), "--port", "70000"])
    assert port.exit_code == 2
    nodir = runner.invoke(cli, ["annotate", "--query", str(pair[0]), "--reference", str(pair[1]),
                                "--query-landmarks", str(tmp_path / "no" / "dir.csv")])
    assert nodir.exit_code == 1 and "does not exist" in nodir.output
    same = runner.invoke(cli, ["annotate", "--query", str(pair[0]), "--reference", str(pair[1]),
                               "--query-landmarks", str(tmp_path / "a.csv"),
                               "--reference-landmarks", str(tmp_path / "a.csv")])
    assert same.exit_code == 1 and "a landmark file each" in same.output


def test_the_index_is_built_on_the_first_start_and_loaded_on_the_second(
        pair: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(AnnotationServer, "serve_forever", lambda self: None)
    args = ["annotate", "--query", str(pair[0]), "--reference", str(pair[1])]
    first = CliRunner().invoke(cli, args)
    assert first.exit_code == 0, first.output
    folder = pair[0].with_name(pair[0].name + ".annotate")
    assert f"index built now, stored {folder}" in first.output
    second = CliRunner().invoke(cli, args)
    assert second.exit_code == 0, second.output
    assert f"index loaded from {folder}" in second.output
