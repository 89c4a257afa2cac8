"""Simulated cells beside the paper's: errors, results.json, report.md and Figure 5."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from renderer.atomic import atomic_write_bytes

RESOLUTION_S = 0.01  # the paper's timer resolution


def score(rec: dict, role: str) -> dict:
    """Relative error of one cell; cells the paper's timer could not resolve (reported as
    0.00 or 0.01 s) count as matched when the simulated value is within half a tick."""
    paper, sim = rec["paper"], rec["simulated"]
    if rec.get("paper_bound") == "upper":
        ok = sim <= paper
        return {**rec, "role": role, "rel_error": 0.0 if ok else (sim - paper) / paper,
                "at_timer_resolution": True, "within_resolution": bool(ok)}
    if "paper_range" in rec:
        lo, hi = rec["paper_range"]
        return {**rec, "role": role, "rel_error": (sim - paper) / paper,
                "at_timer_resolution": False, "within_resolution": bool(lo <= sim <= hi)}
    timed = rec["row"].endswith(("projection", "traversal", "_s", "ray", "_low", "_high",
                                 "_min", "_max", "_variation")) and "over" not in rec["row"]
    near_tick = timed and paper <= RESOLUTION_S + 1e-12
    within = timed and abs(sim - paper) <= RESOLUTION_S / 2
    rel = (sim - paper) / paper if paper > 0 else (0.0 if within else float("inf"))
    if near_tick and within:
        rel = 0.0
    return {**rec, "role": role, "rel_error": rel, "at_timer_resolution": bool(near_tick),
            "within_resolution": bool(within)}


def summary(records: list[dict]) -> dict:
    pred = [r for r in records if r["role"] == "prediction" and np.isfinite(r["rel_error"])]
    errs = np.abs([r["rel_error"] for r in pred])
    fig5 = [r for r in records if r["table"] == "figure5"]
    at16 = {r["row"]: r["rel_error"] for r in fig5 if r["cpus"] == 16}
    per_table = {}
    for t in sorted({r["table"] for r in pred}):
        e = np.abs([r["rel_error"] for r in pred if r["table"] == t])
        per_table[t] = {"cells": int(e.size), "median_abs_rel_error": float(np.median(e)),
                        "worst_abs_rel_error": float(e.max())}
    return {"predicted_cells": len(pred), "per_table": per_table,
            "median_abs_rel_error": float(np.median(errs)) if errs.size else None,
            "worst_abs_rel_error": float(errs.max()) if errs.size else None,
            "worst_cell": max(pred, key=lambda r: abs(r["rel_error"]))["row"] if pred else None,
            "figure5_speedup_error_16cpu": at16,
            "figure5_within_10pct_all": bool(all(abs(r["rel_error"]) <= 0.10 for r in fig5)),
            "figure5_within_timer_resolution_all": bool(all(r["within_resolution"]
                                                            for r in fig5)),
            "median_within_15pct": bool(errs.size and np.median(errs) <= 0.15)}


def _table_md(records: list[dict], table: str) -> str:
    rows = sorted({r["row"] for r in records if r["table"] == table},
                  key=[r["row"] for r in records if r["table"] == table].index)
    cpus = sorted({r["cpus"] for r in records if r["table"] == table})
    cell = {(r["row"], r["cpus"]): r for r in records if r["table"] == table}
    head = "| | " + " | ".join(f"{p} CPU" for p in cpus) + " |\n|---|" + "---|" * len(cpus)
    lines = [head]
    for row in rows:
        out = []
        for p in cpus:
            r = cell.get((row, p))
            if r is None:
                out.append("")
                continue
            mark = "*" if r["role"] == "calibration" else ""
            err = "ok" if r["within_resolution"] and r["at_timer_resolution"] else \
                f"{100 * r['rel_error']:+.0f}%"
            lt = "< " if r.get("paper_bound") == "upper" else ""
            if "paper_range" in r:
                inside = "inside" if r["within_resolution"] else "outside"
                err += f"; {inside} {r['paper_range'][0]:.1f}-{r['paper_range'][1]:.1f}"
            out.append(f"{lt}{r['paper']:g} / {r['simulated']:.3g}{mark} ({err})")
        lines.append(f"| {row} | " + " | ".join(out) + " |")
    return "\n".join(lines)


def figure5_png(path: Path, records: list[dict]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    for kind, colour in (("nonadaptive", "tab:blue"), ("adaptive", "tab:orange")):
        rs = sorted((r for r in records if r["table"] == "figure5"
                     and r["row"] == f"{kind}_speedup"), key=lambda r: r["cpus"])
        p = [r["cpus"] for r in rs]
        ax.plot(p, [r["simulated"] for r in rs], "-o", color=colour, label=f"{kind}, simulated")
        ax.plot(p, [r["paper"] for r in rs], "s", mfc="none", color=colour,
                label=f"{kind}, paper")
    ax.plot([1, 16], [1, 16], ":", color="grey", label="linear")
    ax.set_xlabel("processors")
    ax.set_ylabel("speedup (projection + traversal)")
    ax.set_title("Figure 5: MRI brain, parallel projection")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


TITLES = {"table1": "Table 1: MRI brain (256x256x124)", "table2": "Table 2: CT head (256x256x225)",
          "table3": "Table 3: per-CPU load balance, brain, 12 CPUs",
          "table4": "Table 4: HiPIP, interactive (t0 = 10) against fixed classification (120)",
          "table5": "Table 5: lobster, interactive (t0 = 30) against fixed classification (90)",
          "table6": "Table 6: F15 stand-in, shrunken volume (m = 2) against low LOD",
          "figure5": "Figure 5: speedups, brain, parallel projection"}


def report_md(records: list[dict], summ: dict, calib: dict, notes: list[str]) -> str:
    tables = [t for t in TITLES if any(r["table"] == t for r in records)]
    parts = ["# presence-sim: the paper's tables on the simulated Power Challenge", "",
             "Each cell: paper / simulated (relative error). `*` marks the calibration cells; "
             "every other cell is a prediction. Cells the paper reports at its 0.01 s timer "
             "resolution read `ok` when the simulated value is within half a tick.", "",
             f"**Predicted cells:** {summ['predicted_cells']}; median |relative error| "
             f"{_pct(summ['median_abs_rel_error'])}, worst {_pct(summ['worst_abs_rel_error'])} "
             f"({summ['worst_cell']}). Figure 5 speedup error at 16 CPUs: "
             + ", ".join(f"{k} {_pct(v)}" for k, v in summ["figure5_speedup_error_16cpu"].items())
             + (" (all Figure 5 points lie inside the range the paper's 0.01 s timer allows)"
                if summ.get("figure5_within_timer_resolution_all") else "")
             + ".", "",
             "Median |error| per table: " + ", ".join(
                 f"{t} {_pct(v['median_abs_rel_error'])}" for t, v in summ["per_table"].items())
             + ".", "",
             "Figure 5 cells also show the range of speedups the paper's rounded table cells "
             "allow (each of its two 0.01 s cells can be off by half a tick).", "",
             f"**Calibration:** fitted on {calib['calibration_set']}; group scales "
             + ", ".join(f"{k} x{v:.2f}" for k, v in calib["scales"].items()) + ".", ""]
    for t in tables:
        parts += [f"## {TITLES[t]}", "", _table_md(records, t), ""]
        if t == "figure5":
            parts += ["![Figure 5](figure5.png)", ""]
    if notes:
        parts += ["## Where cells miss, and why", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(parts)


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * abs(v):.0f}%"
