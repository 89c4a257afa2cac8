"""Reports of a simulation result (:func:`sim.simulate.simulate`): a text table, a Chrome trace
of the per-CPU timeline and a Gantt chart.

* :func:`format_table`: one row per run (phase times, frame speedup, bus, cache, alarms), then for
  every multi-CPU run the load balance in the form of the paper's Table 3 (per phase the
  range "min - max" of the CPU times and its "variation", in seconds) and the alarms.
* :func:`chrome_trace` / :func:`write_timeline`: the Chrome trace event format (JSON object
  form), for Perfetto (ui.perfetto.dev) or chrome://tracing. One process per run, one thread
  per CPU; per CPU and phase a ``"phase"`` slice spanning the CPU's time in the phase (the
  quantity of Table 3) with nested ``"units"`` slices grouping consecutive work units, and an
  instant event per alarm at its read time.
* :func:`gantt`: a PNG of the per-CPU phase bars with the alarms marked.

Files are written atomically (:func:`renderer.atomic.atomic_write_bytes`).
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from renderer.atomic import atomic_write_bytes
from sim import speedup

#: Phase order in tables and traces; unknown phases follow in the order they appear.
PHASE_ORDER = ("projection", "combine", "traversal")
#: Phase colours of the Gantt chart.
PHASE_COLOURS = {"projection": "tab:blue", "combine": "tab:orange", "traversal": "tab:green"}
_EXTRA_COLOURS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
#: Chrome trace process / thread ids are offset by one: Perfetto treats pid 0 and tid 0
#: specially (the Linux idle task), so run i is pid i + 1 and CPU k is tid k + 1; the run
#: index and CPU number are in the metadata events' args and the names say "CPU k".
PID_BASE = 1
TID_BASE = 1
#: Alarms listed per run in :func:`format_table`.
MAX_ALARM_LINES = 10
#: Subplots of :func:`gantt` by default.
MAX_GANTT_RUNS = 4

_US = 1e6  # seconds -> microseconds
_MS = 1e3  # seconds -> milliseconds


def _phase_names(run: dict) -> list[str]:
    names = [tl["phase"] for tl in run.get("timeline", ())]
    for n in run.get("per_cpu_s", {}):
        if n not in names:
            names.append(n)
    known = [n for n in PHASE_ORDER if n in names]
    return known + [n for n in names if n not in PHASE_ORDER]


def _ms(seconds: float | None) -> str:
    return "never" if seconds is None else f"{seconds * _MS:.3f} ms"


# -- text table ---------------------------------------------------------------------------

_COLUMNS = (  # header, width, value of a run
    ("CPUs", 4, lambda r: f"{r['cpus']:d}"),
    ("policy", 14, lambda r: str(r["policy"])),
    ("proj ms", 9, lambda r: f"{r['phases'].get('projection_s', 0.0) * _MS:.3f}"),
    ("comb ms", 9, lambda r: f"{r['phases'].get('combine_s', 0.0) * _MS:.3f}"),
    ("trav ms", 9, lambda r: f"{r['phases'].get('traversal_s', 0.0) * _MS:.3f}"),
    ("total ms", 9, lambda r: f"{r['total_s'] * _MS:.3f}"),
    (speedup.FRAME, 7, lambda r: f"{r.get('speedup', float('nan')):.2f}"),
    ("bus %", 6, lambda r: f"{r['bus_utilization'] * 100:.1f}"),
    ("L1 miss %", 9, lambda r: f"{r['cache']['l1_miss_rate'] * 100:.2f}"),
    ("L2 miss %", 9, lambda r: f"{r['cache']['l2_miss_rate'] * 100:.2f}"),
    ("alarms", 6, lambda r: f"{len(r.get('alarms', ())):d}"),
    ("wall s", 7, lambda r: f"{r.get('wall_s', 0.0):.3f}"),
)


def _row(cells: Iterable[str]) -> str:
    out = []
    for (head, width, _), cell in zip(_COLUMNS, cells, strict=True):
        w = max(width, len(head))
        out.append(cell.ljust(w) if head == "policy" else cell.rjust(w))
    return "  ".join(out).rstrip()


def _alarm_line(a: dict) -> str:
    return (
        f"    alarm: pixel {a['pixel']} ({a['x']}, {a['y']}): reader CPU {a['reader_cpu']}, "
        f"writer CPU {a['writer_cpu']}, read at {_ms(a['read_time_s'])}, "
        f"set at {_ms(a.get('set_time_s'))}"
    )


def format_table(result: dict) -> str:
    """Plain-text summary of ``result``: one row per run, then per multi-CPU run the load
    balance in the form of Table 3 of the paper and up to 10 of its alarms."""
    runs = result["runs"]
    lines = [
        f"machine {result.get('machine', '?')}, fidelity {result.get('fidelity', '?')}, "
        f"{len(runs)} run(s)",
        _row(h for h, _, _ in _COLUMNS),
    ]
    lines.append("-" * len(lines[-1]))
    lines += [_row(f(r) for _, _, f in _COLUMNS) for r in runs]
    lines.append(f"({speedup.FRAME_DEFINITION}, against the 1-CPU paper run)")
    for r in runs:
        chosen = [f"{k}: {v['level']} ({v['reason']})"
                  for k, v in r.get("phase_levels", {}).items() if v.get("reason")]
        if chosen:
            lines.append(f"P={r['cpus']} {r['policy']} auto fidelity: " + "; ".join(chosen))
    for r in runs:
        if r["cpus"] <= 1:
            continue
        lines += [
            "",
            f"P={r['cpus']} {r['policy']}: load balance per CPU (Table 3 form), "
            f"total {r['total_s'] * _MS:.3f} ms",
        ]
        lines.append(
            f"  {'phase':<12}{'min - max (s)':>16}{'variation (s)':>16}"
            f"{'min - max (ms)':>22}{'variation (ms)':>17}"
        )
        lb = r.get("load_balance", {})
        for name in _phase_names(r):
            if name not in lb:
                continue
            b = lb[name]
            lo, hi, var = b["min_s"], b["max_s"], b["variation_s"]
            lines.append(
                f"  {name:<12}{f'{lo:.3f} - {hi:.3f}':>16}{f'{var:.3f}':>16}"
                f"{f'{lo * _MS:.3f} - {hi * _MS:.3f}':>22}{f'{var * _MS:.3f}':>17}"
            )
        alarms = r.get("alarms", ())
        lines.append(f"  alarms: {len(alarms)}")
        lines += [_alarm_line(a) for a in alarms[:MAX_ALARM_LINES]]
        if len(alarms) > MAX_ALARM_LINES:
            lines.append(f"    ... and {len(alarms) - MAX_ALARM_LINES} more")
    return "\n".join(lines) + "\n"


# -- Chrome trace -------------------------------------------------------------------------


def _jsonable(v: Any) -> Any:
    """Plain JSON values (numpy scalars and tuples from alarm records included)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if hasattr(v, "item") and callable(v.item):  # numpy scalar
        return v.item()
    return v


