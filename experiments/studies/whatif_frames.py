"""The what-if studies' frames: one trace per scene kind replayed on a machine, cached per
(kind, CPUs, policy, machine variant, combine), and what a study keeps of each frame.

Each frame is replayed at fidelity ``unit``; a count the cache model cannot hold
(``ValueError`` from ``sim.cache``) becomes a skipped row with the reason.
"""

from __future__ import annotations

import traceback
from pathlib import Path

from experiments.paper.partition_picture import scene_for
from sim.combine import COMBINES
from sim.simulate import simulate_frame
from sim.speedup import frame_speedup

KINDS = ("nonadaptive", "adaptive")
POLS = ("paper", "stealing")
COMBINE, ALT_COMBINE = COMBINES  # the paper's, and the variant the scaling study adds
SENS_CPUS = 16
_SENS_FIELDS = (("bus clock", "bus_clock_hz"), ("L2 size", "l2_size_bytes"))
SENSITIVITY = tuple((f"{n} x{f:g}", k, f) for n, k in _SENS_FIELDS for f in (0.5, 2.0))


def _from_cache(exc: BaseException) -> bool:
    files = (Path(f.filename).parts[-2:] for f in traceback.extract_tb(exc.__traceback__))
    return ("sim", "cache.py") in files


def guarded(cpus: int, fn, *args, **kwargs) -> dict:
    """``fn(*args, **kwargs)``, or a skipped row if the cache model cannot hold ``cpus``
    CPUs."""
    try:
        return fn(*args, **kwargs)
    except ValueError as exc:
        if not _from_cache(exc):
            raise
        return {"cpus": cpus, "skipped": f"sim.cache: {exc}"}


def study_traces(dataset: str, image: int) -> tuple[dict, float]:
    """Traces of the parallel-view scene, non-adaptive and adaptive, and its threshold."""
    from experiments.paper.scenes import trace_of

    sc = {k: scene_for(dataset, image, adaptive=k == "adaptive") for k in KINDS}
    return {k: trace_of(s)[0] for k, s in sc.items()}, sc["adaptive"].threshold


class Runner:
    """Simulated frames, cached per (scene kind, CPUs, policy, machine variant, combine).
    One CPU has no combine, so its frame is the same in every combine mode and is run once."""

    def __init__(self, traces: dict, machine, progress=None, memo: dict | None = None):
        self.traces, self.machine, self.progress = traces, machine, progress
        self.cache: dict = {}
        self.memo = {} if memo is None else memo  # caches' outcomes, shared across machines

    def __call__(self, kind: str, cpus: int, policy: str = "paper", variant=None,
                 combine: str = COMBINE) -> dict:
        key = (kind, cpus, policy, variant) + ((combine,) if combine != COMBINE else ())
        if cpus == 1 and combine != COMBINE:
            return dict(self(kind, cpus, policy, variant), combine=combine)
        if key not in self.cache:
            m = self.machine
            if variant is not None:
                field, factor = variant
                old = m.bus.clock_hz if field == "bus_clock_hz" else m.l2.size_bytes
                m = m.with_(**{field: type(old)(old * factor)})
            if self.progress:
                self.progress(f"{kind} {policy} P={cpus}" + (f" {variant}" if variant else "")
                              + (f" {combine}" if combine != COMBINE else ""))
            r = guarded(cpus, simulate_frame, self.traces[kind], m, cpus, policy, "unit",
                        combine=combine, memo=self.memo)
            r.pop("timeline", None)
            self.cache[key] = r
        return self.cache[key]


def frame_row(r: dict, one_s: float | None = None) -> dict:
    if "skipped" in r:
        return {"cpus": r["cpus"], "skipped": r["skipped"]}
    out = {"cpus": int(r["cpus"]), "total_s": float(r["total_s"]), "alarms": len(r["alarms"])}
    out["phases"] = {k: float(v) for k, v in r["phases"].items()}
    out.update(bus_utilization=float(r["bus_utilization"]), steals=int(r["steals"]))
    out["l2_miss_rate"] = float(r["cache"]["l2_miss_rate"])
    if one_s is not None:
        out["speedup"] = frame_speedup(one_s, out["total_s"])
    return out


def alarm_scan(run, max_cpus: int = 128) -> dict:
    """First CPU count in 2..max_cpus whose frame sounds the alarm, coarse to fine.

    ``run(P)`` returns a simulated frame. Powers of two (and ``max_cpus``) are simulated up
    to the first that sounds, then the counts between it and the last silent one are
    bisected. The answer is the first sounding count among those simulated, every simulated
    count below it silent; counts not simulated are assumed silent below a silent power of
    two (the alarm need not be monotone in P, so this is a scan, not a proof).
    """
    seen: dict[int, dict] = {}
    first_event: dict[int, dict] = {}

    def sounds(p: int) -> bool | None:
        if p not in seen:
            r = run(p)
            seen[p] = frame_row(r)
            if r.get("alarms"):
                first_event[p] = min(r["alarms"], key=lambda e: e["read_time_s"])
        return None if "skipped" in seen[p] else seen[p]["alarms"] > 0

    coarse = sorted({2**k for k in range(1, max_cpus.bit_length())} | {max_cpus} - {1})
    lo, hi = 1, None
    for p in coarse:
        s = sounds(p)
        if s:
            hi = p
            break
        if s is False:
            lo = p
    while hi is not None and hi - lo > 1:
        mid = (lo + hi) // 2
        s = sounds(mid)
        if s is None:
            break
        lo, hi = (lo, mid) if s else (mid, hi)
    sim = [seen[p] for p in sorted(seen)]
    keep = ("cpus", "alarms", "skipped")
    out = {"range": [2, max_cpus], "first_alarm_cpus": hi, "last_silent_cpus": lo}
    out["simulated"] = [{k: r[k] for k in keep if k in r} for r in sim]
    out["skipped"] = [r["cpus"] for r in sim if "skipped" in r]
    out["first_event"] = first_event.get(hi)
    return out


def brief(r: dict) -> dict:
    row = frame_row(r)
    if "skipped" in row:
        return row
    out = dict(row["phases"], total_s=row["total_s"], bus_utilization=row["bus_utilization"])
    out.update(l2_miss_rate=row["l2_miss_rate"])
    out["proj_combine_s"] = out["projection_s"] + out["combine_s"]
    return out


def ratio(a: dict, b: dict, key: str) -> float | None:
    return a[key] / b[key] if key in a and key in b and b[key] > 0 else None


def peak_of(rows: list[dict]) -> dict:
    """The best speedup among the rows simulated, its CPU count, and at the largest count
    the speedup and the combine's share of the frame."""
    ok = [r for r in rows if "skipped" not in r]
    if not ok:
        return {"peak_speedup": None, "peak_cpus": None, "max_cpus": None,
                "speedup_at_max": None, "combine_share_at_max": None}
    best, last = max(ok, key=lambda r: r["speedup"]), ok[-1]
    return {"peak_speedup": best["speedup"], "peak_cpus": best["cpus"],
            "max_cpus": last["cpus"], "speedup_at_max": last["speedup"],
            "combine_share_at_max": last["phases"]["combine_s"] / last["total_s"]}
