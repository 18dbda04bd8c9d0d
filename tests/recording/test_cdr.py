"""The hand-written CDR codec against the .msg texts and against itself."""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pytest

from evpr_dataset.errors import RecordingError
from evpr_dataset.recording import channels as ch
from evpr_dataset.recording import messages as msgs
from evpr_dataset.recording.cdr import FieldSpec, deserialize, serialize
from tests.conftest import T0_US, random_events

_BUILTIN = {"Header": "std_msgs/Header"}


def _msg_fields(msgtype: str) -> list[tuple[str, str]]:
    fields = []
    for line in ch.msg_definition(msgtype).splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line:  # blank, or a constant
            continue
        ftype, name = line.split()[:2]
        fields.append((name, ftype))
    return fields


def _check_spec(msgtype: str, spec: FieldSpec) -> None:
    fields = _msg_fields(msgtype)
    assert [n for n, _ in spec] == [n for n, _ in fields], msgtype
    for (name, kind), (_, ftype) in zip(spec, fields, strict=True):
        if isinstance(kind, str):
            assert kind == ftype, f"{msgtype}.{name}: {kind} != {ftype}"
        else:
            dep = _BUILTIN.get(ftype, ftype)
            if "/" not in dep:  # a type of the same package
                dep = f"{msgtype.split('/')[0]}/{dep}"
            pkg, typ = dep.split("/")
            _check_spec(f"{pkg}/msg/{typ}", kind)


@pytest.mark.parametrize("msgtype", sorted(msgs.SPECS_BY_TYPE))
def test_specs_match_the_msg_files(msgtype: str) -> None:
    _check_spec(msgtype, msgs.SPECS_BY_TYPE[msgtype])


@pytest.mark.parametrize("cdef", ch.ALL_CHANNELS, ids=lambda c: c.key)
def test_schema_text_has_every_dependency_once(cdef: ch.ChannelDef) -> None:
    text = ch.schema_text(cdef.msgtype)
    deps = re.findall(r"^MSG: (\S+)$", text, flags=re.M)
    assert len(deps) == len(set(deps))
    assert all(line == "=" * 80 for line in re.findall(r"^=+$", text, flags=re.M))
    if "header" in dict(msgs.SPECS_BY_TYPE[cdef.msgtype]):
        assert "std_msgs/Header" in deps and "builtin_interfaces/Time" in deps


def _values(spec: FieldSpec, rng: np.random.Generator) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, kind in spec:
        if not isinstance(kind, str):
            out[name] = _values(kind, rng)
        elif kind == "string":
            out[name] = "frame_é" * int(rng.integers(0, 3))
        elif kind.endswith("[]"):
            n = int(rng.integers(0, 9))
            if kind == "float64[]":
                out[name] = rng.normal(size=n)
            else:
                dt = {"uint8": np.uint8, "int64": np.int64, "uint32": np.uint32}[kind[:-2]]
                out[name] = rng.integers(0, 200, n).astype(dt)
        elif kind.endswith("]"):
            out[name] = rng.normal(size=int(kind[kind.index("[") + 1 : -1]))
        elif kind in ("float64",):
            out[name] = float(rng.normal())
        elif kind == "bool":
            out[name] = bool(rng.integers(0, 2))
        else:
            hi = {"uint8": 255, "int8": 127, "uint16": 65535}.get(kind, 2**31 - 1)
            out[name] = int(rng.integers(0, hi))
    return out


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    return bool(a == b)


@pytest.mark.parametrize("msgtype", sorted(msgs.SPECS_BY_TYPE))
def test_round_trip(msgtype: str) -> None:
    rng = np.random.default_rng(0)
    spec = msgs.SPECS_BY_TYPE[msgtype]
    for _ in range(20):
        value = _values(spec, rng)
        assert _equal(deserialize(spec, serialize(spec, value)), value)


def test_out_of_range_value_is_an_error() -> None:
    with pytest.raises(RecordingError, match="uint8"):
        serialize((("v", "uint8"),), {"v": 256})


def test_truncated_message_is_an_error() -> None:
    data = serialize(
        msgs.TEMPERATURE_SPEC,
        {
            "header": msgs.header(T0_US, "cam"),
            "temperature": 1.0,
            "variance": 0.0,
        },
    )
    with pytest.raises(RecordingError, match="truncated"):
        deserialize(msgs.TEMPERATURE_SPEC, data[:-3])
    with pytest.raises(RecordingError, match="not little-endian CDR"):
        deserialize(msgs.TEMPERATURE_SPEC, b"\x00\x00" + data[2:])


