from __future__ import annotations

import numpy as np
import pytest
import usb.core
import usb.util

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.decoder import Decoder
from evpr_dataset.mock import (
    Faults,
    ManualClock,
    MockCamera,
    MockIdentity,
    MockUsbBackend,
    SyntheticConfig,
    SyntheticScene,
)

M = k.Module


def camera(**kw: object) -> MockCamera:
    scene = SyntheticScene(SyntheticConfig(edge_rate_hz=2e5, noise_rate_hz=1e4), seed=1)
    return MockCamera(scene, **kw)  # type: ignore[arg-type]


def opened(cam: MockCamera) -> usb.core.Device:
    dev = usb.core.find(backend=MockUsbBackend(cam))
    assert dev is not None
    dev.set_configuration(1)
    usb.util.claim_interface(dev, 0)
    return dev


def read_reg(dev: usb.core.Device, module: int, param: int) -> int:
    return int.from_bytes(bytes(dev.ctrl_transfer(0xC0, 0xBF, module, param, 4)), "big")


def write_reg(dev: usb.core.Device, module: int, param: int, value: int) -> None:
    assert dev.ctrl_transfer(0x40, 0xBF, module, param, value.to_bytes(4, "big")) == 4


def test_pyusb_sees_the_reference_descriptors() -> None:
    cam = camera(identity=MockIdentity(serial="00000448"))
    dev = usb.core.find(backend=MockUsbBackend(cam), idVendor=0x152A, idProduct=0x841A)
    assert dev is not None
    assert dev.bcdDevice & 0xFF == 6 and dev.bcdUSB == 0x0300
    assert dev.serial_number == "00000448"
    assert dev.manufacturer == "iniVation" and dev.product == "DAVIS FX3"
    assert dev.speed == usb.util.SPEED_SUPER and (dev.bus, dev.address) == (1, 7)
    cfg = dev[0]
    assert cfg.bConfigurationValue == 1
    intf = cfg[(0, 0)]
    assert intf.bInterfaceClass == 0xFF
    eps = {e.bEndpointAddress: e for e in intf}
    assert usb.util.endpoint_type(eps[0x82].bmAttributes) == usb.util.ENDPOINT_TYPE_BULK
    assert eps[0x82].wMaxPacketSize == 1024
    assert usb.util.endpoint_type(eps[0x81].bmAttributes) == usb.util.ENDPOINT_TYPE_INTR
    usb2 = camera(identity=MockIdentity(superspeed=False))
    dev2 = usb.core.find(backend=MockUsbBackend(usb2))
    assert dev2.speed == usb.util.SPEED_HIGH and dev2[0][(0, 0)][1].wMaxPacketSize == 512


def test_register_file_reset_values_section_8_2() -> None:
    dev = opened(camera())
    expect = {
        (M.SYSINFO, 0): 18, (M.SYSINFO, 7): 1, (M.SYSINFO, 1): 5, (M.SYSINFO, 2): 1,
        (M.DVS, 0): 260, (M.DVS, 1): 346, (M.DVS, 2): 4, (M.APS, 0): 260, (M.APS, 1): 346,
        (M.APS, 2): 4, (M.APS, 3): 0, (M.APS, 6): 1, (M.APS, 7): 1, (M.IMU, 0): 1,
        (M.IMU, 1): 0, (M.DVS, 10): 1, (M.DVS, 30): 1, (M.DVS, 80): 1, (M.MUX, 80): 1,
        (M.EXTINPUT, 10): 1, (M.USB, 0): 1, (M.MUX, 0): 0, (M.APS, 4): 0,
        (M.DVS, 32): 80, (M.APS, 10): 345, (M.APS, 11): 259,
    }
    for (module, param), value in expect.items():
        assert read_reg(dev, module, param) == value, (module, param)
    assert read_reg(dev, 7, 3) == 0  # unknown address
    assert read_reg(dev, M.SYSINFO, 6) == 1000


def test_writes_echo_masked_read_only_and_unknown_ignored() -> None:
    dev = opened(camera())
    write_reg(dev, M.BIAS, 10, 0xFFFF_427F)
    assert read_reg(dev, M.BIAS, 10) == 0x427F  # coarse-fine: 15 bits
    write_reg(dev, M.BIAS, 2, 0x3FF)
    assert read_reg(dev, M.BIAS, 2) == 0x1FF  # VDAC: 9 bits
    write_reg(dev, M.SYSINFO, 0, 99)
    assert read_reg(dev, M.SYSINFO, 0) == 18
    write_reg(dev, 7, 3, 5)
    assert read_reg(dev, 7, 3) == 0
    payload = bytes([0, 2, 0, 0, 0, 1, 0, 2, 0, 0, 0, 0, 5, 35, 0, 0, 0x84, 0x10])
    assert dev.ctrl_transfer(0x40, 0xC2, 3, 0, payload) == 18
    assert read_reg(dev, M.BIAS, 35) == 0x8410
    assert read_reg(dev, M.MUX, 2) == 0  # an impulse reads 0


