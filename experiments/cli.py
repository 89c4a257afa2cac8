"""The ``presence-sim`` command line: render, bench, simulate, reproduce (and the commands
other modules register: whatif, machine, sweep, ...)."""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
from pathlib import Path

import numpy as np

from experiments.cli_args import (
    add_render_args,
    add_volume_args,
    scene_of_args,
    settings_from_args,
    transfer_function_for,
    volume_from_args,
)
from renderer.volume import VolumeError


@contextlib.contextmanager
def writing(path, option: str):
    """Name the output in a failed write (a full disk, a lost mount): the system's message
    alone does not say which file."""
    try:
        yield
    except OSError as exc:
        why = exc.strerror or str(exc) or type(exc).__name__
        raise OSError(f"{option} {path}: cannot write it ({why}); free some space there or "
                      "choose another place") from exc


def cmd_render(a) -> int:
    from experiments.output import save_image
    from renderer import datasets
    from renderer.render import render

    if a.list:
        print(datasets.dataset_table())
        return 0
    vol = volume_from_args(a)
    lod = volume_from_args(a, a.lod) if a.lod else None
    s = settings_from_args(a, vol)
    tf = transfer_function_for(vol, s)
    # an untimed warm frame first: compile/load, gradient and caches, and the memory the
    # frame touches, so that even one timed frame is a steady-state frame
    warm = render(vol, s, tf=tf, reference=a.reference, low_lod=lod, threads=a.threads)
    frames = [render(vol, s, tf=tf, reference=a.reference, trace=bool(a.trace), low_lod=lod,
                     threads=a.threads)
              for _ in range(max(1, a.repeat))]
    last = frames[-1]
    med = {k: statistics.median(f.timings[k] for f in frames)
           for k in ("projection_s", "traversal_s", "total_s")}
    if a.out:
        with writing(a.out, "--out"):
            save_image(a.out, last.image)
    if a.trace:
        with writing(a.trace, "--trace"):
            last.trace.save(a.trace)
    report = {"volume": vol.name, "dims": list(vol.dims), "source": vol.source,
              "reference": bool(a.reference), **med,
              "preprocess_s": frames[0].timings["preprocess_s"], "repeat": len(frames),
              "threads": last.timings["threads"],
              "compile_s": warm.timings["compile_s"],
              "caster_setup_s": warm.timings["caster_setup_s"],
              "warm_frame_total_s": warm.timings["total_s"],
              "boundary_cells": last.stats.get("boundary_cells", 0),
              "runs": last.stats.get("runs", 0), **last.stats}
    if a.json:
        print(json.dumps(report))
    else:
        kind = "brute force" if a.reference else "presence-accelerated"
        print(f"{vol.name} {vol.dims[0]}x{vol.dims[1]}x{vol.dims[2]} ({kind}, {s.view}, "
              f"threshold {s.threshold:g}): frame {med['total_s'] * 1e3:.1f} ms "
              f"(projection {med['projection_s'] * 1e3:.1f}, traversal "
              f"{med['traversal_s'] * 1e3:.1f}; median of {len(frames)}), "
              f"{report['rays']} rays, {report['samples']} samples"
              + (f", {report['boundary_cells']} boundary cells in {report['runs']} runs"
                 if not a.reference else "")
              + f"; {report['threads']} thread{'s' if report['threads'] > 1 else ''}"
              + f"; not in the frame time: a warm-up frame "
                f"({report['warm_frame_total_s'] * 1e3:.1f} ms)"
              + (f", kernel compile/load {report['compile_s'] * 1e3:.0f} ms, gradient and voxel "
                 f"set-up {report['caster_setup_s'] * 1e3:.0f} ms"
                 if report["compile_s"] + report["caster_setup_s"] > 1e-3 else ""))
        for path in (a.out, a.trace):
            if path:
                print(f"wrote {path}")
    return 0


