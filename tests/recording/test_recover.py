"""A writer killed mid-recording loses at most its open chunk; recover finishes the file."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording import RecordingReader, recover

KILLED_WRITER = textwrap.dedent("""
    import os, sys
    import numpy as np
    sys.path.insert(0, {root!r})
    from tests.conftest import random_events
    from tests.recording.helpers import sample_frames, sample_imu
    from evpr_dataset.recording import RecordingWriter
    events = random_events(400_000, span_us=4_000_000)
    rec = RecordingWriter({path!r}, chunk_bytes=128 * 1024)
    rec.set_metadata("device", {{"serial": "00000391"}})
    for frame in sample_frames():
        rec.write_frame(frame)
    rec.write_imu(sample_imu())
    for part in np.array_split(events, 40):
        rec.write_events(part)
    rec.flush()
    os._exit(9)  # killed: no close, no summary
""")


@pytest.fixture
def killed(tmp_path: Path) -> Path:
    path = tmp_path / "killed.mcap"
    root = str(Path(__file__).resolve().parents[2])
    proc = subprocess.run(
        [sys.executable, "-c", KILLED_WRITER.format(root=root, path=str(path))], check=False
    )
    assert proc.returncode == 9
    return path


def test_killed_recording_is_readable_and_recovered(killed: Path, tmp_path: Path) -> None:
    from tests.conftest import random_events

    events = random_events(400_000, span_us=4_000_000)
    with RecordingReader(killed) as rec:
        assert not rec.complete
        assert "without a footer" in rec.stop_reason
        got = rec.read_events()
        assert rec.metadata["device"] == {"serial": "00000391"}
    # flush() wrote every complete packet; only the still-open 1 ms cell was lost.
    assert np.array_equal(got, events[: got.size])
    assert events.size - got.size < 2_000
    out = tmp_path / "fixed.mcap"
    result = recover(killed, out)
    assert not result.was_complete and result.events == got.size
    assert result.frames == 3 and result.imu_samples == 50
    with RecordingReader(out) as rec:
        assert rec.complete and rec.stop_reason == ""
        assert np.array_equal(rec.read_events(), got)
        assert len(list(rec.iter_frames())) == 3
        assert rec.metadata["evpr.recovered_from"]["was_complete"] is False
        assert rec.metadata["device"] == {"serial": "00000391"}


def test_recover_refuses_to_overwrite_its_input(killed: Path) -> None:
    with pytest.raises(RecordingError, match="other than the input"):
        recover(killed, killed)
    with RecordingReader(killed) as rec:
        assert not rec.complete


def test_recover_writes_nothing_from_a_file_without_a_complete_chunk(tmp_path: Path) -> None:
    """A file cut inside its first chunk holds nothing: no empty recording is made of it."""
    from evpr_dataset.recording.mcap_io import load_index
    from tests.recording.helpers import write_sample

    full = tmp_path / "full.mcap"
    write_sample(full, chunk_bytes=64 * 1024)
    with open(full, "rb") as fh:
        first = load_index(fh, str(full)).chunks[0]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: first.offset + first.length - 1])
    out = tmp_path / "out.mcap"
    with pytest.raises(RecordingError, match=r"is truncated.*cannot restore anything"):
        recover(cut, out)
    assert not out.exists()


def test_recover_keeps_the_nmea_sentences(tmp_path: Path) -> None:
    from evpr_dataset.recording import RecordingWriter
    from tests.conftest import random_events

    path = tmp_path / "gps.mcap"
    events = random_events(50_000, span_us=3_000_000)
    with RecordingWriter(path, chunk_bytes=64 * 1024) as rec:
        for k, part in enumerate(np.array_split(events, 30)):
            rec.write_events(part)
            rec.write_nmea(int(part["t"][0]), f"$GPTXT,{k}*00", frame_id="gps")
    data = path.read_bytes()
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(data[: len(data) // 2])
    out = tmp_path / "fixed.mcap"
    result = recover(killed, out)
    with RecordingReader(killed) as cut, RecordingReader(out) as r:
        kept = cut.read_nmea()
        assert 0 < len(kept) == result.nmea_sentences and r.read_nmea() == kept