def test_malformed_requests_stall_ep0() -> None:
    dev = opened(camera())
    with pytest.raises(usb.core.USBError) as err:
        dev.ctrl_transfer(0x40, 0xC2, 2, 0, bytes(7))
    assert err.value.errno == 32
    with pytest.raises(usb.core.USBError):
        dev.ctrl_transfer(0xC0, 0xBF, 0, 0, 2)
    with pytest.raises(usb.core.USBError):
        dev.ctrl_transfer(0x40, 0xB2, 0, 0, b"")


def _start(dev: usb.core.Device, *producers: tuple[int, int]) -> None:
    for module, param in [(M.MUX, 3), (M.USB, 0), (M.MUX, 1), (M.MUX, 0), *producers]:
        write_reg(dev, module, param, 1)


def test_streams_only_while_usb_and_mux_run() -> None:
    cam = camera(speed=1.0, clock=ManualClock())
    dev = opened(cam)
    with pytest.raises(usb.core.USBTimeoutError):
        dev.read(0x82, 8192, 50)  # nothing runs: the read times out
    _start(dev)
    data = bytes(dev.read(0x82, 65536, 100))
    d = Decoder().decode(data)
    assert d.events.size == 0 and d.imu.size == 0 and len(data) > 0  # only wraps
    write_reg(dev, M.DVS, 3, 1)
    write_reg(dev, M.IMU, 2, 1)
    total = b"".join(bytes(dev.read(0x82, 65536, 100)) for _ in range(5))
    d = Decoder().decode(data + total)
    assert d.events.size > 1000 and d.imu.size > 10
    assert np.isnan(d.imu["gx"]).all() and np.isfinite(d.imu["ax"]).all()  # gyro stays off


def test_virtual_time_stands_still_without_producers() -> None:
    cam = camera()
    dev = opened(cam)
    _start(dev)
    with pytest.raises(usb.core.USBTimeoutError):
        dev.read(0x82, 8192, 20)
    assert cam.device_time_us() == 0
    write_reg(dev, M.DVS, 3, 1)
    assert len(dev.read(0x82, 8192, 20)) > 0 and cam.device_time_us() == 10_000


def test_timestamp_reset_emits_the_reset_word() -> None:
    cam = camera()
    dev = opened(cam)
    _start(dev, (M.DVS, 3))
    before = bytes(dev.read(0x82, 65536, 100))
    dev.ctrl_transfer(0x40, 0xC2, 2, 0, bytes([0, 2, 0, 0, 0, 1, 0, 2, 0, 0, 0, 0]))
    after = bytes(dev.read(0x82, 65536, 100))
    assert after[:2] == b"\x01\x00"  # 0x0001, little-endian
    dec = Decoder(wait_for_reset=True)
    assert dec.decode(before).events.size == 0
    d = dec.decode(after)
    assert d.events.size > 0 and int(d.events["t"][0]) < 20_000


def test_stream_does_not_depend_on_read_sizes() -> None:
    def run(sizes: list[int], faults: Faults) -> bytes:
        cam = camera(faults=faults)
        dev = opened(cam)
        _start(dev, (M.DVS, 3), (M.APS, 4), (M.IMU, 2))
        out = b""
        i = 0
        while cam.device_time_us() < 200_000 or len(out) % 2:
            out += bytes(dev.read(0x82, sizes[i % len(sizes)], 100))
            i += 1
        return out

    a = run([512], Faults())
    b = run([131072, 1024, 4096], Faults(short_reads=True))
    c = run([8192], Faults(odd_reads=True))
    n = min(len(a), len(b), len(c))
    assert n > 100_000
    assert a[:n] == b[:n] == c[:n]


def test_faults_at_the_usb_level() -> None:
    cam = camera(faults=Faults(access_denied=True))
    dev = usb.core.find(backend=MockUsbBackend(cam))
    with pytest.raises(usb.core.USBError) as err:
        dev.set_configuration(1)
    assert err.value.errno == 13
    with pytest.raises(ValueError, match="langid"):
        _ = dev.serial_number  # what pyusb says without permissions
    busy = camera(faults=Faults(busy=True))
    dev = usb.core.find(backend=MockUsbBackend(busy))
    dev.set_configuration(1)
    with pytest.raises(usb.core.USBError) as err:
        usb.util.claim_interface(dev, 0)
    assert err.value.errno == 16
    gone = camera(faults=Faults(disconnect_after_reads=2))
    backend = MockUsbBackend(gone)
    dev = opened(gone)
    _start(dev, (M.DVS, 3))
    dev.read(0x82, 1024, 100)
    dev.read(0x82, 1024, 100)
    with pytest.raises(usb.core.USBError) as err:
        dev.read(0x82, 1024, 100)
    assert err.value.errno == 19
    assert list(usb.core.find(find_all=True, backend=backend)) == []
    stall = camera(faults=Faults(stall_every=5))
    dev = opened(stall)
    _start(dev, (M.DVS, 3))
    for _ in range(4):
        dev.read(0x82, 1024, 100)
    with pytest.raises(usb.core.USBError) as err:
        dev.read(0x82, 1024, 100)
    assert err.value.errno == 32
    with pytest.raises(usb.core.USBError):
        dev.read(0x82, 1024, 100)  # halted until cleared
    dev.clear_halt(0x82)
    assert len(dev.read(0x82, 1024, 100)) > 0


