"""The camera view: a column renderer of the road, the sky and the roadside billboards.

A pinhole camera (``CameraModel``) looks forward along the road.  Each image is put
together from three parts, all with numpy and none with per-pixel or per-object Python:

* **sky** above the horizon: a vertical gradient, a glow towards the sun, and the distant
  skyline (hills and tree lines at infinity, so it only moves when the car turns);
* **ground** below it: every row is a distance ahead; the route's centreline is
  projected into the camera to find, for that distance, the arc length and the lateral
  offset of every pixel, which index the route's ground texture at the mip level that
  matches the row's footprint (no shimmering far away);
* **billboards**: every column is a ray; for the nearest ``K`` billboards the ray crosses,
  the rows of their band boundaries follow from the depth, the front-most billboard
  wins each row interval, and the resulting runs of constant value are expanded into
  the image with one ``np.repeat``.

Radiance is reflectance times the light of the traverse's :class:`Condition` (sun and
ambient shading per face, haze towards the horizon radiance, headlights at night), in
units where a white surface in full daylight is 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from evpr_dataset.sim._errors import SimError
from evpr_dataset.sim.conditions import Condition
from evpr_dataset.sim.route import (
    BANDS,
    GROUND_CELL_M,
    GROUND_HALF_M,
    SKYLINE_SAMPLES,
    TEX_U,
    Primitives,
    Route,
)

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

MAX_LAYERS = 12
"""Billboards drawn per column at most (the nearest ones; farther ones are dropped)."""
_MID_GREY = 0.25
# Index of the lowest set bit of a slot mask (-1 for none): the front-most covering slot.
_BITS = np.arange(1 << MAX_LAYERS, dtype=np.int64)
_LOWEST_BIT = np.where(_BITS > 0, np.log2(np.maximum(_BITS & -_BITS, 1)), -1).astype(np.int64)


@dataclass(frozen=True)
class CameraModel:
    """The pinhole camera on the car.

    ``focal_px`` 250 px is a 4.5 mm lens on the DAVIS346's 18.5 µm pixels (69° across);
    ``height_m`` is the lens height above the road; ``mount_pitch_rad`` the fixed pitch
    (negative = looking down); billboards nearer than ``near_m`` or farther than
    ``draw_m`` are not drawn, and they fade into the haze over the last ``fade_m``.
    """

    width: int = 346
    height: int = 260
    focal_px: float = 250.0
    height_m: float = 1.4
    mount_pitch_rad: float = -0.03
    near_m: float = 0.7
    draw_m: float = 90.0
    fade_m: float = 20.0

    def __post_init__(self) -> None:
        if not (8 <= self.width < 32768 and 8 <= self.height < 2048):
            raise SimError(
                f"camera size {self.width}x{self.height} px is outside 8x8 .. 32767x2047"
            )
        for name in ("focal_px", "height_m", "near_m"):
            if getattr(self, name) <= 0:
                raise SimError(f"camera {name} must be > 0, got {getattr(self, name)}")
        if not (self.near_m < self.draw_m and 0 < self.fade_m < self.draw_m):
            raise SimError(
                f"camera distances must satisfy near_m < draw_m and 0 < fade_m < draw_m, got "
                f"near_m={self.near_m}, draw_m={self.draw_m}, fade_m={self.fade_m}"
            )


def _contrast(refl: npt.NDArray[np.floating], contrast: float) -> F32:
    """Raise reflectance ratios about mid-grey to ``contrast``."""
    r = np.maximum(np.asarray(refl, dtype=np.float64), 1e-4)
    return np.asarray(_MID_GREY * (r / _MID_GREY) ** contrast, dtype=np.float32)


class Renderer:
    """Renders the radiance image seen from a camera pose on one route, in one condition."""

    def __init__(self, route: Route, primitives: Primitives, condition: Condition,
                 camera: CameraModel | None = None) -> None:
        cam = camera or CameraModel()
        self.route = route
        self.prims = primitives
        self.cond = condition
        self.cam = cam
        self.w, self.h, self.f = cam.width, cam.height, cam.focal_px
        self.cx, self.cy = cam.width / 2.0, cam.height / 2.0
        self.xc = ((np.arange(cam.width) + 0.5 - self.cx) / self.f).astype(np.float32)
        self.col_angle = np.arctan((self.cx - (np.arange(cam.width) + 0.5)) / self.f)
        c = condition
        sun_up = max(math.sin(c.sun_elevation_rad), 0.0)
        direct = 1.0 - c.ambient
        # Faces: Lambert on the sun's azimuth; round things get half of the direct light.
        facing = np.cos(primitives.normal_rad - c.sun_azimuth_rad)
        facing = np.where(np.isnan(facing), 0.5, np.maximum(facing, 0.0))
        lit = c.ambient + direct * facing * math.cos(c.sun_elevation_rad) * (sun_up > 0)
        self.prim_gain = (c.illuminance * lit).astype(np.float32)
        self.tex = _contrast(primitives.texture, c.contrast).reshape(-1)
        self.heights = primitives.heights_m
        self.ground_gain = c.illuminance * (c.ambient + direct * (0.3 + 0.7 * sun_up))
        self.horizon = c.illuminance * c.sky_ratio
        lut = _contrast(np.arange(256) / 255.0, c.contrast)
        self.ground = np.clip(np.rint(lut * 255.0), 0, 255).astype(np.uint8)[route.ground.data]
        g = route.ground
        self.g_off = g.offsets
        self.g_rows = g.rows
        self.g_cols = g.cols
        self.g_levels = int(g.rows.size)
        self.hl_gain = 3.0 * c.illuminance if c.headlight_m > 0 else 0.0
        # The distant skyline: dark trees and hills (reflectance 0.12) seen through haze that
        # lets 45 % through and adds the light of the low sky.
        self.skyline = route.skyline_rad
        self.skyline_value = 0.45 * 0.12 * c.illuminance + 0.55 * 0.3 * self.horizon
        self._ahead = np.arange(-2.0, 160.0, 1.0)
        self._row_centres = np.arange(cam.height) + 0.5
        # Texture offset of band b when the intervals list the top band first.
        self._band_offsets = (np.arange(BANDS - 1, -1, -1) * TEX_U)[None, :]
        self._slot_bits = np.asarray([1 << (i % MAX_LAYERS) for i in range(16)], dtype=np.uint16)
        self._col_keys = (np.arange(cam.width, dtype=np.int32) << 16)[:, None]
        pr = primitives
        self._s_lo = pr.s_m - pr.extent_m
        self._s_hi = pr.s_m + pr.extent_m
        self._px0, self._py0 = pr.p0[:, 0].copy(), pr.p0[:, 1].copy()
        self._px1, self._py1 = pr.p1[:, 0].copy(), pr.p1[:, 1].copy()
        self._half_w = np.where(pr.camera_facing, 0.5 * pr.width_m, 0.0)
        self._repeat = pr.repeat

    # -- public ----------------------------------------------------------------------------

    def render(self, x_m: float, y_m: float, heading_rad: float, pitch_rad: float,
               s_m: float) -> F32:
        """Return the ``(height, width)`` float32 radiance image from this camera pose.

        ``pitch_rad`` is the car's pitch (nose up positive) on top of the mount pitch;
        ``s_m`` the camera's arc length along the route (to find what is ahead).
        """
        cy_eff = self.cy + self.f * math.tan(self.cam.mount_pitch_rad + pitch_rad)
        img = np.empty((self.h, self.w), dtype=np.float32)
        gr = int(min(max(math.ceil(cy_eff), 0), self.h))
        if gr > 0:
            img[:gr] = self._sky(gr, cy_eff, heading_rad)
        if gr < self.h:
            img[gr:] = self._ground(gr, cy_eff, x_m, y_m, heading_rad, s_m)
        obj = self._objects(x_m, y_m, heading_rad, cy_eff, s_m)
        if obj is not None:
            np.copyto(img, obj, where=obj >= 0)
        return img

    # -- parts -----------------------------------------------------------------------------

    def _sky(self, rows: int, cy_eff: float, heading: float) -> F32:
        c = self.cond
        r = self._row_centres[:rows]
        elev = np.maximum(np.arctan((cy_eff - r) / self.f), 0.0)
        base = self.horizon * (0.7 + 0.3 * np.exp(-elev / 0.25))
        az = heading + self.col_angle
        d = (az - c.sun_azimuth_rad + math.pi) % (2 * math.pi) - math.pi
        glow_c = (c.sun_glow * self.horizon) * np.exp(-(d / 0.7) ** 2)
        fall = np.exp(-elev / 0.3)
        sky: F32 = np.multiply.outer(fall.astype(np.float32), glow_c.astype(np.float32))
        sky += base.astype(np.float32)[:, None]
        idx = ((az % (2 * math.pi)) * (SKYLINE_SAMPLES / (2 * math.pi))).astype(np.int64)
        top = cy_eff - self.f * np.tan(self.skyline[np.minimum(idx, SKYLINE_SAMPLES - 1)])
        hill = r.astype(np.float32)[:, None] >= top.astype(np.float32)[None, :]
        np.copyto(sky, np.float32(self.skyline_value), where=hill)
        return sky

    def _ground(self, gr: int, cy_eff: float, x: float, y: float, heading: float,
                s_cam: float) -> F32:
        c = self.cond
        f = self.f
        r = self._row_centres[gr:]
        below = np.maximum(r - cy_eff, 0.5)
        d = f * self.cam.height_m / below
        # The centreline ahead, in camera coordinates (Z forward, X right).
        s_ahead = s_cam + self._ahead
        px, py = self.route.point(s_ahead)
        dx, dy = px - x, py - y
        ch, sh = math.cos(heading), math.sin(heading)
        zc = np.maximum.accumulate(dx * ch + dy * sh)
        xr = dx * sh - dy * ch
        x_centre = np.interp(d, zc, xr)
        s_row = np.interp(d, zc, s_ahead)
        footprint = np.maximum(d * d / (f * self.cam.height_m), d / f)
        level = np.minimum(np.log2(np.maximum(footprint / GROUND_CELL_M, 1.0)).astype(np.int64),
                           self.g_levels - 1)
        cell = GROUND_CELL_M * (2.0 ** level)
        nrow = self.g_rows[level]
        ncol = self.g_cols[level]
        si = np.minimum(np.maximum((s_row / cell).astype(np.int64), 0), nrow - 1)
        base: npt.NDArray[np.int64] = self.g_off[level] + si.astype(np.int64) * ncol
        scale = (d / cell).astype(np.float32)
        off = ((x_centre + GROUND_HALF_M) / cell).astype(np.float32)
        li = np.multiply.outer(scale, -self.xc)
        li += off[:, None]
        np.maximum(li, 0.0, out=li)
        np.minimum(li, (ncol - 1).astype(np.float32)[:, None], out=li)
        idx = li.astype(np.intp)
        idx += base[:, None]
        vals: F32 = np.take(self.ground, idx).astype(np.float32)
        t = np.exp(-d / c.visibility_m)
        gain = (self.ground_gain + self._headlight(d)) * t / 255.0
        haze = self.horizon * (1.0 - t)
        vals *= gain.astype(np.float32)[:, None]
        vals += haze.astype(np.float32)[:, None]
        return vals

    def _headlight(self, z: npt.NDArray[np.floating]) -> npt.NDArray[np.floating]:
        if self.hl_gain == 0.0:
            return np.zeros_like(z)
        gain: npt.NDArray[np.floating] = self.hl_gain / (1.0 + (z / self.cond.headlight_m) ** 2)
        return gain

    def _objects(self, x: float, y: float, heading: float, cy_eff: float,
                 s_cam: float) -> F32 | None:
        cam = self.cam
        lo, hi = s_cam - 15.0, s_cam + cam.draw_m + 10.0
        sel = np.flatnonzero((self._s_hi > lo) & (self._s_lo < hi))
        if sel.size == 0:
            return None
        ch, sh = math.cos(heading), math.sin(heading)
        ax = self._px0[sel] - x
        ay = self._py0[sel] - y
        bx = self._px1[sel] - x
        by = self._py1[sel] - y
        half = self._half_w[sel]
        # Round things (half > 0): a segment across the line of sight.
        scale = half / np.maximum(np.hypot(ax, ay), 1e-6)
        ax, ay, bx, by = ax + ay * scale, ay - ax * scale, bx - by * scale, by + bx * scale
        z0 = ax * ch + ay * sh
        z1 = bx * ch + by * sh
        x0 = ax * sh - ay * ch
        x1 = bx * sh - by * ch
        near, far = cam.near_m, cam.draw_m
        xmax = float(self.xc[-1]) + 1.0 / self.f
        zmin = np.minimum(z0, z1)
        ahead = (z0 > 0) & (z1 > 0)
        outside = ahead & (((x0 > xmax * z0) & (x1 > xmax * z1))
                           | ((x0 < -xmax * z0) & (x1 < -xmax * z1)))
        keep = np.flatnonzero((np.maximum(z0, z1) > near) & (zmin < far) & ~outside)
        if keep.size == 0:
            return None
        keep = keep[np.argsort(zmin[keep], kind="stable")]
        g = sel[keep]
        n = keep.size
        z0f, z1f, x0f, x1f = (v[keep].astype(np.float32) for v in (z0, z1, x0, x1))
        # Column-major from here on, (width, ...), as the final runs are.
        w, h = self.w, self.h
        xc = self.xc[:, None]
        dz = z1f - z0f
        with np.errstate(divide="ignore", invalid="ignore"):
            u = (x0f - z0f * xc) / (dz * xc - (x1f - x0f))
            zz = z0f + u * dz
            cover = (u >= 0) & (u < 1) & (zz > near) & (zz < far)
        ci, oi = np.nonzero(cover)
        if ci.size == 0:
            return None
        counts = np.bincount(ci, minlength=w)
        k = int(min(int(counts.max()), MAX_LAYERS))
        # Rank of each crossing within its column (objects are in near-end order).
        rank = np.arange(ci.size) - np.repeat(np.cumsum(counts) - counts, counts)
        sel_k = rank < k
        ci, oi, rank = ci[sel_k], oi[sel_k], rank[sel_k]
        z_k = np.full((w, k), np.inf, dtype=np.float32)
        slot_o = np.zeros((w, k), dtype=np.int64)
        z_k[ci, rank] = zz[ci, oi]
        slot_o[ci, rank] = oi
        # Sort the slots of each column by true depth there (empty slots last).
        order = np.argsort(z_k, axis=1, kind="stable")
        z_k = np.take_along_axis(z_k, order, 1)
        slot_o = np.take_along_axis(slot_o, order, 1)
        valid = z_k < np.inf
        cols_k = np.arange(w)[:, None]
        u_k = u[cols_k, slot_o]
        g_k = g[slot_o]
        zsafe = np.where(valid, z_k, np.float32(1.0))
        # Rows of the band boundaries (index 0 = ground level, the bottom), as integers.
        hgt = self.heights[g_k] - np.float32(cam.height_m)
        hgt *= np.float32(-self.f) / zsafe[:, :, None]
        hgt += np.float32(cy_eff)
        np.rint(hgt, out=hgt)
        np.minimum(np.maximum(hgt, 0.0, out=hgt), float(h), out=hgt)
        rows = hgt.astype(np.int16)
        rows[~valid] = h
        # Object-level intervals: sort all tops and bottoms; the set of billboards covering
        # the interval after each edge is the running XOR of their bits, and the front-most
        # one is the lowest bit set (slots are in depth order).
        # One flat sort of keys (column, row, slot) instead of many short row sorts.
        key = np.concatenate([rows[:, :, BANDS], rows[:, :, 0]], axis=1).astype(np.int32)
        key <<= 4
        key += np.concatenate([np.arange(k, dtype=np.int32)] * 2)
        key += self._col_keys
        key = np.sort(key.ravel()).reshape(w, 2 * k)
        pos = ((key >> 4) & 0x7FF).astype(np.int16)
        mask = np.bitwise_xor.accumulate(self._slot_bits[key & 15], axis=1)
        edges = np.concatenate([np.zeros((w, 1), np.int16), pos, np.full((w, 1), h, np.int16)],
                               axis=1)
        masks = np.concatenate([np.zeros((w, 1), np.uint16), mask], axis=1)
        seg_len = np.diff(edges, axis=1)
        ci, ii = np.nonzero(seg_len)
        lo_e = edges[ci, ii]
        hi_e = edges[ci, ii + 1]
        slot = _LOWEST_BIT[masks[ci, ii]]
        fg = slot >= 0
        slot_c = np.maximum(slot, 0)
        # Split each interval at its winner's inner band boundaries (top band first).
        inner = rows[ci, slot_c][:, BANDS - 1:0:-1]
        inner = np.minimum(np.maximum(inner, lo_e[:, None]), hi_e[:, None])
        inner[~fg] = hi_e[~fg][:, None]
        bounds = np.concatenate([lo_e[:, None], inner, hi_e[:, None]], axis=1)
        lengths = np.diff(bounds, axis=1)
        gw = g_k[ci, slot_c]
        uw = u_k[ci, slot_c] * self._repeat[gw]
        ui = np.minimum(((uw - np.floor(uw)) * TEX_U).astype(np.int64), TEX_U - 1)
        refl = self.tex[(gw * (BANDS * TEX_U) + ui)[:, None] + self._band_offsets]
        zw = z_k[ci, slot_c]
        c = self.cond
        trans = np.exp(-zw / np.float32(c.visibility_m))
        trans *= np.minimum(np.maximum((far - zw) / np.float32(cam.fade_m), 0.0), 1.0)
        gain = (self.prim_gain[gw] + self._headlight(zw)) * trans
        haze = np.float32(self.horizon) * (1.0 - trans)
        gain[~fg] = 0.0
        haze[~fg] = -1.0
        refl *= gain[:, None]
        refl += haze[:, None]
        del n
        return np.repeat(refl.ravel(), lengths.ravel()).reshape(w, h).T
