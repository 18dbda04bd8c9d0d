from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from evpr_dataset.davis import (
    DeviceConfig,
    DeviceConfigError,
    DeviceDisconnectedError,
    FirmwareVersionError,
    UnsupportedDeviceError,
    load_preset,
    open_device,
)
from evpr_dataset.davis import constants as k
from evpr_dataset.davis.device import Davis346, DeviceBatch
from evpr_dataset.davis.errors import DeviceStateError, DeviceUrlError
from evpr_dataset.davis.transport import UsbTransport
from evpr_dataset.davis.words import decode_registers
from evpr_dataset.events import EVENT_DTYPE, join_events
from evpr_dataset.mock import Faults, MockCamera, ReplayScene, SyntheticScene
from evpr_dataset.samples import IMU_DTYPE, SensorChunk
from tests.davis.mockutil import HOST_T0_US, FakeHostClock, backend, camera, device

M = k.Module

# davis346-protocol.md table 4.2, in libcaer's write order.
BIAS_VECTORS = [
    (0, 0x019B), (1, 0x0195), (2, 0x01E0), (3, 0x01C1), (4, 0x01D5), (8, 0x5A4F), (9, 0x7D7E),
    (10, 0x427F), (11, 0x5FFF), (12, 0x401F), (13, 0x690F), (14, 0x23AD), (15, 0x110D),
    (16, 0x419D), (17, 0x614D), (18, 0x6DBF), (19, 0x514D), (20, 0x001F), (21, 0x63CD),
    (22, 0x531F), (23, 0x65BF), (24, 0x450D), (25, 0x798D), (26, 0x5FFF), (27, 0x5FFF),
    (34, 0x5FEF), (35, 0x8410), (36, 0x8410),
]


def read_all(cam: Davis346) -> list[DeviceBatch]:
    out: list[DeviceBatch] = []
    while True:
        batch = cam.read(timeout_s=2.0)
        if batch is None:
            if cam.stream_ended:
                return out
            continue
        out.append(batch)


def record_for(cam: Davis346, device_s: float) -> list[DeviceBatch]:
    """Start, read until ``device_s`` of device time (or the scene's end), stop, read the rest."""
    cam.start()
    out: list[DeviceBatch] = []
    assert cam.anchor is not None
    limit = cam.anchor.host_time_us + int(device_s * 1e6)
    while (not out or out[-1].end_time_us < limit) and not cam.stream_ended:
        batch = cam.read(timeout_s=2.0)
        if batch is not None:
            out.append(batch)
    cam.stop()
    return out + read_all(cam)


def test_open_reads_identity_and_capabilities() -> None:
    with device(camera(serial="00000391", imu_type=2, color_filter=1)) as cam:
        info = cam.info
        assert (info.serial, info.firmware_version, info.logic_version, info.logic_patch) == (
            "00000391", 6, 18, 1)
        assert info.chip_name == "DAVIS346B" and info.sensor_size == (346, 260)
        assert (info.dvs_columns, info.dvs_rows, info.dvs_orientation) == (260, 346, 4)
        assert info.imu_type == 2 and info.color_filter == 1 and info.has_global_shutter
        assert info.clock_mhz("adc") == 30 and info.clock_mhz("usb") == 80
        assert all(info.features.values()) and info.usb_speed.startswith("super")
        d = info.to_dict()
        assert d["color"] == "RGBG" and d["imu"] == "InvenSense MPU-9250"


@pytest.mark.parametrize(("identity", "cls", "message"), [
    ({"firmware": 5}, FirmwareVersionError, "older than the firmware 6 .* Flashy"),
    ({"firmware": 10}, FirmwareVersionError, "newer than firmware 6.*DV software.*Flashy"),
    ({"logic_version": 16}, FirmwareVersionError, "logic version 16, older than the required 18"),
    ({"logic_version": 19}, FirmwareVersionError, "logic version 19, newer"),
    ({"logic_patch": 0}, FirmwareVersionError, "patch level 0, but patch 1 is required"),
    ({"chip_id": 2}, UnsupportedDeviceError, "DAVIS240C .* supports the DAVIS346"),
])
def test_version_and_chip_checks(identity: dict[str, Any], cls: type[Exception],
                                 message: str) -> None:
    cam = camera(None, **identity)
    with pytest.raises(cls, match=message):
        device(cam)
    assert not cam.claimed  # a refused camera is released


