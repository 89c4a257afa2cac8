"""Adaptive image sampling (section 2.3, after Levoy 1990).

The image is cut into w x w tiles that share their edge pixels (tile stride
w - 1).  Rays are cast from tile corners first; a tile whose corner colours
differ by more than ``color_diff`` (Euclidean distance in RGB 0-255) casts rays
from all its pixels; every other pixel is filled bilinearly from its tile's
corners.
"""

from __future__ import annotations

import numpy as np


def lattice(n: int, w: int) -> np.ndarray:
    """Corner positions along one image axis: 0, s, 2s, ... and the last pixel (s = w - 1)."""
    if w < 2:
        raise ValueError(f"adaptive tile size must be at least 2 pixels, got {w}")
    pts = list(range(0, n, w - 1))
    if pts[-1] != n - 1:
        pts.append(n - 1)
    return np.asarray(pts, np.int64)


def owner_tiles(n: int, lat: np.ndarray) -> np.ndarray:
    """Tile index along one axis that owns each pixel coordinate.

    A pixel on an interior lattice line belongs to the tile that starts there (below/right);
    the last line, N - 1, to the last tile.
    """
    idx = np.searchsorted(lat, np.arange(n), side="right") - 1
    return np.minimum(idx, lat.size - 2)


def corner_pixels(n: int, lx: np.ndarray, ly: np.ndarray) -> np.ndarray:
    """Flat indices of all tile corners, in scanline order."""
    return (ly[:, None] * n + lx[None, :]).ravel()


def refine_mask(corner_rgb: np.ndarray, color_diff: float) -> np.ndarray:
    """(nty, ntx) tiles whose 4 corner colours differ by more than ``color_diff`` (RGB 0-255)."""
    c = np.asarray(corner_rgb, np.float64) * 255.0
    corners = [c[:-1, :-1], c[:-1, 1:], c[1:, :-1], c[1:, 1:]]
    worst = np.zeros(c.shape[:2], np.float64)[:-1, :-1]
    for a in range(4):
        for b in range(a + 1, 4):
            worst = np.maximum(worst, np.sqrt(((corners[a] - corners[b]) ** 2).sum(-1)))
    return worst > color_diff


def refined_pixels(n: int, lx: np.ndarray, ly: np.ndarray, refine: np.ndarray,
                   cast: np.ndarray) -> np.ndarray:
    """Flat indices of pixels of refined tiles not cast yet (scanline order, no repeats)."""
    want = np.zeros((n, n), bool)
    for ty, tx in zip(*np.nonzero(refine), strict=True):
        want[ly[ty] : ly[ty + 1] + 1, lx[tx] : lx[tx + 1] + 1] = True
    want &= ~cast.reshape(n, n)
    return np.flatnonzero(want)


def bilinear_fill(image: np.ndarray, cast: np.ndarray, lx: np.ndarray, ly: np.ndarray) -> None:
    """Fill every pixel not cast from its owner tile's 4 corners, in place."""
    n = image.shape[0]
    ox, oy = owner_tiles(n, lx), owner_tiles(n, ly)
    ys, xs = np.nonzero(~cast.reshape(n, n))
    tx, ty = ox[xs], oy[ys]
    x0, x1, y0, y1 = lx[tx], lx[tx + 1], ly[ty], ly[ty + 1]
    fx = ((xs - x0) / (x1 - x0))[:, None]
    fy = ((ys - y0) / (y1 - y0))[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bot = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    image[ys, xs] = top * (1 - fy) + bot * fy


def tile_counts(n: int, lx: np.ndarray, ly: np.ndarray, cast: np.ndarray) -> tuple:
    """Per tile (nty, ntx): rays cast from and pixels filled in the pixels it owns."""
    ox, oy = owner_tiles(n, lx), owner_tiles(n, ly)
    tid = (oy[:, None] * (lx.size - 1) + ox[None, :]).ravel()
    ntiles = (lx.size - 1) * (ly.size - 1)
    c = cast.ravel()
    rays = np.bincount(tid[c], minlength=ntiles).reshape(ly.size - 1, lx.size - 1)
    filled = np.bincount(tid[~c], minlength=ntiles).reshape(ly.size - 1, lx.size - 1)
    return rays.astype(np.int32), filled.astype(np.int32)
