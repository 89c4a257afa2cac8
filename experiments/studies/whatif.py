"""What-if studies on the calibrated Power Challenge model (the brain scene of Table 1).

* CPU count beyond 16 (1-128): total time, speedup, bus utilisation and phase times, with
  the paper's combine (each CPU merges its rows from all P partial buffers, the default) and
  beside it the touched-rows combine (``sim.combine``: only the rows and column spans each
  CPU's projection wrote), and the first CPU count at which the shared-pixel alarm of
  section 3.2 sounds with the paper's static partition (adaptive sampling), and with
  dynamic task stealing;
* the bus clock and the L2 size halved and doubled, at 16 CPUs;
* one shared Zn/Zf pair under exclusive access against private partial buffers (3.1);
* interleaved against contiguous partitions (non-adaptive), and why, at three image sizes
  (``locality_study``: misses, bus and load variation);
* the headlines over the inputs the machine's facts mark as estimates (``UNCERTAIN``: the L2
  hit latency, the memory latency), each with its range and whether its conclusion holds
  across the range (``uncertainty_study``).

Each simulated frame is one trace replayed at fidelity ``unit``; speedups are frame speedups
(``sim.speedup.FRAME``: whole frame, combine included) against the 1-CPU run of the same
scene. A count the cache model cannot hold (``ValueError`` from ``sim.cache``) is recorded as
skipped with the reason. ``--quick`` is not the same study made cheaper: see ``quick_note``.

The text, markdown and plot forms of a result are in ``experiments.studies.whatif_report``.
"""


from __future__ import annotations

import time
from pathlib import Path

from experiments.paper.partition_picture import add_partition_args
from experiments.studies import whatif_frames as frames
from experiments.studies.whatif_frames import (
    ALT_COMBINE,
    COMBINE,
    KINDS,
    POLS,
    SENS_CPUS,
    SENSITIVITY,
    Runner,
    alarm_scan,
    brief,
    frame_row,
    peak_of,
    ratio,
)
from experiments.studies.whatif_ranges import (
    LOCALITY_CPUS,
    LOCALITY_IMAGES,
    UNCERTAIN,
    headlines,
    locality_study,
    uncertainty_study,
)
from renderer.atomic import atomic_write_bytes
from sim.combine import COMBINES
from sim.speedup import FRAME_DEFINITION

FULL_COUNTS = (1, 2, 4, 8, 16, 32, 64, 128)
QUICK_COUNTS = (1, 4, 16, 64, 128)
FULL_IMAGE, QUICK_IMAGE = 256, 128
SMALL_COUNTS = (4, 8, 16)


def _versus(run, counts, policy: str, key: str, names: tuple[str, str]) -> list[dict]:
    """The paper's non-adaptive frame against ``policy`` at each count; ratio of ``key``."""
    out = []
    for p in counts:
        a, b = brief(run("nonadaptive", p)), brief(run("nonadaptive", p, policy))
        label = f"{names[1]}_over_{names[0]}"
        out.append({"cpus": p, names[0]: a, names[1]: b, label: ratio(b, a, key)})
    return out


def combine_study(run, counts, one: dict, scaling: dict) -> dict:
    """The scaling curve with the touched-rows combine beside the paper's (``scaling``, run
    with the default): its rows per scene kind, and per mode and kind the peak speedup, its
    CPU count and the combine's share of the frame at the largest count."""
    alt = {k: [frame_row(run(k, p, combine=ALT_COMBINE), one[k]) for p in counts] for k in KINDS}
    curves = {COMBINE: scaling, ALT_COMBINE: alt}
    return {"default": COMBINE, "alternative": ALT_COMBINE, "scaling": {ALT_COMBINE: alt},
            "summary": {m: {k: peak_of(curves[m][k]) for k in KINDS} for m in COMBINES}}



