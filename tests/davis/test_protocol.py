from __future__ import annotations

import itertools
import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evpr_dataset.davis.decoder import Decoded, Decoder
from evpr_dataset.davis.encoder import Encoder, FrameToEncode, ImuEncoding
from evpr_dataset.davis.errors import ProtocolError
from evpr_dataset.davis.words import StreamLayout, decode_registers, encode_registers
from evpr_dataset.errors import EvprError
from evpr_dataset.events import EVENT_DTYPE, EventArray, join_events
from evpr_dataset.samples import IMU_DTYPE, SPECIAL_DTYPE, SpecialKind

G = 9.80665


def words(*w: int) -> npt.NDArray[np.uint16]:
    return np.array(w, dtype=np.uint16)


def events_of(d: Decoded) -> list[tuple[int, int, int, int]]:
    return [(int(e["t"]), int(e["x"]), int(e["y"]), int(e["p"])) for e in d.events]


# --- the reference's word-level examples ---------------------------------------------------


def test_dvs_example_section_5_5() -> None:
    d = Decoder().decode(words(0x84D2, 0x1064, 0x3032, 0x2033, 0x3040))
    assert events_of(d) == [(1234, 100, 50, 1), (1234, 100, 51, 0), (1234, 100, 64, 1)]


def test_timestamp_example_section_8_4() -> None:
    dec = Decoder()
    d = dec.decode(words(0x8001, 0x1000, 0x3000, 0x7001, 0x1001, 0x2005))
    assert events_of(d) == [(1, 0, 0, 1), (32768, 1, 5, 0)]
    assert dec.stats.garbled_words == 0


def test_big_wrap_after_65536_wraps() -> None:
    dec = Decoder()
    stream = np.concatenate([words(0x8005, 0x1002, 0x3003), np.full(65536, 0x7001, np.uint16),
                             words(0x8010, 0x1004, 0x3006, 0x0005, 0x53E5,
                                   *([0x5000] * 14), 0x0007)])
    d = dec.decode(stream)
    assert events_of(d) == [(5, 2, 3, 1), ((1 << 31) + 16, 4, 6, 1)]
    wraps = d.special[d.special["kind"] == SpecialKind.TIMESTAMP_WRAP]
    assert wraps.size == 1 and int(wraps["t"][0]) == 1 << 31 and int(wraps["data"][0]) == 1
    assert dec.stats.big_wraps == 1
    # The libcaer bug: other event types after the big wrap kept the old epoch.
    assert int(d.imu["t"][0]) == (1 << 31) + 16


def _frame_words(reset: int, values: list[list[int]], *, roi: tuple[int, int, int, int] = (
        10, 20, 11, 21)) -> list[int]:
    w = [0x8001, 8, 0x6000 | 100, 0x6000, 0x6000]
    for v in roi:
        w += [0x5100 | (v >> 8), 0x5200 | (v & 0xFF)]
    for _ in range(len(values)):
        w += [11] + [0x4000 | reset] * len(values[0]) + [13]
    w += [0x8005, 14, 0x8010, 15]
    for col in values:
        w += [12] + [0x4000 | (reset - v) for v in col] + [13]
    return [*w, 0x8020, 10]


def test_frame_example_reset_800() -> None:
    vals = [[1, 2], [3, 799]]
    d = Decoder().decode(words(*_frame_words(800, vals)))
    (f,) = d.frames
    assert f.image.tolist() == [[1 << 6, 2 << 6], [3 << 6, 799 << 6]]
    assert (f.position_x, f.position_y) == (10, 20)
    assert (f.start_of_frame_us, f.exposure_start_us, f.exposure_end_us,
            f.end_of_frame_us) == (1, 5, 16, 32)
    assert f.exposure_cycles == 100 and f.global_shutter


def test_frame_reset_below_384_is_forced_white() -> None:
    d = Decoder().decode(words(*_frame_words(300, [[5, 6], [7, 8]])))
    assert d.frames[0].image.tolist() == [[65472, 65472], [65472, 65472]]