def test_fx2_camera_needs_firmware_4() -> None:
    with device(camera(product_id=k.PRODUCT_ID_FX2, firmware=4)) as cam:
        assert cam.info.product_id == k.PRODUCT_ID_FX2


def test_configure_writes_the_reference_test_vectors() -> None:
    mc = camera()
    with device(mc) as cam:
        start = len(mc.control_log)
        cam.configure()
        multi = [r for r in mc.control_log[start:] if r.request == k.VR_FPGA_CONFIG_MULTIPLE]
        biases, chip, fpga = (decode_registers(r.data) for r in multi[:3])
        assert [(p, v) for _, p, v in biases] == BIAS_VECTORS  # one 0xC2, libcaer's order
        assert all(m == M.BIAS for m, _, _ in biases)
        assert [p for _, p, _ in chip] == [*range(128, 139), 140, 141, 143, 144]
        regs = {(m, p): v for m, p, v in fpga}
        assert regs[(M.APS, k.Aps.EXPOSURE)] == 4000 * 30  # µs x ADC clock (30 MHz)
        assert regs[(M.APS, k.Aps.FRAME_INTERVAL)] == 40_000 * 30
        assert regs[(M.USB, k.UsbParam.EARLY_PACKET_DELAY)] == 1000 * 80
        assert regs[(M.IMU, k.Imu.ACCEL_FULL_SCALE)] == 1
        assert regs[(M.DVS, k.Dvs.FILTER_BACKGROUND_ACTIVITY_TIME)] == 8
        assert (M.IMU, k.Imu.GYRO_DLPF) not in regs  # MPU-6150: no gyro DLPF register
        assert regs[(M.BIAS, k.Chip.GLOBAL_SHUTTER)] == 1
        for addr, value in BIAS_VECTORS:
            assert mc.register(M.BIAS, addr) == value
        assert cam.read_biases() == load_preset("libcaer")
        cam.configure(DeviceConfig(biases=load_preset("ddd17"), exposure_us=390,
                                   accel_full_scale=3, global_shutter=False))
        assert mc.register(M.BIAS, 2) == 0x01D9  # AdcRefHigh V 25, I 7
        assert mc.register(M.APS, k.Aps.EXPOSURE) == 390 * 30
        assert mc.register(M.APS, k.Aps.GLOBAL_SHUTTER) == 0
        assert mc.register(M.IMU, k.Imu.ACCEL_FULL_SCALE) == 3


def test_bad_settings_are_refused_with_their_range() -> None:
    with pytest.raises(DeviceConfigError, match=r"exposure_us = 0 µs is out of range; use 1"):
        DeviceConfig(exposure_us=0)
    with pytest.raises(DeviceConfigError, match="gyro_full_scale = 4"):
        DeviceConfig(gyro_full_scale=4)


@pytest.mark.parametrize(("option", "value"), [("transfer_bytes", 1000),
                                               ("queue_transfers", 0)])
def test_bad_read_settings_are_configuration_errors(option: str, value: int) -> None:
    transport = UsbTransport.open(backend=backend(camera()))
    options: dict[str, Any] = {option: value}
    with pytest.raises(DeviceConfigError, match=f"{option} = {value}") as err:
        Davis346(transport, **options)
    assert isinstance(err.value, ValueError) and not isinstance(err.value, OSError)
    assert transport.closed  # the camera is released, not left claimed


