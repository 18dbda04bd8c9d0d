"""The annotation index: built once beside the recording, loaded after, rebuilt on change."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.annotation import Traverse
from evpr_dataset.annotation.index import MAX_THUMBS, index_folder, thumb_step_us
from tests.annotation.conftest import Pair
from tests.annotation.scenes import write_traverse


def test_the_first_start_builds_and_stores_the_index_the_second_loads_it(pair: Pair) -> None:
    with Traverse(pair.query, role="query") as first:
        assert first.index.built
        frames, counts = first.frame_times.copy(), first.timeline.counts
        stops = first.detected_stationary()
        thumbs = first.thumbnails()["t_us"]
    assert (index_folder(pair.query) / "index.json").is_file()
    with Traverse(pair.query, role="query") as second:
        assert not second.index.built
        np.testing.assert_array_equal(second.frame_times, frames)
        assert second.timeline.counts == counts
        assert second.detected_stationary() == stops
        assert second.thumbnails()["t_us"] == thumbs
        assert second.thumbnail_png(0).startswith(b"\x89PNG")
    # The same as indexing without the stored index.
    with Traverse(pair.query, role="query", use_index=False) as fresh:
        np.testing.assert_array_equal(fresh.frame_times, frames)
        assert fresh.timeline.counts == counts


def test_a_changed_recording_is_indexed_again(pair: Pair) -> None:
    with Traverse(pair.query, role="query") as t:
        assert t.index.built
        n = t.frame_times.size
    write_traverse(pair.query, duration_s=2.0, seed=3)  # rewritten: another file
    with Traverse(pair.query, role="query") as t:
        assert t.index.built
        assert t.frame_times.size != n


def test_a_damaged_index_is_rebuilt_not_trusted(pair: Pair) -> None:
    with Traverse(pair.reference, role="reference") as t:
        counts = t.timeline.counts
    folder = index_folder(pair.reference)
    (folder / "counts.npy").write_bytes(b"not numpy")
    with Traverse(pair.reference, role="reference") as t:
        assert t.index.built
        assert t.timeline.counts == counts


def test_event_only_recordings_get_event_thumbnails(pair: Pair) -> None:
    with Traverse(pair.reference, role="reference") as t:
        times = t.thumbnails()["t_us"]
        assert len(times) == 5  # one a second over 5 s
        img = t.index.thumbnail(2)
        assert img.shape[1] == 96
        # The camera drives past stripes: events make the thumbnail differ from grey.
        assert np.count_nonzero(img != 128) > 0


def test_an_unwritable_folder_stores_the_index_in_the_user_cache(
    pair: Pair, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    # A file where the index folder's parent would need a temporary folder: the beside
    # location fails, as in a read-only folder (chmod does not stop root).
    real = tempfile.mkdtemp

    def refuse_beside(prefix: str = "", dir: str | os.PathLike[str] | None = None) -> str:
        if dir is not None and Path(dir) == pair.query.parent:
            raise PermissionError("read-only")
        return str(real(prefix=prefix, dir=dir))

    monkeypatch.setattr(tempfile, "mkdtemp", refuse_beside)
    with Traverse(pair.query, role="query") as t:
        assert t.index.built
        assert str(t.index.folder).startswith(str(tmp_path / "cache"))
    with Traverse(pair.query, role="query") as t:
        assert not t.index.built
    shutil.rmtree(tmp_path / "cache")


def test_thumbnail_spacing_caps_their_number() -> None:
    assert thumb_step_us(5_000_000) == 1_000_000
    assert -(-3_600_000_000 // thumb_step_us(3_600_000_000)) <= MAX_THUMBS