def test_imu_example_section_8_4() -> None:
    sample = [0x0005, 0x53E5, 0x5000, 0x5000, 0x5000, 0x5000, 0x5020, 0x5000,
              0x5000, 0x5000, 0x5000, 0x5000, 0x5000, 0x5000, 0x5000, 0x5000, 0x0007]
    d = Decoder().decode(words(0x8003, *sample))
    (s,) = d.imu
    assert s["az"] == pytest.approx(1.0 * G)  # raw 8192 at ±4 g
    assert s["ax"] == 0 and s["gx"] == 0
    assert s["temperature_c"] == pytest.approx(35.0)
    d2 = Decoder(StreamLayout(imu_type=2)).decode(words(0x8003, *sample))
    assert d2.imu["temperature_c"][0] == pytest.approx(21.0)


def test_imu_state_machine_matches_the_fast_path() -> None:
    # Cut across two transfers, the sample goes through the word-by-word state machine.
    sample = [0x0005, 0x53E9, 0x507F, 0x50FF, 0x5080, 0x5000, 0x5001, 0x5002,
              0x5003, 0x5004, 0x5005, 0x5006, 0x50F0, 0x5000, 0x500A, 0x500B, 0x0007]
    fast = Decoder().decode(words(0x8003, *sample)).imu
    dec = Decoder()
    first = dec.decode(words(0x8003, *sample[:8]))
    slow = dec.decode(words(*sample[8:])).imu
    assert first.imu.size == 0
    assert fast.tobytes() == slow.tobytes()
    # Scale byte 0xE9: all sensors on, accel ±8 g (4096 LSB/g), gyro ±500 °/s (65.536).
    assert fast["ax"][0] == pytest.approx(32767 / 4096 * G)
    assert fast["ay"][0] == pytest.approx(-32768 / 4096 * G)
    assert fast["az"][0] == pytest.approx(0x0102 / 4096 * G)
    assert fast["temperature_c"][0] == pytest.approx(0x0304 / 340 + 35)
    assert fast["gx"][0] == pytest.approx(0x0506 / 65.536 * math.pi / 180)
    assert fast["gy"][0] == pytest.approx(-4096 / 65.536 * math.pi / 180)
    assert fast["gz"][0] == pytest.approx(0x0A0B / 65.536 * math.pi / 180)


def test_imu_with_sensors_off_skips_their_bytes() -> None:
    # accel + gyro on, temperature off: 12 data bytes, temperature NaN.
    sample = [0x0005, 0x53C5, *([0x5000] * 4), 0x5010, 0x5000, *([0x5000] * 5), 0x5001,
              0x0007]
    d = Decoder().decode(words(0x8003, *sample))
    assert d.imu["az"][0] == pytest.approx(4096 / 8192 * G)
    assert math.isnan(d.imu["temperature_c"][0])
    assert d.imu["gz"][0] == pytest.approx(1 / 65.536 * math.pi / 180)


# --- where libcaer is wrong or silent (reference addendum) ---------------------------------


def test_events_after_a_reset_continue_the_timeline() -> None:
    dec = Decoder()
    d = dec.decode(words(0x8064, 0x1001, 0x3001, 0x0001, 0x8005, 0x1002, 0x3002))
    assert events_of(d) == [(100, 1, 1, 1), (101 + 5, 2, 2, 1)]
    assert d.resets == (101,)
    resets = d.special[d.special["kind"] == SpecialKind.TIMESTAMP_RESET]
    assert resets["t"].tolist() == [101]


def test_adc_samples_are_masked_to_10_bits() -> None:
    w = _frame_words(800, [[1, 2], [3, 4]])
    i = w.index(0x4000 | (800 - 4))
    w[i] |= 0x0C00
    dec = Decoder()
    d = dec.decode(words(*w))
    assert d.frames[0].image[1, 1] == 4 << 6
    assert dec.stats.adc_out_of_range == 1


def test_imu_flip_saturates() -> None:
    sample = [0x0005, 0x53E5, 0x5080, 0x5000, *([0x5000] * 12), 0x0007]  # ax raw -32768
    d = Decoder(StreamLayout(imu_orientation=0b100)).decode(words(0x8003, *sample))
    assert d.imu["ax"][0] == pytest.approx(32767 / 8192 * G)


