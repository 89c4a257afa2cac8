"""What-if studies on the calibrated Power Challenge model (the brain scene of Table 1).

* CPU count beyond 16 (1-128): total time, speedup, bus utilisation and phase times, and the
  first CPU count at which the shared-pixel alarm of section 3.2 sounds with the paper's
  static partition (adaptive sampling), and with dynamic task stealing;
* the bus clock and the L2 size halved and doubled, at 16 CPUs;
* one shared Zn/Zf pair under exclusive access against private partial buffers (3.1);
* interleaved against contiguous partitions (non-adaptive).

Each simulated frame is one trace replayed at fidelity ``unit``; speedups are against the
1-CPU run of the same scene. A count the cache model cannot hold (``ValueError`` from
``sim.cache``) is recorded as skipped with the reason.
"""

from __future__ import annotations

import io
import sys
import time
import traceback
from pathlib import Path

from experiments.partition_picture import add_partition_args, scene_for
from renderer.atomic import atomic_write_bytes
from sim.simulate import EXCLUSIVE_UPDATE_CYCLES, simulate_frame

FULL_COUNTS = (1, 2, 4, 8, 16, 32, 64, 128)
QUICK_COUNTS = (1, 4, 16, 64, 128)
SMALL_COUNTS = (4, 8, 16)
SENS_CPUS = 16
_SENS_FIELDS = (("bus clock", "bus_clock_hz"), ("L2 size", "l2_size_bytes"))
SENSITIVITY = tuple((f"{n} x{f:g}", k, f) for n, k in _SENS_FIELDS for f in (0.5, 2.0))
KINDS = ("nonadaptive", "adaptive")
POLS = ("paper", "stealing")


def _from_cache(exc: BaseException) -> bool:
    files = (Path(f.filename).parts[-2:] for f in traceback.extract_tb(exc.__traceback__))
    return ("sim", "cache.py") in files


def guarded(cpus: int, fn, *args) -> dict:
    """``fn(*args)``, or a skipped row if the cache model cannot hold ``cpus`` CPUs."""
    try:
        return fn(*args)
    except ValueError as exc:
        if not _from_cache(exc):
            raise
        return {"cpus": cpus, "skipped": f"sim.cache: {exc}"}


def _traces(dataset: str, image: int) -> tuple[dict, float]:
    """Traces of the parallel-view scene, non-adaptive and adaptive, and its threshold."""
    from experiments.scenes import trace_of

    sc = {k: scene_for(dataset, image, adaptive=k == "adaptive") for k in KINDS}
    return {k: trace_of(s)[0] for k, s in sc.items()}, sc["adaptive"].threshold


class Runner:
    """Simulated frames, cached per (scene kind, machine variant, CPUs, policy)."""

    def __init__(self, traces: dict, machine, progress=None):
        self.traces, self.machine, self.progress = traces, machine, progress
        self.cache: dict = {}

    def __call__(self, kind: str, cpus: int, policy: str = "paper", variant=None) -> dict:
        key = (kind, cpus, policy, variant)
        if key not in self.cache:
            m = self.machine
            if variant is not None:
                field, factor = variant
                old = m.bus.clock_hz if field == "bus_clock_hz" else m.l2.size_bytes
                m = m.with_(**{field: type(old)(old * factor)})
            if self.progress:
                self.progress(f"{kind} {policy} P={cpus}" + (f" {variant}" if variant else ""))
            r = guarded(cpus, simulate_frame, self.traces[kind], m, cpus, policy, "unit")
            r.pop("timeline", None)
            self.cache[key] = r
        return self.cache[key]


def _row(r: dict, one_s: float | None = None) -> dict:
    if "skipped" in r:
        return {"cpus": r["cpus"], "skipped": r["skipped"]}
    out = {"cpus": int(r["cpus"]), "total_s": float(r["total_s"]), "alarms": len(r["alarms"])}
    out["phases"] = {k: float(v) for k, v in r["phases"].items()}
    out.update(bus_utilization=float(r["bus_utilization"]), steals=int(r["steals"]))
    out["l2_miss_rate"] = float(r["cache"]["l2_miss_rate"])
    if one_s is not None:
        out["speedup"] = one_s / out["total_s"] if out["total_s"] > 0 else 0.0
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
            seen[p] = _row(r)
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


