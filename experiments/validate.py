"""Up-front checks of the command line: refuse bad input before any work starts.

Every number is checked finite and within a sane range, every output path and extension is
checked before the first result is written (all or nothing), arguments that a command would
silently ignore are refused, and the cost of a frame (memory, sample count) is estimated from
the sizes alone so that a run that cannot finish is refused with the estimate instead of
failing an hour or 30 GB later.  Every refusal is a ``UsageError`` (a ValueError), which
:func:`experiments.cli.main` prints as one line with exit status 2.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

MAX_IMAGE = 16384
MAX_CPUS = 4096
#: samples of one frame above which `render`/`simulate` ask for --allow-slow: about a minute
#: of ray casting on one core of the 2-core machine this was written on (~20-50 ns a sample)
MAX_SAMPLES = 2 * 10**9
#: options that shape a rendered frame; `simulate --load-trace` replays a recorded one instead
FRAME_OPTIONS = ("volume", "native", "dims", "dtype", "byteorder", "spacing", "lod",
                 "header_bytes", "allow_outside_data", "threshold", "encode_threshold", "view",
                 "rotate", "image", "macrocell", "template", "adaptive", "tile", "color_diff",
                 "ert", "step", "no_shading", "fov", "eye_distance", "eye", "allow_slow")


class UsageError(ValueError):
    """A command-line value that cannot work; the message names the option and the fix."""


def _opt(name: str) -> str:
    return "--" + name.replace("_", "-") if name != "volume" else "the volume argument"


def _between(a, name: str, lo: float, hi: float, lo_open=False) -> None:
    v = getattr(a, name, None)
    if v is None:
        return
    vals = v if isinstance(v, tuple | list) else (v,)
    for x in vals:
        if not (math.isfinite(x) and (x > lo if lo_open else x >= lo) and x <= hi):
            side = "(" if lo_open else "["
            raise UsageError(f"{_opt(name)} {','.join(f'{t:g}' for t in vals)}: each value must "
                             f"be a finite number in {side}{lo:g}, {hi:g}]")


def check_numbers(a) -> None:
    """Every float option finite (whatever the subcommand), and the render options in range."""
    for name, v in vars(a).items():
        vals = v if isinstance(v, tuple | list) else (v,)
        if any(isinstance(x, float) and not math.isfinite(x) for x in vals):
            raise UsageError(f"{_opt(name)} {v!r}: must be finite (not nan or inf)")
    _between(a, "threshold", -1e30, 1e30)
    _between(a, "encode_threshold", -1e30, 1e30)
    _between(a, "rotate", -36000, 36000)
    _between(a, "eye", -1e6, 1e6)
    _between(a, "eye_distance", 0.0, 1e4, lo_open=True)
    _between(a, "fov", 0.0, 179.0, lo_open=True)
    _between(a, "color_diff", 0.0, 442.0)  # 442 > the largest RGB distance, sqrt(3)*255
    _between(a, "ert", 0.0, 1.0, lo_open=True)
    _between(a, "step", 1e-3, 1e3)
    _between(a, "spacing", 1e-6, 1e6, lo_open=True)
    _between(a, "image", 2, MAX_IMAGE)
    _between(a, "macrocell", 1, 64)
    _between(a, "repeat", 1, 10000)
    _between(a, "header_bytes", 0, 2**62)
    if getattr(a, "dims", None) is not None:
        _between(a, "dims", 2, 65536)
    if getattr(a, "tile", None) is not None and getattr(a, "image", None) is not None:
        _between(a, "tile", 2, a.image)
    sp = getattr(a, "spacing", None)
    if sp is not None and max(sp) / min(sp) > 1e4:
        raise UsageError(f"--spacing {','.join(map(str, sp))}: the axes differ by more than "
                         "10^4 times; give the spacing in one unit for all three axes")


def parse_cpus(text: str) -> tuple[int, ...]:
    try:
        cpus = tuple(int(c) for c in text.split(","))
    except ValueError:
        cpus = ()
    if not cpus or not all(1 <= c <= MAX_CPUS for c in cpus):
        raise UsageError(f"--cpus takes CPU counts from 1 to {MAX_CPUS}, comma-separated "
                         f"like 1,4,16; got {text!r}")
    return cpus


def check_output(value, option: str, suffixes: tuple[str, ...] | None) -> None:
    """An output file (or, with ``suffixes`` None, a folder) that can be written."""
    if not value:
        return
    path = Path(value)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise UsageError(f"{option} {value}: must end in {' or '.join(suffixes)}")
    if suffixes is not None and path.is_dir():
        raise UsageError(f"{option} {value}: is a folder; name a file in it")
    if suffixes is None and path.exists() and not path.is_dir():
        raise UsageError(f"{option} {value}: is a file; name a folder for the results")
    folder = path if suffixes is None else path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent  # the first existing ancestor: the one we would create in
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {value}: cannot write in {folder}; choose another place")


def check_ignored(a, defaults) -> None:
    """Refuse options the command would drop without a word (``defaults``: the command's
    values when nothing is given; None for commands without such options)."""
    if defaults is None:
        return
    if getattr(a, "load_trace", None):
        given = [n for n in FRAME_OPTIONS
                 if hasattr(a, n) and getattr(a, n) != getattr(defaults, n, None)]
        if given:
            them = "it" if len(given) == 1 else "them"
            raise UsageError(
                "simulate --load-trace replays the recorded frame; "
                f"{', '.join(_opt(n) for n in given)} would be ignored: drop {them}, or "
                f"render a new trace with {them}"
            )
    if hasattr(a, "adaptive") and not a.adaptive:
        given = [n for n in ("tile", "color_diff") if getattr(a, n) != getattr(defaults, n)]
        if given:
            verb, them = ("applies", "it") if len(given) == 1 else ("apply", "them")
            raise UsageError(f"{' and '.join(_opt(n) for n in given)} only {verb} with "
                             f"--adaptive; add --adaptive or drop {them}")


def check_args(a, defaults) -> None:
    """Everything that can be checked from the command line alone, before any work."""
    check_numbers(a)
    check_ignored(a, defaults)
    if a.cmd == "render":
        check_output(a.out, "--out", (".png", ".npy"))
        check_output(a.trace, "--trace", (".npz",))
        if a.out and a.trace and Path(a.out).resolve() == Path(a.trace).resolve():
            raise UsageError("--out and --trace name the same file; give each its own")
    elif a.cmd == "simulate":
        parse_cpus(a.cpus)
        check_output(a.timeline, "--timeline", (".json",))
        check_output(a.gantt, "--gantt", (".png",))
        from experiments.plugins import is_plugin_spec, load_policy
        from sim.simulate import POLICIES

        bad = [p for p in a.policy.split(",") if p not in POLICIES and not is_plugin_spec(p)]
        if bad:
            raise UsageError(f"--policy {a.policy}: {', '.join(bad)} not known; choose from "
                             f"{', '.join(POLICIES)} or name a plug-in partition as "
                             "module:function")
        for p in a.policy.split(","):
            if is_plugin_spec(p):
                load_policy(p)  # a missing module or function is refused before any work
    elif getattr(a, "out", None) and a.cmd in ("reproduce", "whatif", "stability", "study",
                                                "peers"):
        check_output(a.out, "--out", None)


def frame_samples(dims, spacing, image: int, step: float) -> float:
    """An upper estimate of one frame's samples: every pixel's ray crossing the diagonal."""
    diag = math.sqrt(sum(((d - 1) * s) ** 2 for d, s in zip(dims, spacing, strict=True)))
    return image**2 * (diag / (step * min(spacing)) + 1)


def check_samples(a, dims, spacing) -> None:
    """Refuse a frame whose sample estimate is above MAX_SAMPLES, unless --allow-slow."""
    if getattr(a, "allow_slow", False):
        return
    n = frame_samples(dims, spacing, a.image, a.step)
    if n > MAX_SAMPLES:
        raise UsageError(
            f"--step {a.step:g} at --image {a.image} on a {'x'.join(map(str, dims))} volume "
            f"means up to {n:.2g} samples, more than the limit of {MAX_SAMPLES:.0e} (about a "
            "minute of ray casting); raise --step or lower --image, or pass --allow-slow"
        )


# ------------------------------------------------- shared by `sweep` and its Python API
def usable_cores() -> int:
    """CPUs this process may run on: its affinity mask, lowered by a cgroup CPU quota."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    for quota_file, period_file in (("/sys/fs/cgroup/cpu.max", None),
                                    ("/sys/fs/cgroup/cpu/cpu.cfs_quota_us",
                                     "/sys/fs/cgroup/cpu/cpu.cfs_period_us")):
        try:
            parts = Path(quota_file).read_text().split()
            if period_file is not None:
                parts.append(Path(period_file).read_text().strip())
            quota, period = int(parts[0]), int(parts[1])
        except (OSError, ValueError, IndexError):
            continue  # no such cgroup file, or "max": no quota
        if quota > 0 and period > 0:
            n = min(n, max(1, math.ceil(quota / period)))
    return max(1, n)