def quick_note(image: int, counts) -> str | None:
    """What a run's settings change against the full study, or None for the full study.

    The image size sets the number of tile rows, so at a given CPU count each CPU's block
    of the adaptive partition has fewer rows on a smaller image and its neighbour's shared
    pixels are reached sooner: the first alarm sounds at fewer CPUs. The combine merges N/P
    rows of P buffers of N x N pixels, so the balance of traversal against combine and bus,
    and with it the peak speedup, also moves with N; and the peak can only be one of the
    counts simulated.
    """
    counts = tuple(counts)
    if image == FULL_IMAGE and counts == FULL_COUNTS:
        return None
    parts = []
    if image != FULL_IMAGE:
        parts.append(f"{image}x{image} images, not {FULL_IMAGE}x{FULL_IMAGE}: fewer tile rows "
                     "per CPU's block, so the first alarm sounds at fewer CPUs, and the "
                     "combine's share of the frame differs, so the peak speedup and the count "
                     "it falls at can differ")
    if counts != FULL_COUNTS:
        missing = sorted(set(FULL_COUNTS) - set(counts))
        parts.append(f"CPU counts {', '.join(map(str, counts))}"
                     + (f" (not {', '.join(map(str, missing))}): the peak is the best of these"
                        if missing else ""))
    return "; ".join(parts) + ". Compare these figures only with runs of the same settings."


def planned_frames(counts) -> int:
    """An upper bound on the frames ``run_whatif`` simulates for ``counts``, for a progress
    display: every frame but the alarm scans' is known in advance; a scan simulates at most
    every power of two and then bisects one gap."""
    counts = tuple(counts)
    top = max(counts)
    small = [p for p in SMALL_COUNTS if p <= top]
    keys = {(k, p, "paper", None) for k in KINDS for p in (1, *counts)}
    keys |= {(k, p, "paper", None, ALT_COMBINE) for k in KINDS for p in counts if p > 1}
    keys |= {(k, SENS_CPUS, "paper", v) for k in KINDS
             for v in (None, *((f, x) for _, f, x in SENSITIVITY))}
    keys |= {("nonadaptive", p, pol, None) for p in small
             for pol in ("paper", "shared-buffers", "interleaved")}
    coarse = {2**k for k in range(1, top.bit_length())} | {top} - {1}
    keys |= {("adaptive", p, pol, None) for p in coarse for pol in POLS}
    keys |= {("nonadaptive", p, "interleaved", None) for p in LOCALITY_CPUS if p <= top}
    per_corner = 1 + len([p for p in counts if p >= SENS_CPUS]) + 2 + 2 + len(SENSITIVITY)
    corners = len(UNCERTAIN[0][2]) * len(UNCERTAIN[1][2]) * per_corner
    locality = (len(LOCALITY_IMAGES) - 1) * (1 + 2 * len(LOCALITY_CPUS))
    return len(keys) + len(POLS) * max(top.bit_length() - 2, 0) + 1 + corners + locality


