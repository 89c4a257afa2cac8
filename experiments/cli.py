"""The ``presence-sim`` command line: render, bench, simulate, reproduce."""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np

from renderer.io import RAW_DTYPES
from renderer.volume import VolumeError


def _triple(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(t) for t in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}")
    return vals


def add_volume_args(p: argparse.ArgumentParser) -> None:
    """A data set name or a file, shared by render and simulate."""
    p.add_argument("volume", nargs="?", help="data set name (see --list) or a volume file "
                   "(.raw/.raw.gz with --dims/--dtype, .vtk, .nrrd/.nhdr, .nii/.nii.gz)")
    p.add_argument("--list", action="store_true", help="list the named data sets and exit")
    p.add_argument("--native", action="store_true",
                   help="use a data set at its native size, not resampled to the paper's")
    p.add_argument("--dims", nargs=3, type=int, metavar=("X", "Y", "Z"), help="raw file size")
    p.add_argument("--dtype", choices=list(RAW_DTYPES), help="raw file voxel type")
    p.add_argument("--byteorder", choices=["little", "big"], default="little")
    p.add_argument("--header-bytes", type=int, default=0,
                   help="raw file: bytes to skip before the voxels")
    p.add_argument("--allow-outside-data", action="store_true", help="let a detached NRRD "
                   "header (.nhdr) name a data file outside its own folder")
    p.add_argument("--spacing", type=_triple, help="voxel spacing sx,sy,sz")
    p.add_argument("--lod", help="low-LOD volume (data set name or file) for boundary "
                   "estimation; rays still sample the full volume")


def add_render_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--threshold", type=float, help="opacity threshold (default: the data "
                   "set's)")
    p.add_argument("--encode-threshold", type=float,
                   help="build the encoding at this lower threshold t0 (interactive "
                   "classification: an encoding at t0 serves any threshold >= t0)")
    p.add_argument("--view", choices=["parallel", "perspective"], default="parallel")
    p.add_argument("--rotate", type=_triple, default=(0.0, 0.0, 0.0),
                   help="rotation about X,Y,Z in degrees")
    p.add_argument("--image", type=int, default=256, help="image size N (N x N pixels)")
    p.add_argument("--macrocell", type=int, default=2, help="macrocell size m (1 = cells)")
    p.add_argument("--template", choices=["low", "middle", "high"], default="low")
    p.add_argument("--adaptive", action="store_true", help="adaptive image sampling")
    p.add_argument("--tile", type=int, default=3, help="adaptive tile size w")
    p.add_argument("--color-diff", type=float, default=25.0,
                   help="adaptive refinement threshold, Euclidean RGB distance in 0-255")
    p.add_argument("--ert", type=float, default=0.95, help="early ray termination opacity")
    p.add_argument("--step", type=float, default=1.0, help="sample step in voxels")
    p.add_argument("--allow-slow", action="store_true", help="render even when the sample "
                   "estimate is above the limit (experiments.validate.MAX_SAMPLES)")
    p.add_argument("--no-shading", action="store_true", help="no gradient, no Phong shading")
    p.add_argument("--fov", type=float, default=30.0, help="perspective field of view, degrees")
    p.add_argument("--eye-distance", type=float, default=4.0,
                   help="perspective eye distance in bounding-sphere radii")
    p.add_argument("--eye", type=_triple, help="perspective eye position x,y,z in voxel "
                   "indices (may lie inside the volume)")
    p.add_argument("--fit", choices=["box", "sphere"], default="box",
                   help="camera scale: box, the volume's projected box fills the image (the "
                   "paper's 256^2 images, about one voxel per pixel); sphere, its bounding "
                   "sphere does (any rotation fits; --eye-distance applies)")
    p.add_argument("--pixel-voxels", type=float, help="camera scale in voxels per pixel "
                   "(overrides --fit)")
    p.add_argument("--refine-rule", choices=["pairwise", "mean"], default="pairwise",
                   help="adaptive: corner colour difference as the largest distance between "
                   "two corners (pairwise) or from the corners' mean")


def volume_from_args(a, which: str | None = None):
    """The volume (or, with ``which``, the low-LOD volume), refused up front when a frame of
    it would not fit the memory budget or would take more samples than the limit."""
    from experiments import validate
    from renderer import budget, datasets
    from renderer.io import load_volume

    name = a.volume if which is None else which
    if name is None:
        raise VolumeError("name a data set (see `presence-sim render --list`) or a file")
    need = budget.frame_budget(a.image, not a.no_shading) if which is None else None
    if not Path(name).suffix and not Path(name).exists():
        info = datasets.get_info(name)
        if a.native and f"{name}-native" in datasets.REGISTRY:
            info = datasets.REGISTRY[f"{name}-native"]
        if need is not None:
            need.check(f"data set {info.name!r}", info.size, 1 + 4)
            validate.check_samples(a, info.size, a.spacing or info.spacing)
        return datasets.load_dataset(name, native=a.native)
    vol = load_volume(name, dims=a.dims, dtype=a.dtype, byteorder=a.byteorder,
                      spacing=a.spacing, max_bytes=need, header_bytes=a.header_bytes,
                      data_anywhere=a.allow_outside_data)
    if which is None:
        validate.check_samples(a, vol.dims, vol.spacing)
    return vol


