"""`presence-sim reproduce`: the main job behind `make reproduce`.

For now it renders the images of the paper's figures and runs the renderer
benchmark; the paper's tables follow with the machine model.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from experiments.bench import format_bench, run_bench
from experiments.figures import FIGURES, render_figure
from experiments.output import save_json


def _progress(i: int, n: int, label: str, t0: float) -> None:
    width = 30
    done = int(width * i / n)
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {i}/{n} {label:<40.40s} "
                     f"{time.perf_counter() - t0:6.1f}s")
    sys.stderr.flush()


def run_reproduce(out: Path, quick: bool = False) -> int:
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    figs = FIGURES[:2] if quick else FIGURES
    steps = len(figs) + 1
    written = []
    for i, fig in enumerate(figs):
        _progress(i, steps, fig.name, t0)
        written.append(render_figure(fig, out / "figures", image=128 if quick else 256))
    _progress(len(figs), steps, "benchmark", t0)
    bench = run_bench(repeat=3 if quick else 7, image=256)
    save_json(out / "bench.json", bench)
    _progress(steps, steps, "done", t0)
    sys.stderr.write("\n")
    print(format_bench(bench))
    print(f"images: {', '.join(str(p) for p in written)}")
    print(f"results in {out}/ ({time.perf_counter() - t0:.0f} s)")
    return 0
