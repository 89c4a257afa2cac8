"""Tables 1-6 and Figure 5 of the paper, simulated cell by cell on a machine model.

Each cell is a record ``{table, row, cpus, paper, simulated}``.  A projection cell is the
projection phase alone: the paper reports the combine of the partial buffers separately, as
"less than our minimum measurable time (0.01 seconds)" for 256^2 buffers, so Tables 1 and 2
get a ``combine`` row whose paper value is that upper bound.
"""

from __future__ import annotations

from experiments.paper.scenes import Scene, paper_scene, targets, trace_of
from sim.simulate import simulate_frame

_SIMS: dict = {}


def sim(machine, scene: Scene, cpus: int, fidelity: str = "unit") -> dict:
    """Simulated frame of a scene (cached per machine, scene, CPU count and fidelity)."""
    key = (machine.to_json(), scene, cpus, fidelity)
    hit = _SIMS.get(key)
    if hit is None:
        trace, _ = trace_of(scene)
        hit = simulate_frame(trace, machine, cpus, "paper", fidelity)
        hit.pop("timeline", None)
        _SIMS[key] = hit
    return hit


def proj_s(r: dict) -> float:
    return r["phases"]["projection_s"]


def combine_s(r: dict) -> float:
    return r["phases"]["combine_s"]


def ray_s(r: dict) -> float:
    return r["phases"]["traversal_s"]


def medical_scenes(name: str, image: int = 256) -> dict[str, Scene]:
    """The three scenes of Table 1 (brain) or Table 2 (head)."""
    return {"parallel": paper_scene(name, image=image),
            "perspective": paper_scene(name, "perspective", image=image),
            "adaptive": paper_scene(name, adaptive=True, image=image)}


def _rec(table, row, cpus, paper, simulated, bound=None):
    rec = {"table": table, "row": row, "cpus": int(cpus), "paper": float(paper),
           "simulated": float(simulated)}
    if bound:
        rec["paper_bound"] = bound  # "upper": the paper gives only "less than" this value
    return rec


def table_medical(machine, table: str, image: int = 256, fidelity: str = "unit") -> list[dict]:
    """Table 1 (brain) or Table 2 (head)."""
    key, name = ("table1_mri_brain", "brain") if table == "table1" else ("table2_ct_head", "head")
    tg = targets()[key]
    sc = medical_scenes(name, image)
    out = []
    for i, p in enumerate(tg["processors"]):
        par, per = sim(machine, sc["parallel"], p, fidelity), sim(machine, sc["perspective"], p,
                                                                   fidelity)
        ada = sim(machine, sc["adaptive"], p, fidelity)
        out += [_rec(table, "parallel_projection", p, tg["parallel_projection"][i], proj_s(par)),
                _rec(table, "perspective_projection", p, tg["perspective_projection"][i],
                     proj_s(per)),
                _rec(table, "nonadaptive_traversal", p, tg["nonadaptive_traversal"][i],
                     ray_s(par)),
                _rec(table, "adaptive_traversal", p, tg["adaptive_traversal"][i], ray_s(ada)),
                _rec(table, "best_frame_rate_hz", p, tg["best_frame_rate_hz"][i],
                     1.0 / (proj_s(par) + ray_s(ada)))]
        if p > 1:
            out.append(_rec(table, "combine", p, 0.01, combine_s(par), bound="upper"))
    return out


def table3(machine, image: int = 256, fidelity: str = "unit") -> list[dict]:
    """Per-CPU min, max and variation on 12 CPUs (brain)."""
    tg = targets()["table3_load_balance_mri_brain_12cpu"]
    sc = medical_scenes("brain", image)
    par, ada = sim(machine, sc["parallel"], 12, fidelity), sim(machine, sc["adaptive"], 12,
                                                               fidelity)
    out = []
    for row, r, phase in (("projection", par, "projection"), ("nonadaptive_rt", par, "traversal"),
                          ("adaptive_rt", ada, "traversal")):
        lb = r["load_balance"][phase]
        lo, hi = tg[f"{row}_min_max"]
        out += [_rec("table3", f"{row}_min", 12, lo, lb["min_s"]),
                _rec("table3", f"{row}_max", 12, hi, lb["max_s"]),
                _rec("table3", f"{row}_variation", 12, tg[f"{row}_variation"], lb["variation_s"])]
    return out