def test_start_follows_the_documented_order() -> None:
    mc = camera()
    with device(mc) as cam:
        cam.configure()
        start = len(mc.control_log)
        cam.start()
        writes: list[tuple[int, int, int]] = []
        for r in mc.control_log[start:]:
            if r.request == k.VR_FPGA_CONFIG and r.request_type == 0x40:
                writes.append((r.value, r.index, int.from_bytes(r.data, "big")))
            elif r.request == k.VR_FPGA_CONFIG_MULTIPLE:
                writes.extend(decode_registers(r.data))
        stop_all = [(M.DVS, 3, 0), (M.APS, 4, 0), (M.IMU, 2, 0), (M.IMU, 3, 0), (M.IMU, 4, 0),
                    (M.EXTINPUT, 0, 0), (M.MUX, 0, 0), (M.MUX, 1, 0), (M.USB, 0, 0),
                    (M.MUX, 3, 0)]
        assert writes == [
            *stop_all, (M.MUX, 3, 1), (M.USB, 0, 1), (M.MUX, 1, 1), (M.MUX, 0, 1),
            (M.MUX, 2, 1), (M.MUX, 2, 0),  # timestamp reset: one 0xC2, 1 then 0
            (M.DVS, 3, 1), (M.APS, 4, 1), (M.IMU, 2, 1), (M.IMU, 3, 1), (M.IMU, 4, 1),
            (M.EXTINPUT, 0, 1),
        ]
        with pytest.raises(DeviceStateError, match="already streaming"):
            cam.start()
        with pytest.raises(DeviceStateError, match="stop\\(\\) first"):
            cam.configure()
        start = len(mc.control_log)
        cam.stop()
        log = mc.control_log[start:]
        stops = [(r.value, r.index) for r in log if r.request_type == 0x40]
        assert stops == [(m, p) for m, p, _ in stop_all]
        # The drop counters are read first: the FPGA clears them when the MUX stops.
        reads = [(r.value, r.index) for r in log if r.request_type == 0xC0]
        assert reads == [(M.MUX, 83), (M.MUX, 84), (M.MUX, 83), (M.MUX, 81), (M.MUX, 82),
                         (M.MUX, 81)]
        assert log.index(next(r for r in log if r.request_type == 0x40)) == 6
        assert cam.device_statistics == {"dvs_dropped": 0, "extinput_dropped": 0}
        cam.stop()  # idempotent


def test_times_are_anchored_to_the_host_clock() -> None:
    ev = np.zeros(5, dtype=EVENT_DTYPE)
    ev["t"] = [0, 1000, 2000, 250_000, 250_001]
    ev["x"] = [1, 2, 3, 4, 5]
    sc = ReplayScene(ev, t0_us=0)
    clock = FakeHostClock(step_us=10)
    with device(MockCamera(sc), host_clock_us=clock) as cam:
        batches = record_for(cam, 0.3)
        anchor = cam.anchor
        assert anchor is not None
        out = join_events([b.events for b in batches])
        # The mock's device time 0 is the reset; the host read 10 µs before and after.
        assert anchor.uncertainty_us == 5
        assert HOST_T0_US < anchor.host_time_us < HOST_T0_US + 1000
        assert (out["t"] - anchor.host_time_us).tolist() == ev["t"].tolist()
        assert out["x"].tolist() == [1, 2, 3, 4, 5]
        report = cam.clock_report()
        assert report["device_zero_unix_us"] == anchor.host_time_us
        assert "host_minus_device_us_first_s" in report and "drift_us" in report


def test_batches_carry_frames_imu_and_counters() -> None:
    with device() as cam:
        cam.configure(DeviceConfig(frame_interval_us=20_000))
        batches = record_for(cam, 0.5)
    frames = [f for b in batches for f in b.frames]
    imu = np.concatenate([b.imu for b in batches])
    assert len(frames) >= 24
    f = frames[3]
    assert f.image.shape == (260, 346) and f.encoding == "mono16"
    assert f.exposure_us == 4000 and f.t_us == f.exposure_start_us
    assert [fr.index for fr in frames] == list(range(len(frames)))
    assert imu.dtype == IMU_DTYPE
    # The stop sequence turns the accelerometer and gyroscope off before the thermometer:
    # samples read in between carry only a temperature (NaN elsewhere, as decoded).
    full = imu[np.isfinite(imu["ay"])]
    assert full.size >= 490 and np.all(np.isfinite(imu["temperature_c"]))
    assert np.mean(full["ay"]) == pytest.approx(9.81, abs=0.05)
    last = batches[-1]
    assert last.decoder.garbled_words == 0 and last.dropped_transfers == 0
    assert last.queue_capacity == 256 and sum(b.bytes for b in batches) > 0


def test_same_seed_same_recording() -> None:
    def run(**faults: object) -> np.ndarray:
        with device(camera(faults=Faults(**faults))) as cam:  # type: ignore[arg-type]
            cam.configure(DeviceConfig(aps=False, imu=False))
            batches = record_for(cam, 0.3)
            limit = cam.anchor.host_time_us + 300_000  # type: ignore[union-attr]
            ev = join_events([b.events for b in batches])
            return ev[ev["t"] < limit]

    a = run()
    assert a.size > 50_000
    assert np.array_equal(a, run())
    # Stalls, timeouts, short and odd reads change how the stream is cut, not its content.
    assert np.array_equal(a, run(short_reads=True, odd_reads=True, stall_every=7,
                                 timeout_every=5))


def test_stalls_are_cleared_and_counted() -> None:
    with device(camera(faults=Faults(stall_every=4))) as cam:
        batches = record_for(cam, 0.2)
    assert batches[-1].stalls >= 2


