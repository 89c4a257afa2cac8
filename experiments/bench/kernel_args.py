"""The kernels' calling convention measured: positional scalars against one per-view structure.

``python -m experiments.bench.kernel_args --base REV`` loads the renderer's kernel modules
as they were at git revision ``REV`` (a copy in a temporary folder, imported as a package
of another name) beside this tree's, and times the same call both ways in one process:
the traversal kernel (``cast_rays``) on a frame's presence-bounded pixels and the
projection (``project``) of the frame's boundary cells, on one core, in interleaved
rounds (the order alternates each round, so drift hits both alike): the ratio of the
medians of ``--repeat`` rounds, and of the fastest rounds.  It also checks that both give
the same buffers, image and counts bit for bit.  Nothing is asserted on time: the numbers
are printed.
"""

from __future__ import annotations

import argparse
import importlib
import io
import json
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

from experiments.paper import scenes
from renderer import datasets
from renderer.projection import project
from renderer.render import RayCaster, camera_for
from renderer.traversal import cast_rays

BASE_PACKAGE = "renderer_base"
SCENES = ("head", "brain")


def load_base(rev: str, repo: Path) -> tuple:
    """The (kernel, projection) modules of ``renderer/`` at git revision ``rev``."""
    blob = subprocess.run(["git", "-C", str(repo), "archive", rev, "renderer"],
                          capture_output=True, check=False)
    if blob.returncode != 0:
        raise ValueError(f"cannot read renderer/ at revision {rev!r}: "
                         f"{blob.stderr.decode().strip()}; give a commit of this repository")
    root = Path(tempfile.mkdtemp(prefix="kernel_args_"))
    with tarfile.open(fileobj=io.BytesIO(blob.stdout)) as tar:
        tar.extractall(root, filter="data")
    (root / "renderer").rename(root / BASE_PACKAGE)
    sys.path.insert(0, str(root))
    return (importlib.import_module(f"{BASE_PACKAGE}.kernel"),
            importlib.import_module(f"{BASE_PACKAGE}.projection"))


def _positional(kernel, c: RayCaster, pixels, zn, zf, rgb, stats, out):
    """The kernel called with every per-view value as its own argument."""
    k = c._vscale if c.vol is c._compact else 1.0
    return kernel(pixels, c.n, c.frame, zn, zf, True, np.ascontiguousarray(c.vol),
                  np.ascontiguousarray(c.grad), c.shading, c.lut, c.v0 * k, c.lscale / k,
                  c.thr * k, c.dz, c.z_near, c.ert, c.light, c.phong, c.spacing, rgb, stats, out)


def _interleaved(a, b, repeat: int) -> tuple[list[float], list[float]]:
    ta, tb = [], []
    for r in range(repeat):
        for name in ("ab" if r % 2 == 0 else "ba"):
            fn, times = (a, ta) if name == "a" else (b, tb)
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
    return ta, tb


def _row(what: str, t_old: list[float], t_new: list[float], same: bool) -> dict:
    mo, mn = statistics.median(t_old), statistics.median(t_new)
    spread = (max(t_old) - min(t_old)) / mo
    # on a shared machine the fastest round is the one least disturbed: its ratio beside
    return {"kernel": what, "old_ms": mo * 1e3, "new_ms": mn * 1e3, "ratio": mn / mo,
            "ratio_fastest": min(t_new) / min(t_old), "old_spread": spread, "identical": same}


def measure(scene_key: str, view: str, base, repeat: int = 9) -> list[dict]:
    """Old and new calls of the traversal kernel and of the projection on one frame."""
    base_kernel, base_projection = base
    sc = scenes.paper_scene(scene_key, view=view)
    vol = datasets.load_dataset(sc.dataset)
    s = sc.settings()
    tf = sc.transfer_function(vol)
    camera = camera_for(vol, s)
    frame = scenes.render_scene(sc, trace=False)
    enc = frame.encoding
    rows = []
    results = {}

    def proj(mod, key):
        results[key] = mod.project(camera, enc, s.template)

    proj(base_projection, "old")
    proj(sys.modules[project.__module__], "new")
    t_old, t_new = _interleaved(lambda: proj(base_projection, "old"),
                                lambda: proj(sys.modules[project.__module__], "new"), repeat)
    same = all(np.array_equal(a, b) for a, b in zip(results["old"], results["new"], strict=True))
    rows.append(_row("project", t_old, t_new, same))

    zn, zf, _ = results["new"]
    c = RayCaster(vol, tf, camera, s)
    n = camera.image
    pixels = np.flatnonzero(zf.ravel() >= zn.ravel()).astype(np.int64)
    zr, fr = zn.ravel(), zf.ravel()
    bufs = {k: (np.zeros((n * n, 3)), np.zeros((n * n, 4), np.int64),
                np.zeros((n * n, 3), np.float32)) for k in ("old", "new")}
    counts = {}

    def old():
        rgb, st, out = bufs["old"]
        counts["old"] = _positional(base_kernel.cast_rays, c, pixels, zr, fr, rgb, st, out)

    def new():
        rgb, st, out = bufs["new"]
        counts["new"] = cast_rays(pixels, zr, fr, True, c.view(), rgb, st, out)

    old()
    new()
    t_old, t_new = _interleaved(old, new, repeat)
    same = counts["old"] == counts["new"] and all(
        np.array_equal(a, b) for a, b in zip(bufs["old"], bufs["new"], strict=True))
    rows.append(_row("cast_rays", t_old, t_new, same))
    for r in rows:
        r.update(scene=scene_key, view=view, image=n)
    return rows


def format_rows(rows: list[dict]) -> str:
    lines = [f"{'scene':<7}{'view':<13}{'kernel':<11}{'old ms':>9}{'new ms':>9}{'new/old':>9}"
             f"{'fastest':>9}{'spread':>8}  identical"]
    for r in rows:
        lines.append(f"{r['scene']:<7}{r['view']:<13}{r['kernel']:<11}{r['old_ms']:>9.2f}"
                     f"{r['new_ms']:>9.2f}{r['ratio']:>9.3f}{r['ratio_fastest']:>9.3f}"
                     f"{r['old_spread']:>8.1%}  "
                     f"{r['identical']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench.kernel_args",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--base", required=True, help="git revision of the positional kernels")
    p.add_argument("--repeat", type=int, default=9, help="interleaved rounds (median)")
    p.add_argument("--views", default="parallel,perspective")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    base = load_base(a.base, Path(__file__).resolve().parents[2])
    rows = [r for key in SCENES for view in a.views.split(",")
            for r in measure(key, view, base, a.repeat)]
    print(json.dumps(rows) if a.json else format_rows(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
