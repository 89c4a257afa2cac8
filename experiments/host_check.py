"""The simulator against reality: this machine's cores running the paper's partitions.

The renderer runs one non-adaptive frame in threads with the simulator's partitions
(``renderer.parallel``); the ``host`` machine model, its operation costs scaled by one
factor fitted on the measured one-thread frame, predicts the multi-thread frames.
"""

from __future__ import annotations

import os
import statistics

from experiments.scenes import scene_for, trace_of
from machine_models import get_machine
from renderer import datasets
from renderer.encoding import ENCODINGS
from renderer.parallel import parallel_frame
from renderer.render import RayCaster, camera_for
from sim.simulate import simulate_frame


def host_check(dataset: str = "head", repeat: int = 5) -> dict:
    scene = scene_for(dataset)
    thr = scene.threshold
    vol = datasets.load_dataset(dataset)
    tf = scene.transfer_function(vol)
    s = scene.settings()
    cam = camera_for(vol, s)
    enc = ENCODINGS.get(vol, thr, s.macrocell)
    caster = RayCaster(vol, tf, cam, s)
    trace, _ = trace_of(scene)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    counts = sorted({1, 2, cores or 1})
    parallel_frame(caster, cam, enc, s.template, 1)  # warm the kernels
    measured = {}
    for p in counts:  # alternate thread counts so machine noise hits them alike
        measured[p] = []
    for _ in range(repeat):
        for p in counts:
            measured[p].append(parallel_frame(caster, cam, enc, s.template, p)["total_s"])
    med = {p: statistics.median(v) for p, v in measured.items()}
    host = get_machine("host")
    scale = 1.0
    for _ in range(4):  # memory stalls do not scale with the op costs: iterate the fit
        fitted = host.with_(op_cycles={k: v * scale for k, v in host.op_cycles.items()})
        scale *= med[1] / simulate_frame(trace, fitted, 1, "paper", "unit")["total_s"]
    fitted = host.with_(op_cycles={k: v * scale for k, v in host.op_cycles.items()})
    rows = []
    for p in counts:
        pred = simulate_frame(trace, fitted, p, "paper", "unit")["total_s"]
        rows.append({"threads": p, "measured_s": med[p], "predicted_s": pred,
                     "rel_error": (pred - med[p]) / med[p],
                     "measured_speedup": med[1] / med[p],
                     "predicted_speedup": med[1] / pred})
    return {"dataset": dataset, "cores": cores, "op_scale_fitted_on_1_thread": scale,
            "rows": rows}


def format_host(r: dict) -> str:
    out = [f"host check: {r['dataset']}, {r['cores']} cores; host op costs scaled by "
           f"{r['op_scale_fitted_on_1_thread']:.2f} (fitted on the 1-thread frame)",
           "threads  measured ms  predicted ms   error   speedup measured / predicted"]
    for x in r["rows"]:
        out.append(f"{x['threads']:>7} {x['measured_s'] * 1e3:12.2f} {x['predicted_s'] * 1e3:13.2f}"
                   f" {100 * x['rel_error']:+7.1f}%   {x['measured_speedup']:.2f} / "
                   f"{x['predicted_speedup']:.2f}")
    return "\n".join(out)