def settings_from_args(a, volume):
    from renderer import datasets
    from renderer.render import RenderSettings

    thr = a.threshold
    if thr is None:
        thr = datasets.default_threshold(volume)
    return RenderSettings(
        image=a.image, view=a.view, rotate=tuple(a.rotate), threshold=float(thr),
        encode_threshold=a.encode_threshold, macrocell=a.macrocell, template=a.template,
        adaptive=a.adaptive, tile=a.tile, color_diff=a.color_diff, ert=a.ert, step=a.step,
        shading=not a.no_shading, fov_deg=a.fov, eye_distance=a.eye_distance,
        eye=None if a.eye is None else tuple(a.eye), fit=a.fit, pixel_voxels=a.pixel_voxels,
        refine_rule=a.refine_rule)


def transfer_function_for(volume, settings):
    from renderer import datasets

    return datasets.transfer_function(volume, settings.threshold)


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
    if a.threads is not None and a.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {a.threads}")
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
        save_image(a.out, last.image)
    if a.trace:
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
        from experiments.host_check import SCENES, format_host, host_check, parse_threads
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

    threads = None
    if a.threads is not None:
        if not a.threads.isdigit() or int(a.threads) < 1:
            raise ValueError(f"--threads takes one thread count >= 1 for the side-by-side run "
                             f"(a list like 1..8 goes with --host), got {a.threads!r}")
        threads = int(a.threads)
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


#: Render options a paper scene takes from the command line (others leave the scene).
_SCENE_OPTIONS = {"threshold": "threshold", "view": "view", "rotate": "rotate", "image": "image",
                  "adaptive": "adaptive", "encode_threshold": "encode_threshold",
                  "macrocell": "macrocell", "refine_rule": "refine_rule", "fit": "fit",
                  "pixel_voxels": "pixel_voxels"}


def _given(a, parser_defaults: dict) -> set[str]:
    """Render options the user set to something other than their defaults."""
    return {k for k, v in parser_defaults.items() if hasattr(a, k) and getattr(a, k) != v}


def scene_of_args(a):
    """The paper scene a bare data set name stands for, with the options given applied; None
    for files, other names, or options no scene carries."""
    from dataclasses import replace

    from experiments.scenes import DEFAULT_SCENE, scene_for

    if a.volume not in DEFAULT_SCENE or a.native or a.lod:
        return None
    probe = argparse.ArgumentParser()
    add_render_args(probe)
    given = _given(a, vars(probe.parse_args([])))
    if given - set(_SCENE_OPTIONS):
        return None
    sc = scene_for(a.volume)
    changes = {_SCENE_OPTIONS[k]: (tuple(getattr(a, k)) if k == "rotate" else getattr(a, k))
               for k in given}
    return replace(sc, **changes)


def cmd_simulate(a) -> int:
    from experiments.plugins import resolve_policies
    from experiments.scenes import trace_of
    from experiments.validate import parse_cpus
    from machine_models import get_machine
    from renderer import datasets
    from renderer.render import render
    from renderer.trace import Trace
    from sim import report
    from sim.simulate import simulate

    if a.list:
        print(datasets.dataset_table())
        return 0
    try:
        machine = get_machine(a.machine)
    except KeyError as exc:
        raise ValueError(str(exc.args[0] if exc.args else exc)) from exc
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
    result = simulate(trace, machine, cpus, policies, a.fidelity)
    if a.timeline:
        report.write_timeline(a.timeline, result)
    if a.gantt:
        report.gantt(a.gantt, result)
    cal = machine.sources.get("op_cycles.sample", "")
    header = {"what": what, "machine": machine.name,
              "op_costs": "fitted (calibrated)" if cal.startswith("fitted") else
              "first-principles estimates (not calibrated)",
              "scene": None if scene is None else scene.describe()}
    if a.json:
        slim = {**result, "header": header,
                "runs": [{k: v for k, v in r.items() if k != "timeline"}
                         for r in result["runs"]]}
        print(json.dumps(slim))
    else:
        print(f"{what}; machine {machine.name}, op costs {header['op_costs']}")
        print(report.format_table(result))
    return 0


def cmd_reproduce(a) -> int:
    from experiments.reproduce import run_calibrate, run_reproduce

    if a.calibrate:
        return run_calibrate()
    return run_reproduce(out=Path(a.out), quick=a.quick, table=a.table)


def _machine_help() -> str:
    from machine_models import MACHINE_HELP

    return "machine model: " + "; ".join(f"{k}: {v}" for k, v in MACHINE_HELP.items())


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
    rp.set_defaults(func=cmd_reproduce)

    from experiments import whatif
    from experiments.peers import compare as peers
    from experiments.stability import add_parser as add_stability

    whatif.add_parser(sub)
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