def check_workers(workers: int | None) -> None:
    """A local cluster's worker count: 1 to the cores this process may use (each worker is
    a process with its own copy of the scene; more than the cores only adds memory)."""
    if workers is None:
        return
    cores = usable_cores()
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= cores:
        raise UsageError(f"--workers {workers}: this process may use {cores} CPU"
                         f"{'s' if cores != 1 else ''}; give 1 to {cores}, or use --scheduler "
                         "for a larger cluster")


def cache_model_bytes(machine, cpus: int) -> int:
    """What ``sim.cache.CacheSystem`` allocates for ``cpus`` CPUs of ``machine``: a tag and
    an LRU word (2 x int64) per line of each CPU's L1 D and L2."""
    lines = machine.l1d.size_bytes // machine.l1d.line_bytes
    lines += machine.l2.size_bytes // machine.l2.line_bytes
    return 16 * int(cpus) * lines


def check_sim_memory(machine, cpus: int, image: int | None, where: str) -> None:
    """Refuse a simulated frame whose cache model (and ``image``'s frame buffers) would not
    fit the memory budget ($PRESENCE_SIM_MAX_BYTES, else half the RAM), before any work."""
    from renderer.budget import ENV_VAR, FRAME_BYTES_PER_PIXEL, default_max_bytes, fmt_bytes

    need = cache_model_bytes(machine, cpus)
    pixels = FRAME_BYTES_PER_PIXEL * int(image) ** 2 if image else 0
    limit = default_max_bytes()
    if need + pixels > limit:
        what = (f"the caches of {cpus} CPU{'s' if cpus != 1 else ''} (L2 "
                f"{machine.l2.size_bytes} bytes each)")
        if pixels:
            what += f" and a {image}x{image} frame"
        raise UsageError(f"{where}: {what} need about {fmt_bytes(need + pixels)}, more than "
                         f"the memory budget of {fmt_bytes(limit)}; lower the L2 size, the "
                         f"CPUs or the image, or raise {ENV_VAR} if the memory is free")