def test_repeated_imu_end_emits_nothing() -> None:
    sample = [0x0005, 0x53E5, *([0x5000] * 14), 0x0007]
    dec = Decoder()
    d = dec.decode(words(0x8003, *sample, 0x8004, 0x0007))
    assert d.imu.size == 1
    assert dec.stats.imu_anomalies == 1


def test_frame_with_a_short_column_is_dropped() -> None:
    w = _frame_words(800, [[1, 2], [3, 4]])
    i = w.index(0x4000 | (800 - 4))
    del w[i]
    dec = Decoder()
    assert dec.decode(words(*w)).frames == ()
    assert dec.stats.incomplete_frames == 1


def test_imu_data_before_a_scale_byte_is_dropped() -> None:
    dec = Decoder()
    d = dec.decode(words(0x8003, 0x0005, *([0x5000] * 14), 0x0007))
    assert d.imu.size == 0
    assert dec.stats.imu_dropped_samples == 1 and dec.stats.imu_anomalies == 14


def test_column_without_row_after_reset_is_dropped() -> None:
    dec = Decoder()
    d = dec.decode(words(0x8001, 0x1005, 0x3001, 0x0001, 0x8002, 0x3002, 0x1006, 0x3003))
    assert [(e[1], e[2]) for e in events_of(d)] == [(5, 1), (6, 3)]
    assert dec.stats.columns_without_row == 1


def test_extra_exposure_words_imu_bytes_and_empty_scale_are_anomalies() -> None:
    w = _frame_words(800, [[1, 2], [3, 4]])
    w.insert(5, 0x6000)  # a fourth exposure word
    dec = Decoder()
    assert len(dec.decode(words(*w)).frames) == 1
    assert dec.stats.aps_anomalies == 1
    dec = Decoder()
    sample = [0x0005, 0x53E5, *([0x5000] * 15), 0x0007]
    assert dec.decode(words(0x8003, *sample)).imu.size == 1
    assert dec.stats.imu_anomalies == 1
    dec = Decoder()
    assert dec.decode(words(0x8003, 0x0005, 0x5305, 0x0007)).imu.size == 0
    assert dec.stats.imu_anomalies >= 1 and dec.stats.imu_dropped_samples == 1


def test_bad_addresses_unknown_codes_and_non_monotonic_time_are_counted() -> None:
    dec = Decoder()
    d = dec.decode(words(0x8010, 0x1000 | 346, 0x3001, 0x1005, 0x3000 | 260, 0x3002,
                         0x0000, 0x0006, 0x0012, 0x5400, 0x6400, 0x8008, 0x1007, 0x3003))
    assert [(e[0], e[1], e[2]) for e in events_of(d)] == [(16, 5, 2), (16, 7, 3)]
    s = dec.stats
    assert s.bad_row_addresses == 1
    assert s.bad_column_addresses == 1
    assert s.columns_without_row == 1  # the column after the bad row word has no row yet
    assert s.unknown_special_codes == 3
    assert s.unknown_misc_codes == 2
    assert s.non_monotonic_timestamps == 1
    assert s.garbled_words == 9


def test_wait_for_reset_skips_what_came_before() -> None:
    dec = Decoder(wait_for_reset=True)
    d = dec.decode(words(0x8010, 0x1001, 0x3001))
    assert d.events.size == 0 and dec.waiting_for_reset
    d = dec.decode(words(0x8011, 0x0001, 0x8002, 0x1001, 0x3001))
    assert events_of(d) == [(2, 1, 1, 1)]
    assert dec.stats.skipped_words == 4


def test_odd_byte_is_carried_to_the_next_transfer() -> None:
    raw = words(0x84D2, 0x1064, 0x3032).tobytes()
    dec = Decoder()
    a = dec.decode(raw[:3])
    b = dec.decode(raw[3:])
    assert events_of(a) == [] and events_of(b) == [(1234, 100, 50, 1)]
    assert dec.stats.odd_byte_transfers == 1


