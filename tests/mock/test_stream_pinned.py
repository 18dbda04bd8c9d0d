"""The bytes a mocked camera sends for a given URL and seed are pinned.

Recordings made from a mock are compared across versions (benchmarks, the demo, bug
reports quote a URL and a seed), so the bulk-IN stream must not change when the mock's
code does.  Each case drives a camera over pyusb with a fixed script of register writes
and read sizes and compares the SHA-256 of the first bytes read with the value the
stream had when it was pinned.  A change that alters the stream on purpose must say so
and pin the new values.

Changed on purpose: the synthetic scenes' frames follow the exposure register (light
gathered grows with the exposure), so the ``bars`` and ``loop`` cases, which write it,
were pinned again; every stream with the power-on exposure is as it was.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import pytest
import usb.core

from evpr_dataset.davis import constants as k
from evpr_dataset.davis import parse_device_url
from evpr_dataset.mock import ManualClock, MockCamera, mock_camera_from_url

from .test_camera import opened, write_reg

M = k.Module
Write = tuple[int, int, int]

START: tuple[Write, ...] = (
    (M.MUX, k.Mux.RUN_CHIP, 1), (M.USB, k.UsbParam.RUN, 1), (M.MUX, k.Mux.TIMESTAMP_RUN, 1),
    (M.MUX, k.Mux.DROP_DVS_ON_TRANSFER_STALL, 1), (M.MUX, k.Mux.RUN, 1),
    (M.DVS, k.Dvs.RUN, 1), (M.APS, k.Aps.RUN, 1), (M.IMU, k.Imu.RUN_ACCELEROMETER, 1),
    (M.IMU, k.Imu.RUN_GYROSCOPE, 1), (M.IMU, k.Imu.RUN_TEMPERATURE, 1),
    (M.EXTINPUT, k.ExtInput.RUN_DETECTOR, 1),
)
"""What a host writes to start every producer (the driver's order, roughly)."""


@dataclass(frozen=True)
class Case:
    """One pinned stream: a URL, how it is read, and what the host does meanwhile."""

    url: str
    total: int
    reads: tuple[int, ...] = (65536,)
    writes: dict[int, tuple[Write, ...]] = field(default_factory=dict)
    late_s: dict[int, float] = field(default_factory=dict)
    manual_clock: bool = False
    sha256: str = ""


CASES = {
    "bars": Case(
        "mock://?scene=bars&seed=1&rate=2e5&speed=0", 1_500_000, reads=(8192, 65536),
        writes={10: ((M.MUX, k.Mux.TIMESTAMP_RESET, 1),),
                20: ((M.APS, k.Aps.EXPOSURE, 9000), (M.IMU, k.Imu.ACCEL_FULL_SCALE, 3)),
                30: ((M.APS, k.Aps.START_COLUMN_0, 40), (M.APS, k.Aps.END_ROW_0, 120))},
        sha256="42c608b0a7f6a9e913759dcc3ab5fcc5b2c1e784fdbd32b5ada98038448342b4",
    ),
    "route": Case(
        "mock://?scene=route&route_m=150&route_seed=2&condition=sunset&seed=3&speed=0",
        2_000_000, reads=(131072,),
        writes={5: ((M.APS, k.Aps.EXPOSURE, 60000),)},
        sha256="322e6049e86b8140dc609e1d5ac6accad99ee1f52ce6b0282b18d3d03d5186b3",
    ),
    "storms": Case(
        "mock://?scene=noise&seed=4&rate=3e5&speed=0&garbage=5000&wrap_storm=200"
        "&reset_storm=20&frames=0", 600_000, reads=(16384,),
        sha256="9076ce2752df3cd895222a2a09545e7bffccdeffcf77bcda8ef3cf71e4e80c16",
    ),
    "short_reads": Case(
        "mock://?scene=bars&seed=5&rate=1e5&speed=0&short_reads=1&garbage=2000"
        "&hot_pixels=20&burst_every_ms=50", 2_000_000, reads=(512, 131072, 4096),
        sha256="8496a8fa4a6102564acc757e0484929bcec46dc778957cd57295535d2b7bc9b2",
    ),
    "odd_reads": Case(
        "mock://?scene=bars&seed=6&rate=1e5&speed=0&odd_reads=1&reset_storm=10",
        500_000, reads=(8192, 1024),
        sha256="3df7fd3449aa75a511c4fa66160710f4feac37b1f0fbb07dc80da22a4384a137",
    ),
    "loop": Case(
        "mock://?scene=bars&seed=7&rate=5e5&speed=0&loop_s=0.1&garbage=1000&reset_storm=5",
        3_000_000, reads=(65536,),
        writes={30: ((M.APS, k.Aps.EXPOSURE, 12000),)},
        sha256="0bbb3e67b43c9df5534069ce1979973b47d7b7bfa87a34ee420b393257fac476",
    ),
    "real_time_late_host": Case(
        "mock://?scene=bars&seed=8&rate=2e6&speed=1&process=0", 3_000_000,
        reads=(1 << 20,), late_s={2: 1.5}, manual_clock=True,
        sha256="d6da1a0e3072dfce1b21d276eca515a337921ca6f28828aeb6df8f25e4b837d5",
    ),
}


def _write(dev: usb.core.Device, writes: tuple[Write, ...]) -> None:
    for module, param, value in writes:
        write_reg(dev, module, param, value)


def stream(case: Case) -> bytes:
    """The first ``case.total`` bytes the camera sends under the case's script."""
    clock = ManualClock() if case.manual_clock else None
    camera = mock_camera_from_url(parse_device_url(case.url), clock=clock)
    dev = opened(camera)
    _write(dev, START)
    out = bytearray()
    i = 0
    while len(out) < case.total:
        _write(dev, case.writes.get(i, ()))
        if clock is not None:
            clock.t += case.late_s.get(i, 0.0)
        out += bytes(dev.read(k.EP_DATA_IN, case.reads[i % len(case.reads)], 1000))
        i += 1
    return bytes(out[: case.total])


@pytest.mark.parametrize("name", list(CASES))
def test_the_stream_of_a_mock_url_is_pinned(name: str) -> None:
    case = CASES[name]
    assert hashlib.sha256(stream(case)).hexdigest() == case.sha256


REGISTERS_SHA256 = "fac4be99a73ad231498642df15d2613104d83e93209e1cf1f9122e8d08f66db6"
"""Every register a host can address, read at power-on and after writing all ones."""


def _register_reads(camera: MockCamera) -> bytes:
    return b"".join(
        bytes(camera.control(k.REQUEST_TYPE_VENDOR_IN, k.VR_FPGA_CONFIG, module, param, 4))
        for module in range(16) for param in range(256)
    )


def test_the_register_file_is_pinned() -> None:
    camera = mock_camera_from_url(parse_device_url("mock://?scene=blank&speed=0"))
    camera.open()
    power_on = _register_reads(camera)
    for module in range(16):
        for param in range(256):
            camera.control(k.REQUEST_TYPE_VENDOR_OUT, k.VR_FPGA_CONFIG, module, param,
                           b"\xff\xff\xff\xff")
    written = _register_reads(camera)
    assert hashlib.sha256(power_on + written).hexdigest() == REGISTERS_SHA256
