"""`presence-sim reproduce`: the main job behind `make reproduce`.

Calibrates the 1999 program's operation costs on the declared calibration set, simulates
every cell of Tables 1-6 and Figure 5 on the Power Challenge model, writes them beside the
paper's numbers (results.json, report.md, figure5.png), renders the figures' images and
runs the renderer benchmark.
"""

from __future__ import annotations

import json
from pathlib import Path

from experiments import paper_report as pr
from experiments.bench import format_bench, run_bench
from experiments.calibration import GROUPS, calibrate
from experiments.figures import FIGURES, render_figure
from experiments.output import save_json
from experiments.partition_picture import partition_picture
from experiments.progress import Progress
from experiments.tables import TABLES, figure5
from experiments.whatif import plot_whatif, run_whatif, whatif_md
from machine_models import get_machine
from renderer.atomic import atomic_write_bytes

CALIBRATION_ROWS = set(GROUPS) | {"best_frame_rate_hz"}


def role_of(rec: dict) -> str:
    if rec["table"] == "table1" and rec["cpus"] == 1 and rec["row"] in CALIBRATION_ROWS:
        return "calibration"
    if rec["table"] == "figure5" and rec["cpus"] == 1:
        return "calibration"  # 1.0 by definition
    return "prediction"


def _notes(records: list[dict], calib: dict) -> list[str]:
    notes = []
    fit = calib["fit"]["adaptive_traversal"]
    if abs(fit["simulated_s"] - fit["paper_s"]) > 0.1 * fit["paper_s"]:
        notes.append(
            f"Adaptive traversal could not be fitted ({fit['simulated_s']:.2f} s against "
            f"{fit['paper_s']} s, brain, 1 CPU): on the substitute brain most ray work lies in "
            "tiles that refine (long, mostly transparent rays along the silhouette), so "
            "adaptive sampling saves little; the paper's ETL brain saved 60%. A data set "
            "difference, not a fitted gap.")
    notes.append("The substitute data sets differ from the paper's (see README, Data): their "
                 "boundary cells, silhouettes and opacities set the work, so cells of Tables "
                 "2 and 4-6 test the model's transfer to other data, not a fit.")
    return notes


def run_reproduce(out: Path, quick: bool = False, table: int | None = None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    image = 128 if quick else 256
    names = list(TABLES) if table is None else [f"table{table}"]
    if table is not None and f"table{table}" not in TABLES:
        raise ValueError(f"--table takes 1 to 6, got {table}")
    figs = [] if (quick or table is not None) else list(FIGURES)
    full = table is None
    prog = Progress(1 + len(names) + len(figs) + (3 if full else 0))
    prog.step("calibration")
    machine, calib = calibrate(get_machine("power_challenge"), image=image)
    records = []
    for name in names:
        prog.step(name)
        records += TABLES[name](machine, image=image)
    if "table1" in names:
        records += figure5(records)
    records = [pr.score(r, role_of(r)) for r in records]
    summ = pr.summary(records)
    for fig in figs:
        prog.step(fig.name)
        render_figure(fig, out / "figures", image=image)
    bench = whatif = None
    if full:
        prog.step("what-if studies")
        whatif = run_whatif(machine=machine, image=image, quick=quick)
        save_json(out / "whatif.json", whatif)
        plot_whatif(whatif, out / "whatif_scaling.png")
        prog.step("figure 2 partition")
        partition_picture(out / "figure2_partition.png", "brain", cpus=4, image=image)
        prog.step("benchmark")
        bench = run_bench(repeat=3 if quick else 7, image=256)
        save_json(out / "bench.json", bench)
    prog.close()
    if "table1" in names:
        pr.figure5_png(out / "figure5.png", records)
    save_json(out / "results.json", {"machine": machine.to_dict(), "calibration": calib,
                                     "summary": summ, "image": image, "records": records})
    md = pr.report_md(records, summ, calib, _notes(records, calib))
    if whatif is not None:
        md += "\n" + whatif_md(whatif) + "\n\n## Figure 2: the image partition (brain, 4 CPUs)" \
            "\n\n![Figure 2](figure2_partition.png)\n"
    atomic_write_bytes(out / "report.md", md.encode())
    print(f"{len(records)} cells ({summ['predicted_cells']} predicted): median |error| "
          f"{pr._pct(summ['median_abs_rel_error'])}, worst {pr._pct(summ['worst_abs_rel_error'])}"
          f" ({summ['worst_cell']})")
    if summ["figure5_speedup_error_16cpu"]:
        print("Figure 5 speedup error at 16 CPUs: " + json.dumps(
            {k: round(v, 3) for k, v in summ["figure5_speedup_error_16cpu"].items()}))
    if bench:
        print(format_bench(bench))
    print(f"results in {out}/ (report.md, results.json)")
    return 0