def _brief(r: dict) -> dict:
    row = _row(r)
    if "skipped" in row:
        return row
    out = dict(row["phases"], total_s=row["total_s"], bus_utilization=row["bus_utilization"])
    out.update(l2_miss_rate=row["l2_miss_rate"])
    out["proj_combine_s"] = out["projection_s"] + out["combine_s"]
    return out


def _ratio(a: dict, b: dict, key: str) -> float | None:
    return a[key] / b[key] if key in a and key in b and b[key] > 0 else None


def _versus(run, counts, policy: str, key: str, names: tuple[str, str]) -> list[dict]:
    """The paper's non-adaptive frame against ``policy`` at each count; ratio of ``key``."""
    out = []
    for p in counts:
        a, b = _brief(run("nonadaptive", p)), _brief(run("nonadaptive", p, policy))
        ratio = f"{names[1]}_over_{names[0]}"
        out.append({"cpus": p, names[0]: a, names[1]: b, ratio: _ratio(b, a, key)})
    return out


def run_whatif(machine=None, image=256, quick=False, progress=None, dataset="brain", counts=None):
    """All what-if studies; a JSON-able dict. ``machine=None``: the calibrated Power
    Challenge (the committed calibration, the same machine every command runs).
    ``quick``: 128 x 128 images and fewer CPU counts; ``counts`` overrides the CPU counts
    (the alarm scan runs up to the largest)."""
    t0 = time.perf_counter()
    image = 128 if quick else image
    counts = tuple(counts or (QUICK_COUNTS if quick else FULL_COUNTS))
    from machine_models import get_machine
    from machine_models.calibrated import load_calibration

    machine = machine or get_machine("power_challenge")
    rep = load_calibration() or {}
    calib = {"scales": rep.get("scales"), "calibration_set": rep.get("calibration_set")}
    traces, thr = _traces(dataset, image)
    run = Runner(traces, machine, progress)
    one = {k: run(k, 1)["total_s"] for k in KINDS}
    scaling = {k: [_row(run(k, p), one[k]) for p in counts] for k in KINDS}
    max_p = max(counts)
    scan = {pol: alarm_scan(lambda p, pol=pol: run("adaptive", p, pol), max_p) for pol in POLS}
    first = scan["paper"]["first_alarm_cpus"]
    scan["stealing_silences_paper_alarm"] = None
    if first is not None:
        at = _row(run("adaptive", first, "stealing"))
        scan["stealing_silences_paper_alarm"] = None if "skipped" in at else at["alarms"] == 0
        from sim.simulate import FrameModel

        m = machine if first <= machine.n_cpus else machine.with_(n_cpus=first)
        rows = FrameModel(traces["adaptive"], m, first, "paper").tiles()[4]
        scan["paper"]["row_bounds"] = rows.tolist()
    sens = []
    for label, field, factor in (("baseline", None, 1.0), *SENSITIVITY):
        row = {"case": label, "parameter": field, "factor": factor}
        for k in KINDS:
            b = _brief(run(k, SENS_CPUS, "paper", None if field is None else (field, factor)))
            if "total_s" in b:
                b["change"] = b["total_s"] / _brief(run(k, SENS_CPUS))["total_s"] - 1.0
            row[k] = b
        sens.append(row)
    small = [p for p in SMALL_COUNTS if p <= max_p]
    res = {"dataset": dataset, "threshold": float(thr), "image": image, "quick": quick}
    res.update(machine=machine.name, fidelity="unit", calibration=calib, counts=list(counts))
    res.update(scaling=scaling, alarm_scan=scan, sensitivity={"cpus": SENS_CPUS, "rows": sens})
    res["buffers"] = _versus(run, small, "shared-buffers", "proj_combine_s", ("private", "shared"))
    names = ("contiguous", "interleaved")
    res["interleaved"] = _versus(run, small, "interleaved", "total_s", names)
    res.update(frames_simulated=len(run.cache), wall_s=time.perf_counter() - t0)
    return res


