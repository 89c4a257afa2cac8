"""Simulator fidelity against cost: every level's wall time and its deviation from the finest.

`presence-sim bench --sim` prints, for a traced frame and several CPU counts, each fidelity
level's wall time, simulated CPU cycles per wall second and the relative deviation of
each phase time from the ``transaction`` level.

The frame's wall time includes the cache simulation and the address streams, which are the
same work at every level and, on a shared machine, most of its noise; "timing s" is the part
the level decides (the bus model), and "pre-pass s" what ``auto`` spent on analytic timings
it then discarded for the transaction level (``sim.phases.auto_level``): ``auto`` costs at
most that much more than ``transaction``. Each level runs once, one after the other, so
compare the timing column, not frame walls taken seconds apart on a loaded machine.
"""

from __future__ import annotations

from experiments.paper.scenes import scene_for, trace_of
from machine_models import get_machine
from sim.phases import FIDELITIES
from sim.simulate import simulate_frame


def fidelity_study(dataset: str = "brain", cpus=(1, 4, 16), image: int = 256,
                   adaptive: bool = False) -> list[dict]:
    trace, _ = trace_of(scene_for(dataset, adaptive=adaptive, image=image))
    m = get_machine("power_challenge")
    rows = []
    for p in cpus:
        runs = {lv: simulate_frame(trace, m, p, "paper", lv) for lv in FIDELITIES}
        fine = runs["transaction"]
        for lv, r in runs.items():
            dev = {k: (r["phases"][k] - fine["phases"][k]) / fine["phases"][k]
                   for k in r["phases"] if fine["phases"][k] > 0}
            rows.append({"dataset": dataset, "cpus": p, "fidelity": lv, "wall_s": r["wall_s"],
                         "timing_wall_s": r["timing_wall_s"],
                         "auto_prepass_s": r["auto_prepass_s"],
                         "levels": {k: v["level"] for k, v in r["phase_levels"].items()},
                         "total_s": r["total_s"],
                         "total_dev": (r["total_s"] - fine["total_s"]) / fine["total_s"],
                         "phase_dev": dev, "sim_cycles_per_wall_s": r["sim_cycles_per_wall_s"]})
    return rows


def format_fidelity(rows: list[dict]) -> str:
    out = ["dataset  CPUs  fidelity      wall s  timing s  pre-pass s   total ms   dev total   "
           "worst phase dev  sim cycles/wall s  auto chose"]
    for r in rows:
        worst = max((abs(v) for v in r["phase_dev"].values()), default=0.0)
        chose = "" if r["fidelity"] != "auto" else ", ".join(
            f"{k} {v}" for k, v in r["levels"].items())
        out.append(f"{r['dataset']:<8} {r['cpus']:>4}  {r['fidelity']:<12} {r['wall_s']:7.2f} "
                   f"{r['timing_wall_s']:9.2f} {r['auto_prepass_s']:11.3f} "
                   f"{r['total_s'] * 1e3:10.2f} {100 * r['total_dev']:+10.1f}% "
                   f"{100 * worst:15.1f}% {r['sim_cycles_per_wall_s']:18.3g}  {chose}".rstrip())
    return "\n".join(out)
