"""The 'analytic' level: no events, per-unit bounds stretched to the bus bound."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from machine_models.base import Machine

from .common import CpuWork, _bus_stats, _Consts, _counts, _unit_terms


def _analytic(mc: Machine, works: Sequence[CpuWork], start: np.ndarray):
    k = _Consts.of(mc)
    finishes, totals = [], np.zeros(3)
    for w, s in zip(works, start, strict=True):
        t = _unit_terms(w, k)
        dur_cyc = np.where(t["has"], np.maximum(w.compute_cycles, t["mem_alone"] / k.cyc),
                           w.compute_cycles)  # fmt: skip
        finishes.append(s + np.cumsum(dur_cyc) * k.cyc)
        totals += [t["addr"].sum(), t["data"].sum(), t["tok"].sum()]
    ends = np.array([f[-1] if f.size else s for f, s in zip(finishes, start, strict=True)])
    t0 = float(start.min())
    bus_end = t0 + float(totals.max())
    cpu_end = float(ends.max())
    if bus_end > cpu_end:  # bandwidth-bound: stretch every CPU's timeline in proportion
        dur = ends - start
        factor = min((bus_end - s) / d for s, d in zip(start, dur, strict=True) if d > 0)
        finishes = [s + (f - s) * factor for f, s in zip(finishes, start, strict=True)]
        ends = np.array([f[-1] if f.size else s for f, s in zip(finishes, start, strict=True)])
    span = float(ends.max()) - t0
    return finishes, _bus_stats(float(totals[0]), float(totals[1]), span, _counts(works)), 0