def test_without_invert_xy_rows_are_y() -> None:
    lay = StreamLayout(dvs_columns=346, dvs_rows=260, dvs_orientation=0)
    assert lay.sensor_size == (346, 260)
    d = Decoder(lay).decode(words(0x8001, 0x1000 | 200, 0x3000 | 300))
    assert events_of(d) == [(1, 300, 200, 1)]


def test_registers_payload_round_trip() -> None:
    entries = [(0, 2, 1), (0, 2, 0), (5, 35, 0x8410)]
    payload = encode_registers(entries)
    assert payload[:6] == bytes([0, 2, 0, 0, 0, 1])
    assert decode_registers(payload) == entries
    with pytest.raises(ProtocolError, match="6-byte entries"):
        decode_registers(payload[:5])


# --- encoder → decoder ----------------------------------------------------------------------


def _events(n: int, seed: int, span: int = 3_000_000) -> EventArray:
    rng = np.random.default_rng(seed)
    ev = np.zeros(n, dtype=EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(0, span, n))
    ev["x"] = rng.integers(0, 346, n)
    ev["y"] = rng.integers(0, 260, n)
    ev["p"] = rng.integers(0, 2, n)
    return ev


@pytest.mark.parametrize("orientation", [4, 5, 6, 7, 0, 3])
def test_frames_round_trip_in_every_orientation(orientation: int) -> None:
    invert = bool(orientation & 4)
    lay = StreamLayout(aps_orientation=orientation,
                       aps_columns=260 if invert else 346, aps_rows=346 if invert else 260)
    rng = np.random.default_rng(orientation)
    img = (rng.integers(0, 1024, (30, 40)) << 6).astype(np.uint16)
    enc = Encoder(lay)
    f = FrameToEncode(img, 10, 20, 500, 700, exposure_cycles=12345, position_x=3,
                      position_y=4, global_shutter=orientation % 2 == 0)
    d = Decoder(lay).decode(np.concatenate([enc.reset(), enc.encode(frames=[f])]))
    (out,) = d.frames
    assert np.array_equal(out.image, img)
    assert (out.position_x, out.position_y, out.exposure_cycles) == (3, 4, 12345)
    assert (out.exposure_start_us, out.exposure_end_us) == (20, 500)
    assert out.global_shutter == (orientation % 2 == 0)


def test_encoder_refuses_out_of_order_and_outside_data() -> None:
    enc = Encoder()
    enc.encode(_events(10, 0, span=1000))
    with pytest.raises(ProtocolError, match="already encoded"):
        enc.encode(_events(10, 1, span=10))
    bad = _events(3, 2)
    bad["x"][1] = 400
    with pytest.raises(ProtocolError, match="outside"):
        Encoder().encode(bad)
    sp = np.zeros(1, dtype=SPECIAL_DTYPE)
    sp["kind"] = SpecialKind.TIMESTAMP_RESET
    with pytest.raises(ProtocolError, match="cannot be encoded"):
        Encoder().encode(special=sp)
    unsorted = _events(3, 3)[::-1].copy()
    with pytest.raises(ProtocolError, match="sorted"):
        Encoder().encode(unsorted)
    flat = FrameToEncode(np.zeros(10, dtype=np.uint16), 0, 0, 1, 2)
    with pytest.raises(ProtocolError, match="2-D"):
        Encoder().encode(frames=[flat])


def test_protocol_errors_are_the_projects_value_errors() -> None:
    # Bad input, not a camera problem: never an OSError, always catchable as EvprError.
    assert issubclass(ProtocolError, EvprError) and issubclass(ProtocolError, ValueError)
    assert not issubclass(ProtocolError, OSError)


def test_long_gaps_and_idle_wraps() -> None:
    ev = _events(4, 3, span=100)
    ev["t"] = [5, 10, 200_000_000, 200_000_000 + (1 << 31)]  # gaps of > 4095 wraps
    enc = Encoder()
    w = np.concatenate([enc.reset(), enc.encode(ev, until_us=(1 << 32))])
    dec = Decoder(wait_for_reset=True)
    d = dec.decode(w)
    assert np.array_equal(d.events, ev)
    assert dec.time_us == (1 << 32)
    assert dec.stats.big_wraps == 2


