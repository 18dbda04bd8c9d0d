"""The precompiled event-packet head packs the same bytes as the general function."""

from __future__ import annotations

import numpy as np
import pytest

from evpr_dataset.recording import messages as msgs


@pytest.mark.parametrize("frame_id", ["davis346", "", "a", "cam_left_0", "ünï"])
@pytest.mark.parametrize("sensor_size", [(346, 260), (640, 480), (1, 1)])
def test_event_packet_heads_equal_event_packet_head(frame_id: str,
                                                    sensor_size: tuple[int, int]) -> None:
    heads = msgs.EventPacketHeads(sensor_size, frame_id)
    rng = np.random.default_rng(len(frame_id))
    times = [0, 1, 999_999, 1_000_000, (1 << 31) - 1, 1 << 31, 1_700_000_000_123_456,
             *rng.integers(0, (1 << 31) * 1_000_000, 20).tolist()]
    for seq, t in enumerate(times):
        n_bytes = 8 * (seq * 37 % 5000)
        expected = msgs.event_packet_head(n_bytes, t, seq=seq * 1_000_003,
                                          sensor_size=sensor_size, frame_id=frame_id)
        assert heads(n_bytes, t, seq * 1_000_003) == expected
        # ... and the packet parses back.
        packet = expected + bytes(n_bytes)
        parsed = msgs.parse_event_packet(packet)
        assert parsed[0] == sensor_size[0] and parsed[1] == sensor_size[1]
