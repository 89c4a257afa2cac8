"""The paper's parallel frame on this machine's cores, in threads (section 3).

The same partitions the simulator uses (``renderer.partition``): each thread projects its
contiguous share of the run list into private partial buffers, the partial buffers are
combined by blocks of buffer scanlines, and each thread casts the rays of its image
block.  The numba kernels release the GIL, so the threads run in parallel.  Used to check
the simulator's predictions against measured times.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from renderer import partition as pt

from .camera import Camera
from .encoding import Encoding
from .frame_work import cells
from .projection import empty_buffers, project

_POOLS: dict = {}


def cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


# Below these sizes a phase runs on the calling thread: handing work to the pool costs
# more than it saves (measured: hipip at 64x64, 6,122 cells and ~1,100 rays, is faster
# serial; the head at 256x256, 100,780 cells and ~16,000 rays, gains from two threads).
MIN_PARALLEL_CELLS = 20_000
MIN_PARALLEL_RAYS = 2_048


def pool(threads: int) -> ThreadPoolExecutor:
    """A persistent pool of ``threads`` workers (made, and its threads started, once)."""
    p = _POOLS.get(threads)
    if p is None:
        p = ThreadPoolExecutor(max_workers=threads, thread_name_prefix=f"presence{threads}")
        list(p.map(time.sleep, [0.001] * threads))  # start every worker now, not in a frame
        _POOLS[threads] = p
    return p


def project_threads(camera: Camera, enc: Encoding, template: str, dtype, threads: int,
                    counts: dict | None = None):
    """Section 3.1: each thread projects its contiguous share of the run list (about equal
    boundary cells) into private buffers, then the buffers are combined by blocks of
    scanlines.  Min and max are exact, so Zn, Zf and the per-run pixel counts equal the
    serial projection's bit for bit.  Returns (zn, zf, run_pixels)."""
    if threads <= 1 or cells(enc) < MIN_PARALLEL_CELLS:
        return project(camera, enc, template, dtype, counts=counts)
    n = camera.image
    bounds = pt.object_partition(enc.run_len, threads)
    partial = [empty_buffers(n) for _ in range(threads)]
    ex = pool(threads)
    seen = [{} for _ in range(threads)]
    parts = list(ex.map(lambda k: project(camera, enc, template, dtype,
                                          slice(bounds[k], bounds[k + 1]), partial[k],
                                          counts=seen[k]),
                        range(threads)))
    if counts is not None:
        for key in seen[0]:
            counts[key] = sum(c[key] for c in seen)
    zn, zf = partial[0]
    rows = pt.combine_blocks(n, threads)

    def combine(k):
        sl = slice(rows[k], rows[k + 1])
        for pzn, pzf in partial[1:]:
            np.minimum(zn[sl], pzn[sl], out=zn[sl])
            np.maximum(zf[sl], pzf[sl], out=zf[sl])

    list(ex.map(combine, range(threads)))
    return zn, zf, np.concatenate([p[2] for p in parts])


def cast_threads(caster, pixels: np.ndarray, zn, zf, rgb, stats, threads: int) -> None:
    """Section 3.2: the pixels (ascending flat indices) cut into ``threads`` contiguous
    ranges of about equal estimated work g(d) (eq. 7 with the bounded ray length), each
    cast by one thread; brute force (no Zn/Zf) casts 8 chunks per thread, each taken by
    the next free thread.  Each pixel's ray is the same whichever thread casts it, so
    the image does not depend on ``threads``."""
    pixels = np.ascontiguousarray(pixels, np.int64)
    if threads <= 1 or pixels.size < max(2 * threads, MIN_PARALLEL_RAYS):
        caster.cast(pixels, zn, zf, rgb, stats)
        return
    if zn is None:  # brute force: no estimate; 8 chunks per thread, taken as threads free up
        chunks = np.array_split(pixels, 8 * threads)
        list(pool(threads).map(lambda c: caster.cast(c, zn, zf, rgb, stats), chunks))
        return
    work = 1.0 + np.maximum(zf.ravel()[pixels] - zn.ravel()[pixels], 0.0) / caster.dz
    bounds = pt.contiguous_split(work, threads)
    list(pool(threads).map(
        lambda k: caster.cast(pixels[bounds[k]:bounds[k + 1]], zn, zf, rgb, stats),
        range(threads)))


def _timed(fn, *args):
    """(wall s, this thread's CPU s) of one call: CPU time excludes time the OS ran others."""
    t, c = time.perf_counter(), time.thread_time()
    fn(*args)
    return time.perf_counter() - t, time.thread_time() - c


def parallel_frame(caster, camera: Camera, enc: Encoding, template: str,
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