def _phase_spans(
    run: dict,
) -> list[tuple[str, list[float], list[float], list[list[float]], list[list[float]]]]:
    """Per phase (time order): name, per-CPU span start and duration (s), unit starts and
    finishes per CPU. A CPU without units in a phase spans from the phase's first start."""
    P = int(run["cpus"])
    out = []
    prev_end = 0.0
    for tl in run.get("timeline", ()):
        name = tl["phase"]
        starts, finishes = tl["start_s"], tl["finish_s"]
        firsts = [s[0] for s in starts if len(s)]
        phase_start = min(firsts) if firsts else prev_end
        per_cpu = run.get("per_cpu_s", {}).get(name)
        span_start, span_dur = [], []
        for c in range(P):
            s, f = starts[c], finishes[c]
            t0 = float(s[0]) if len(s) else phase_start
            if per_cpu is not None:
                dur = float(per_cpu[c])
            else:
                dur = float(f[-1]) - t0 if len(f) else 0.0
            span_start.append(t0)
            span_dur.append(max(dur, 0.0))
        ends = [a + b for a, b in zip(span_start, span_dur, strict=True)]
        prev_end = max(ends, default=prev_end)
        out.append((name, span_start, span_dur, starts, finishes))
    return out


def _dur(t0: float, t1: float) -> float:
    """``t1 - t0`` (>= 0), rounded down so that ``t0 + dur <= t1`` holds in floating point:
    viewers nest complete events by ``ts + dur``, one ulp too long misnests them."""
    d = max(t1 - t0, 0.0)
    while d > 0.0 and t0 + d > t1:
        d = math.nextafter(d, 0.0)
    return d


