"""The what-if headlines over the inputs the machine's facts mark as estimates, and the
contiguous-against-interleaved comparison explained by image size.

``uncertainty_study`` gives each headline (peak speedup and where it occurs, the first
alarm, contiguous against interleaved at 16 and 64 CPUs, the bus and L2 sensitivity) at the
corners of ``UNCERTAIN``, its range, and whether its conclusion holds at every corner;
``locality_study`` gives the L2 misses, bus use and traversal load variation that decide
contiguous against interleaved at each image size.
"""

from __future__ import annotations

from experiments.studies import whatif_frames as frames
from experiments.studies.whatif_frames import (
    SENS_CPUS,
    SENSITIVITY,
    Runner,
    alarm_scan,
    brief,
    frame_row,
    peak_of,
    ratio,
)
from sim.speedup import frame_speedup

#: The low-confidence inputs (docs/machine.md §5) and the corners of their ranges: an L2
#: hit of 8-10 cycles (the IP25's L2 clock ratio is unknown), and a memory part of the miss
#: from the 250-300 ns DRAM estimate (an unloaded miss of 485 ns) to one that makes the
#: unloaded miss 1 us (the loaded figure, as if queueing the model does not see doubled it).
UNCERTAIN = (("l2_hit_cycles", "L2 hit, cycles", (8.0, 10.0)),
             ("mem_latency_ns", "memory part of a miss, ns", (275.0, 790.0)))
#: CPU counts of the locality study, and its image sizes.
LOCALITY_CPUS, LOCALITY_IMAGES = (16, 64), (64, 128, 256)


def headlines(run, counts, near: dict | None = None) -> dict:
    """The what-if study's headline answers on one machine (``run`` a ``Runner``).

    ``near``: the headlines of a nearby machine, to check before searching: the peak among
    the counts from 16 up, and the alarm's first count and the one below it (the full scan
    only if they disagree with ``near``'s)."""
    one = run("nonadaptive", 1)["total_s"]
    peak_counts = counts if near is None else [p for p in counts if p >= SENS_CPUS]
    peak = peak_of([frame_row(run("nonadaptive", p), one) for p in peak_counts])
    first = None if near is None else near["first_alarm_cpus"]
    if first is None or first <= 2 or not run("adaptive", first)["alarms"] \
            or run("adaptive", first - 1)["alarms"]:
        first = alarm_scan(lambda p: run("adaptive", p), max(counts))["first_alarm_cpus"]
    out = {"peak_speedup": peak["peak_speedup"], "peak_cpus": peak["peak_cpus"],
           "first_alarm_cpus": first}
    for p in (16, 64):
        if p <= max(counts):
            a, b = brief(run("nonadaptive", p)), brief(run("nonadaptive", p, "interleaved"))
            out[f"interleaved_over_contiguous@{p}"] = ratio(b, a, "total_s")
    base = brief(run("nonadaptive", SENS_CPUS))
    for label, field, factor in SENSITIVITY:
        b = brief(run("nonadaptive", SENS_CPUS, "paper", (field, factor)))
        out[f"{label} change"] = ratio(b, base, "total_s") - 1.0 if "total_s" in b else None
    return out


#: What each headline concludes, as a test of its value: the conclusion holds across the
#: range when the test gives the same answer at every corner.
CONCLUSIONS = {
    "peak_speedup": ("the peak speedup (a value, no conclusion)", None),
    "peak_cpus": ("where the speedup peaks", lambda v: v),
    "first_alarm_cpus": ("the first CPU count that sounds the alarm", lambda v: v),
    "interleaved_over_contiguous@16": ("contiguous faster than interleaved at 16 CPUs",
                                       lambda v: v > 1.0),
    "interleaved_over_contiguous@64": ("contiguous faster than interleaved at 64 CPUs",
                                       lambda v: v > 1.0),
    "bus clock x0.5 change": ("half the bus clock slows the frame by more than 1%",
                              lambda v: v > 0.01),
    "bus clock x2 change": ("twice the bus clock speeds the frame up by more than 1%",
                            lambda v: v < -0.01),
    "L2 size x0.5 change": ("half the L2 slows the frame by more than 1%", lambda v: v > 0.01),
    "L2 size x2 change": ("twice the L2 speeds the frame up by more than 1%",
                          lambda v: v < -0.01),
}


