"""Checks of the conservative-presence invariant, used by tests and the stability study.

``presence_violations`` walks every ray like the brute-force caster and reports
each visible sample (value at or above the threshold) whose depth lies outside
the pixel's [Zn, Zf].  Presence acceleration is exact only when there are none.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .camera import Camera
from .traversal import _slab1


@nb.njit(cache=True)
def _violations(n, frame, zn, zf, vol, thr, dz, z_near):
    nz, ny, nx = vol.shape
    hx_, hy_, hz_ = nx - 1.0, ny - 1.0, nz - 1.0
    count = 0
    worst = 0.0
    visible = 0
    for p in range(n * n):
        py = p // n
        px = p - py * n
        ox = frame[0, 0] + px * frame[1, 0] + py * frame[2, 0]
        oy = frame[0, 1] + px * frame[1, 1] + py * frame[2, 1]
        oz = frame[0, 2] + px * frame[1, 2] + py * frame[2, 2]
        dx = frame[3, 0] + px * frame[4, 0] + py * frame[5, 0]
        dy = frame[3, 1] + px * frame[4, 1] + py * frame[5, 1]
        dzr = frame[3, 2] + px * frame[4, 2] + py * frame[5, 2]
        tin, tout = _slab1(ox, dx, hx_, -1e300, 1e300)
        tin, tout = _slab1(oy, dy, hy_, tin, tout)
        tin, tout = _slab1(oz, dzr, hz_, tin, tout)
        tin = max(tin, z_near)
        if not tin <= tout:
            continue
        for s in range(int(np.ceil(tin / dz)), int(np.floor(tout / dz)) + 1):
            z = s * dz
            x = min(max(ox + z * dx, 0.0), hx_)
            y = min(max(oy + z * dy, 0.0), hy_)
            w = min(max(oz + z * dzr, 0.0), hz_)
            ix = min(int(x), nx - 2)
            iy = min(int(y), ny - 2)
            iz = min(int(w), nz - 2)
            fx = x - ix
            fy = y - iy
            fz = w - iz
            hi = -1e300
            for c in range(8):
                hi = max(hi, vol[iz + (c >> 2), iy + ((c >> 1) & 1), ix + (c & 1)])
            if hi < thr:
                continue
            a00 = vol[iz, iy, ix] + fx * (vol[iz, iy, ix + 1] - vol[iz, iy, ix])
            a01 = vol[iz, iy + 1, ix] + fx * (vol[iz, iy + 1, ix + 1] - vol[iz, iy + 1, ix])
            a10 = vol[iz + 1, iy, ix] + fx * (vol[iz + 1, iy, ix + 1] - vol[iz + 1, iy, ix])
            a11 = vol[iz + 1, iy + 1, ix] + fx * (
                vol[iz + 1, iy + 1, ix + 1] - vol[iz + 1, iy + 1, ix])
            b0 = a00 + fy * (a01 - a00)
            b1 = a10 + fy * (a11 - a10)
            if b0 + fz * (b1 - b0) < thr:
                continue
            visible += 1
            over = max(zn[p] - z, z - zf[p])
            if over > 0:
                count += 1
                worst = max(worst, over)
    return count, worst, visible


def presence_violations(vol: np.ndarray, threshold: float, camera: Camera, zn: np.ndarray,
                        zf: np.ndarray, dz: float) -> dict:
    """Visible samples outside [Zn, Zf]: {'violations', 'worst_depth', 'visible_samples'}."""
    c, w, v = _violations(camera.image, camera.ray_frame(), zn.ravel(), zf.ravel(), vol,
                          float(threshold), float(dz), camera.z_near)
    return {"violations": int(c), "worst_depth": float(w), "visible_samples": int(v)}
