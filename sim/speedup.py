"""The project's two speedups, defined once; every command that prints one labels it from here.

``FRAME`` (the project's speedup; the ``speedup`` key of ``simulate()``'s runs and of the
what-if scaling rows, the "frame speedup" columns of ``simulate`` and ``whatif``):
    ``total_s(1 CPU) / total_s(P CPUs)`` of the same scene and policy: the whole simulated
    frame, projection + combine of the partial buffers + traversal, barriers included.

``FIGURE5`` (only the ``figure5`` records of ``experiments.paper.tables`` and the Figure 5 plot):
    ``(projection + traversal)(1) / (projection + traversal)(P)``, summed from Table 1's
    cells, because that is how the paper's Figure 5 is built and its Table 1 reports the
    combine of the partial buffers on its own row (< 0.01 s). One CPU has no partial buffers
    to combine, so leaving the combine out never makes this one the smaller of the two.

Both are ratios of simulated times, not of wall times on this machine. Two other ratios the
project prints are named apart from these: ``bench``'s ``speedup`` is the brute-force frame
time over the accelerated one (one CPU, the renderer's acceleration, not a parallel
speedup), and ``bench --host`` reports 1-thread over P-thread frame times of the threaded
renderer measured here (``measured_speedup``, ``kernel_cpu_speedup``, ...) beside the
simulator's prediction of the same whole frame (``predicted_speedup``), which is ``FRAME``.
"""

from __future__ import annotations

#: short labels for table headers and plot axes
FRAME = "frame speedup"
FIGURE5 = "Figure 5 speedup"

#: the frame speedup in one line, printed beside the numbers and stored in JSON
#: (``speedup_definition``)
FRAME_DEFINITION = ("frame speedup = total(1 CPU) / total(P): projection + combine of the "
                    "partial buffers + traversal")


def frame_speedup(one_cpu_total_s: float, total_s: float) -> float:
    """``FRAME``: 1-CPU frame time over this frame's time (0 for an empty frame)."""
    return one_cpu_total_s / total_s if total_s > 0 else 0.0
