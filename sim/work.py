"""Operation counts of the paper's projection that the renderer's trace does not hold.

Section 2.2: the generic template M of a parallel view is the bounding box of a cell's
projected area, sampled at template pixels placed on the cell's projected centre.  When the
centre does not fall on an image pixel, each image pixel the template covers lies between
two to four template pixels, and the nearest of their near and the farthest of their far
distances are taken.  The renderer evaluates its template at the true offset instead (the
same conservative bound, found another way), so the count of template-pixel reads the 1999
program made is recomputed here from the runs and the view, as is the size of the template
M_1 the program makes for each cell from M (section 2.2.1).
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def cell_box(vecs, i, j, k, hx, hy, n):
    """Projected centre (fx, fy) of parallel-view cell (i, j, k) and the image pixels its
    template's bounding box covers, clipped to the image: (fx, fy, x0, x1, y0, y1)."""
    fx = vecs[0, 0] + i * vecs[1, 0] + j * vecs[2, 0] + k * vecs[3, 0]
    fy = vecs[0, 1] + i * vecs[1, 1] + j * vecs[2, 1] + k * vecs[3, 1]
    x0 = max(int(np.ceil(fx - hx)), 0)
    x1 = min(int(np.floor(fx + hx)), n - 1)
    y0 = max(int(np.ceil(fy - hy)), 0)
    y1 = min(int(np.floor(fy + hy)), n - 1)
    return fx, fy, x0, x1, y0, y1


@nb.njit(cache=True, inline="always")
def perspective_box(lin, off, cs, pix, z_near, n, i, j, k):
    """Image pixels of the bounding box of perspective cell (i, j, k)'s 8 projected vertices,
    clipped to the image: (x0, x1, y0, y1); the whole image if a vertex is behind the near
    plane (the cell may then cover any pixel)."""
    half = n / 2.0 - 0.5
    xmin = 1e300
    xmax = -1e300
    ymin = 1e300
    ymax = -1e300
    for v in range(8):
        qx = (i + (v & 1)) * cs[0]
        qy = (j + ((v >> 1) & 1)) * cs[1]
        qz = (k + (v >> 2)) * cs[2]
        ex = lin[0, 0] * qx + lin[0, 1] * qy + lin[0, 2] * qz + off[0]
        ey = lin[1, 0] * qx + lin[1, 1] * qy + lin[1, 2] * qz + off[1]
        ez = lin[2, 0] * qx + lin[2, 1] * qy + lin[2, 2] * qz + off[2]
        if ez <= z_near:
            return 0, n - 1, 0, n - 1
        px = ex / ez / pix + half
        py = ey / ez / pix + half
        xmin = min(xmin, px)
        xmax = max(xmax, px)
        ymin = min(ymin, py)
        ymax = max(ymax, py)
    x0 = max(int(np.ceil(xmin)), 0)
    x1 = min(int(np.floor(xmax)), n - 1)
    y0 = max(int(np.ceil(ymin)), 0)
    y1 = min(int(np.floor(ymax)), n - 1)
    return x0, x1, y0, y1


@nb.njit(cache=True)
def template_reads(units, run_x, run_len, run_j, run_k, vecs, hx, hy, n):
    """Per run of ``units``: sum over its cells of covered image pixels x surrounding template
    pixels (1, 2 or 4: 2 along an axis where the centre falls between pixels)."""
    out = np.zeros(units.shape[0], np.int64)
    for u in range(units.shape[0]):
        r = units[u]
        total = 0
        for i in range(run_x[r], run_x[r] + run_len[r]):
            fx, fy, x0, x1, y0, y1 = cell_box(vecs, i, run_j[r], run_k[r], hx, hy, n)
            if x1 < x0 or y1 < y0:
                continue
            kx = 1 if abs(fx - np.round(fx)) < 1e-9 else 2
            ky = 1 if abs(fy - np.round(fy)) < 1e-9 else 2
            total += (x1 - x0 + 1) * (y1 - y0 + 1) * kx * ky
        out[u] = total
    return out


def template_elements(hx: float, hy: float) -> int:
    """Elements of the generic template M (and so of each cell's M_1): the template pixels,
    at whole-pixel offsets from its centre, inside the cell's projected bounding box of
    half-extents ``hx``, ``hy`` (edges included, as for the covered pixels).

    >>> template_elements(1.0, 1.0), template_elements(1.7, 0.4)
    (9, 3)
    """
    if not (np.isfinite(hx) and np.isfinite(hy)) or hx < 0 or hy < 0:
        raise ValueError(f"template half-extents must be finite and >= 0, got {hx}, {hy}")
    return (2 * int(np.floor(hx + 1e-9)) + 1) * (2 * int(np.floor(hy + 1e-9)) + 1)