@pytest.mark.parametrize("frame_id", ["", "a", "davis346", "camera_frame"])
def test_fast_event_packet_codec_equals_the_generic_one(frame_id: str) -> None:
    events = random_events(1000, t0_us=T0_US + 12_345)
    fast = msgs.pack_event_packet(events, seq=7, sensor_size=(346, 260), frame_id=frame_id)
    generic = serialize(
        msgs.EVENT_PACKET_SPEC,
        {
            "header": msgs.header(int(events["t"][0]), frame_id),
            "height": 260,
            "width": 346,
            "seq": 7,
            "time_base": (int(events["t"][0]) & ~msgs.TS_MASK) * 1000,
            "encoding": "libcaer",
            "is_bigendian": False,
            "events": msgs.encode_libcaer(events).view(np.uint8),
        },
    )
    assert fast == generic
    width, height, seq, base, enc, big, payload = msgs.parse_event_packet(fast)
    assert (width, height, seq, enc, big) == (346, 260, 7, "libcaer", False)
    assert np.array_equal(msgs.decode_libcaer(np.frombuffer(payload, np.uint8), base), events)
    with pytest.raises(RecordingError, match="truncated"):
        msgs.parse_event_packet(fast[:-1])


@pytest.mark.parametrize("frame_id", ["", "imu", "davis346_imu_frame"])
def test_fast_imu_codec_equals_the_generic_one(frame_id: str) -> None:
    from evpr_dataset.samples import IMU_DTYPE

    sample = np.zeros(1, dtype=IMU_DTYPE)
    sample[0] = (T0_US + 1234, 1.0, -2.0, 9.81, 0.1, 0.2, -0.3, 25.0)
    generic = serialize(
        msgs.IMU_SPEC,
        {
            "header": msgs.header(T0_US + 1234, frame_id),
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            "orientation_covariance": [-1.0] + [0.0] * 8,
            "angular_velocity": {"x": 0.1, "y": 0.2, "z": -0.3},
            "angular_velocity_covariance": [0.0] * 9,
            "linear_acceleration": {"x": 1.0, "y": -2.0, "z": 9.81},
            "linear_acceleration_covariance": [0.0] * 9,
        },
    )
    assert msgs.pack_imu_batch(sample, frame_id) == [generic]
    assert msgs.parse_imu(generic) == (T0_US + 1234, 1.0, -2.0, 9.81, 0.1, 0.2, -0.3)
    with pytest.raises(RecordingError, match="truncated"):
        msgs.parse_imu(generic[:-8])


@pytest.mark.parametrize("frame_id", ["", "davis", "imu_link0"])
def test_batch_packing_of_imu_and_temperature_equals_the_generic_codec(
    frame_id: str,
) -> None:
    from evpr_dataset.samples import IMU_DTYPE

    rng = np.random.default_rng(3)
    samples = np.zeros(40, dtype=IMU_DTYPE)
    samples["t"] = T0_US + np.sort(rng.integers(0, 10**9, 40))
    for name in ("ax", "ay", "az", "gx", "gy", "gz", "temperature_c"):
        samples[name] = rng.normal(size=40)

    def vec(s: np.void, a: str, b: str, c: str) -> dict[str, float]:
        return {"x": float(s[a]), "y": float(s[b]), "z": float(s[c])}

    imu = [
        serialize(msgs.IMU_SPEC, {
            "header": msgs.header(int(s["t"]), frame_id),
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            "orientation_covariance": [-1.0] + [0.0] * 8,
            "angular_velocity": vec(s, "gx", "gy", "gz"),
            "angular_velocity_covariance": [0.0] * 9,
            "linear_acceleration": vec(s, "ax", "ay", "az"),
            "linear_acceleration_covariance": [0.0] * 9,
        })
        for s in samples
    ]
    assert msgs.pack_imu_batch(samples, frame_id) == imu
    temps = [
        serialize(msgs.TEMPERATURE_SPEC, {"header": msgs.header(int(s["t"]), frame_id),
                                          "temperature": float(s["temperature_c"]),
                                          "variance": 0.0})
        for s in samples
    ]
    got = msgs.pack_temperature_batch(samples["t"], samples["temperature_c"], frame_id)
    assert got == temps
    assert [msgs.unpack_temperature(m) for m in got] == [
        (int(s["t"]), float(s["temperature_c"])) for s in samples]
    assert msgs.pack_imu_batch(samples[:0], frame_id) == []

