"""The simulator against reality: this machine's cores running the paper's partitions.

For each scene the renderer runs non-adaptive frames in threads with the simulator's
partitions (``renderer.parallel``), thread counts alternating within each repetition so
slow spells of a shared machine hit them alike; the figures are medians with their spread.
The ``host`` machine model (cores, SMT siblings and cache sharing read from sysfs) has its
operation costs scaled by one factor per scene, fitted so the simulated one-thread frame
matches the measured one; every other thread count is a prediction.

Besides wall time, each frame records (a) every thread's CPU time per phase, which leaves
out time the OS gave to other processes, and (b) the CPUs busy with other processes during
the frame (``/proc/stat`` minus this process), so a miss can be told apart into model
error, contention and the Python/thread overhead between the kernels.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from experiments.host_probe import busy_cpu_s, compute_probe
from experiments.scenes import Scene, scene_for, trace_of
from machine_models.host import host_machine
from machine_models.topology import allowed_cpus, read_topology
from renderer import datasets
from renderer import partition as pt
from renderer.encoding import ENCODINGS
from renderer.parallel import parallel_frame
from renderer.render import RayCaster, camera_for
from sim.simulate import simulate_frame

SCENES = ("head", "brain", "hipip")
PHASES = ("projection", "combine", "traversal")
TARGET = 0.15  # the issue's: predicted speedup within 15% of measured


def host_scene(dataset: str) -> Scene:
    """The scene timed for ``dataset``: its paper scene (experiments.scenes)."""
    return scene_for(dataset)


def parse_threads(text: str | None, cores: int) -> list[int]:
    """``"1..4"``, ``"1-4"`` or ``"1,2,4"`` -> sorted thread counts; None -> 1 and ``cores``.

    >>> parse_threads("1..3,8", 2)
    [1, 2, 3, 8]
    """
    if not text:
        return sorted({1, cores})
    out: set[int] = set()
    for part in text.split(","):
        lo, sep, hi = part.replace("..", "-").partition("-")
        out.update(range(int(lo), int(hi) + 1) if sep else [int(lo)])
    if not out or min(out) < 1:
        raise ValueError(f"thread counts must be >= 1, got {text!r}")
    return sorted(out | {1})  # the fit needs the one-thread frame


def spread(values) -> dict:
    """Median, min, max and interquartile range of a list of numbers."""
    a = np.asarray(values, float)
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return {"median": float(med), "min": float(a.min()), "max": float(a.max()),
            "q1": float(q1), "q3": float(q3), "n": int(a.size)}


def _timed_frame(args, p: int, pixel_work) -> dict:
    b0, c0, t0 = busy_cpu_s(), time.process_time(), time.perf_counter()
    f = parallel_frame(*args, p, pixel_work=pixel_work)
    wall, cpu, b1 = time.perf_counter() - t0, time.process_time() - c0, busy_cpu_s()
    r = {"total_s": f["total_s"], **{f"{ph}_s": f[f"{ph}_s"] for ph in PHASES}}
    per = f["per_thread_cpu_s"]
    r.update({f"{ph}_cpu_s": max(per[ph]) for ph in PHASES})  # the phase's critical thread
    r["kernel_cpu_s"] = sum(r[f"{ph}_cpu_s"] for ph in PHASES)
    walls = {ph: f[f"per_thread_{ph}_s"] for ph in ("projection", "traversal")}
    # beyond the slowest thread's kernel call: pool dispatch and the serial Python between
    r["dispatch_s"] = sum(f[f"{ph}_s"] - max(w) for ph, w in walls.items())
    # inside kernel calls but not on a CPU: the OS ran something else on that thread's CPU
    r["descheduled_s"] = sum(max(w - c for w, c in zip(walls[ph], per[ph], strict=True))
                             for ph in walls)
    r["own_cpus"] = cpu / wall  # this process's CPUs busy: with other_cpus, is the box full?
    r["other_cpus"] = ((b1 - b0 - cpu) / wall) if b0 is not None and b1 is not None else None
    return r


def measure(scene: Scene, threads: list[int], repeat: int) -> dict[int, list[dict]]:
    """``repeat`` frames per thread count, the counts alternating (ascending, then
    descending) within each repetition; one untimed frame per count first warms the numba
    kernels and the thread pool's first use."""
    vol = datasets.load_dataset(scene.dataset)
    tf = scene.transfer_function(vol)
    s = scene.settings()
    cam = camera_for(vol, s)
    enc = ENCODINGS.get(vol, scene.threshold, s.macrocell)
    args = (RayCaster(vol, tf, cam, s), cam, enc, s.template)
    trace, _ = trace_of(scene)
    work = pt.g_of_d(trace.zn, trace.zf, dz=float(trace.meta["dz"]))  # = the simulator's g
    for p in threads:
        parallel_frame(*args, p, pixel_work=work)
    out: dict[int, list[dict]] = {p: [] for p in threads}
    for rep in range(repeat):
        for p in threads if rep % 2 == 0 else threads[::-1]:
            out[p].append(_timed_frame(args, p, work))
    return out


