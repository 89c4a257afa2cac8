"""Calibration, declared: the 1999 program's operation costs, fitted where the data is the
paper's own, and one scene parameter per stand-in data set.

Hardware figures (clock, caches, bus, memory) are never fitted.  The per-operation cycle
costs come in four groups, each scaled by one factor from its first-principles estimate
(``machine_models.power_challenge.R10K_OP_DERIVATION``).  The factors are fitted on the CT
head's one-CPU column (Table 2): the head is the same UNC scan the paper rendered, so its
work is the paper's work.  Every other cell of every table is a prediction.

* parallel projection (per run, scanline and cell of eq. 3-6, per covered pixel, per
  template pixel of section 2.2) and the combine of the partial buffers (the same
  compare-and-store per pixel; no one-CPU cell holds a combine to fit it on)
  <- parallel projection;
* perspective cell projection                 <- perspective projection;
* ray traversal (per ray, sample, shaded sample, skipped pixel) <- non-adaptive traversal;
* adaptive sampling (per tile, filled pixel, flag check) <- adaptive traversal (the part of
  it the adaptive costs add; a negative remainder is clamped at zero and reported).

HiPIP, the paper's protein in VTK's copy, was tried as a second calibration data set, to
tell the per-cell from the per-pixel projection cost (its cells cover seven times the
head's pixels): the per-cell scale then came out at x12, far outside its estimate, so the
two data sets disagree about the projection's pixel work and HiPIP stays a prediction.

Then, on the calibrated machine, each stand-in's declared scene parameter
(``experiments.scenes.STAND_INS``) is fitted on its data set's one-CPU non-adaptive
traversal cell.  A cross-check fits the machine on the brain instead and predicts the head:
the gap between the two fits is the model's transfer error.

``presence-sim reproduce --calibrate`` writes the result to the committed calibration file
(``machine_models.calibrated.CALIBRATION_FILE``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from experiments.scenes import STAND_INS, paper_scene, targets
from experiments.tables import proj_s, ray_s, sim
from machine_models.calibrated import CALIBRATION_FILE
from machine_models.power_challenge import R10K_OP_CYCLES, power_challenge
from renderer.atomic import atomic_write_bytes

GROUPS = {
    "parallel_projection": ("proj_run", "proj_scanline", "proj_cell_parallel", "proj_pixel",
                            "proj_template_pixel", "combine_pixel"),
    "perspective_projection": ("proj_cell_perspective",),
    "nonadaptive_traversal": ("ray_setup", "sample", "sample_shaded", "pixel_skip"),
    "adaptive_traversal": ("tile", "pixel_fill", "alarm_check"),
}
GROUP_OF = {k: g for g, keys in GROUPS.items() for k in keys}
CALIBRATION_TABLE = "table2"
CALIBRATION_SET = ("table2 (CT head, the paper's own scan), 1 CPU: parallel projection, "
                   "perspective projection, non-adaptive and adaptive traversal")
_TABLE_KEY = {"table1": ("table1_mri_brain", "brain"), "table2": ("table2_ct_head", "head")}
TOLERANCE = 0.002  # relative: a fit stops when every fitted cell is this close
CREDIBLE = (0.5, 5.0)  # a fitted scale outside this range of its estimate is a finding
#: What the model may lack where a group's scale leaves ``CREDIBLE`` (named in the report).
MISSING_COST = {
    "perspective_projection": "work of the 1999 code beyond the arithmetic counted in the "
    "estimate: a general 4x4 homogeneous transform with a divide per coordinate, all 8 "
    "vertices projected where 4 could be reused, and a call per vertex",
    "parallel_projection": "per-cell work beyond eq. 3 and the template reads (float-to-int "
    "conversions, clipping, the loop over the template's rows)",
    "nonadaptive_traversal": "stalls the 32-entry window cannot overlap across samples "
    "(dependent misses, the write-back buffer, TLB refills)",
}


def scaled(machine, scales: dict):
    """The machine with each op cost its first estimate times its group's scale."""
    return machine.with_(op_cycles={k: R10K_OP_CYCLES[k] * scales[g]
                                    for k, g in GROUP_OF.items()})


def _cells(table: str, image: int, params: dict | None) -> dict:
    """group -> (scene, getter, paper seconds) of the one-CPU cell it is fitted on."""
    key = _TABLE_KEY[table][1]
    tg = targets()[_TABLE_KEY[table][0]]
    out = {"parallel_projection": (paper_scene(key, image=image, params=params), proj_s),
            "perspective_projection": (paper_scene(key, "perspective", image=image,
                                                   params=params), proj_s),
            "nonadaptive_traversal": (paper_scene(key, image=image, params=params), ray_s),
            "adaptive_traversal": (paper_scene(key, adaptive=True, image=image,
                                               params=params), ray_s)}
    return {g: (sc, get, tg[g][0]) for g, (sc, get) in out.items()}