# -- presentation ---------------------------------------------------------------------------
def _ms(x) -> str:
    return "-" if x is None else f"{1e3 * x:.2f}"


def _pct(x, signed=False) -> str:
    return "-" if x is None else (f"{100 * x:+.1f}%" if signed else f"{100 * x:.1f}%")


def _x(x) -> str:
    return "-" if x is None else f"{x:.3f}x"


def _table(title: str, head: str, rows: list[list[str]]) -> tuple[str, list[str], list]:
    return title, head.split("|"), rows


def _tables(res: dict) -> list[tuple[str, list[str], list[list[str]]]]:
    """(title, header, rows) of every study, shared by the text and markdown forms."""
    out = []
    for k in KINDS:
        rows = []
        for r in res["scaling"][k]:
            if "skipped" in r:
                rows.append([str(r["cpus"]), f"skipped ({r['skipped'][:60]})"] + [""] * 7)
                continue
            ph, keys = r["phases"], ("projection_s", "combine_s", "traversal_s")
            rows.append([str(r["cpus"]), _ms(r["total_s"]), f"{r['speedup']:.2f}"])
            rows[-1] += [_pct(r["bus_utilization"])] + [_ms(ph[q]) for q in keys]
            rows[-1] += [_pct(r["l2_miss_rate"]), str(r["alarms"])]
        head = "CPUs|total ms|speedup|bus|proj ms|comb ms|trav ms|L2 miss|alarms"
        out.append(_table(f"CPU count, {k}, paper's partitions", head, rows))
    rows = []
    for pol in POLS:
        a = res["alarm_scan"][pol]
        sim = [f"{s['cpus']}:{'skip' if 'skipped' in s else s['alarms']}" for s in a["simulated"]]
        first = str(a["first_alarm_cpus"] or f"none up to {a['range'][1]}")
        rows.append([pol, first, str(a["last_silent_cpus"]), ", ".join(sim)])
    title = "Shared-pixel alarm, adaptive (simulated count: alarms)"
    out.append(_table(title, "policy|first alarm|last silent|simulated", rows))
    rows = []
    for r in res["sensitivity"]["rows"]:
        rows.append([r["case"]])
        for b in (r[k] for k in KINDS):
            rows[-1] += ["skipped"] * 3 if "skipped" in b else [_ms(b["total_s"])]
            rows[-1] += [] if "skipped" in b else [_pct(b["change"], True)]
            rows[-1] += [] if "skipped" in b else [_pct(b["bus_utilization"])]
    head = "case|non-adaptive ms|change|bus|adaptive ms|change|bus"
    out.append(_table(f"Bus and L2 at {res['sensitivity']['cpus']} CPUs", head, rows))
    rows = []
    for r in res["buffers"]:
        a, b = r["private"], r["shared"]
        rows.append([str(r["cpus"]), _ms(a.get("proj_combine_s")), _ms(a.get("combine_s"))])
        rows[-1] += [_ms(b.get("proj_combine_s")), _x(r["shared_over_private"])]
    title = "Private partial buffers (paper) against one shared pair (exclusive access)"
    out.append(_table(title, "CPUs|private proj+comb ms|of which comb|shared ms|ratio", rows))
    rows = []
    for r in res["interleaved"]:
        rows.append([str(r["cpus"])])
        for c in (r["contiguous"], r["interleaved"]):
            rows[-1] += [_ms(c.get("total_s")), _pct(c.get("l2_miss_rate"))]
            rows[-1] += [_pct(c.get("bus_utilization"))]
        rows[-1].append(_x(r["interleaved_over_contiguous"]))
    title = "Contiguous (paper) against interleaved partitions, non-adaptive"
    head = "CPUs|contig ms|L2 miss|bus|interl ms|L2 miss|bus|ratio"
    out.append(_table(title, head, rows))
    return out