def table_classification(machine, table: str, image: int = 256,
                         fidelity: str = "unit") -> list[dict]:
    """Table 4 (hipip) or Table 5 (lobster): interactive against fixed classification."""
    key, name = ("table4_hipip", "hipip") if table == "table4" else ("table5_lobster", "lobster")
    tg = targets()[key]
    low, inter, fixed = (paper_scene(f"{name}-{k}", image=image)
                         for k in ("low", "interactive", "high"))
    out = []
    for i, p in enumerate(tg["processors"]):
        rl, ri, rf = (sim(machine, s, p, fidelity) for s in (low, inter, fixed))
        out += [_rec(table, "interactive_proj_low", p, tg["interactive_proj_low"][i], proj_s(rl)),
                _rec(table, "interactive_ray_low", p, tg["interactive_ray_low"][i], ray_s(rl)),
                _rec(table, "interactive_ray_high", p, tg["interactive_ray_high"][i], ray_s(ri)),
                _rec(table, "fixed_proj_high", p, tg["fixed_proj_high"][i], proj_s(rf)),
                _rec(table, "fixed_ray_high", p, tg["fixed_ray_high"][i], ray_s(rf))]
    cells_low = trace_of(low)[1]["boundary_cells_found"]
    cells_high = trace_of(fixed)[1]["boundary_cells_found"]
    out.append(_rec(table, "boundary_cells_high_over_low", 1, tg["boundary_cells_high_over_low"],
                    cells_high / cells_low))
    return out


def table6(machine, image: int = 256, fidelity: str = "unit") -> list[dict]:
    """Table 6 (f15): boundaries from the shrunken volume (m=2) against the low-LOD volume."""
    tg = targets()["table6_f15"]
    out = []
    for kind, key in (("shrunken", "f15"), ("lowlod", "f15-lowlod")):
        par = paper_scene(key, image=image)
        per = paper_scene(key, "perspective", image=image)
        for i, p in enumerate(tg["processors"]):
            a, b = sim(machine, par, p, fidelity), sim(machine, per, p, fidelity)
            out += [_rec("table6", f"{kind}_parallel_projection", p,
                         tg[f"{kind}_parallel_projection"][i], proj_s(a)),
                    _rec("table6", f"{kind}_perspective_projection", p,
                         tg[f"{kind}_perspective_projection"][i], proj_s(b)),
                    _rec("table6", f"{kind}_ray", p, tg[f"{kind}_ray"][i], ray_s(b))]
    return out


def figure5(records: list[dict]) -> list[dict]:
    """Speedups of non-adaptive and adaptive rendering of the brain, projection included and
    the combine not: ``sim.speedup.FIGURE5``, as the paper builds Figure 5 from Table 1."""
    tg = targets()["figure5_speedup_mri_brain_parallel"]
    t1 = targets()["table1_mri_brain"]
    cell = {(r["row"], r["cpus"]): r["simulated"] for r in records if r["table"] == "table1"}
    out = []
    for kind in ("nonadaptive", "adaptive"):
        one = cell[("parallel_projection", 1)] + cell[(f"{kind}_traversal", 1)]
        p1 = t1["parallel_projection"][0] + t1[f"{kind}_traversal"][0]
        for i, p in enumerate(tg["processors"]):
            t = cell[("parallel_projection", p)] + cell[(f"{kind}_traversal", p)]
            rec = _rec("figure5", f"{kind}_speedup", p, tg[f"{kind}_speedup"][i], one / t)
            # the paper's speedups come from two cells each rounded to 0.01 s
            tp = t1["parallel_projection"][i] + t1[f"{kind}_traversal"][i]
            rec["paper_range"] = [(p1 - 0.01) / (tp + 0.01), (p1 + 0.01) / max(tp - 0.01, 1e-3)]
            out.append(rec)
    return out


TABLES = {
    "table1": lambda m, **k: table_medical(m, "table1", **k),
    "table2": lambda m, **k: table_medical(m, "table2", **k),
    "table3": table3,
    "table4": lambda m, **k: table_classification(m, "table4", **k),
    "table5": lambda m, **k: table_classification(m, "table5", **k),
    "table6": table6,
}
