"""``dataset fetch``: the real download code against a local HTTP server on 127.0.0.1."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
from click.testing import CliRunner

from evpr_dataset.cli import cli
from evpr_dataset.datasets import CatalogError, load_catalog, transfer
from evpr_dataset.datasets import download as dl
from evpr_dataset.datasets.download import MD5_CACHE, fetch_dataset
from evpr_dataset.datasets.transfer import DownloadError, file_write_problem
from tests.datasets.http_server import FileServer

BAG_A = "dvs_vpr_mini_a.bag"
BAG_B = "dvs_vpr_mini_b.bag"


def _bytes(n: int, seed: int) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


FILES = {
    BAG_A: _bytes(200_000, 1),
    "a_concat.nmea": b"$GPRMC,170039.00,A,2728.0,S,15300.0,E,0.0,0.0,210420,,,A*00\r\n" * 40,
    "dvs_vpr_mini_a_hot_pixels.txt": b"10, 20\n30, 40\n",
    BAG_B: _bytes(150_000, 2),
    "b_concat.nmea": b"$GPRMC,172431.00,A,2728.0,S,15300.0,E,0.0,0.0,220420,,,A*00\r\n" * 30,
    "dvs_vpr_mini_b_hot_pixels.txt": b"5, 6\n",
}


def _md5(data: bytes) -> str:
    return hashlib.md5(data, usedforsecurity=False).hexdigest()


def write_catalog(path: Path, files: dict[str, bytes], *, wrong_md5: str | None = None,
                  base_url: str = "https://example.invalid/records/1/files/") -> Path:
    """A catalog of two traverses ``a`` and ``b`` in the packaged schema."""
    def entry(name: str, published: bool = True) -> dict[str, Any]:
        md5 = _md5(files[name]) if published else None
        if name == wrong_md5:
            md5 = "0" * 32
        return {"name": name, "md5": md5}

    traverses = {
        t: {"bag": entry(f"dvs_vpr_mini_{t}.bag"), "nmea": entry(f"{t}_concat.nmea"),
            "hot_pixels": entry(f"dvs_vpr_mini_{t}_hot_pixels.txt", published=False),
            "parquet": None, "video_beginning": {"table": 1587452582.35}}
        for t in ("a", "b")
    }
    path.write_text(json.dumps({
        "name": "mini-vpr", "sensor_size": [346, 260], "base_url": base_url,
        "url_suffix": "?download=1", "offset_tables": {"table": "made up for the tests"},
        "default_offset_table": "table", "reference": "a", "queries": ["b"],
        "checksum_source": "the test's own md5 sums", "traverses": traverses,
    }))
    return path


class Env(NamedTuple):
    server: FileServer
    catalog_path: Path
    dest: Path


@pytest.fixture
def env(tmp_path: Path) -> Iterator[Env]:
    with FileServer(FILES) as server:
        yield Env(server, write_catalog(tmp_path / "mini.json", FILES), tmp_path / "data")


def _fetch(env: Env, **kw: Any) -> list[dl.FetchedFile]:
    kw.setdefault("base_url", env.server.base_url)
    kw.setdefault("retry_wait_s", 0.0)
    kw.setdefault("timeout_s", 10.0)
    return fetch_dataset(load_catalog(env.catalog_path), env.dest, **kw)


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name != MD5_CACHE)


def test_fetch_downloads_and_verifies_every_file(env: Env, monkeypatch: pytest.MonkeyPatch
                                                 ) -> None:
    files = _fetch(env)
    assert [f.path.name for f in files] == list(FILES)
    for f in files:
        assert f.path.read_bytes() == FILES[f.path.name]
        assert f.md5 == _md5(FILES[f.path.name]) and f.how == "downloaded"
        assert f.size == len(FILES[f.path.name])
    assert {f.path.name: f.verified for f in files} == {n: "hot_pixels" not in n for n in FILES}
    assert files[2].status == "not verified (no published checksum)"
    assert files[0].status == "verified (md5)"
    assert _leftovers(env.dest) == sorted(FILES)  # no .part, no temporaries
    # A second run asks the server for nothing and, thanks to the sidecar, hashes nothing.
    n_requests = len(env.server.requests)
    monkeypatch.setattr(dl, "_hash_file", lambda *a: pytest.fail("hashed again"))
    again = _fetch(env)
    assert [f.how for f in again] == ["present"] * len(FILES)
    assert len(env.server.requests) == n_requests


def test_a_changed_file_is_hashed_again_and_refused(env: Env) -> None:
    _fetch(env, traverses=["a"])
    bag = env.dest / BAG_A
    data = bytearray(FILES[BAG_A])
    data[5] ^= 1
    bag.write_bytes(bytes(data))
    os.utime(bag, ns=(1, 1))
    with pytest.raises(DownloadError, match=rf"{BAG_A} is there but its md5 .* move it away"):
        _fetch(env, traverses=["a"])
    assert bag.read_bytes() == bytes(data)  # the user's file is left alone


def test_dropped_connection_resumes_with_a_range_for_the_missing_bytes(env: Env) -> None:
    env.server.drop_after[BAG_A] = 70_000
    env.server.drops_left[BAG_A] = 1
    files = _fetch(env, traverses=["a"])
    assert (env.dest / BAG_A).read_bytes() == FILES[BAG_A]
    assert env.server.asked(BAG_A) == [None, "bytes=70000-"]
    assert files[0].verified


def test_a_rerun_resumes_the_part_a_failed_run_kept(env: Env) -> None:
    env.server.drop_after[BAG_A] = 60_000
    with pytest.raises(DownloadError, match=r"closed after 60000 of .* \(tried 2 times\).* "
                                            r"is kept and a rerun resumes it"):
        _fetch(env, traverses=["a"], retries=1)
    part = env.dest / f"{BAG_A}.part"
    assert not (env.dest / BAG_A).exists()
    assert part.read_bytes() == FILES[BAG_A][:120_000]  # two drops of 60000 bytes
    assert env.server.asked(BAG_A) == [None, "bytes=60000-"]
    env.server.drop_after.clear()
    env.server.requests.clear()
    files = _fetch(env, traverses=["a"])
    assert env.server.asked(BAG_A) == ["bytes=120000-"]  # only the missing bytes
    assert (env.dest / BAG_A).read_bytes() == FILES[BAG_A]
    assert files[0].how == "resumed" and not part.exists()


def test_a_server_that_ignores_the_range_is_read_from_the_start(env: Env) -> None:
    env.dest.mkdir()
    (env.dest / f"{BAG_A}.part").write_bytes(FILES[BAG_A][:50_000])
    env.server.ignore_range.add(BAG_A)
    _fetch(env, traverses=["a"])
    assert env.server.asked(BAG_A) == ["bytes=50000-"]
    assert (env.dest / BAG_A).read_bytes() == FILES[BAG_A]  # not the part + the whole file


def test_a_part_that_is_already_whole_is_finished_on_416(env: Env) -> None:
    env.dest.mkdir()
    (env.dest / f"{BAG_A}.part").write_bytes(FILES[BAG_A])
    files = _fetch(env, traverses=["a"])
    assert env.server.asked(BAG_A) == [f"bytes={len(FILES[BAG_A])}-"]
    assert (env.dest / BAG_A).read_bytes() == FILES[BAG_A] and files[0].how == "resumed"


def test_a_redirect_keeps_the_range(env: Env) -> None:
    env.server.files["real/" + BAG_A] = FILES[BAG_A]
    env.server.redirect[BAG_A] = "/real/" + BAG_A
    env.server.drop_after["real/" + BAG_A] = 1000
    env.server.drops_left["real/" + BAG_A] = 1
    _fetch(env, traverses=["a"])
    assert env.server.asked("real/" + BAG_A) == [None, "bytes=1000-"]
    assert (env.dest / BAG_A).read_bytes() == FILES[BAG_A]


def test_a_wrong_checksum_is_kept_as_bad_never_under_the_name(env: Env, tmp_path: Path
                                                              ) -> None:
    cat = write_catalog(tmp_path / "wrong.json", FILES, wrong_md5="a_concat.nmea")
    with pytest.raises(DownloadError, match=r"a_concat.nmea: md5 \w+ does not match the "
                                            r"published 0{32} \(the test's own md5 sums\); "
                                            r"the download is kept as .*a_concat.nmea.bad"):
        fetch_dataset(load_catalog(cat), env.dest, base_url=env.server.base_url)
    assert not (env.dest / "a_concat.nmea").exists()
    assert (env.dest / "a_concat.nmea.bad").read_bytes() == FILES["a_concat.nmea"]
    assert (env.dest / BAG_A).is_file()  # what was verified before stays
    assert not list(env.dest.glob("*.part"))


def test_404_and_server_errors(env: Env) -> None:
    env.server.missing.add("a_concat.nmea")
    with pytest.raises(DownloadError, match=r"http://127.0.0.1:\d+/a_concat.nmea: HTTP 404 "
                                            r"Not Found; the file is not at this address"):
        _fetch(env, traverses=["a"])
    assert _leftovers(env.dest) == [BAG_A]  # no empty part left behind
    env.server.missing.clear()
    env.server.answers["a_concat.nmea"] = [503, 503]  # transient: retried
    _fetch(env, traverses=["a"])
    assert env.server.asked("a_concat.nmea")[-3:] == [None, None, None]
    env.server.answers["b_concat.nmea"] = [503] * 5
    with pytest.raises(DownloadError, match=r"HTTP 503 .* \(tried 2 times\); nothing was kept"):
        _fetch(env, traverses=["b"], retries=1)


def test_not_enough_disk_space(env: Env, monkeypatch: pytest.MonkeyPatch) -> None:
    real = shutil.disk_usage
    monkeypatch.setattr(shutil, "disk_usage",
                        lambda p: real(p)._replace(free=100_000))
    with pytest.raises(DownloadError, match=rf"not enough disk space for {BAG_A}: it needs "
                                            r"200 kB more, .* has 100 kB free"):
        _fetch(env, traverses=["a"])
    assert _leftovers(env.dest) == []


def test_the_disk_filling_up_while_writing(env: Env, monkeypatch: pytest.MonkeyPatch) -> None:
    real = shutil.disk_usage
    calls = []

    def usage(path: Any) -> Any:
        calls.append(path)
        return real(path)._replace(free=10**12 if len(calls) == 1 else 1000)

    monkeypatch.setattr(shutil, "disk_usage", usage)
    monkeypatch.setattr(transfer, "DISK_CHECK_BYTES", 16_384)
    monkeypatch.setattr(transfer, "CHUNK_BYTES", 8192)
    with pytest.raises(DownloadError, match=r"not enough disk space .* \(the part is kept and "
                                            r"a rerun resumes it"):
        _fetch(env, traverses=["a"])
    part = env.dest / f"{BAG_A}.part"
    assert part.read_bytes() == FILES[BAG_A][:16_384]
    assert not (env.dest / BAG_A).exists()


def test_a_full_disk_is_one_line_naming_the_file(tmp_path: Path) -> None:
    line = file_write_problem(tmp_path / "x.bag.part", OSError(errno.ENOSPC, "No space left"))
    assert line.startswith(f"the disk is full while writing {tmp_path / 'x.bag.part'}")
    assert "a rerun resumes it" in line and "\n" not in line


def test_from_a_folder_links_or_copies_verified_files(env: Env, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    for name, data in FILES.items():
        (mine / name).write_bytes(data)
    files = _fetch(env, traverses=["a"], from_dir=mine)
    assert [f.how for f in files] == ["linked"] * 3
    assert os.path.samefile(env.dest / BAG_A, mine / BAG_A)
    assert env.server.requests == []

    def no_link(src: Any, dst: Any) -> None:
        raise OSError(errno.EXDEV, "Invalid cross-device link")

    monkeypatch.setattr(os, "link", no_link)
    files = _fetch(env, traverses=["b"], from_dir=mine)
    assert [f.how for f in files] == ["copied"] * 3
    assert (env.dest / BAG_B).read_bytes() == FILES[BAG_B]
    assert not os.path.samefile(env.dest / BAG_B, mine / BAG_B)
    assert _leftovers(env.dest) == sorted(FILES)


def test_from_a_folder_refuses_wrong_and_missing_files(env: Env, tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / BAG_A).write_bytes(FILES[BAG_A][:-1] + b"?")
    with pytest.raises(DownloadError, match=rf"mine/{BAG_A}: md5 \w+ does not match the "
                                            r"published .*nothing was written"):
        _fetch(env, traverses=["a"], from_dir=mine)
    assert not env.dest.exists() or _leftovers(env.dest) == []
    (mine / BAG_A).write_bytes(FILES[BAG_A])
    with pytest.raises(DownloadError, match=r"a_concat.nmea \(a's nmea file\) is not in "
                                            r".*mine; put it there, or fetch without --from"):
        _fetch(env, traverses=["a"], from_dir=mine)
    assert _leftovers(env.dest) == [BAG_A]


def test_an_unknown_traverse_names_the_valid_ones(env: Env) -> None:
    with pytest.raises(CatalogError, match=r"traverse 'c' is not in mini-vpr .*: a, b"):
        _fetch(env, traverses=["a", "c"])
    assert not env.dest.exists()  # refused before anything was made


def _one_error_line(result: Any, code: int = 1) -> str:
    out = str(result.output)
    assert result.exit_code == code, out
    assert "Traceback" not in out
    if code == 1:
        assert out.startswith("error: ") and out.strip().count("\n") == 0
    return out


def test_cli_fetch_end_to_end(env: Env) -> None:
    args = ["dataset", "fetch", "mini-vpr", str(env.dest), "--catalog", str(env.catalog_path),
            "--base-url", env.server.base_url]
    result = CliRunner().invoke(cli, [*args, "--traverse", "b"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].split() == ["file", "size", "how", "checksum"]
    assert lines[1].split()[:4] == [BAG_B, "150", "kB", "downloaded"]
    assert lines[1].endswith("verified (md5)")
    assert lines[3].endswith("not verified (no published checksum)")
    assert lines[-1] == f"3 files in {env.dest}; 1 not verified (no published checksum)"
    assert sorted(p.name for p in env.dest.glob("*_b*")) == sorted(
        n for n in FILES if "_b" in n)
    as_json = CliRunner().invoke(cli, [*args, "--traverse", "b", "--json"])
    assert [f["how"] for f in json.loads(as_json.output)] == ["present"] * 3
    # The catalog path may stand for the dataset name too.
    whole = CliRunner().invoke(cli, ["dataset", "fetch", str(env.catalog_path), str(env.dest),
                                     "--base-url", env.server.base_url])
    assert whole.exit_code == 0, whole.output
    assert len(whole.output.splitlines()) == 1 + len(FILES) + 1


def test_cli_fetch_bad_input(env: Env, tmp_path: Path) -> None:
    args = ["dataset", "fetch", "mini-vpr", str(env.dest), "--catalog", str(env.catalog_path),
            "--base-url", env.server.base_url]
    line = _one_error_line(CliRunner().invoke(cli, [*args, "--traverse", "sunset9"]))
    assert "traverse 'sunset9' is not in mini-vpr" in line and ": a, b" in line
    line = _one_error_line(CliRunner().invoke(
        cli, ["dataset", "fetch", "brisbane-event-vpr", str(env.dest), "--catalog",
              str(env.catalog_path)]))
    assert "describes the dataset 'mini-vpr', not 'brisbane-event-vpr'" in line
    line = _one_error_line(CliRunner().invoke(cli, ["dataset", "fetch", "nope", str(env.dest)]))
    assert "'nope' is neither a known dataset (brisbane-event-vpr)" in line
    wrong = write_catalog(tmp_path / "wrong.json", FILES, wrong_md5=BAG_A)
    line = _one_error_line(CliRunner().invoke(
        cli, ["dataset", "fetch", str(wrong), str(env.dest), "--base-url", env.server.base_url,
              "--traverse", "a"]))
    assert f"{BAG_A}: md5" in line and f"{BAG_A}.bad" in line
    usage = _one_error_line(CliRunner().invoke(cli, [*args[:-1], "ftp://x/"]), code=2)
    assert "not an http:// or https:// address" in usage
    assert not (env.dest / BAG_A).exists()


def test_cli_lists_the_dataset_group() -> None:
    result = CliRunner().invoke(cli, ["--help"])
    assert "dataset" in result.output and "Published datasets" in result.output
    sub = CliRunner().invoke(cli, ["dataset", "fetch", "--help"])
    assert sub.exit_code == 0 and "--from" in sub.output and "--base-url" in sub.output