def fit_machine(table: str = CALIBRATION_TABLE, image: int = 256, fidelity: str = "unit",
                params: dict | None = None, iterations: int = 8) -> tuple:
    """Fit the group scales on a table's one-CPU column: (machine, scales, notes)."""
    base = power_challenge()
    cells = _cells(table, image, params)
    scales = dict.fromkeys(GROUPS, 1.0)
    notes = []
    for _ in range(iterations):
        worst = 0.0
        notes = []  # of the last round only
        for g, (scene, get, want) in cells.items():
            got = get(sim(scaled(base, scales), scene, 1, fidelity))
            worst = max(worst, abs(got - want) / want)
            if g == "adaptive_traversal":  # scale only the part the adaptive costs add
                rest = get(sim(scaled(base, {**scales, g: 0.0}), scene, 1, fidelity))
                extra = get(sim(scaled(base, {**scales, g: 1.0}), scene, 1, fidelity)) - rest
                fitted = (want - rest) / extra if extra > 0 else 0.0
                if fitted < 0:
                    notes.append(f"{table}: the adaptive costs would need a negative scale "
                                 f"(even at no cost, the adaptive traversal takes {rest:.3f} s "
                                 f"against the paper's {want} s: adaptive sampling saves less "
                                 "of the traversal here than in the paper); clamped at 0, "
                                 "and the adaptive cell is then a prediction")
                scales[g] = max(fitted, 0.0)
            else:
                scales[g] *= want / got
        if worst <= TOLERANCE:
            break
    for g, v in scales.items():
        if g in MISSING_COST and not CREDIBLE[0] <= v <= CREDIBLE[1]:
            notes.append(f"{table}: {g} comes out at x{v:.2f} of its first estimate, outside "
                         f"[{CREDIBLE[0]:g}, {CREDIBLE[1]:g}]; the model may lack "
                         f"{MISSING_COST[g]}")
    machine = scaled(base, scales)
    return machine, scales, notes


def _fit_param(key: str, name: str, cell: tuple, machine, image: int, fidelity: str,
               params: dict) -> float:
    """Secant on log(parameter) against log(time) for one stand-in's parameter."""
    table, row = cell
    want = targets()[table][row][0]
    scene_key = {"brain": "brain", "lobster": "lobster-low"}[key]
    lo, hi = {"alpha_max": (0.005, 1.0)}[name]

    def time_at(v: float) -> float:
        sc = paper_scene(scene_key, image=image, params={**params, key: v})
        return ray_s(sim(machine, sc, 1, fidelity))

    x0, x1 = math.log(0.6), math.log(0.3)
    f0, f1 = math.log(time_at(math.exp(x0))) - math.log(want), 0.0
    for _ in range(12):
        f1 = math.log(time_at(math.exp(x1))) - math.log(want)
        if abs(f1) <= TOLERANCE or f1 == f0:
            break
        x0, x1, f0 = x1, x1 - f1 * (x1 - x0) / (f1 - f0), f1
        x1 = min(max(x1, math.log(lo)), math.log(hi))
    return float(f"{math.exp(x1):.4g}")


def calibrate(image: int = 256, fidelity: str = "unit") -> dict:
    """The whole declared calibration; returns the record written to the calibration file."""
    params: dict = {}
    machine, scales, notes = fit_machine(CALIBRATION_TABLE, image, fidelity, params)
    for key, (name, cell) in STAND_INS.items():
        params[key] = _fit_param(key, name, cell, machine, image, fidelity, params)
    # the fit is independent of the stand-in parameters; recheck with them in place
    cross_machine, cross_scales, cross_notes = fit_machine("table1", image, fidelity, params)
    cross = {}
    for table, m in (("table1", machine), ("table2", cross_machine)):
        for g, (scene, get, want) in _cells(table, image, params).items():
            got = get(sim(m, scene, 1, fidelity))
            cross[f"{table}.{g}"] = {"paper_s": want, "simulated_s": got,
                                     "rel_error": (got - want) / want}
    fit = {}
    for g, (scene, get, want) in _cells(CALIBRATION_TABLE, image, params).items():
        fit[g] = {"paper_s": want, "simulated_s": get(sim(machine, scene, 1, fidelity))}
    return {
        "calibration_set": CALIBRATION_SET, "image": image, "fidelity": fidelity,
        "scales": scales, "group_of": GROUP_OF,
        "op_cycles": {k: R10K_OP_CYCLES[k] * scales[GROUP_OF[k]] for k in GROUP_OF},
        "first_estimates": dict(R10K_OP_CYCLES), "fit": fit, "notes": notes,
        "scene_parameters": params,
        "scene_parameter_cells": {k: {"parameter": n, "fitted_on": f"{c[0]}.{c[1]}, 1 CPU"}
                                  for k, (n, c) in STAND_INS.items()},
        "cross_check": {"fitted_on": "table1 (MRI brain stand-in), 1 CPU", "scales": cross_scales,
                        "notes": cross_notes,
                        "predictions": cross,
                        "scale_ratio_brain_over_head": {g: cross_scales[g] / scales[g]
                                                        if scales[g] else None
                                                        for g in GROUPS}},
    }


def write_calibration(record: dict, path: Path = CALIBRATION_FILE) -> Path:
    """Write the calibration file atomically (sorted, stable text for a reviewable diff)."""
    return atomic_write_bytes(path, (json.dumps(record, indent=1, sort_keys=True) + "\n")
                              .encode())