def test_special_events_round_trip() -> None:
    sp = np.zeros(3, dtype=SPECIAL_DTYPE)
    sp["t"] = [10, 20, 30]
    sp["kind"] = [SpecialKind.EXTERNAL_INPUT_RISING_EDGE, SpecialKind.EXTERNAL_INPUT_FALLING_EDGE,
                  SpecialKind.EXTERNAL_INPUT_PULSE]
    enc = Encoder()
    d = Decoder().decode(np.concatenate([enc.reset(), enc.encode(special=sp)]))
    got = d.special[d.special["kind"] != SpecialKind.TIMESTAMP_RESET]
    assert got["t"].tolist() == [10, 20, 30]
    assert got["kind"].tolist() == sp["kind"].tolist()


def _imu_from_raw(raw: npt.NDArray[np.int64], t: npt.NDArray[np.int64], fs_a: int, fs_g: int
                  ) -> npt.NDArray[np.void]:
    lsb_a = 65536.0 / (4 * (1 << fs_a))
    lsb_g = 65536.0 / (500 * (1 << fs_g))
    out = np.zeros(t.size, dtype=IMU_DTYPE)
    out["t"] = t
    for i, axis in enumerate("xyz"):
        out["a" + axis] = raw[:, i] * (G / lsb_a)
        out["g" + axis] = raw[:, 4 + i] * (math.pi / 180.0 / lsb_g)
    out["temperature_c"] = raw[:, 3] / 340.0 + 35.0
    return out


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n_events=st.integers(0, 3000),
    span=st.sampled_from([50, 40_000, 3_000_000, 80_000_000]),
    n_imu=st.integers(0, 20),
    fs=st.tuples(st.integers(0, 3), st.integers(0, 3)),
    frame=st.booleans(),
    seed=st.integers(0, 2**31),
    cuts=st.lists(st.integers(0, 10**6), max_size=12),
)
def test_encode_then_decode_is_the_identity(n_events: int, span: int, n_imu: int,
                                            fs: tuple[int, int], frame: bool, seed: int,
                                            cuts: list[int]) -> None:
    rng = np.random.default_rng(seed)
    ev = _events(n_events, seed, span)
    raw = rng.integers(-32768, 32768, (n_imu, 7))
    imu = _imu_from_raw(raw, np.sort(rng.integers(0, span, n_imu)), *fs)
    frames = []
    if frame:
        img = (rng.integers(0, 1024, (7, 9)) << 6).astype(np.uint16)
        t0 = int(rng.integers(0, span))
        frames.append(FrameToEncode(img, t0, t0 + 1, t0 + 50, t0 + 60, 77, 5, 6))
    enc = Encoder()
    stream = np.concatenate([enc.reset(), enc.encode(
        ev, frames=frames, imu=imu, imu_encoding=ImuEncoding(accel_full_scale=fs[0],
                                                             gyro_full_scale=fs[1]))])
    raw_bytes = stream.tobytes()
    points = sorted({c % (len(raw_bytes) + 1) for c in cuts})
    dec = Decoder(wait_for_reset=True)
    parts = [dec.decode(raw_bytes[a:b]) for a, b in zip([0, *points], [*points, len(raw_bytes)],
                                                         strict=True)]
    out = join_events([p.events for p in parts])
    assert np.array_equal(out, ev)
    got_imu = np.concatenate([p.imu for p in parts])
    assert got_imu["t"].tolist() == imu["t"].tolist()
    for name in ("ax", "ay", "az", "gx", "gy", "gz", "temperature_c"):
        np.testing.assert_allclose(got_imu[name], imu[name], rtol=1e-12, atol=1e-12)
    got_frames = [f for p in parts for f in p.frames]
    assert len(got_frames) == len(frames)
    for g, f in zip(got_frames, frames, strict=True):
        assert np.array_equal(g.image, f.image)
        assert (g.exposure_start_us, g.exposure_end_us) == (f.exposure_start_us,
                                                            f.exposure_end_us)
    assert dec.stats.garbled_words == 0