def uncertainty_study(machine, traces, counts, nominal: dict, progress=None,
                      memo: dict | None = None) -> dict:
    """The headlines at each corner of ``UNCERTAIN`` (the calibrated op costs held fixed:
    a refit at a corner would move the one-CPU times, which ``one_cpu_change`` shows), their
    range, and whether each conclusion holds at every corner.  At a corner the peak is
    sought from 16 CPUs up and the alarm checked at the nominal first count and the one
    below it (the first sounding count, as the scan defines it, if those two agree)."""
    corners = []
    for a in UNCERTAIN[0][2]:
        for b in UNCERTAIN[1][2]:
            corners.append({UNCERTAIN[0][0]: a, UNCERTAIN[1][0]: b})
    memo = {} if memo is None else memo  # a corner changes latencies only: caches replay once
    one = Runner(traces, machine, memo=memo)("nonadaptive", 1)["total_s"]
    rows = []
    for c in corners:
        run = Runner(traces, machine.with_(**c), progress, memo)
        h = headlines(run, counts, near=nominal)
        rows.append({"inputs": c, "one_cpu_change": run("nonadaptive", 1)["total_s"] / one - 1,
                     "headlines": h})
    table = {}
    for key, (what, verdict) in CONCLUSIONS.items():
        vals = [r["headlines"].get(key) for r in rows]
        known = [v for v in [nominal.get(key), *vals] if v is not None]
        answers = set() if verdict is None else {verdict(v) for v in known}
        table[key] = {"what": what, "nominal": nominal.get(key), "corners": vals,
                      "min": min(known) if known else None,
                      "max": max(known) if known else None,
                      "answer": verdict(nominal[key]) if answers and nominal.get(key)
                      is not None else None,
                      "holds": len(answers) == 1 if answers else None}
    now = {"l2_hit_cycles": machine.l2.hit_cycles, "mem_latency_ns": machine.mem_latency_ns}
    inputs = [{"field": f, "what": w, "nominal": now[f], "range": list(r)}
              for f, w, r in UNCERTAIN]
    return {"inputs": inputs, "counts": list(counts), "corners": rows, "headlines": table}


def locality_study(dataset: str = "brain", images=LOCALITY_IMAGES, cpus=LOCALITY_CPUS,
                   machine=None, progress=None, runners: dict | None = None) -> list[dict]:
    """Contiguous (the paper's) against interleaved partitions at each image size: the
    frame, and what decides it — L2 misses, bus use and the traversal's load variation.
    ``runners``: image -> a ``Runner`` of that image's scene already in use."""
    from machine_models import resolve_machine

    machine = resolve_machine(machine or "power_challenge")
    out = []
    for image in images:
        run = (runners or {}).get(image)
        if run is None:
            traces, _ = frames.study_traces(dataset, image)
            run = Runner({"nonadaptive": traces["nonadaptive"]}, machine, progress)
        one = run("nonadaptive", 1)["total_s"]
        for p in cpus:
            row = {"image": image, "cpus": p}
            for name, pol in (("contiguous", "paper"), ("interleaved", "interleaved")):
                r = run("nonadaptive", p, pol)
                if "skipped" in r:
                    row[name] = {"skipped": r["skipped"]}
                    continue
                lb = r["load_balance"]["traversal"]
                row[name] = {"total_s": r["total_s"], "speedup": frame_speedup(one, r["total_s"]),
                             "traversal_s": r["phases"]["traversal_s"],
                             "projection_s": r["phases"]["projection_s"],
                             "l2_miss_rate": r["cache"]["l2_miss_rate"],
                             "bus_utilization": r["bus_utilization"],
                             "traversal_variation_s": lb["variation_s"]}
            a, b = row["contiguous"], row["interleaved"]
            row["interleaved_over_contiguous"] = ratio(b, a, "total_s")
            out.append(row)
    return out