def _alarm_cause(a: dict) -> str:
    e, rows = a.get("first_event"), a.get("row_bounds")
    if not e:
        return ""
    text = (
        f" (first: CPU {e['reader_cpu']} read shared pixel ({e['x']}, {e['y']}) at "
        f"{1e3 * e['read_time_s']:.3f} ms, CPU {e['writer_cpu']} set it "
        + ("never" if e["set_time_s"] is None else f"at {1e3 * e['set_time_s']:.3f} ms")
    )
    if rows:
        n = rows[e["reader_cpu"] + 1] - rows[e["reader_cpu"]]
        text += f"; the reader's block has {n} tile row{'s' * (n != 1)}"
    return text + ")"


def _findings(res: dict) -> list[str]:
    sc, out = res["alarm_scan"], []
    for k in KINDS:
        ok = [r for r in res["scaling"][k] if "skipped" not in r]
        if ok:
            best, last = max(ok, key=lambda r: r["speedup"]), ok[-1]
            comb = last["phases"]["combine_s"] / last["total_s"]
            out.append(
                f"{k}: peak speedup {best['speedup']:.1f} at {best['cpus']} CPUs; at "
                f"{last['cpus']} CPUs {last['speedup']:.1f}, bus "
                f"{_pct(last['bus_utilization'])}, combine {_pct(comb)} of the frame"
            )
    p, s = sc["paper"]["first_alarm_cpus"], sc["stealing"]["first_alarm_cpus"]
    top = sc["paper"]["range"][1]
    head = "Paper's static partition: "
    out.append(
        f"{head}the alarm first sounds at {p} CPUs{_alarm_cause(sc['paper'])}"
        if p
        else f"{head}silent at every simulated count up to {top}"
    )
    if p:
        verdict = {True: "silences it", False: "does not silence it", None: "-"}
        out.append(
            f"Task stealing {verdict[sc['stealing_silences_paper_alarm']]} at {p} CPUs; "
            f"with stealing the alarm first sounds at {s or f'no count up to {top}'}"
        )
        if s == p and sc["stealing"]["first_event"] == sc["paper"]["first_event"]:
            out[-1] += " (the same first event: same pixel, same read and set times)"
    sens = [
        (r["case"], r["nonadaptive"].get("change"), r["adaptive"].get("change"))
        for r in res["sensitivity"]["rows"][1:]
    ]
    out.append(
        f"At {res['sensitivity']['cpus']} CPUs (non-adaptive/adaptive): "
        + "; ".join(f"{c} {_pct(a, True)}/{_pct(b, True)}" for c, a, b in sens)
    )
    for r in res["buffers"][-1:]:
        out.append(
            f"Shared buffers (exclusive) over private, projection + combine at "
            f"{r['cpus']} CPUs: {_x(r['shared_over_private'])}"
        )
    for r in res["interleaved"][-1:]:
        c, i = (r[k].get("l2_miss_rate") for k in ("contiguous", "interleaved"))
        out.append(
            f"Interleaved over contiguous, total at {r['cpus']} CPUs: "
            f"{_x(r['interleaved_over_contiguous'])}, L2 miss {_pct(c)} -> {_pct(i)}"
        )
    skipped = sorted(set(sc["paper"]["skipped"]) | set(sc["stealing"]["skipped"]))
    if skipped:
        out.append(f"Counts skipped (cache model limit): {skipped}")
    return out


def format_whatif(res: dict) -> str:
    lines = [
        f"What-if studies: {res['dataset']} (threshold {res['threshold']:g}), parallel "
        f"view, {res['image']}x{res['image']}, {res['machine']}, fidelity "
        f"{res['fidelity']}; {res['frames_simulated']} frames in {res['wall_s']:.1f} s"
    ]
    for title, head, rows in _tables(res):
        w = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(head)]
        lines += ["", title, "  ".join(h.rjust(w[i]) for i, h in enumerate(head))]
        lines += ["  ".join(c.rjust(w[i]) for i, c in enumerate(r)) for r in rows]
    return "\n".join(lines + [""] + [f"* {f}" for f in _findings(res)])