@settings(max_examples=150, deadline=None)
@given(st.lists(st.binary(max_size=3000), max_size=6))
def test_random_bytes_never_raise(pieces: list[bytes]) -> None:
    dec = Decoder()
    last_t = -1
    for piece in pieces:
        d = dec.decode(piece)
        for arr in (d.events["t"], d.imu["t"], d.special["t"]):
            assert np.all(np.diff(arr) >= 0)
        if d.events.size:
            assert int(d.events["t"][0]) >= last_t
            last_t = int(d.events["t"][-1])
            assert int(d.events["x"].max()) < 346 and int(d.events["y"].max()) < 260
        for f in d.frames:
            assert f.image.dtype == np.uint16 and f.exposure_end_us >= f.exposure_start_us
    s = dec.stats
    assert all(v >= 0 for v in s.to_dict().values())
    assert s.bytes == sum(len(p) for p in pieces)


_WORD = st.one_of(
    st.integers(0x8000, 0xFFFF),  # timestamps
    st.integers(0x7000, 0x7003),  # wraps
    st.integers(0x1000, 0x1000 + 350),  # rows (some bad)
    st.integers(0x2000, 0x3000 + 270),  # columns (some bad)
    st.sampled_from([0x0001, 0x0005, 0x0007, 0x53E5, 0x5000, 0x4100, 0x0008, 0x000A, 0x000B,
                     0x000C, 0x000D]),
)


@settings(max_examples=100, deadline=None)
@given(st.lists(_WORD, max_size=400), st.lists(st.integers(0, 800), max_size=8))
def test_output_is_time_ordered_and_independent_of_transfer_cuts(w: list[int],
                                                                 cuts: list[int]) -> None:
    raw = np.array(w, dtype=np.uint16).tobytes()
    whole_dec = Decoder()
    whole = whole_dec.decode(raw)
    points = sorted({c % (len(raw) + 1) for c in cuts})
    dec = Decoder()
    parts = [dec.decode(raw[a:b]) for a, b in zip([0, *points], [*points, len(raw)],
                                                   strict=True)]
    ev = join_events([p.events for p in parts])
    assert np.all(np.diff(ev["t"]) >= 0)
    assert np.array_equal(ev, whole.events)
    assert np.concatenate([p.imu for p in parts]).tobytes() == whole.imu.tobytes()
    assert dec.stats.garbled_words == whole_dec.stats.garbled_words


def _word_by_word(ev: EventArray, groups: list[tuple[int, list[int]]] | None = None
                  ) -> list[int]:
    """The multiplexer's rule (reference §5.4), one item at a time: [wraps] [timestamp]
    [row] column for an event, [wraps] [timestamp] words for a word group (after the
    events of equal time); a timestamp only when time moved and its low 15 bits are not
    0, a row word when time moved, the row changed or a group came between (invert-XY:
    the row is x)."""
    items = [(t, 0, i) for i, t in enumerate(ev["t"].tolist())]
    items += [(t, 1, i) for i, (t, _) in enumerate(groups or [])]
    out: list[int] = []
    last_t, last_row = 0, -1
    for t, is_group, i in sorted(items):
        wraps = (t >> 15) - (last_t >> 15)
        while wraps > 0:
            out.append(0x7000 | min(wraps, 4095))
            wraps -= min(wraps, 4095)
        if t != last_t and t & 0x7FFF:
            out.append(0x8000 | (t & 0x7FFF))
        if is_group:
            out += (groups or [])[i][1]
            last_t, last_row = t, -1
            continue
        x, y, p = int(ev["x"][i]), int(ev["y"][i]), int(ev["p"][i])
        if t != last_t or x != last_row:
            out.append(0x1000 | x)
        out.append(0x2000 | (p << 12) | y)
        last_t, last_row = t, x
    return out


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0, 0, 0, 1, 7, 32_767, 32_768, 1 << 20, 200_000_000]),
                          st.integers(0, 345), st.integers(0, 259), st.integers(0, 1)),
                min_size=1, max_size=300))