def run_whatif(machine=None, image=FULL_IMAGE, quick=False, progress=None, dataset="brain",
               counts=None):
    """All what-if studies; a JSON-able dict. ``machine=None``: the calibrated Power
    Challenge (the committed calibration, the same machine every command runs).
    ``quick``: 128 x 128 images and fewer CPU counts (``quick_note`` says what that changes,
    and the result carries it); ``counts`` overrides the CPU counts (the alarm scan runs up to
    the largest)."""
    t0 = time.perf_counter()
    image = QUICK_IMAGE if quick else image
    counts = tuple(counts or (QUICK_COUNTS if quick else FULL_COUNTS))
    from machine_models import resolve_machine
    from machine_models.calibrated import load_calibration

    machine = resolve_machine(machine or "power_challenge")
    rep = load_calibration() or {}
    calib = {"scales": rep.get("scales"), "calibration_set": rep.get("calibration_set")}
    traces, thr = frames.study_traces(dataset, image)
    run = Runner(traces, machine, progress)
    one = {k: run(k, 1)["total_s"] for k in KINDS}
    scaling = {k: [_widened(frame_row(run(k, p), one[k]), machine) for p in counts] for k in KINDS}
    combine = combine_study(run, counts, one, scaling)
    for rows in combine["scaling"][ALT_COMBINE].values():
        for r in rows:
            _widened(r, machine)
    max_p = max(counts)
    scan = {pol: alarm_scan(lambda p, pol=pol: run("adaptive", p, pol), max_p) for pol in POLS}
    first = scan["paper"]["first_alarm_cpus"]
    scan["stealing_silences_paper_alarm"] = None
    if first is not None:
        at = frame_row(run("adaptive", first, "stealing"))
        scan["stealing_silences_paper_alarm"] = None if "skipped" in at else at["alarms"] == 0
        from sim.frame_model import FrameModel

        m = machine.widened(first)
        rows = FrameModel(traces["adaptive"], m, first, "paper").tiles()[4]
        scan["paper"]["row_bounds"] = rows.tolist()
    sens = []
    for label, field, factor in (("baseline", None, 1.0), *SENSITIVITY):
        row = {"case": label, "parameter": field, "factor": factor}
        for k in KINDS:
            b = brief(run(k, SENS_CPUS, "paper", None if field is None else (field, factor)))
            if "total_s" in b:
                b["change"] = b["total_s"] / brief(run(k, SENS_CPUS))["total_s"] - 1.0
            row[k] = b
        sens.append(row)
    small = [p for p in SMALL_COUNTS if p <= max_p]
    res = {"dataset": dataset, "threshold": float(thr), "image": image, "quick": quick}
    res.update(quick_note=quick_note(image, counts), speedup_definition=FRAME_DEFINITION)
    res.update(machine=machine.name, fidelity="unit", calibration=calib, counts=list(counts))
    res.update(scaling=scaling, combine=combine, alarm_scan=scan)
    res["sensitivity"] = {"cpus": SENS_CPUS, "rows": sens}
    res["buffers"] = _versus(run, small, "shared-buffers", "proj_combine_s", ("private", "shared"))
    names = ("contiguous", "interleaved")
    res["interleaved"] = _versus(run, small, "interleaved", "total_s", names)
    res["uncertainty"] = uncertainty_study(machine, traces, counts, headlines(run, counts),
                                           progress, run.memo)
    res["locality"] = locality_study(dataset, machine=machine, progress=progress,
                                     images=(QUICK_IMAGE // 2, QUICK_IMAGE) if quick
                                     else LOCALITY_IMAGES, runners={image: run})
    res["widened"] = machine.widening(k[1] for k in run.cache)
    res.update(frames_simulated=len(run.cache), wall_s=time.perf_counter() - t0)
    return res


def _widened(row: dict, machine) -> dict:
    """A scaling row that says when its count is above the machine's own CPUs."""
    if row["cpus"] > machine.n_cpus:
        row["widened_from_cpus"] = machine.n_cpus
    return row


# -- command line ---------------------------------------------------------------------------
def cmd_whatif(a) -> int:
    if a.partition_picture:
        from experiments.paper.partition_picture import cmd_partition_picture

        return cmd_partition_picture(a)
    from experiments.studies.whatif_report import format_whatif, plot_whatif, whatif_md
    from experiments.support.output import RunFolder, save_json
    from experiments.support.progress import Progress

    counts = QUICK_COUNTS if a.quick else FULL_COUNTS
    bar = Progress(planned_frames(counts))  # an upper bound: the alarm scans bisect
    res = run_whatif(machine=a.machine, image=a.image, quick=a.quick, progress=bar.step,
                     dataset=a.dataset)
    bar.close()
    out = Path(a.out)
    with RunFolder(out, "whatif") as run:  # the three files together or none of them
        run.write("whatif.json", lambda p: save_json(p, res))
        run.write("whatif.md", lambda p: atomic_write_bytes(p, whatif_md(res).encode()))
        run.write("whatif_scaling.png", lambda p: plot_whatif(res, p))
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
    p.add_argument("--quick", action="store_true", help="128 x 128 images, fewer CPU counts "
                   "(moves the first alarm and the peak: the output says how)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--dataset", default="brain", help="data set (default: brain, Table 1)")
    p.add_argument("--image", type=int, default=256, help="image size N (without --quick)")
    p.add_argument("--machine", default="power_challenge", help="machine name or machine "
                   "file (.toml or .json, see `presence-sim machine show`); counts above its "
                   "CPUs widen it, and the report says so")
    add_partition_args(p)
    p.set_defaults(func=cmd_whatif)
    return p