def test_real_time_camera_paces_data_on_its_clock() -> None:
    clock = ManualClock()
    cam = camera(speed=1.0, clock=clock)
    dev = opened(cam)
    _start(dev, (M.DVS, 3))
    t0 = clock.now()
    out = b""
    while cam.device_time_us() < 500_000:
        out += bytes(dev.read(0x82, 1 << 20, 1000))
    assert clock.now() - t0 == pytest.approx(0.5, abs=0.011)
    fast = camera(speed=10.0, clock=ManualClock())
    dev = opened(fast)
    _start(dev, (M.DVS, 3))
    while fast.device_time_us() < 500_000:
        dev.read(0x82, 1 << 20, 1000)
    assert fast.clock.now() == pytest.approx(0.05, abs=0.002)


def test_debug_endpoint_says_system_started() -> None:
    dev = opened(camera())
    msg = bytes(dev.read(0x81, 64, 10))
    assert msg[0] == 0 and msg[6:] == b"System started."
    with pytest.raises(usb.core.USBTimeoutError):
        dev.read(0x81, 64, 1)


def test_injected_storms_reach_the_stream() -> None:
    cam = camera(faults=Faults(garbage_per_s=5000, wrap_storm_per_s=200, reset_storm_per_s=20),
                 seed=4)
    dev = opened(cam)
    _start(dev, (M.DVS, 3))
    dec = Decoder()
    last = -1
    while cam.device_time_us() < 1_000_000:
        d = dec.decode(bytes(dev.read(0x82, 1 << 16, 100)))
        if d.events.size:
            assert int(d.events["t"][0]) >= last
            assert np.all(np.diff(d.events["t"]) >= 0)
            last = int(d.events["t"][-1])
    s = dec.stats
    assert s.timestamp_resets >= 5
    assert s.garbled_words > 100


def test_a_late_host_makes_the_real_time_camera_drop_dvs_events() -> None:
    clock = ManualClock()
    scene = SyntheticScene(SyntheticConfig(edge_rate_hz=4e6, noise_rate_hz=1e5), seed=2)
    cam = MockCamera(scene, speed=1.0, clock=clock)
    dev = opened(cam)
    write_reg(dev, M.MUX, 5, 1)  # DROP_DVS_ON_TRANSFER_STALL, as the driver configures it
    _start(dev, (M.DVS, 3))
    dev.read(0x82, 1 << 16, 100)
    assert cam.dvs_dropped == 0
    clock.t += 2.0  # the host stops reading for two seconds
    dec = Decoder()
    while cam.device_time_us() < 2_000_000:
        dec.decode(bytes(dev.read(0x82, 1 << 20, 100)))
    assert 4e6 < cam.dvs_dropped < 8.5e6  # what did not fit in the camera's buffer
    high, low = read_reg(dev, M.MUX, 83), read_reg(dev, M.MUX, 84)
    assert (high << 32 | low) == cam.dvs_dropped
    write_reg(dev, M.MUX, 0, 0)
    assert read_reg(dev, M.MUX, 84) == 0  # statistics clear when the multiplexer stops


def test_a_finite_scene_reports_its_end_after_its_last_data() -> None:
    scene = SyntheticScene(SyntheticConfig(edge_rate_hz=2e5, noise_rate_hz=1e4,
                                           duration_us=120_000), seed=1)
    cam = MockCamera(scene)
    dev = opened(cam)
    _start(dev, (M.DVS, 3), (M.APS, 4))
    dec = Decoder()
    n = frames = 0
    while not cam.scene_over:
        assert cam.device_time_us() < 1_000_000, "the scene's end was never reported"
        d = dec.decode(bytes(dev.read(0x82, 1 << 14, 100)))
        n += d.events.size
        frames += len(d.frames)
        if d.events.size:
            assert int(d.events["t"][-1]) < 120_000
    assert n == scene.chunk(0, 120_000).events.size
    assert frames == len(scene.chunk(0, 120_000).frames) == 3
    with pytest.raises(usb.core.USBTimeoutError):
        dev.read(0x82, 1 << 14, 100)  # nothing more comes
    assert cam.scene_over