def _groups(n: int, cap: int) -> list[tuple[int, int]]:
    """``n`` consecutive units in at most ``cap`` contiguous, near-equal groups."""
    k = min(n, cap)
    bounds = [i * n // k for i in range(k + 1)] if k else [0]
    return [(bounds[i], bounds[i + 1]) for i in range(k)]


def chrome_trace(result: dict, max_slices_per_cpu_phase: int = 400) -> dict:
    """``result`` as a Chrome trace (JSON object form; ``ts``/``dur`` in microseconds).

    Process ``i + 1`` is run ``i`` (named "P=<cpus> <policy>"), thread ``k + 1`` its CPU k
    (named "CPU k"). Per CPU and phase: an ``X`` slice of category ``"phase"`` lasting the
    CPU's time in the phase (``per_cpu_s``), and inside it at most
    ``max_slices_per_cpu_phase`` ``X`` slices of category ``"units"`` merging consecutive work
    units (``args.units``: how many, ``args.first_unit``: position of the first in the CPU's
    list). Alarms are thread-scoped instant events at their read time on the reader CPU.
    """
    cap = max_slices_per_cpu_phase
    if isinstance(cap, bool) or not isinstance(cap, int) or cap < 1:
        raise ValueError(f"max_slices_per_cpu_phase must be an integer >= 1, got {cap!r}")
    meta: list[dict] = []
    events: list[dict] = []
    for i, run in enumerate(result["runs"]):
        pid = i + PID_BASE
        P = int(run["cpus"])
        meta.append(
            {
                "ph": "M",
                "name": "process_name",
                "pid": pid,
                "tid": TID_BASE,
                "args": {"name": f"P={P} {run['policy']}", "run_index": i},
            }
        )
        meta.append(
            {
                "ph": "M",
                "name": "process_sort_index",
                "pid": pid,
                "tid": TID_BASE,
                "args": {"sort_index": i},
            }
        )
        for c in range(P):
            meta.append(
                {
                    "ph": "M",
                    "name": "thread_name",
                    "pid": pid,
                    "tid": c + TID_BASE,
                    "args": {"name": f"CPU {c}", "cpu": c},
                }
            )
            meta.append(
                {
                    "ph": "M",
                    "name": "thread_sort_index",
                    "pid": pid,
                    "tid": c + TID_BASE,
                    "args": {"sort_index": c},
                }
            )
        per_thread: list[list[dict]] = [[] for _ in range(P)]
        spans = _phase_spans(run)
        for k, (name, span_start, span_dur, starts, finishes) in enumerate(spans):
            for c in range(P):
                ts = span_start[c] * _US
                end = ts + span_dur[c] * _US
                if k + 1 < len(spans):  # never past the CPU's next phase (rounding)
                    end = max(min(end, spans[k + 1][1][c] * _US), ts)
                s, f = starts[c], finishes[c]
                per_thread[c].append(
                    {
                        "ph": "X",
                        "cat": "phase",
                        "name": name,
                        "pid": pid,
                        "tid": c + TID_BASE,
                        "ts": ts,
                        "dur": _dur(ts, end),
                        "args": {"units": len(s)},
                    }
                )
                groups = _groups(len(s), cap)
                # nest inside the phase slice, siblings back to back
                cuts = [min(max(float(s[a]) * _US, ts), end) for a, _ in groups]
                for j, (a, b) in enumerate(groups):
                    u0 = cuts[j]
                    u1 = min(max(float(f[b - 1]) * _US, u0), end)
                    if j + 1 < len(groups):
                        u1 = max(min(u1, cuts[j + 1]), u0)
                    per_thread[c].append(
                        {
                            "ph": "X",
                            "cat": "units",
                            "name": name,
                            "pid": pid,
                            "tid": c + TID_BASE,
                            "ts": u0,
                            "dur": _dur(u0, u1),
                            "args": {"units": b - a, "first_unit": a},
                        }
                    )
        alarms = sorted(
            run.get("alarms", ()), key=lambda a: (a["read_time_s"], a["pixel"], a["reader_cpu"])
        )
        for a in alarms:
            t = float(a["read_time_s"])
            c = int(a["reader_cpu"])
            if not math.isfinite(t) or not 0 <= c < P:
                continue
            args = {k: _jsonable(v) for k, v in a.items()}
            per_thread[c].append(
                {
                    "ph": "i",
                    "s": "t",
                    "cat": "alarm",
                    "name": f"alarm pixel ({a['x']}, {a['y']})",
                    "pid": pid,
                    "tid": c + TID_BASE,
                    "ts": max(t * _US, 0.0),
                    "args": args,
                }
            )
        for evs in per_thread:
            # time order; at equal ts the enclosing phase slice first, alarms last (stable)
            rank = {"phase": 0, "units": 1, "alarm": 2}
            evs.sort(key=lambda e: (e["ts"], rank[e["cat"]]))
            events.extend(evs)
    return {
        "traceEvents": meta + events,
        "displayTimeUnit": "ms",
        "otherData": {
            "machine": str(result.get("machine", "")),
            "fidelity": str(result.get("fidelity", "")),
            "runs": len(result["runs"]),
        },
    }


def _check_suffix(path: str | os.PathLike, suffix: str, what: str) -> Path:
    p = Path(path)
    if p.suffix.lower() != suffix:
        try:
            hint = str(p.with_suffix(suffix))
        except ValueError:
            hint = f"out{suffix}"
        raise ValueError(
            f"{what} path must end in {suffix}, got {str(p)!r}; rename it, e.g. {hint!r}"
        )
    return p


def write_timeline(
    path: str | os.PathLike, result: dict, max_slices_per_cpu_phase: int = 400
) -> Path:
    """Write :func:`chrome_trace` of ``result`` to ``path`` (must end in .json) atomically."""
    p = _check_suffix(path, ".json", "timeline")
    data = json.dumps(
        chrome_trace(result, max_slices_per_cpu_phase), separators=(",", ":"), allow_nan=False
    ).encode()
    return atomic_write_bytes(p, data)


# -- Gantt chart --------------------------------------------------------------------------


def _select(runs: list[dict], run_index: int | Sequence[int] | None) -> list[int]:
    if run_index is None:
        sel = [i for i, r in enumerate(runs) if r["cpus"] > 1]
        return (sel or list(range(len(runs))))[:MAX_GANTT_RUNS]
    idx = [run_index] if isinstance(run_index, int) else list(run_index)
    if not idx:
        raise ValueError("run_index selects no run")
    for i in idx:
        if isinstance(i, bool) or not isinstance(i, int) or not -len(runs) <= i < len(runs):
            raise ValueError(f"run_index {i!r} out of range for {len(runs)} run(s)")
    return [i % len(runs) for i in idx]


def gantt(
    path: str | os.PathLike, result: dict, run_index: int | Sequence[int] | None = None
) -> Path:
    """Gantt chart PNG of the selected runs (default: the first 4 runs with more than one
    CPU, or the first runs if none has): per CPU a bar per phase, alarms as red markers."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    p = _check_suffix(path, ".png", "gantt")
    runs = result["runs"]
    if not runs:
        raise ValueError("result has no runs to plot")
    sel = _select(runs, run_index)
    heights = [max(1.2, 0.35 * runs[i]["cpus"] + 0.9) for i in sel]
    fig = Figure(figsize=(10, sum(heights) + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(sel), 1, squeeze=False, height_ratios=heights)[:, 0]
    colours: dict[str, str] = {}
    alarm_seen = False
    for ax, i in zip(axes, sel, strict=True):
        run = runs[i]
        P = int(run["cpus"])
        for name, span_start, span_dur, _, _ in _phase_spans(run):
            col = colours.setdefault(
                name, PHASE_COLOURS.get(name, _EXTRA_COLOURS[len(colours) % len(_EXTRA_COLOURS)])
            )
            ax.barh(
                range(P),
                [d * _MS for d in span_dur],
                left=[s * _MS for s in span_start],
                height=0.7,
                color=col,
                edgecolor="black",
                linewidth=0.3,
            )
        pts = [
            (float(a["read_time_s"]) * _MS, int(a["reader_cpu"]))
            for a in run.get("alarms", ())
            if math.isfinite(float(a["read_time_s"]))
        ]
        if pts:
            alarm_seen = True
            ax.plot(
                [x for x, _ in pts],
                [y for _, y in pts],
                linestyle="none",
                marker="x",
                color="red",
                markersize=7,
                markeredgewidth=1.5,
                zorder=3,
            )
        ax.set_yticks(range(P), [f"CPU {c}" for c in range(P)])
        ax.set_ylim(P - 0.5, -0.5)
        ax.set_xlim(0.0, max(run["total_s"] * _MS, 1e-9) * 1.01)
        ax.set_title(
            f"P={P} {run['policy']}: total {run['total_s'] * _MS:.3f} ms, "
            f"{len(run.get('alarms', ()))} alarm(s)",
            fontsize=10,
        )
        ax.grid(axis="x", alpha=0.3)
    axes[-1].set_xlabel("time (ms)")
    handles = [Patch(facecolor=c, edgecolor="black", label=n) for n, c in colours.items()]
    if alarm_seen:
        handles.append(
            Line2D(
                [], [], linestyle="none", marker="x", color="red", label="alarm (read before set)"
            )
        )
    fig.legend(
        handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8, frameon=False
    )
    fig.suptitle(
        f"{result.get('machine', '')} ({result.get('fidelity', '')} fidelity)", fontsize=11
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    return atomic_write_bytes(p, buf.getvalue())
