"""Calibration, declared: the per-operation cycle costs of the 1999 program are fitted on
Table 1's one-CPU column (brain) only; every other cell is a prediction.

Hardware figures (clock, caches, bus, memory) are never fitted.  Four groups of operation
costs are each scaled by one factor, so the fit has exactly as many unknowns as its
calibration cells:

* parallel projection (per run, scanline, cell and template pixel) <- parallel projection;
* perspective cell projection                                     <- perspective projection;
* ray traversal (per ray, sample, shaded sample, skipped pixel)   <- non-adaptive traversal;
* adaptive sampling overheads (per tile, filled pixel, flag check) <- adaptive traversal.
"""

from __future__ import annotations

from experiments.scenes import targets
from experiments.tables import medical_scenes, proj_s, ray_s, sim

GROUPS = {
    "parallel_projection": ("proj_run", "proj_scanline", "proj_cell_parallel", "proj_pixel"),
    "perspective_projection": ("proj_cell_perspective",),
    "nonadaptive_traversal": ("ray_setup", "sample", "sample_shaded", "pixel_skip"),
    "adaptive_traversal": ("tile", "pixel_fill", "alarm_check"),
}
CALIBRATION_SET = "table1 (MRI brain), 1 CPU: parallel projection, perspective projection, " \
                  "non-adaptive and adaptive traversal"


def _scaled(machine, scales: dict):
    base = machine.op_cycles
    ops = {k: base[k] * scales[g] for g, keys in GROUPS.items() for k in keys}
    return machine.with_(op_cycles=ops)


def calibrate(machine, image: int = 256, iterations: int = 4, fidelity: str = "unit"):
    """Fit the four group scales on the calibration cells; returns (machine, report dict)."""
    tg = targets()["table1_mri_brain"]
    sc = medical_scenes("brain", tg["boundary_cell_fraction"], image)
    cells = {"parallel_projection": (sc["parallel"], proj_s),
             "perspective_projection": (sc["perspective"], proj_s),
             "nonadaptive_traversal": (sc["parallel"], ray_s),
             "adaptive_traversal": (sc["adaptive"], ray_s)}
    scales = dict.fromkeys(GROUPS, 1.0)
    for _ in range(iterations):
        for g, (scene, get) in cells.items():
            m = _scaled(machine, scales)
            got = get(sim(m, scene, 1, fidelity))
            want = tg[g][0]
            if g == "adaptive_traversal":  # scale only the part the adaptive costs add
                base = get(sim(_scaled(machine, {**scales, g: 0.0}), scene, 1, fidelity))
                extra = got - base
                scales[g] = max(scales[g] * (want - base) / extra, 0.0) if extra > 0 else 0.0
            else:
                scales[g] *= want / got
    fitted = _scaled(machine, scales)
    final = {g: get(sim(fitted, scene, 1, fidelity)) for g, (scene, get) in cells.items()}
    report = {"calibration_set": CALIBRATION_SET, "scales": scales,
              "op_cycles": dict(fitted.op_cycles),
              "fit": {g: {"paper_s": tg[g][0], "simulated_s": final[g]} for g in GROUPS}}
    return fitted.with_(name=f"{machine.name} (calibrated)"), report
