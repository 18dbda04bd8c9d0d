"""The mocked DAVIS346's producers: the scene turned into the 16-bit word stream.

:class:`StreamSource` is the FPGA's side of the camera.  Each :meth:`~StreamSource.step`
asks the scene for one step of device time, keeps what the running producers (DVS, APS,
IMU, the external-input detector) make of it as the registers configure them, encodes it
with the driver's own encoder and puts the words in the camera's FIFO.  Frames, IMU
samples and special events come as groups of words with a device time each; they wait
in a heap until the step that reaches their time, so each goes out in time order with
the events around it.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from typing import cast

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.encoder import Encoder, FrameToEncode
from evpr_dataset.davis.words import StreamLayout
from evpr_dataset.events import empty_events
from evpr_dataset.mock.clock import DeviceClock
from evpr_dataset.mock.dvs_filters import DvsFilters
from evpr_dataset.mock.faults import FaultTable
from evpr_dataset.mock.fifo import Fifo
from evpr_dataset.mock.registers import MockIdentity, RegisterFile
from evpr_dataset.mock.registry import MockError
from evpr_dataset.samples import Frame, Scene

U16 = npt.NDArray[np.uint16]


class StreamSource:
    """A scene streamed through the producers the registers run.

    Not thread-safe by itself: the camera holds its lock around every call.

    Args:
        scene: what the sensor sees.
        identity: the camera (APS orientation, IMU type and orientation, ADC clock).
        registers: the camera's register file (read, never written here).
        clock: the camera's device clock; each step advances it.
        faults: the faults the stream carries (timestamp-reset storms, inserted words).
        fifo: where the words go.
        step_us: device time per step, µs.

    Attributes:
        dvs_filters: the on-camera DVS filters (:mod:`evpr_dataset.mock.dvs_filters`).
        dvs_dropped: DVS events dropped because the host read too late (the MUX
            statistics registers 83/84 report it; the camera clears it).

    """

    def __init__(self, scene: Scene, identity: MockIdentity, registers: RegisterFile,
                 clock: DeviceClock, faults: FaultTable, fifo: Fifo, step_us: int) -> None:
        self.scene = scene
        self.identity = identity
        self.registers = registers
        self.clock = clock
        self.faults = faults
        self.fifo = fifo
        self.step_us = int(step_us)
        self.layout = StreamLayout(aps_orientation=identity.aps_orientation,
                                   imu_type=identity.imu_type,
                                   imu_orientation=identity.imu_orientation)
        self.encoder = Encoder(self.layout)
        self.dvs_filters = DvsFilters(self.layout.sensor_size,
                                      activity=identity.activity_filter)
        self.dvs_dropped = 0
        self._pending: list[tuple[int, int, U16]] = []
        self._seq = 0
        self._aps_timing: tuple[int, int] | None = None

    @property
    def duration_us(self) -> int | None:
        """The scene's length, µs; None for a scene without an end."""
        return cast("int | None", getattr(self.scene, "duration_us", None))

    def scene_done(self) -> bool:
        """Whether a scene of finite length has ended and every group in it went out."""
        c = self.clock
        duration = self.duration_us
        return (duration is not None and c.scene_origin_us is not None and not self._pending
                and c.device_us - c.scene_origin_us >= duration)

    def timestamp_reset(self) -> None:
        """Reset the device's timestamps: the reset word goes out, time counts from now."""
        self.fifo.append(self.encoder.reset().tobytes())
        self.clock.reset_timestamps()

    def step(self, *, drop_dvs: bool = False) -> int:
        """Make one step's data; return how many bytes it added to the FIFO.

        With ``drop_dvs`` the step's DVS events are dropped (and counted) if the MUX is
        set to drop them on a transfer stall.
        """
        c = self.clock
        regs = self.registers
        step = self.step_us
        t0 = c.device_us
        t1 = t0 + step
        origin = c.scene_origin_us if c.scene_origin_us is not None else t0
        self._sync_aps_timing()
        chunk = self.scene.chunk(t0 - origin, t1 - origin)
        chip = regs.on(k.Module.MUX, k.Mux.RUN_CHIP)
        if self.faults.reset_due(step):
            self.timestamp_reset()
        shift = origin - c.ts_base_us
        events = empty_events()
        if chip and regs.on(k.Module.DVS, k.Dvs.RUN) and chunk.events.size:
            # The FPGA filters events on their way to its FIFO, where a stall drops them.
            passed = self.dvs_filters.apply(chunk.events, regs)
            if drop_dvs and regs.on(k.Module.MUX, k.Mux.DROP_DVS_ON_TRANSFER_STALL):
                self.dvs_dropped += int(passed.size)
            else:
                events = passed
        if chip and regs.on(k.Module.APS, k.Aps.RUN):
            for frame in chunk.frames:
                self._queue_frame(frame, origin)
        imu = regs.imu_encoding()
        if imu is not None:
            for t, words in self.encoder.imu_groups(chunk.imu, imu):
                self._push(t + origin, words)
        if regs.on(k.Module.EXTINPUT, k.ExtInput.RUN_DETECTOR) and chunk.special.size:
            for t, words in self.encoder.special_groups(chunk.special):
                self._push(t + origin, words)
        due: list[tuple[int, U16]] = []
        while self._pending and self._pending[0][0] < t1:
            t_abs, _, words = heapq.heappop(self._pending)
            due.append((max(t_abs, t0) - c.ts_base_us, words))
        duration = self.duration_us
        if (duration is not None and t0 < origin + duration <= t1
                and origin + duration - c.ts_base_us >= self.encoder.time_us):
            # The scene is over: a last timestamp word carries the stream's time to its end
            # (after the last event), so a host knows how long the scene was.
            due.append((origin + duration - c.ts_base_us, np.empty(0, dtype=np.uint16)))
        words = self.encoder.encode(events, groups=due, until_us=t1 - c.ts_base_us,
                                    time_offset_us=shift)
        data = self.faults.inject(words, step).tobytes()
        self.fifo.append(data)
        c.device_us = t1
        return len(data)

    def _push(self, t_abs: int, words: U16) -> None:
        self._seq += 1
        heapq.heappush(self._pending, (int(t_abs), self._seq, words))

    def _queue_frame(self, frame: Frame, origin: int) -> None:
        regs = self.registers
        aps = k.Module.APS
        width, height = self.layout.aps_size
        x0, y0, x1, y1 = regs.aps_window(width, height)
        img = np.asarray(frame.image)
        if img.shape != (height, width):
            raise MockError(f"scene frame has shape {img.shape}; the mock's APS is "
                            f"{height}x{width} (height x width)")
        roi = np.ascontiguousarray(img[y0: y1 + 1, x0: x1 + 1]).astype(np.uint16)
        es = frame.exposure_start_us + origin
        ee = max(es, frame.exposure_end_us + origin)
        readout_us = 1 + roi.size // 100  # ~10 ns a pixel; the exact value does not matter
        shutter = regs.on(aps, k.Aps.GLOBAL_SHUTTER)
        cycles = regs.value(aps, k.Aps.EXPOSURE)
        rel = FrameToEncode(roi, 0, 0, ee - es, ee - es + readout_us, cycles, x0, y0, shutter)
        for t, words in self.encoder.frame_groups(rel):
            self._push(t + es, words)

    def _sync_aps_timing(self) -> None:
        """Tell a scene that follows the camera's APS timing (a simulated traverse) of it."""
        regs = self.registers
        timing = (regs.value(k.Module.APS, k.Aps.EXPOSURE),
                  regs.value(k.Module.APS, k.Aps.FRAME_INTERVAL))
        if timing != self._aps_timing:
            self._aps_timing = timing
            hook = cast("Callable[[int, int], None] | None",
                        getattr(self.scene, "set_aps_timing", None))
            if hook is not None:
                adc = self.identity.adc_mhz
                hook(round(timing[0] / adc), round(timing[1] / adc))
