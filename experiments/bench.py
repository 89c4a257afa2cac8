"""`presence-sim bench`: the renderer's speed against brute force, measured side by side.

Everything runs on one core (the kernels are serial), each figure is the median
of repeated runs taken in one process, and the ratios are computed from those
medians.  Nothing here is asserted: the numbers are printed.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from renderer import datasets
from renderer.encoding import encode
from renderer.render import RenderSettings, render

BENCH_VIEW = (-90.0, 180.0, 0.0)  # the head upright, seen from the front (as in Figure 4)


def _median_time(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def run_bench(dataset: str = "head", image: int = 256, repeat: int = 7,
              native: bool = False) -> dict:
    vol = datasets.load_dataset(dataset, native=native)
    thr = datasets.default_threshold(vol)
    tf = datasets.transfer_function(vol, thr)
    s = RenderSettings(image=image, view="parallel", rotate=BENCH_VIEW, threshold=thr)
    render(vol, s, tf=tf)  # compile the kernels and fill the caches once
    render(vol, s, tf=tf, reference=True)
    pre_s, enc = _median_time(lambda: encode(vol, thr, s.macrocell), max(3, repeat // 2))
    frames = [render(vol, s, tf=tf) for _ in range(repeat)]
    acc = statistics.median(f.timings["total_s"] for f in frames)
    proj = statistics.median(f.timings["projection_s"] for f in frames)
    trav = statistics.median(f.timings["traversal_s"] for f in frames)
    refs = [render(vol, s, tf=tf, reference=True) for _ in range(max(3, repeat // 2))]
    brute = statistics.median(f.timings["total_s"] for f in refs)
    f, r = frames[-1], refs[-1]
    mem = enc.memory_bytes()
    return {
        "dataset": vol.name, "dims": list(vol.dims), "source": vol.source, "image": image,
        "view": "parallel", "rotate": list(BENCH_VIEW), "threshold": thr,
        "macrocell": s.macrocell, "template": s.template,
        "accelerated_frame_s": acc, "projection_s": proj, "traversal_s": trav,
        "brute_force_frame_s": brute, "speedup": brute / acc,
        "preprocess_s": pre_s, "paper_preprocess_s": 18.3 if dataset == "head" else None,
        "frame_under_33ms": acc < 0.033, "preprocess_under_1s": pre_s < 1.0,
        "max_abs_image_diff": float(np.abs(f.image - r.image).max()),
        "boundary_cells_found": enc.boundary_cells_found,
        "boundary_fraction": enc.boundary_cells_found / enc.volume_cells,
        "boundary_macrocells": enc.n_cells, "runs": enc.n_runs,
        "rays": f.stats["rays"], "rays_brute_force": r.stats["rays"],
        "samples_per_ray": f.stats["samples"] / max(f.stats["rays"], 1),
        "samples_per_ray_brute_force": r.stats["samples"] / max(r.stats["rays"], 1),
        "encoding_bytes": mem["stored"], "encoding_bytes_eq2": mem["eq2"],
        "volume_bytes_uint8": vol.data.size, "encoding_over_volume": mem["stored"] / vol.data.size,
        "repeat": repeat,
    }


def format_bench(b: dict) -> str:
    yes = {True: "yes", False: "NO"}
    lines = [
        f"bench: {b['dataset']} {'x'.join(map(str, b['dims']))} ({b['source']}), "
        f"{b['image']}x{b['image']} parallel, threshold {b['threshold']:g}, m={b['macrocell']}, "
        f"{b['template']} template, one core, medians of {b['repeat']}",
        f"  accelerated frame      {b['accelerated_frame_s'] * 1e3:8.2f} ms  (projection "
        f"{b['projection_s'] * 1e3:.2f} + traversal {b['traversal_s'] * 1e3:.2f})"
        f"  under 33 ms: {yes[b['frame_under_33ms']]}",
        f"  brute-force frame      {b['brute_force_frame_s'] * 1e3:8.2f} ms",
        f"  speedup                {b['speedup']:8.2f} x   (target >= 10x; same image: max "
        f"|diff| = {b['max_abs_image_diff']:.2g})",
        f"  boundary detection + encoding {b['preprocess_s']:.3f} s (paper: 18.3 s on the head)"
        f"  under 1 s: {yes[b['preprocess_under_1s']]}",
        f"  boundary cells {b['boundary_cells_found']} ({100 * b['boundary_fraction']:.2f}% of "
        f"cells), {b['boundary_macrocells']} macrocells kept in {b['runs']} runs",
        f"  samples per ray {b['samples_per_ray']:.1f} (brute force "
        f"{b['samples_per_ray_brute_force']:.1f}); rays {b['rays']} (brute force "
        f"{b['rays_brute_force']})",
        f"  encoding {b['encoding_bytes'] / 1024:.1f} KiB (eq. 2: "
        f"{b['encoding_bytes_eq2'] / 1024:.1f} KiB) = {100 * b['encoding_over_volume']:.2f}% "
        "of the 8-bit volume",
    ]
    return "\n".join(lines)
