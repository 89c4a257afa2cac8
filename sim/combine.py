"""The combine of the private partial buffers (section 3.1): the paper's, and the touched rows.

``all-buffers`` (the paper's, the default): after projection each CPU merges its block of
N/P scanlines of Zn/Zf from all P full-size partial buffers, every pixel of every buffer
read and compared.  This is an assumption of the model, not a measurement: it makes the
combine move P x N x N pixel pairs over the bus whatever the scene, which is what bounds
the speedup at large CPU counts.

``touched-rows`` (what a larger machine would use): during projection each CPU records,
per scanline of its own partial buffer, the column span [x0, x1] its cells' footprints
covered; the combine reads only those spans of each buffer, so untouched rows and columns
are neither read nor compared.  The spans are the union, per row, of the same cell boxes
the projection stream writes (``sim.work.cell_box``, ``sim.work.perspective_box``).

Cost of the touched-rows combine, in units of the machine's ``combine_pixel`` (its ~4
cycles on the R10000: 2 FP loads of the partial pixel, min and max against register-held
Zn/Zf, loop overhead), so no new calibrated operation is needed:

* ``SPAN_CHECK`` per (row, buffer): load the row's span pair and test it for empty (2 loads,
  a compare and a branch): the load and compare work of one merged pixel, 1 combine_pixel;
* ``TOUCHED_MERGE`` per merged pixel: the buffers are taken one after another, so the
  running pair is the complete row (L1-resident, 8 N bytes) rather than registers: 2 more
  loads and 2 stores on the one load/store unit beside combine_pixel's, ~4 -> ~8 cycles,
  2 combine_pixel;
* ``ROW_CLEAR`` per pixel of the complete row: the empty pair (+inf, -inf) stored before the
  merges, 2 stores, ~2 cycles, 0.5 combine_pixel.

Recording the spans is charged to the projection: per (cell, covered row) a load of the
row's span, 2 compares and at most 2 stores, the pattern of one covered pixel's Zn/Zf
update, so one ``proj_pixel`` (about a third of the cell's pixel updates, as a cell covers
2-3 rows of 2-3 pixels).  The span table (8 bytes per row per CPU) stays in the recording
CPU's L1, so its stores are not streamed; the combine's reads of other CPUs' span entries
are.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from sim.work import cell_box, perspective_box

COMBINES = ("all-buffers", "touched-rows")
SPAN_CHECK = 1.0
TOUCHED_MERGE = 2.0
ROW_CLEAR = 0.5


def check_combine(combine: str) -> str:
    if combine not in COMBINES:
        raise ValueError(f"combine must be one of {COMBINES}, got {combine!r}")
    return combine


@nb.njit(cache=True, inline="always")
def _record(spans, rows, c, u, x0, x1, y0, y1):
    if x1 < x0:
        return
    for y in range(y0, y1 + 1):
        spans[c, y, 0] = min(spans[c, y, 0], x0)
        spans[c, y, 1] = max(spans[c, y, 1], x1)
        rows[u] += 1


@nb.njit(cache=True)
def spans_parallel(units, cpu_of_unit, run_x, run_len, run_j, run_k, vecs, hx, hy, n, spans,
                   rows):
    """Union per (CPU, row) of the parallel template boxes; covered rows per run."""
    for u in range(units.shape[0]):
        r = units[u]
        for i in range(run_x[r], run_x[r] + run_len[r]):
            _, _, x0, x1, y0, y1 = cell_box(vecs, i, run_j[r], run_k[r], hx, hy, n)
            _record(spans, rows, cpu_of_unit[u], u, x0, x1, y0, y1)


@nb.njit(cache=True)
def spans_perspective(units, cpu_of_unit, run_x, run_len, run_j, run_k, lin, off, cs, pix,
                      z_near, n, spans, rows):
    """Union per (CPU, row) of the perspective bounding boxes; covered rows per run."""
    for u in range(units.shape[0]):
        r = units[u]
        for i in range(run_x[r], run_x[r] + run_len[r]):
            x0, x1, y0, y1 = perspective_box(lin, off, cs, pix, z_near, n, i, run_j[r],
                                             run_k[r])
            _record(spans, rows, cpu_of_unit[u], u, x0, x1, y0, y1)


def empty_spans(n_cpus: int, n: int) -> np.ndarray:
    """(P, N, 2) spans with nothing touched: x0 = N, x1 = -1 (width 0)."""
    spans = np.empty((n_cpus, n, 2), np.int64)
    spans[..., 0], spans[..., 1] = n, -1
    return spans


def widths(spans: np.ndarray) -> np.ndarray:
    """Pixels of each (CPU, row) span, 0 where untouched."""
    return np.maximum(spans[..., 1] - spans[..., 0] + 1, 0)