def test_vectorised_event_words_follow_the_word_by_word_rule(
        steps: list[tuple[int, int, int, int]]) -> None:
    ev = np.zeros(len(steps), dtype=EVENT_DTYPE)
    ev["t"] = np.cumsum([s[0] for s in steps])
    ev["x"] = [s[1] for s in steps]
    ev["y"] = [s[2] for s in steps]
    ev["p"] = [s[3] for s in steps]
    half = len(steps) // 2
    enc = Encoder()
    words = np.concatenate([enc.encode(ev[:half]), enc.encode(ev[half:])]).tolist()
    assert words == _word_by_word(ev)
    # Word groups (IMU samples, frame parts) between, at and around the event times.
    t = ev["t"].tolist()
    groups = [(t[i] + d, [0x5000 | i, 0x5300 | d]) for i, d in
              zip(range(0, len(t), 3), itertools.cycle([0, 1, 0, 40_000]))]
    groups[0] = (0, [0x5001])
    groups.append((t[-1] + 1, [0x5002]))
    enc = Encoder()
    cut = [g for g in groups if g[0] < t[half]]  # later ones follow events of equal time
    words = np.concatenate([
        enc.encode(ev[:half], groups=[(gt, np.array(w, dtype=np.uint16)) for gt, w in cut]),
        enc.encode(ev[half:], groups=[(gt, np.array(w, dtype=np.uint16))
                                      for gt, w in groups[len(cut):]])]).tolist()
    assert words == _word_by_word(ev, groups)


# --- APS columns with more samples than the ROI ---------------------------------------------


def _small_roi_frame_start(width: int = 2, height: int = 2) -> list[int]:
    """Frame start, exposure and a ``width`` x ``height`` ROI at the origin."""
    w = [0x8001, 8, 0x6000, 0x6000, 0x6000]
    for v in (0, 0, width - 1, height - 1):
        w += [0x5100 | (v >> 8), 0x5200 | (v & 0xFF)]
    return w


def test_surplus_samples_split_over_two_runs_are_counted_once() -> None:
    # A 2x2 ROI column of 5 samples: 3 are surplus, whether the samples come in one run,
    # are split by an unrelated control word, or arrive in two transfers.
    head = [*_small_roi_frame_start(), 11]
    samples = [0x4000 | 800] * 5
    one_run = Decoder()
    one_run.decode(words(*head, *samples, 13))
    split_by_word = Decoder()
    split_by_word.decode(words(*head, *samples[:3], 0x0002, *samples[3:], 13))
    split_by_call = Decoder()
    split_by_call.decode(words(*head, *samples[:3]))
    split_by_call.decode(words(*samples[3:], 13))
    for dec in (one_run, split_by_word, split_by_call):
        assert dec.stats.aps_anomalies == 3
        assert dec.stats.garbled_words == 3


def test_wide_samples_outside_a_column_are_one_anomaly_each() -> None:
    # A sample that is dropped is not also repaired: one word, one count.
    dec = Decoder()
    dec.decode(words(*_small_roi_frame_start(), 0x4C00, 0x4C00, 0x4C00))
    assert dec.stats.aps_anomalies == 3
    assert dec.stats.adc_out_of_range == 0
    assert dec.stats.garbled_words == 3


def _roi_frame(sx: int, sy: int, ex: int, ey: int, gs: bool) -> list[int]:
    w = [8 if gs else 9, 0x6000, 0x6000, 0x6000]
    for v in (sx, sy, ex, ey):
        w += [0x5100 | (v >> 8), 0x5200 | (v & 0xFF)]
    return w