def whatif_md(res: dict) -> str:
    intro = (
        f"Machine model `{res['machine']}`, {res['dataset']} at threshold "
        f"{res['threshold']:g}, parallel view, {res['image']}x{res['image']} images, "
        f"fidelity `{res['fidelity']}`; speedups against the same scene on 1 CPU. The "
        "alarm scan simulates powers of two up to the first that sounds, then bisects "
        "(the counts simulated are listed); counts not simulated are not checked. "
        f"Shared buffers cost {EXCLUSIVE_UPDATE_CYCLES:g} extra cycles per Zn/Zf update and "
        "their coherence traffic; waiting for a held lock is not modelled."
    )
    plot = "![speedup and bus utilisation against CPU count](whatif_scaling.png)"
    out = ["## What-if studies", "", intro, "", plot, ""]
    out += [f"- {f}" for f in _findings(res)]
    for title, head, rows in _tables(res):
        out += ["", f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        out += ["| " + " | ".join(c.replace("|", "/") for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def plot_whatif(res: dict, path) -> Path:
    """Speedup and bus utilisation against CPU count (log2 axis), written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    counts = [c for c in res["counts"]]
    a.plot(counts, counts, "k:", lw=1, label="ideal")
    for k, mk in zip(KINDS, "os", strict=True):
        rows = [r for r in res["scaling"][k] if "skipped" not in r]
        x = [r["cpus"] for r in rows]
        a.plot(x, [r["speedup"] for r in rows], marker=mk, label=k)
        b.plot(x, [100 * r["bus_utilization"] for r in rows], marker=mk, label=k)
    first = res["alarm_scan"]["paper"]["first_alarm_cpus"]
    if first:
        for ax in (a, b):
            ax.axvline(first, color="r", ls="--", lw=1, label=f"first alarm ({first} CPUs)")
    for ax, yl in ((a, "speedup"), (b, "bus utilisation (%)")):
        ax.set_xscale("log", base=2)
        ax.set_xticks(counts, [str(c) for c in counts])
        ax.set_xlabel("CPUs")
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    a.set_yscale("log", base=2)
    a.set_yticks(counts, [str(c) for c in counts])
    b.set_ylim(0, 100)
    fig.suptitle(f"{res['dataset']}, {res['image']}x{res['image']}, {res['machine']}", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


# -- command line ---------------------------------------------------------------------------
def _progress():
    t0 = time.perf_counter()

    def step(label: str) -> None:
        sys.stderr.write(f"\r{time.perf_counter() - t0:6.1f}s  {label:<60.60s}")
        sys.stderr.flush()

    return step


def cmd_whatif(a) -> int:
    if a.partition_picture:
        from experiments.partition_picture import cmd_partition_picture

        return cmd_partition_picture(a)
    from experiments.output import save_json

    res = run_whatif(image=a.image, quick=a.quick, progress=_progress(), dataset=a.dataset)
    sys.stderr.write("\n")
    out = Path(a.out)
    save_json(out / "whatif.json", res)
    atomic_write_bytes(out / "whatif.md", whatif_md(res).encode())
    plot_whatif(res, out / "whatif_scaling.png")
    if a.json:
        import json

        print(json.dumps(res))
    else:
        print(format_whatif(res))
        print(f"wrote {out}/whatif.json, whatif.md, whatif_scaling.png")
    return 0


def add_parser(subparsers):
    """Register ``presence-sim whatif``."""
    p = subparsers.add_parser(
        "whatif",
        help="what-if studies on the calibrated machine model",
        description="CPU counts beyond 16 and the first shared-pixel alarm, bus and L2 "
        "sensitivity, shared against private projection buffers, interleaved against "
        "contiguous partitions; or, with --partition-picture, the paper's Figure 2.",
    )
    p.add_argument("--out", default="out/whatif", help="folder for whatif.json/.md/.png")
    p.add_argument("--quick", action="store_true", help="128 x 128 images, fewer CPU counts")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--dataset", default="brain", help="data set (default: brain, Table 1)")
    p.add_argument("--image", type=int, default=256, help="image size N (without --quick)")
    add_partition_args(p)
    p.set_defaults(func=cmd_whatif)
    return p
