"""How this machine's CPUs scale on pure compute, with nothing else in the way.

One numba loop per thread (a floating-point dependency chain, no memory traffic, the GIL
released) on 1..P threads: its speedup is the most the hardware gives this process right now.
Two SMT siblings give well under 2; other processes on the CPUs lower it too, which the
``other_cpus`` figure (CPUs busy outside this process, from /proc/stat) tells apart.
"""

from __future__ import annotations

import os
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numba as nb

PROBE_STEPS = 4_000_000  # about 15-30 ms on one modern core


def busy_cpu_s(stat: str | os.PathLike = "/proc/stat") -> float | None:
    """CPU-seconds all processes have been busy since boot (None if unreadable). Its tick
    is 10 ms, so one frame's figure is coarse; medians over repetitions are meaningful."""
    try:
        v = [int(x) for x in Path(stat).read_text().splitlines()[0].split()[1:9]]
    except (OSError, ValueError, IndexError):
        return None
    return (sum(v) - v[3] - v[4]) / os.sysconf("SC_CLK_TCK")  # all but idle and iowait


@nb.njit(cache=True, nogil=True)
def _chain(n: int) -> float:
    x, y = 0.0, 1.0
    for _ in range(n):
        x = x * 0.999999 + y
        y = y * 1.0000001 - 1e-9 * x
    return x + y


def compute_probe(threads: list[int], repeat: int, steps: int = PROBE_STEPS) -> dict:
    """Per thread count: median speedup of the same per-thread work against one thread
    (p threads each run ``steps``; speedup = p x t1 / tp), with min and max over
    repetitions paired with the same repetition's one-thread run."""
    _chain(10)
    times: dict[int, list[float]] = {p: [] for p in threads}
    other: dict[int, list[float]] = {p: [] for p in threads}
    with ThreadPoolExecutor(max(threads)) as pool:
        for rep in range(repeat):
            for p in threads if rep % 2 == 0 else threads[::-1]:
                b0, c0, t0 = busy_cpu_s(), time.process_time(), time.perf_counter()
                list(pool.map(lambda _: _chain(steps), range(p)))
                w = time.perf_counter() - t0
                b1 = busy_cpu_s()
                times[p].append(w)
                if b0 is not None and b1 is not None:
                    other[p].append((b1 - b0 - (time.process_time() - c0)) / w)
    out = {}
    for p in threads:
        sp = [p * a / b for a, b in zip(times[1], times[p], strict=True)]
        out[p] = {"speedup": p * statistics.median(times[1]) / statistics.median(times[p]),
                  "speedup_min": min(sp), "speedup_max": max(sp),
                  "wall_s": statistics.median(times[p]),
                  "other_cpus": statistics.median(other[p]) if other[p] else None}
    return out