def predict(trace, threads: list[int], t1_s: float, machine) -> tuple[float, dict[int, dict]]:
    """Fit one op-cost scale so the simulated 1-thread frame is ``t1_s``; simulate the rest.

    Memory stalls do not scale with the op costs, so the fit is iterated."""
    scale = 1.0

    def run(p, sc):
        m = machine.with_(op_cycles={k: v * sc for k, v in machine.op_cycles.items()})
        return simulate_frame(trace, m, p, "paper", "unit", balance="length")

    for _ in range(4):
        scale *= t1_s / run(1, scale)["total_s"]
    return scale, {p: run(p, scale) for p in threads}


def check_scene(dataset: str, threads: list[int], repeat: int, machine,
                cpus: int | None = None) -> dict:
    """Measure and predict one scene. Thread counts above ``cpus`` (the CPUs this process
    may use) are flagged ``oversubscribed``: the threads then time-share CPUs, which the
    model, giving every thread a CPU, does not describe."""
    scene = host_scene(dataset)
    frames = measure(scene, threads, repeat)
    med = {p: {k: statistics.median(f[k] for f in fr) for k in fr[0] if k != "other_cpus"}
           for p, fr in frames.items()}
    trace, _ = trace_of(scene)
    scale, sims = predict(trace, threads, med[1]["total_s"], machine)
    rows = []
    for p in threads:
        sim, fr = sims[p], frames[p]
        pred_sp = sims[1]["total_s"] / sim["total_s"]
        meas_sp = med[1]["total_s"] / med[p]["total_s"]
        cpu_sp = med[1]["kernel_cpu_s"] / med[p]["kernel_cpu_s"]
        # per repetition: frame p against the same repetition's 1-thread frame
        per_rep = [a["total_s"] / b["total_s"] for a, b in zip(frames[1], fr, strict=True)]
        # the same with the time each phase's slowest thread sat descheduled taken out
        on_cpu = [(a["total_s"] - a["descheduled_s"]) / (b["total_s"] - b["descheduled_s"])
                  for a, b in zip(frames[1], fr, strict=True)]
        phases = {}
        for ph in PHASES:
            ps = sim["phases"][f"{ph}_s"]
            m = med[p][f"{ph}_s"]
            p1, c1, cp = sims[1]["phases"][f"{ph}_s"], med[1][f"{ph}_cpu_s"], med[p][f"{ph}_cpu_s"]
            phases[ph] = {"measured_s": spread([f[f"{ph}_s"] for f in fr]),
                          "thread_cpu_s": spread([f[f"{ph}_cpu_s"] for f in fr]),
                          "predicted_s": ps, "rel_error": (ps - m) / m if m > 0 else None,
                          "predicted_speedup": p1 / ps if ps > 0 else None,
                          "thread_cpu_speedup": c1 / cp if cp > 0 else None}
        others = [f["other_cpus"] for f in fr if f["other_cpus"] is not None]
        total = [f["other_cpus"] + f["own_cpus"] for f in fr if f["other_cpus"] is not None]
        rows.append({
            "threads": p, "oversubscribed": cpus is not None and p > cpus,
            "measured_s": spread([f["total_s"] for f in fr]),
            "kernel_cpu_s": spread([f["kernel_cpu_s"] for f in fr]),
            "predicted_s": sim["total_s"],
            "rel_error": (sim["total_s"] - med[p]["total_s"]) / med[p]["total_s"],
            "measured_speedup": meas_sp, "speedup_per_repetition": spread(per_rep),
            "predicted_speedup": pred_sp, "speedup_error": pred_sp / meas_sp - 1,
            "kernel_cpu_speedup": cpu_sp, "speedup_error_vs_cpu": pred_sp / cpu_sp - 1,
            "on_cpu_speedup": spread(on_cpu),
            "speedup_error_vs_on_cpu": pred_sp / statistics.median(on_cpu) - 1,
            "dispatch_s": spread([f["dispatch_s"] for f in fr]),
            "descheduled_s": spread([f["descheduled_s"] for f in fr]),
            "other_cpus": spread(others) if others else None,
            "own_cpus": spread([f["own_cpus"] for f in fr]),
            "all_cpus_busy": spread(total) if total else None,
            "phases": phases, "bus_utilization": sim["bus_utilization"], "frames": fr})
    return {"dataset": dataset, "threshold": scene.threshold,
            "op_scale_fitted_on_1_thread": scale, "rows": rows,
            "within_target": all(abs(r["speedup_error"]) <= TARGET
                                 for r in rows if not r["oversubscribed"]),
            "within_target_vs_cpu": all(abs(r["speedup_error_vs_cpu"]) <= TARGET
                                        for r in rows if not r["oversubscribed"])}