def cmd_bench(a) -> int:
    from experiments.bench import run_bench

    if a.host:
        from experiments.host_check import SCENES, format_host, host_check
        from experiments.validate import parse_threads
        from machine_models.topology import allowed_cpus

        names = tuple(a.scenes.split(",")) if a.scenes else SCENES
        r = host_check(names, parse_threads(a.threads, len(allowed_cpus())), repeat=a.repeat)
        print(json.dumps(r) if a.json else format_host(r))
        return 0
    if a.sim:
        from experiments.fidelity import fidelity_study, format_fidelity

        rows = fidelity_study(a.dataset if a.dataset not in (None, "head") else "brain",
                              cpus=(1, 4, 16, 64))
        print(json.dumps(rows) if a.json else format_fidelity(rows))
        return 0

    if a.dataset is not None:  # the one-data-set, one-core summary
        result = run_bench(dataset=a.dataset, image=a.image, repeat=a.repeat, native=a.native)
        if a.json:
            print(json.dumps(result))
        else:
            from experiments.bench import format_bench

            print(format_bench(result))
        return 0
    from experiments.bench import format_suite, run_suite

    threads = None if a.threads is None else int(a.threads)  # checked by validate.check_args
    names = tuple(n for n in a.datasets.split(",") if n)
    result = run_suite(names, image=a.image, repeat=a.repeat, threads=threads,
                       peers=not a.no_peers, rounds=a.rounds, small=not a.quick,
                       first_frame=not a.quick,
                       progress=(lambda m: print(m, file=sys.stderr)) if not a.json else None)
    if a.markdown:
        from experiments.bench import format_suite_markdown

        print(format_suite_markdown(result))
    print(json.dumps(result) if a.json else format_suite(result))
    return 0


def cmd_simulate(a) -> int:
    from experiments.plugins import resolve_policies
    from experiments.scenes import trace_of
    from experiments.validate import parse_cpus
    from machine_models import resolve_machine
    from renderer import datasets
    from renderer.render import render
    from renderer.trace import Trace
    from sim import report
    from sim.simulate import simulate

    if a.list:
        print(datasets.dataset_table())
        return 0
    machine = resolve_machine(a.machine)
    scene = None
    if a.load_trace:
        trace = Trace.load(a.load_trace)
        what = f"trace {a.load_trace}"
    else:
        scene = scene_of_args(a)
        if scene is not None:
            trace = trace_of(scene)[0]
            what = f"scene {scene.title()}"
        else:
            vol = volume_from_args(a)
            lod = volume_from_args(a, a.lod) if a.lod else None
            s = settings_from_args(a, vol)
            trace = render(vol, s, tf=transfer_function_for(vol, s), trace=True,
                           low_lod=lod).trace
            what = f"volume {vol.name}, {s.view}, threshold {s.threshold:g} (not a paper scene)"
    cpus = parse_cpus(a.cpus)
    policies = resolve_policies(a.policy)
    result = simulate(trace, machine, cpus, policies, a.fidelity, a.balance)
    if a.timeline:
        with writing(a.timeline, "--timeline"):
            report.write_timeline(a.timeline, result)
    if a.gantt:
        with writing(a.gantt, "--gantt"):
            report.gantt(a.gantt, result)
    cal = machine.sources.get("op_cycles.sample", "")
    header = {"what": what, "machine": machine.name, "balance": a.balance,
              "op_costs": "fitted (calibrated)" if cal.startswith("fitted") else
              "first-principles estimates (not calibrated)",
              "scene": None if scene is None else scene.describe(),
              "machine_cpus": machine.n_cpus, "widened": machine.widening(cpus)}
    if a.json:
        slim = {**result, "header": header,
                "runs": [{k: v for k, v in r.items() if k != "timeline"}
                         for r in result["runs"]]}
        print(json.dumps(slim))
    else:
        print(f"{what}; machine {machine.name}, op costs {header['op_costs']}, "
              f"image partition balanced by {a.balance}")
        if header["widened"]:
            print(f"{header['widened']}: the counts above {machine.n_cpus} run with identical "
                  "CPUs added, each with its own caches, on the same bus")
        print(report.format_table(result))
    return 0


