"""``sweep --plot``: frame speedup, bus utilisation and load balance against one swept axis.

Reads the results file only (no simulation).  One line per combination of the other axes
that vary in the file, and per machine (points simulated on machines with different numbers,
by ``machine_digest``, are never joined into one line); the load balance is the largest
CPU's busy time over the smallest's (``cpu_max_s / cpu_min_s``, 1 = even), the speedup
``sim.speedup.FRAME`` against the same variant's 1-CPU point (left out where the file has
none).
"""

from __future__ import annotations

import math
from pathlib import Path

from experiments.sweep.spec import AXES, MACHINE_AXIS

#: plot axis -> the params key it reads
AXIS_PARAM = {"scene": "scene", "cpus": "cpus", "policy": "policy", "adaptive": "adaptive",
              "bus": "bus_factor", "l2": "l2_factor", "fidelity": "fidelity", "image": "image",
              "view": "view"}
AXIS_LABEL = {"bus": "bus clock factor", "l2": "L2 size factor", "cpus": "CPUs"}
#: the pseudo-axis that keeps points of different machines on different lines
MACHINE = "machine"
METRICS = (("speedup", "frame speedup"), ("bus_utilization", "bus utilisation"),
           ("load_balance", "load balance (max / min CPU time)"))


def check_plot_args(png: str, x: str | None) -> None:
    from experiments.support.validate import check_output

    check_output(png, "--plot", (".png",))
    if x is None:
        raise ValueError(f"sweep --plot needs --x AXIS, one of {', '.join(AXES)}")
    if x not in AXES and not (x.startswith(MACHINE_AXIS) and len(x) > len(MACHINE_AXIS)):
        raise ValueError(f"sweep --x {x}: not an axis; choose one of {', '.join(AXES)} or "
                         f"{MACHINE_AXIS}<path>")


def value_of(rec: dict, axis: str):
    """A record's value on ``axis`` (None when its point did not sweep that machine field)."""
    if axis == MACHINE:
        return machine_of(rec)
    if axis.startswith(MACHINE_AXIS):
        return rec["params"].get("machine_axes", {}).get(axis[len(MACHINE_AXIS):])
    return rec["params"].get(AXIS_PARAM[axis])


def machine_of(rec: dict) -> str:
    """The machine a record ran on, as a line label: its name (a machine file's stem) and
    the first digits of its digest, which differ whenever the machine's numbers do."""
    p = rec["params"]
    name, digest = p.get("machine"), p.get("machine_digest")
    name = Path(name).stem if isinstance(name, str) and name else "?"
    return f"{name}#{str(digest)[:8]}" if digest is not None else name


def axes_of(records: list[dict]) -> list[str]:
    """The plot's axes and every generic machine axis the records carry."""
    paths = sorted({p for r in records for p in r["params"].get("machine_axes", {})})
    return [*AXES, *(MACHINE_AXIS + p for p in paths)]


def _number(x) -> float | None:
    ok = isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
    return float(x) if ok else None


def metrics_of(rec: dict) -> dict:
    r = rec["results"]
    lo, hi = _number(r.get("cpu_min_s")), _number(r.get("cpu_max_s"))
    return {"speedup": _number(rec.get("speedup")),
            "bus_utilization": _number(r.get("bus_utilization")),
            "load_balance": _number(hi / lo) if lo and hi is not None and lo > 0 else None}


def _order(v) -> tuple:
    """A sort key that orders numbers by value and anything else by its text."""
    n = _number(v)
    return (0, n, "") if n is not None else (1, 0.0, repr(v))


def series(records: list[dict], x: str) -> dict[str, list[tuple]]:
    """``{line label: [(x value, metrics), ...]}`` sorted by x, one line per combination of
    the other axes that take more than one value in ``records``, and per machine."""
    varying = [a for a in [*axes_of(records), MACHINE] if a != x
               and len({repr(value_of(r, a)) for r in records}) > 1]
    lines: dict[str, list[tuple]] = {}
    for r in records:
        v = value_of(r, x)
        if v is None or isinstance(v, list | dict):
            continue
        label = ", ".join(f"{a}={_fmt(value_of(r, a))}" for a in varying) or "all"
        lines.setdefault(label, []).append((v, metrics_of(r)))
    for pts in lines.values():
        pts.sort(key=lambda t: _order(t[0]))
    return dict(sorted(lines.items()))


def _machine_label(x: str) -> str:
    from machine_models.machine_file import unit_of

    unit = unit_of(x[len(MACHINE_AXIS):]) if x.startswith(MACHINE_AXIS) else ""
    return f"{x} ({unit})" if unit else x


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def plot_sweep(results_path: str | Path, png: str | Path, x: str) -> Path:
    """Draw the three panels from the results file to ``png`` (written atomically)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from experiments.sweep.results import load_results
    from renderer.atomic import atomic_write_bytes

    check_plot_args(str(png), x)
    records = load_results(results_path)
    if not records:
        raise ValueError(f"sweep --plot: {results_path} has no results to draw")
    lines = series(records, x)
    if not lines:
        raise ValueError(f"sweep --plot: no result in {results_path} sweeps {x}; choose one of "
                         f"{', '.join(axes_of(records))}")
    xs = sorted({t[0] for pts in lines.values() for t in pts}, key=_order)
    numeric = all(_number(v) is not None for v in xs)
    pos = (lambda v: v) if numeric else (lambda v: xs.index(v))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, (metric, title) in zip(axes, METRICS, strict=True):
        for label, pts in lines.items():
            got = [(pos(v), m[metric]) for v, m in pts
                   if m[metric] is not None and math.isfinite(m[metric])]
            if got:
                ax.plot(*zip(*got, strict=True), marker="o", label=label)
        ax.set_title(title)
        ax.set_xlabel(AXIS_LABEL.get(x) or _machine_label(x))
        if not numeric:
            ax.set_xticks(range(len(xs)), [str(v) for v in xs])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"sweep {Path(results_path).name}: {len(records)} points", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return atomic_write_bytes(png, buf.getvalue())