# Pieces of APS-heavy streams: frames with small (or nonsensical) ROIs, columns with too
# few, enough or too many samples (some wider than 10 bits), and stray words between.
_APS_PIECE = st.one_of(
    st.builds(_roi_frame, st.integers(0, 3), st.integers(0, 3), st.integers(0, 4),
              st.integers(0, 4), st.booleans()),
    st.builds(lambda start, n, v: [start] + [0x4000 | v] * n + [13],
              st.sampled_from([11, 12]), st.integers(0, 7),
              st.sampled_from([0, 5, 400, 800, 1023, 0xC00 | 800])),
    st.lists(st.sampled_from([0x4000 | 700, 0x4C00]), min_size=1, max_size=6),
    st.lists(st.sampled_from([8, 9, 10, 11, 12, 13, 14, 15, 0x0002, 0x0001, 0x6000, 0x5100,
                              0x5201, 0x0005, 0x53E5, 0x5000, 0x0007, 0x1005, 0x3005,
                              0x7001]), min_size=1, max_size=3),
    st.integers(0x8000, 0xFFFF).map(lambda t: [t]),
)


def _aps_stream(pieces: list[list[int]]) -> bytes:
    return np.array([w for p in pieces for w in p], dtype=np.uint16).tobytes()


def _outputs(parts: list[Decoded]) -> tuple[bytes, bytes, bytes, list[tuple[object, ...]],
                                             list[int]]:
    frames = [f for p in parts for f in p.frames]
    return (join_events([p.events for p in parts]).tobytes(),
            np.concatenate([p.imu for p in parts]).tobytes(),
            np.concatenate([p.special for p in parts]).tobytes(),
            [(f.image.tobytes(), f.image.shape, f.position_x, f.position_y,
              f.start_of_frame_us, f.end_of_frame_us, f.exposure_start_us, f.exposure_end_us,
              f.exposure_cycles, f.global_shutter) for f in frames],
            [r for p in parts for r in p.resets])


def _stream_stats(dec: Decoder) -> dict[str, int]:
    # Only how many transfers ended on an odd byte depends on where the stream is cut.
    s = dec.stats.to_dict()
    del s["odd_byte_transfers"]
    return s


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_APS_PIECE, max_size=60) | st.lists(_WORD.map(lambda w: [w]), max_size=300),
       st.data())
def test_anomaly_counts_are_bounded_by_words_and_independent_of_cuts(
        pieces: list[list[int]], data: st.DataObject) -> None:
    raw = _aps_stream(pieces)
    whole_dec = Decoder()
    whole = whole_dec.decode(raw)
    s = whole_dec.stats
    # Each word is refused, repaired or skipped at most once.
    assert s.garbled_words + s.skipped_words <= s.words == len(raw) // 2
    assert s.aps_anomalies + s.adc_out_of_range <= s.words
    # Cut anywhere (even mid-word), in one place or several: the same output and counts.
    cuts = data.draw(st.lists(st.integers(0, len(raw)), max_size=4))
    points = sorted(set(cuts))
    dec = Decoder()
    parts = [dec.decode(raw[a:b]) for a, b in zip([0, *points], [*points, len(raw)],
                                                   strict=True)]
    assert _outputs(parts) == _outputs([whole])
    assert _stream_stats(dec) == _stream_stats(whole_dec)


def test_every_single_cut_of_an_aps_stream_gives_the_same_result() -> None:
    # A complete 2x2 frame, then a column with surplus samples, wide samples and markers
    # out of place: decoding in two pieces, cut at every byte, equals decoding at once.
    w = _frame_words(800, [[1, 2], [3, 4]], roi=(0, 0, 1, 1))
    w += [*_small_roi_frame_start(), 11, *[0x4000 | 700] * 5, 0x0002, 0x4C00, 0x4000, 13,
          13, 0x4000, 12, 0x4000, 0x8030, 10, 10, 0x0005, 0x53E5, 0x0007]
    raw = words(*w).tobytes()
    whole_dec = Decoder()
    whole = _outputs([whole_dec.decode(raw)])
    assert len(whole[3]) == 1
    for cut in range(len(raw) + 1):
        dec = Decoder()
        parts = [dec.decode(raw[:cut]), dec.decode(raw[cut:])]
        assert _outputs(parts) == whole, cut
        assert _stream_stats(dec) == _stream_stats(whole_dec), cut
