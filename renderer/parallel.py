"""The paper's parallel frame on this machine's cores, in threads (section 3).

The same partitions the simulator uses (``renderer.partition``): each thread projects its
contiguous share of the run list into private partial buffers, the partial buffers are
combined by blocks of buffer scanlines, and each thread casts the rays of its image
block.  The numba kernels release the GIL, so the threads run in parallel.  Used to check
the simulator's predictions against measured times.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from renderer import partition as pt

from .camera import Camera
from .encoding import Encoding
from .projection import empty_buffers, project
from .render import RayCaster


def _timed(fn, *args):
    """(wall s, this thread's CPU s) of one call: CPU time excludes time the OS ran others."""
    t, c = time.perf_counter(), time.thread_time()
    fn(*args)
    return time.perf_counter() - t, time.thread_time() - c


def parallel_frame(caster: RayCaster, camera: Camera, enc: Encoding, template: str,
                   threads: int, pixel_work: np.ndarray | None = None) -> dict:
    """One non-adaptive frame on ``threads`` threads: image, buffers and per-phase times."""
    n = camera.image
    bounds = pt.object_partition(enc.run_len, threads)
    partial = [empty_buffers(n) for _ in range(threads)]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        t0 = time.perf_counter()
        per = list(pool.map(lambda k: _timed(project, camera, enc, template, np.float64,
                                             np.arange(bounds[k], bounds[k + 1]), partial[k]),
                            range(threads)))
        t1 = time.perf_counter()
        zn, zf = empty_buffers(n)
        rows = pt.combine_blocks(n, threads)

        def combine(k):
            sl = slice(rows[k], rows[k + 1])
            for pzn, pzf in partial:
                np.minimum(zn[sl], pzn[sl], out=zn[sl])
                np.maximum(zf[sl], pzf[sl], out=zf[sl])

        comb = list(pool.map(lambda k: _timed(combine, k), range(threads)))
        t2 = time.perf_counter()
        work = pixel_work if pixel_work is not None else pt.g_of_d(zn.ravel(), zf.ravel())
        pix_bounds = pt.image_partition(work, n, threads)
        image = np.zeros((n * n, 3))
        stats = np.zeros((n * n, 4), np.int64)

        def trace(k):
            pix = np.arange(pix_bounds[k], pix_bounds[k + 1])
            pix = pix[(zf.ravel()[pix] >= zn.ravel()[pix])]
            caster.cast(pix, zn, zf, image, stats)

        trav = list(pool.map(lambda k: _timed(trace, k), range(threads)))
        t3 = time.perf_counter()
    return {"image": np.clip(image.reshape(n, n, 3), 0, 1).astype(np.float32), "zn": zn,
            "zf": zf, "projection_s": t1 - t0, "combine_s": t2 - t1, "traversal_s": t3 - t2,
            "total_s": t3 - t0, "per_thread_projection_s": [w for w, _ in per],
            "per_thread_traversal_s": [w for w, _ in trav],
            "per_thread_cpu_s": {"projection": [c for _, c in per],
                                 "combine": [c for _, c in comb],
                                 "traversal": [c for _, c in trav]}}
