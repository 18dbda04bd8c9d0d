"""The DAVIS346 word stream encoder: sensor data in, the words the camera's FPGA would send.

:class:`Encoder` is the inverse of :class:`~evpr_dataset.davis.decoder.Decoder`, written
the way the FPGA's multiplexer writes the stream (reference §5.4); what both share is in
:mod:`~evpr_dataset.davis.words`.  The mocked camera streams through it and the property
tests round-trip through both.  Like the decoder it is vectorised: a real-time mock
encodes up to 12 Mev/s.  Input it cannot encode raises
:class:`~evpr_dataset.davis.errors.ProtocolError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from evpr_dataset.davis import constants as k
from evpr_dataset.davis.errors import ProtocolError
from evpr_dataset.davis.words import (
    I64,
    IMU_ACCEL_ON,
    IMU_GYRO_ON,
    IMU_TEMPERATURE_ON,
    RESET_WORD,
    SPECIAL_CODES,
    U16,
    StreamLayout,
    accel_lsb_per_g,
    gyro_lsb_per_dps,
)
from evpr_dataset.events import EventArray, empty_events


@dataclass(frozen=True)
class FrameToEncode:
    """An APS frame to encode, times in device µs (since the last timestamp reset).

    ``image`` is ``(height, width)`` uint16 of the ROI (the top 10 bits are sent);
    ``position_x``/``position_y`` place it in the full frame.  For a global-shutter frame
    all columns are reset-read at ``start_of_frame_us`` and signal-read at
    ``exposure_end_us``; for a rolling-shutter one, reset and signal reads interleave.
    """

    image: npt.NDArray[np.uint16]
    start_of_frame_us: int
    exposure_start_us: int
    exposure_end_us: int
    end_of_frame_us: int
    exposure_cycles: int = 0
    position_x: int = 0
    position_y: int = 0
    global_shutter: bool = True


@dataclass(frozen=True)
class ImuEncoding:
    """How the IMU is set up: which sensors run and their full-scale codes (0..3)."""

    accel: bool = True
    gyro: bool = True
    temperature: bool = True
    accel_full_scale: int = 1
    gyro_full_scale: int = 1

    @property
    def scale_byte(self) -> int:
        """The misc-8 sub-code 3 data byte (reference §7.1)."""
        return ((IMU_ACCEL_ON if self.accel else 0) | (IMU_GYRO_ON if self.gyro else 0)
                | (IMU_TEMPERATURE_ON if self.temperature else 0)
                | (self.accel_full_scale & 3) << 2 | (self.gyro_full_scale & 3))


class Encoder:
    """Turn sensor data into the word stream the DAVIS346's FPGA would send.

    Times are device timestamps in µs since the last reset (int64; wraps are emitted as
    needed).  Successive calls continue the stream; every input must be sorted and not
    earlier than what was already encoded.  A timestamp word precedes each DVS row word,
    APS marker, IMU marker and external-input word whenever time advanced, never with
    value 0, exactly as the multiplexer does (reference §5.4).
    """

    def __init__(self, layout: StreamLayout | None = None) -> None:
        self.layout = layout or StreamLayout()
        self._last_t = 0
        self._last_x = -1

    @property
    def time_us(self) -> int:
        """The device time a decoder knows after the words encoded so far."""
        return self._last_t

    def reset(self) -> U16:
        """Return the timestamp-reset word and restart device time at 0."""
        self._last_t = 0
        self._last_x = -1
        return np.array([RESET_WORD], dtype=np.uint16)

    def resume_at(self, t_us: int) -> None:
        """Continue after words sent from elsewhere brought a decoder to ``t_us``.

        Those words must have sent the wraps up to ``t_us``; what they timed after the
        last wrap is not known here, so the next group gets a timestamp word whenever it
        is later than that wrap, and the next DVS event its row address.
        """
        self._last_t = (int(t_us) >> k.TIMESTAMP_BITS) << k.TIMESTAMP_BITS
        self._last_x = -1

    # -- building blocks -------------------------------------------------------------------

    def frame_groups(self, frame: FrameToEncode) -> list[tuple[int, U16]]:
        """Return the timed word groups of one frame (each first word needs a timestamp)."""
        lay = self.layout
        img = np.asarray(frame.image)
        if img.ndim != 2:
            raise ProtocolError(f"frame image must be 2-D (height, width), got shape {img.shape}")
        vals = (img >> k.APS_PIXEL_SHIFT).astype(np.int32)
        # Chip readout order: invert-XY streams one output row per chip column.
        a = vals if lay.aps_invert_xy else vals.T
        if lay.aps_orientation & k.APS_ORIENTATION_FLIP_Y:
            a = a[:, ::-1]
        if lay.aps_orientation & k.APS_ORIENTATION_FLIP_X:
            a = a[::-1, :]
        reset = np.full(a.shape, k.APS_ADC_MAX, dtype=np.int32)
        signal = k.APS_ADC_MAX - a  # value 1023 gives signal 0, decoded as forced white
        n_cols, n_rows = a.shape
        sp = k.Special

        def columns(samples: npt.NDArray[np.int32], marker: int, cols: range) -> U16:
            block = np.empty((len(cols), n_rows + 2), dtype=np.uint16)
            block[:, 0] = marker
            block[:, 1:-1] = 0x4000 | samples[cols.start: cols.stop]
            block[:, -1] = sp.APS_COLUMN_END
            return block.ravel()

        height, width = img.shape
        roi = (frame.position_x, frame.position_y, frame.position_x + width - 1,
               frame.position_y + height - 1)
        head: list[int] = [int(sp.APS_FRAME_START_GS if frame.global_shutter
                               else sp.APS_FRAME_START_RS)]
        cyc = int(frame.exposure_cycles)
        head += [0x6000 | ((cyc >> (10 * i)) & 0x3FF) for i in range(3)]
        for v in roi:
            head += [0x5100 | ((v >> 8) & 0xFF), 0x5200 | (v & 0xFF)]
        head_w = np.array(head, dtype=np.uint16)
        all_cols = range(n_cols)
        if frame.global_shutter:
            groups = [
                (frame.start_of_frame_us,
                 np.concatenate([head_w, columns(reset, sp.APS_RESET_COLUMN_START, all_cols)])),
                (frame.exposure_start_us, np.array([sp.APS_EXPOSURE_START], dtype=np.uint16)),
                (frame.exposure_end_us,
                 np.concatenate([np.array([sp.APS_EXPOSURE_END], dtype=np.uint16),
                                 columns(signal, sp.APS_SIGNAL_COLUMN_START, all_cols)])),
            ]
        else:
            lag = max(1, n_cols // 4)
            first = columns(reset, sp.APS_RESET_COLUMN_START, range(min(lag, n_cols)))
            tail: list[U16] = [np.array([sp.APS_EXPOSURE_END], dtype=np.uint16)]
            for c in range(n_cols):
                tail.append(columns(signal, sp.APS_SIGNAL_COLUMN_START, range(c, c + 1)))
                if c + lag < n_cols:
                    tail.append(columns(reset, sp.APS_RESET_COLUMN_START,
                                        range(c + lag, c + lag + 1)))
            groups = [
                (frame.start_of_frame_us, head_w),
                (frame.exposure_start_us,
                 np.concatenate([np.array([sp.APS_EXPOSURE_START], dtype=np.uint16), first])),
                (frame.exposure_end_us, np.concatenate(tail)),
            ]
        groups.append((frame.end_of_frame_us, np.array([sp.APS_FRAME_END], dtype=np.uint16)))
        return groups

    def imu_groups(self, samples: npt.NDArray[np.void], imu: ImuEncoding
                   ) -> list[tuple[int, U16]]:
        """Return the word groups of IMU samples (SI units in, rounded raw int16 out)."""
        if samples.size == 0:
            return []
        accel_scale = accel_lsb_per_g(imu.accel_full_scale) / k.STANDARD_GRAVITY
        gyro_scale = gyro_lsb_per_dps(imu.gyro_full_scale) * 180.0 / math.pi
        o = self.layout.imu_orientation
        sign = np.array([-1 if o & k.IMU_ORIENTATION_FLIP_X else 1,
                         -1 if o & k.IMU_ORIENTATION_FLIP_Y else 1,
                         -1 if o & k.IMU_ORIENTATION_FLIP_Z else 1], dtype=np.float64)
        acc = np.stack([samples["ax"], samples["ay"], samples["az"]], axis=1) * sign
        gyr = np.stack([samples["gx"], samples["gy"], samples["gz"]], axis=1) * sign
        lsb_c, zero_c = self.layout.imu_temperature
        temp = (samples["temperature_c"] - zero_c) * lsb_c

        def raw(v: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
            v = np.nan_to_num(v, nan=0.0, posinf=32767, neginf=-32768)
            return np.clip(np.rint(v), -32768, 32767).astype(np.int64)

        cols: list[npt.NDArray[np.int64]] = []
        if imu.accel:
            cols.append(raw(acc * accel_scale))
        if imu.temperature:
            cols.append(raw(temp)[:, None])
        if imu.gyro:
            cols.append(raw(gyr * gyro_scale))
        values = (np.concatenate(cols, axis=1) if cols
                  else np.zeros((samples.size, 0), dtype=np.int64)) & 0xFFFF
        data = np.empty((samples.size, 2 * values.shape[1]), dtype=np.uint16)
        data[:, 0::2] = 0x5000 | (values >> 8)
        data[:, 1::2] = 0x5000 | (values & 0xFF)
        block = np.empty((samples.size, data.shape[1] + 3), dtype=np.uint16)
        block[:, 0] = k.Special.IMU_START_6
        block[:, 1] = 0x5300 | imu.scale_byte
        block[:, 2:-1] = data
        block[:, -1] = k.Special.IMU_END
        return list(zip(samples["t"].tolist(), block, strict=True))

    def special_groups(self, special: npt.NDArray[np.void]) -> list[tuple[int, U16]]:
        """Word groups of external-input / generator special events."""
        out = []
        for t, kind in zip(special["t"].tolist(), special["kind"].tolist(), strict=True):
            code = SPECIAL_CODES.get(int(kind))
            if code is None:
                raise ProtocolError(
                    f"special kind {kind} cannot be encoded; only external input and "
                    f"generator edges/pulses can ({sorted(SPECIAL_CODES)})"
                )
            out.append((int(t), np.array([code], dtype=np.uint16)))
        return out

    # -- the stream ------------------------------------------------------------------------

    def encode(
        self,
        events: EventArray | None = None,
        *,
        frames: tuple[FrameToEncode, ...] | list[FrameToEncode] = (),
        imu: npt.NDArray[np.void] | None = None,
        imu_encoding: ImuEncoding | None = None,
        special: npt.NDArray[np.void] | None = None,
        groups: list[tuple[int, U16]] | None = None,
        until_us: int | None = None,
        time_offset_us: int = 0,
    ) -> U16:
        """Encode data of one stretch of device time into words.

        ``events`` (EVENT_DTYPE, times in device µs, output coordinates), ``frames``,
        ``imu`` (IMU_DTYPE, SI units) and ``special`` (external inputs) are merged in time
        order; at equal times events come first.  ``groups`` adds raw timed word groups.
        ``until_us`` finally advances device time, emitting the wrap words a real camera
        sends while idle.  ``time_offset_us`` is added to the event times (only), which
        saves the caller a copy.
        """
        g: list[tuple[int, U16]] = list(groups or [])
        for f in frames:
            g.extend(self.frame_groups(f))
        if imu is not None and imu.size:
            g.extend(self.imu_groups(imu, imu_encoding or ImuEncoding()))
        if special is not None and special.size:
            g.extend(self.special_groups(special))
        g.sort(key=lambda item: item[0])
        ev = events if events is not None else empty_events()
        out = self._merge(ev, g, time_offset_us)
        if until_us is not None and until_us > self._last_t:
            wraps = (until_us >> k.TIMESTAMP_BITS) - (self._last_t >> k.TIMESTAMP_BITS)
            if wraps > 0:
                out = np.concatenate([out, _wrap_words(wraps)])
                self._last_t = (until_us >> k.TIMESTAMP_BITS) << k.TIMESTAMP_BITS
        return out

    def _merge(self, ev: EventArray, groups: list[tuple[int, U16]], offset: int = 0) -> U16:
        n = int(ev.size)
        if n == 0 and not groups:
            return np.empty(0, dtype=np.uint16)
        ev_t = ev["t"].astype(np.int64)
        if offset:
            ev_t += offset
        first_t = min(int(ev_t[0]) if n else 1 << 62, groups[0][0] if groups else 1 << 62)
        if first_t < self._last_t:
            raise ProtocolError(
                f"data at device time {first_t} µs comes before {self._last_t} µs, which "
                "was already encoded; encode in time order (or reset first)"
            )
        if n > 1 and np.any(ev_t[1:] < ev_t[:-1]):
            raise ProtocolError("events must be sorted by t to be encoded")
        inv = self.layout.dvs_invert_xy
        row_v = np.ascontiguousarray(ev["x"] if inv else ev["y"])
        col_v = np.ascontiguousarray(ev["y"] if inv else ev["x"])
        if n and (int(row_v.max()) >= self.layout.dvs_rows
                  or int(col_v.max()) >= self.layout.dvs_columns):
            raise ProtocolError(
                f"events outside the {self.layout.sensor_size} sensor cannot be encoded"
            )
        col_w = ev["p"].astype(np.uint16)
        col_w <<= 12
        col_w |= col_v
        col_w |= 0x2000
        # Groups go after the events of equal time.
        cuts = np.searchsorted(ev_t, [t for t, _ in groups], side="right").tolist()
        if n and groups:
            merged = self._interleave(ev_t, row_v, col_w, groups, cuts)
            if merged is not None:
                return merged
        # Events between groups encoded as one vectorised run each.
        pieces: list[U16] = []
        lo = 0
        for (t, words), hi in zip(groups, cuts, strict=True):
            if hi > lo:
                pieces.append(self._events(ev_t[lo:hi], row_v[lo:hi], col_w[lo:hi]))
            lo = hi
            pieces.append(self._group(int(t), words))
        if lo < n:
            pieces.append(self._events(ev_t[lo:], row_v[lo:], col_w[lo:]))
        return pieces[0] if len(pieces) == 1 else np.concatenate(pieces)

    def _interleave(self, t: I64, row: npt.NDArray[Any], col_w: U16,
                    groups: list[tuple[int, U16]], cuts: list[int]) -> U16 | None:
        """Encode all events in one pass and splice the groups in between.

        After a group, the next event needs a row word and, if time moved past the group,
        a timestamp, as when the runs are encoded one by one (the few group heads are
        worked out in order here).  Returns None for gaps too long for one wrap word.
        """
        n = t.size
        heads: list[U16] = []
        restart: dict[int, int] = {}
        state_t = self._last_t
        lo = 0
        for (g_t, words), hi in zip(groups, cuts, strict=True):
            if hi > lo:
                state_t = int(t[hi - 1])
            head: list[int] = []
            wraps = (g_t >> k.TIMESTAMP_BITS) - (state_t >> k.TIMESTAMP_BITS)
            if wraps > 0:
                head.extend(_wrap_words(wraps).tolist())
            if g_t != state_t and g_t & 0x7FFF:
                head.append(0x8000 | (g_t & 0x7FFF))
            heads.append(np.concatenate([np.array(head, dtype=np.uint16), words])
                         if head else np.asarray(words, dtype=np.uint16))
            state_t = int(g_t)
            if hi < n:
                restart[hi] = state_t
            lo = hi
        at = np.fromiter(restart.keys(), dtype=np.intp, count=len(restart))
        at_t = np.fromiter(restart.values(), dtype=np.int64, count=len(restart))
        encoded = self._event_words(t, row, col_w, at, at_t)
        if encoded is None:
            return None
        words_ev, end = encoded
        pieces: list[U16] = []
        w_lo = 0
        for head_w, hi in zip(heads, cuts, strict=True):
            w_hi = int(end[hi - 1]) + 1 if hi else 0
            if w_hi > w_lo:
                pieces.append(words_ev[w_lo:w_hi])
            pieces.append(head_w)
            w_lo = w_hi
        if w_lo < words_ev.size:
            pieces.append(words_ev[w_lo:])
        if cuts[-1] == n:
            self._last_t = state_t
            self._last_x = -1
        return np.concatenate(pieces)

    def _group(self, t: int, words: U16) -> U16:
        """Encode a timed word group: wraps and a timestamp if time moved, then the words."""
        head = []
        wraps = (t >> k.TIMESTAMP_BITS) - (self._last_t >> k.TIMESTAMP_BITS)
        if wraps > 0:
            head.extend(_wrap_words(wraps).tolist())
        if t != self._last_t and t & 0x7FFF:
            head.append(0x8000 | (t & 0x7FFF))
        self._last_t = t
        self._last_x = -1  # the next DVS transaction starts with a row word again
        if not head:
            return np.asarray(words, dtype=np.uint16)
        return np.concatenate([np.array(head, dtype=np.uint16), words])

    def _events(self, t: I64, row: npt.NDArray[Any], col_w: U16) -> U16:
        """Words of a run of events: per event [wrap] [timestamp] [row] column."""
        none = np.empty(0, dtype=np.intp)
        encoded = self._event_words(t, row, col_w, none, none.astype(np.int64))
        if encoded is not None:
            return encoded[0]
        # A gap of more than 134 s: split so no wrap word holds more than 4095.
        hi = t >> k.TIMESTAMP_BITS
        prev_hi = np.empty(t.size, dtype=np.int64)
        prev_hi[0] = self._last_t >> k.TIMESTAMP_BITS
        prev_hi[1:] = hi[:-1]
        i = int(np.argmax(hi - prev_hi > 4095))
        split = [self._events(t[:i], row[:i], col_w[:i])] if i else []
        split.append(self._group(int(t[i]), np.empty(0, dtype=np.uint16)))
        split.append(self._events(t[i:], row[i:], col_w[i:]))
        return np.concatenate(split)

    def _event_words(self, t: I64, row: npt.NDArray[Any], col_w: U16,
                     restart_at: npt.NDArray[np.intp], restart_t: I64
                     ) -> tuple[U16, npt.NDArray[np.int32]] | None:
        """Encode events; return the words and the index of each event's last word.

        Each event's words end at its column word; the column words are placed at the
        running sum of the words per event and the rarer wrap, timestamp and row words
        just before them (a real-time mock encodes up to 12 Mev/s, so no pass is spent on
        words that are not sent).  At ``restart_at`` the previous time is ``restart_t``
        and there is no previous row (a word group came between).  None when a gap needs
        more than one wrap word.
        """
        n = t.size
        prev_t = np.empty(n, dtype=np.int64)
        prev_t[0] = self._last_t
        prev_t[1:] = t[:-1]
        prev_row = np.empty(n, dtype=np.int32)
        prev_row[0] = self._last_x
        prev_row[1:] = row[:-1]
        if restart_at.size:
            prev_t[restart_at] = restart_t
            prev_row[restart_at] = -1
        # Times only grow, so a wrap happens somewhere iff the run ends in a later epoch.
        if int(t[-1]) >> k.TIMESTAMP_BITS != self._last_t >> k.TIMESTAMP_BITS:
            wraps = (t >> k.TIMESTAMP_BITS) - (prev_t >> k.TIMESTAMP_BITS)
            wrap_at = np.flatnonzero(wraps)
            wraps = wraps[wrap_at]
            if wrap_at.size and int(wraps.max()) > 4095:
                return None
        else:
            wrap_at = np.empty(0, dtype=np.intp)
        new_t = t != prev_t
        new_row = row != prev_row
        new_row |= new_t
        ts_at = np.flatnonzero(new_t)
        low = (t[ts_at] & 0x7FFF).astype(np.uint16)
        # A timestamp word of value 0 is never sent: a wrap word already says it.
        nonzero = low != 0
        ts_at, low = ts_at[nonzero], low[nonzero]
        row_at = np.flatnonzero(new_row)
        end = new_row.astype(np.int32)
        end += 1
        end[ts_at] += 1
        if wrap_at.size:
            end[wrap_at] += 1
        np.cumsum(end, out=end)
        words: U16 = np.empty(int(end[-1]), dtype=np.uint16)
        end -= 1
        words[end] = col_w
        # A new time always starts a new row transaction: [wrap] timestamp row column.
        words[end[row_at] - 1] = row[row_at] | 0x1000
        words[end[ts_at] - 2] = low | 0x8000
        if wrap_at.size:
            first = end[wrap_at] - 2
            first[np.isin(wrap_at, ts_at, assume_unique=True)] -= 1
            words[first] = (wraps | 0x7000).astype(np.uint16)
        self._last_t = int(t[-1])
        self._last_x = int(row[-1])
        return words, end


def _wrap_words(wraps: int) -> U16:
    """Wrap words adding ``wraps`` x 2^15 µs (at most 4095 per word)."""
    full, rest = divmod(int(wraps), 4095)
    counts = [4095] * full + ([rest] if rest else [])
    return np.array([0x7000 | c for c in counts], dtype=np.uint16)