def test_disconnect_delivers_everything_received_first() -> None:
    mc = camera(faults=Faults(disconnect_after_reads=25))
    with device(mc) as cam:
        cam.start()
        got = 0
        with pytest.raises(DeviceDisconnectedError, match="disconnected"):
            while True:
                batch = cam.read(timeout_s=2.0)
                if batch is not None:
                    got += batch.bytes
        assert got == mc.bytes_sent and got > 0
        assert not cam.running
        cam.stop()
    cam.close()


def test_queue_overflow_is_counted_not_silent() -> None:
    mc = camera(faults=Faults(disconnect_after_reads=40))
    cam = device(mc, queue_transfers=5, block_when_full=False)
    cam.start()
    threads = (cam._thread, cam._decode_thread)
    for thread in threads:  # the reader sees the unplug; the decoder fills the queue
        assert thread is not None
        thread.join(timeout=10)
    batches = []
    with pytest.raises(DeviceDisconnectedError):
        while True:
            b = cam.read(timeout_s=1.0)
            if b is not None:
                batches.append(b)
    kept = sum(b.transfers for b in batches)
    last = batches[-1]
    assert 1 <= kept <= 5 and last.dropped_transfers == 40 - kept
    assert last.dropped_bytes > 0 and last.dropped_events > 0
    assert cam.queue_max_depth <= 5
    cam.close()


def test_faulty_streams_stay_ordered() -> None:
    mc = camera(faults=Faults(garbage_per_s=20_000, wrap_storm_per_s=300, reset_storm_per_s=30),
                seed=3)
    with device(mc) as cam:
        cam.start()
        batches = []
        while mc.device_time_us() < 500_000:  # injected wraps make the timeline run ahead
            b = cam.read(timeout_s=2.0)
            if b is not None:
                batches.append(b)
        cam.stop()
        batches += read_all(cam)
    ev = join_events([b.events for b in batches])
    assert ev.size > 50_000 and np.all(np.diff(ev["t"]) >= 0)
    stats = batches[-1].decoder
    assert stats.timestamp_resets >= 5 and stats.garbled_words > 1000
    assert sum(len(b.resets) for b in batches) == stats.timestamp_resets


def test_reading_in_the_wrong_state() -> None:
    with device() as cam, pytest.raises(DeviceStateError, match="before start"):
        cam.read()
    cam.close()  # idempotent
    with pytest.raises(DeviceStateError, match="closed"):
        cam.configure()


def test_device_urls() -> None:
    with open_device("mock://00000042?scene=noise&rate=1e4&speed=0") as cam:
        assert cam.info.serial == "00000042" and cam.url.startswith("mock://")
    with pytest.raises(DeviceUrlError, match="no scheme"):
        open_device("camera")
    with pytest.raises(DeviceUrlError, match="unknown device URL scheme 'tcp'"):
        open_device("tcp://host")
    with pytest.raises(DeviceUrlError, match="take only transfers=N"):
        open_device("usb://?fast=1")
    with pytest.raises(DeviceUrlError, match="repeats option"):
        open_device("mock://?seed=1&seed=2")


def test_block_when_full_waits_instead_of_dropping() -> None:
    with device(queue_transfers=2) as cam:  # free-running mocks block by default
        cam.start()
        assert cam.anchor is not None
        limit = cam.anchor.host_time_us + 200_000
        got: list[DeviceBatch] = []
        while not got or got[-1].end_time_us < limit:
            b = cam.read(timeout_s=2.0)
            if b is not None:
                got.append(b)
        cam.stop()
        assert got[-1].dropped_transfers == 0 and got[-1].dropped_events == 0


def test_a_failing_reader_is_an_error_not_the_end_of_the_stream() -> None:
    class Broken(SyntheticScene):
        def chunk(self, start_us: int, end_us: int) -> SensorChunk:
            if start_us >= 50_000:
                raise RuntimeError("scene bug")
            return super().chunk(start_us, end_us)

    got = 0
    with device(MockCamera(Broken(seed=1))) as cam:
        cam.start()
        with pytest.raises(DeviceStateError, match=r"thread failed \(RuntimeError: scene bug"):
            for _ in range(1000):
                assert not cam.stream_ended
                batch = cam.read(timeout_s=2.0)
                got += 0 if batch is None else int(batch.events.size)
    assert got > 0  # what came before the failure was delivered first