def host_check(datasets_: tuple[str, ...] = SCENES, threads: list[int] | None = None,
               repeat: int = 7, probe: bool = True) -> dict:
    """The whole check: topology, host model, per-scene measurements and predictions."""
    if repeat < 1:
        raise ValueError("repeat must be >= 1")
    topo = read_topology()
    threads = threads or sorted({1, len(allowed_cpus())})
    machine = host_machine(n_cpus=max(threads), topology=topo)
    scenes = [check_scene(d, threads, repeat, machine, len(topo.cpus)) for d in datasets_]
    return {"cpus_allowed": list(topo.cpus), "topology": topo.to_dict(), "threads": threads,
            "repeat": repeat, "fit": "one op-cost scale per scene, fitted on the median "
            "1-thread wall time; every other thread count predicted",
            "machine": machine.to_dict(),  # op_cycles before each scene's fitted scale
            "probe": compute_probe(threads, repeat) if probe else None,
            "scenes": scenes, "target": TARGET,
            "within_target": all(s["within_target"] for s in scenes),
            "within_target_vs_cpu": all(s["within_target_vs_cpu"] for s in scenes)}


def _sp(s: dict) -> str:
    return f"{s['median'] * 1e3:.1f} [{s['min'] * 1e3:.1f}-{s['max'] * 1e3:.1f}]"


def format_host(r: dict) -> str:
    t = r["topology"]
    out = [f"host check: CPUs {t['cpus']}, cores {t['cores']}, shared caches "
           f"{ {k: v for k, v in t['caches'].items() if any(len(g) > 1 for g in v)} }; "
           f"{r['repeat']} repetitions, thread counts alternating; ms as median [min-max]",
           f"fit: {r['fit']}"]
    if r["probe"]:
        out.append("compute probe (no memory, no Python between kernels): speedup "
                   + ", ".join(f"{p}: {v['speedup']:.2f} [{v['speedup_min']:.2f}-"
                               f"{v['speedup_max']:.2f}]" for p, v in r["probe"].items())
                   + "; other CPUs busy meanwhile "
                   + ", ".join("-" if v["other_cpus"] is None else f"{v['other_cpus']:.2f}"
                               for v in r["probe"].values()))
    for s in r["scenes"]:
        out.append(f"\n{s['dataset']} (threshold {s['threshold']:g}), op costs x"
                   f"{s['op_scale_fitted_on_1_thread']:.2f}")
        out.append("threads  measured ms          predicted  err    speedup meas [min-max] "
                   "/ pred  err    on-CPU speedup     kernel-CPU speedup  other CPUs busy")
        for x in s["rows"]:
            sr, oc, on = x["speedup_per_repetition"], x["other_cpus"], x["on_cpu_speedup"]
            busy = "-" if oc is None else f"{oc['median']:.2f} [max {oc['max']:.2f}]"
            pct = {k: f"{100 * x[k]:+.0f}%" for k in
                   ("rel_error", "speedup_error", "speedup_error_vs_on_cpu",
                    "speedup_error_vs_cpu")}
            out.append(
                f"{x['threads']:>7}  {_sp(x['measured_s']):<20} {x['predicted_s'] * 1e3:7.1f}"
                f" {pct['rel_error']:>5}  {x['measured_speedup']:.2f} [{sr['min']:.2f}-"
                f"{sr['max']:.2f}] / {x['predicted_speedup']:.2f} {pct['speedup_error']:>5}"
                f"  {on['median']:.2f} ({pct['speedup_error_vs_on_cpu']})"
                f"        {x['kernel_cpu_speedup']:.2f} ({pct['speedup_error_vs_cpu']})"
                f"       {busy}" + ("  (more threads than CPUs: not modelled)"
                                      if x["oversubscribed"] else ""))
            out.append("         " + "; ".join(
                f"{ph} {_sp(v['measured_s'])} ms, pred {v['predicted_s'] * 1e3:.1f}"
                + ("" if v["rel_error"] is None else f" ({100 * v['rel_error']:+.0f}%)")
                + ("" if x["threads"] == 1 or v["predicted_speedup"] is None
                   or v["thread_cpu_speedup"] is None else
                   f", CPU speedup {v['thread_cpu_speedup']:.2f} / pred "
                   f"{v['predicted_speedup']:.2f}")
                for ph, v in x["phases"].items()))
    busy = [x["other_cpus"]["median"] for sc in r["scenes"] for x in sc["rows"]
            if x["other_cpus"] is not None]
    if busy and max(busy) > 0.25:
        out.append(f"\nwarning: other processes kept {min(busy):.2f}-{max(busy):.2f} CPUs busy "
                   "(median per row) while frames ran; the wall speedups measure the share of "
                   "the CPUs this process got, not the hardware")
    out.append("\non-CPU: wall less the time each phase's slowest thread sat descheduled; "
               "kernel-CPU: the threads' own CPU time (critical thread per phase)")
    out.append(f"predicted speedup within {100 * r['target']:.0f}% of measured at every "
               "thread count up to the CPU count and every scene: wall "
               f"{'yes' if r['within_target'] else 'no'}, kernel-CPU "
               f"{'yes' if r['within_target_vs_cpu'] else 'no'}")
    return "\n".join(out)