def cmd_reproduce(a) -> int:
    from experiments.reproduce import run_calibrate, run_reproduce

    if a.calibrate:
        if a.machine is not None:
            raise ValueError("reproduce --calibrate fits the power_challenge op costs; drop "
                             "--machine, or run reproduce --machine without --calibrate")
        return run_calibrate()
    return run_reproduce(out=Path(a.out), quick=a.quick, table=a.table, machine=a.machine)


def _machine_help() -> str:
    from machine_models import MACHINE_HELP

    return ("machine model: " + "; ".join(f"{k}: {v}" for k, v in MACHINE_HELP.items())
            + "; or a machine file FILE.toml|FILE.json (`presence-sim machine show NAME "
            "--toml` writes one to start from; docs/machine.md)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="presence-sim", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("render", help="render a volume to an image",
                       description="Render one frame with presence-accelerated ray casting "
                       "(or brute force with --reference).")
    add_volume_args(r)
    add_render_args(r)
    r.add_argument("--out", help="output image, .png or .npy (float RGB, shape (N, N, 3))")
    r.add_argument("--reference", action="store_true", help="brute-force ray casting")
    r.add_argument("--trace", help="save the work trace to FILE.npz")
    r.add_argument("--repeat", type=int, default=1, help="render K frames (after one untimed "
                   "warm-up frame), report the median")
    r.add_argument("--threads", type=int, help="cores to use (default: all); the image is the "
                   "same at any count")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=cmd_render)

    b = sub.add_parser("bench", help="speed of the renderer against brute force and peers",
                       description="Time our accelerated and brute-force frames on one thread "
                       "and on every core, and VolPack and VTK when installed, in interleaved "
                       "rounds in one run: medians, spread, ns per sample, PSNR against the fine "
                       "reference, and the speed targets as measured.  --dataset NAME gives "
                       "the older one-data-set, one-core summary (preprocessing, encoding).")
    b.add_argument("--datasets", default="head,hipip,brain",
                   help="comma-separated data sets of the side-by-side run")
    b.add_argument("--dataset", help="the one-data-set, one-core summary of this data set")
    b.add_argument("--native", action="store_true")
    b.add_argument("--image", type=int, default=256)
    b.add_argument("--repeat", type=int, default=9, help="frames per method (median)")
    b.add_argument("--rounds", type=int, default=3, help="interleaved rounds the frames are "
                   "spread over")
    b.add_argument("--no-peers", action="store_true", help="skip VolPack and VTK")
    b.add_argument("--markdown", action="store_true", help="also print the table as Markdown "
                   "(the README's)")
    b.add_argument("--quick", action="store_true", help="skip the 64x64 HiPIP frame and the "
                   "fresh-process first-render check")
    b.add_argument("--json", action="store_true")
    b.add_argument("--sim", action="store_true", help="the simulator instead: each fidelity "
                   "level's wall time and deviation from the finest (brain, 1-64 CPUs)")
    b.add_argument("--host", action="store_true", help="measure the paper's partitions in "
                   "threads on this machine against the simulator's host-model prediction")
    b.add_argument("--threads", help="the many-thread column of the side-by-side run (default: "
                   "all cores); with --host: thread counts, e.g. 1..8 or 1,2,4 (default 1 and "
                   "every CPU this process may use)")
    b.add_argument("--scenes", help="with --host: comma-separated data sets "
                   "(default head,brain,hipip)")
    b.set_defaults(func=cmd_bench)

    sm = sub.add_parser("simulate", help="a frame on the simulated multiprocessor",
                        description="Replay a frame's trace on a machine model with P CPUs: "
                        "per-phase times, load balance (Table 3), frame speedups (combine "
                        "included, sim/speedup.py), bus and caches, shared-pixel alarms.")
    add_volume_args(sm)
    add_render_args(sm)
    sm.add_argument("--load-trace", help="simulate a saved trace (.npz) instead of rendering")
    sm.add_argument("--machine", default="power_challenge", help=_machine_help())
    sm.add_argument("--cpus", default="1,4,8,12,16", help="CPU counts, comma-separated")
    sm.add_argument("--policy", default="paper", help="comma-separated: paper, interleaved, "
                    "shared-buffers, stealing, or module:function, your own traversal "
                    "partition (a plug-in, see sim/plugin.py; the module is imported from the "
                    "current directory or sys.path)")
    sm.add_argument("--fidelity", default="unit",
                    choices=["analytic", "unit", "transaction", "auto"],
                    help="analytic: no events; unit: one event per work unit; transaction: "
                    "one per bus transaction; auto: analytic where the bus is idle enough, "
                    "transaction elsewhere (the output says which and why)")
    sm.add_argument("--balance", default="fitted", choices=["fitted", "feedback", "length"],
                    help="the work estimate the image partition balances: fitted (the "
                    "paper's eq. 7, g(d) a line through the frame's (ray length, work) "
                    "points), feedback (each pixel's own work: an oracle), length (1 + d)")
    sm.add_argument("--json", action="store_true", help="print one JSON object")
    sm.add_argument("--timeline", help="write the schedule as Chrome trace JSON (Perfetto)")
    sm.add_argument("--gantt", help="draw the schedule to a PNG")
    sm.set_defaults(func=cmd_simulate)

    rp = sub.add_parser("reproduce", help="the main job: reproduce the paper's results",
                        description="Simulate Tables 1-6 and Figure 5 on the calibrated Power "
                        "Challenge model beside the paper's numbers, render the figures' "
                        "images, run the benchmark; results go to --out.  --calibrate "
                        "refits the calibration (the CT head's one-CPU column, and one "
                        "parameter per stand-in scene) into the committed calibration file.")
    rp.add_argument("--calibrate", action="store_true",
                    help="refit the calibration and write machine_models/"
                    "power_challenge_calibration.json")
    rp.add_argument("--out", default="out")
    rp.add_argument("--quick", action="store_true", help="128 x 128 images, tables only")
    rp.add_argument("--table", type=int, help="reproduce one table (1-6) only")
    rp.add_argument("--machine", help=_machine_help() + " (default: power_challenge, the "
                    "calibrated model; the calibration itself is not refitted)")
    rp.set_defaults(func=cmd_reproduce)

    from experiments import machine_check, machine_cmd, whatif
    from experiments.peers import compare as peers
    from experiments.stability import add_parser as add_stability

    whatif.add_parser(sub)
    machine_cmd.add_parser(sub)
    machine_check.add_parser(sub)
    peers.add_parser(sub)
    add_stability(sub)
    from experiments.study import add_parser as add_study

    add_study(sub)
    from experiments.sweep import add_parser as add_sweep

    add_sweep(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; every expected failure is one line on stderr and exit status 2."""
    from experiments.signals import Terminated, terminate_cleanly
    from experiments.validate import check_args

    parser = build_parser()
    args = parser.parse_args(argv)
    defaults = parser.parse_args([args.cmd]) if args.cmd in ("render", "simulate") else None
    try:
        with terminate_cleanly():
            check_args(args, defaults)
            return args.func(args)
    except Terminated as t:
        print(f"presence-sim: stopped by signal {t.signum}; no partial output was kept",
              file=sys.stderr)
        return 128 + t.signum
    except MemoryError:
        print("presence-sim: error: out of memory; lower --image or use a smaller volume, and "
              "set PRESENCE_SIM_MAX_BYTES below the free memory so that such runs are refused "
              "up front", file=sys.stderr)
        return 2
    except (VolumeError, ValueError, OSError, OverflowError) as exc:
        print(f"presence-sim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("presence-sim: interrupted; no partial output was kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
