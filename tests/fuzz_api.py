"""Seeded fuzzing of plug-in partition returns and of the Python API's arguments.

Run as ``python tests/fuzz_api.py N SEED [REAL]`` (tests/test_api_guards.py does, in a child
process so that its peak RSS is its own).  Each case is one of:

* **plug-in**: a partition function returning something hostile (a wrong count of bounds,
  fractions, NaN, inf, huge or negative values, unsorted bounds, wrong types, ragged or deep
  nesting, numpy arrays of odd dtypes and shapes, or raising, SystemExit included), checked
  by ``PartitionPolicy.blocks`` at random CPU counts over pixels or tile rows;
* **api**: one call of ``api.load_scene``, ``render``, ``trace``, ``simulate`` or
  ``machine`` with one to three keywords set to hostile values (NaN, inf, huge, negative,
  zero, wrong types) or valid ones.

A case must end in an accepted result (a plug-in's blocks are then an exact cover; an API
call's work is reached) or in a ValueError/TypeError raised by this project's code with a
one-line message; anything else, a case over 5 s, or a peak RSS over 1 GB is a failure.  The
first REAL accepted render/simulate calls run for real on 16-24 pixel images; the others stop
where the work would start, so that thousands of cases fit in two minutes.  Prints one JSON
line.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import sys
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]
os.environ.setdefault("PRESENCE_SIM_MAX_BYTES", str(1 << 30))

from fuzz_inputs import Hang, peak_rss_mb, time_limit  # noqa: E402

import experiments.api as api  # noqa: E402
import experiments.paper.scenes  # noqa: E402
import sim.simulate  # noqa: E402
from sim.plugin import PartitionError, as_policy  # noqa: E402

CASE_S = 5.0
NAN, INF = math.nan, math.inf


class Accepted(BaseException):
    """The API call reached its work with every argument accepted (the work is skipped)."""


# ----------------------------------------------------------------------------- values
def hostile_number(rng: random.Random):
    return rng.choice([NAN, INF, -INF, 1e300, -1e300, 10**30, 2**63, 2**64 - 1, -(2**63), -1,
                       -1e9, 0, 0.0, 0.5, 1e-300, -0.0, 3.7, np.float32(NAN), np.int64(-5),
                       np.uint64(2**64 - 1), np.float16(65504)])


def hostile_object(rng: random.Random):
    return rng.choice([None, "x", "", "nan", b"x", [], {}, (), set(), object(), True, False,
                       1 + 2j, [1, 2], (1, 2, 3, 4), {"a": 1}, np.array([1.0, 2.0]),
                       np.zeros((2, 2)), np.array("s"), range(3), print, ...])


def hostile(rng: random.Random):
    return hostile_number(rng) if rng.random() < 0.55 else hostile_object(rng)


def triple(rng: random.Random):
    return rng.choice([(hostile_number(rng), 0, 0), (0, hostile_number(rng), 0), (1, 2),
                       (1, 2, 3, 4), [1, 2, 3], (10.0, 20.0, 30.0), np.array([1, 2, 3]),
                       ("a", "b", "c")])


#: per-keyword valid values (small and cheap), mixed in so that later checks are reached
VALID = {
    "threshold": [5.0, 10.0, 30.0], "view": ["parallel", "perspective"],
    "rotate": [(0.0, 0.0, 0.0), (30.0, 30.0, 0.0)], "adaptive": [True, False],
    "encode_threshold": [None, 5.0], "macrocell": [1, 2, 4], "lod": [None], "image": [16, 20, 24],
    "fit": ["box", "sphere"], "pixel_voxels": [None, 1.0], "classification": ["ramp", "binary"],
    "alpha_max": [0.3, 1.0], "refine_rule": ["pairwise", "mean"], "label": ["x"],
    "dataset": ["hipip", "lobster"],
}
SCENE_KEYS = list(VALID)
#: the kinds of frame a real run may render (the others stop where the work would start)
WARM = [(v, a, c) for v in ("parallel", "perspective") for a in (False, True)
        for c in ("ramp", "binary")]
NAMES = ["hipip", "hipip-low", "hipip-interactive", "lobster", "lobster-low", "f15", "nosuch",
         "", "../etc/passwd", "hipip.raw"]
MACHINE_KEYS = ["n_cpus", "cpu_clock_hz", "mem_latency_ns", "mshr_per_cpu", "bus_clock_hz",
                "l2_size_bytes", "l1d_size_bytes", "l2_assoc", "bus_line_bytes",
                "smt_throughput", "cpu_core", "op_cycles", "sources", "name", "nosuch_field",
                "active_list_entries"]


def value_for(key: str, rng: random.Random):
    r = rng.random()
    if key in VALID and r < 0.35:
        return rng.choice(VALID[key])
    if key in ("rotate",) and r < 0.7:
        return triple(rng)
    return hostile(rng)


# ----------------------------------------------------------------------------- plug-ins
def hostile_return(rng: random.Random, P: int, n: int):
    """Something a partition function might return for P CPUs over n units."""
    good = np.linspace(0, n, P + 1).astype(int)
    kind = rng.randrange(16)
    if kind == 0:
        return good.tolist()  # valid
    if kind == 1:  # wrong count
        return np.linspace(0, n, P + 1 + rng.choice([-1, 1, 2, -P - 1, 1000])).astype(int)[:]
    if kind == 2:  # a bad value at one place
        b = good.astype(object).tolist()
        b[rng.randrange(len(b))] = hostile_number(rng)
        return b
    if kind == 3:  # non-integral
        return (good + rng.choice([0.5, 1e-9, -0.25])).tolist()
    if kind == 4:  # unsorted
        b = good.tolist()
        rng.shuffle(b)
        return b
    if kind == 5:  # a huge last bound, past the pixels and up to past int64
        return [0] + [n // 4] * (P - 1) + [rng.choice([3e8, 1e18, 2**62, 1e300, 2**64 - 1])]
    if kind == 6:  # numpy arrays of odd dtypes
        dt = rng.choice([np.bool_, np.int8, np.uint8, np.int16, np.uint64, np.float16,
                         np.float32, np.complex64, object, "U4", "datetime64[s]", "S2"])
        with np.errstate(all="ignore"), contextlib.suppress(TypeError, ValueError,
                                                            OverflowError):
            return good.astype(dt)
        return good.astype(object)
    if kind == 7:  # odd shapes
        return rng.choice([good.reshape(1, -1), np.array(3), np.zeros((P, 0)),
                           np.zeros((P, 2, 2)), good[None, None]])
    if kind == 8:  # wrong types
        return hostile_object(rng)
    if kind == 9:  # ragged / nested
        return rng.choice([[[0, 1], [2, [3]]] + [[]] * max(P - 2, 0), [[0]] * P,
                           [list(range(n))] + [[[1]]] * (P - 1), [None] * P, [good] * P,
                           [[0.5]] + [[]] * (P - 1), [set(), {}] + [[]] * max(P - 2, 0)])
    if kind == 10:  # deep nesting
        x: object = [0]
        for _ in range(rng.choice([40, 200, 2000])):
            x = [x]
        return [x] * P
    if kind == 11:  # blocks with a hostile value
        blocks = [np.arange(good[k], good[k + 1]) for k in range(P)]
        k = rng.randrange(P)
        blocks[k] = np.append(blocks[k].astype(float), hostile_number(rng))
        return blocks
    if kind == 12:  # valid blocks, interleaved
        return [np.arange(k, n, P) for k in range(P)]
    if kind == 13:  # a generator or a dict
        return rng.choice([(x for x in good), dict(enumerate(good)), iter(good.tolist())])
    if kind == 14:  # blocks overlapping or out of range
        return [np.arange(0, n)] * P if P > 1 else [np.arange(-1, n)]
    raise rng.choice([ZeroDivisionError("x"), SystemExit(0), SystemExit("bye"), GeneratorExit(),
                      RecursionError("deep"), MemoryError(), KeyError("k"), ValueError("")])


def plugin_case(rng: random.Random) -> str:
    P = rng.choice([1, 2, 3, 4, 7, 16, 64])
    n = rng.choice([1, 2, 5, 16, 64, 256, 1024])
    tile_rows = rng.random() < 0.3
    seed = rng.randrange(2**32)

    def part(P_, work):
        return hostile_return(random.Random(seed), P_, work.size)
    pol = as_policy(part, f"fuzz{seed}")
    try:
        blocks = pol.blocks(P, np.ones(n), tile_rows=tile_rows)
    except PartitionError as exc:
        _one_line(exc)
        return "refused"
    allv = np.sort(np.concatenate(blocks)) if blocks else np.zeros(0, int)
    assert len(blocks) == P and np.array_equal(allv, np.arange(n)), "accepted a bad cover"
    return "accepted"


# ----------------------------------------------------------------------------- API calls
class Env:
    """The tiny trace and the switch between real and skipped work."""

    def __init__(self, real: int):
        self.real_left = real
        self.last = ""
        self.scene = api.load_scene("hipip", image=16)
        self.trace = api.trace(self.scene)
        for view, adaptive, classification in WARM if real else ():
            # compile every kernel a real run may use, outside the limit
            sc = api.load_scene("hipip", image=16, view=view, adaptive=adaptive,
                                classification=classification)
            for fidelity in ("unit", "analytic", "transaction", "auto"):
                for combine in ("all-buffers", "touched-rows"):
                    api.simulate(sc, cpus=[1, 2], fidelity=fidelity, combine=combine,
                                 policy=["paper", "stealing"] + (
                                     [] if adaptive else ["interleaved", "shared-buffers"]))
        self._render, self._simulate = experiments.paper.scenes.render_scene, sim.simulate.simulate

    @contextlib.contextmanager
    def work(self, real: bool):
        def skip(*_a, **_k):
            raise Accepted()
        experiments.paper.scenes.render_scene = self._render if real else skip
        sim.simulate.simulate = self._simulate if real else skip
        try:
            yield
        finally:
            experiments.paper.scenes.render_scene, sim.simulate.simulate = self._render, \
                self._simulate


def api_case(rng: random.Random, env: Env) -> str:
    fn = rng.choice(["load_scene", "render", "trace", "simulate", "simulate", "machine"])
    keys = SCENE_KEYS if fn != "machine" else MACHINE_KEYS
    changes = {k: value_for(k, rng) for k in rng.sample(keys, rng.randint(1, 3))}
    env.last = f"{fn} {changes!r}"[:200]
    if fn == "machine":
        name = rng.choice(["power_challenge", "power_challenge", "host", "nosuch", 3, None])
        api.machine(name, **changes)
        return "accepted"
    name = rng.choice(NAMES[:6]) if rng.random() < 0.85 else rng.choice(NAMES[6:] + [3, None])
    if fn == "load_scene":
        api.load_scene(name, **changes)
        return "accepted"
    if rng.random() < 0.4:  # a hostile value in the scene itself, bypassing load_scene
        from dataclasses import replace

        scene = replace(env.scene, **{k: v for k, v in changes.items() if k in VALID})
    else:
        scene = api.load_scene(name, **changes)
    small = isinstance(scene.image, int) and scene.image <= 24 and scene.dataset == "hipip" \
        and all(isinstance(x, str | bool) for x in (scene.view, scene.adaptive,
                                                     scene.classification)) \
        and (scene.view, scene.adaptive, scene.classification) in WARM
    real = small and env.real_left > 0
    kw = {}
    if rng.random() < 0.2:
        kw["allow_slow"] = rng.choice([True, False, "no", None, 1])
    with env.work(real):
        if fn in ("render", "trace"):
            getattr(api, fn)(scene, **kw)
        else:
            sim_kw = {"cpus": rng.choice([2, [1, 2], 4, 10**5, 0, -1, 2.5, [], NAN, "4", [2, 2000],
                                          True, np.int64(3), (1, 3), range(1, 3)])}
            for k, pool in (("policy", ["paper", "interleaved", "stealing", [], "nosuch", 3,
                                        None, ["paper", "shared-buffers"], [lambda P, w: w]]),
                            ("fidelity", ["unit", "analytic", "exact", None, 3]),
                            ("balance", ["fitted", "length", "oracle", None]),
                            ("combine", ["all-buffers", "touched-rows", "none", 0]),
                            ("machine", ["power_challenge", "nosuch", 3, None,
                                         api.machine(bus_clock_hz=25e6)])):
                if rng.random() < 0.35:
                    sim_kw[k] = rng.choice(pool)
            if rng.random() < 0.3:  # a hostile plug-in through the API
                seed = rng.randrange(2**32)
                sim_kw["policy"] = ["paper", lambda P, w, s=seed: hostile_return(
                    random.Random(s), P, w.size)]
            target = env.trace if rng.random() < 0.5 else scene
            if target is env.trace and not real:
                real = env.real_left > 0 and isinstance(sim_kw["cpus"], int) and \
                    0 < sim_kw["cpus"] <= 4
            env.last += f" simulate {sim_kw!r}"[:200] + f" real={real}"
            with env.work(real):
                api.simulate(target, **sim_kw, **kw)
    if real:
        env.real_left -= 1
        return "ran"
    return "accepted"


# ----------------------------------------------------------------------------- driver
def _one_line(exc: BaseException) -> None:
    text = str(exc)
    assert text and "\n" not in text and len(text) < 600, f"message {text[:200]!r}"


def _ours(exc: BaseException) -> bool:
    """Raised by this project's code (its innermost frame in the repository)."""
    frames = traceback.extract_tb(exc.__traceback__)
    return bool(frames) and frames[-1].filename.startswith(str(ROOT)) and \
        "/.venv/" not in frames[-1].filename


def run(n: int, seed: int, real: int) -> dict:
    rng = random.Random(seed)
    env = Env(real)
    stats = {"cases": 0, "plugin": 0, "api": 0, "accepted": 0, "refused": 0, "ran": 0,
             "slowest_s": 0.0, "slow": [], "failures": []}
    devnull = open(os.devnull, "w")  # noqa: SIM115 (open for the whole run)
    for i in range(n):
        kind = "plugin" if i % 2 == 0 else "api"
        t0 = time.perf_counter()
        try:
            with time_limit(CASE_S), contextlib.redirect_stdout(devnull), \
                    contextlib.redirect_stderr(devnull):
                try:
                    outcome = plugin_case(rng) if kind == "plugin" else api_case(rng, env)
                except Accepted:
                    outcome = "accepted"
                except (ValueError, TypeError) as exc:
                    if not _ours(exc):
                        raise
                    _one_line(exc)
                    outcome = "refused"
            stats["ran" if outcome == "ran" else outcome] += 1
            stats[kind] += 1
        except Hang as exc:
            where = traceback.extract_tb(exc.__traceback__)
            tail = " < ".join(f"{Path(w.filename).name}:{w.lineno}" for w in where[-3:][::-1])
            stats["failures"].append(f"case {i} ({kind}): over {CASE_S} s at {tail}"
                                     + (f" ({env.last})" if kind == "api" else ""))
        except BaseException as exc:  # the failure this fuzzer looks for  # noqa: BLE001
            if isinstance(exc, KeyboardInterrupt):
                raise
            where = traceback.extract_tb(exc.__traceback__)[-1:]
            at = f" at {Path(where[0].filename).name}:{where[0].lineno}" if where else ""
            stats["failures"].append(f"case {i} ({kind}): {type(exc).__name__}: "
                                     f"{str(exc)[:200]}{at}")
        stats["cases"] += 1
        took = time.perf_counter() - t0
        if took > 1.0:
            stats["slow"].append(f"case {i} ({kind}): {took:.1f} s")
        stats["slowest_s"] = max(stats["slowest_s"], took)
    stats["max_rss_mb"] = peak_rss_mb()
    return stats


if __name__ == "__main__":
    n, seed = int(sys.argv[1]), int(sys.argv[2])
    real = int(sys.argv[3]) if len(sys.argv) > 3 else 3
    print(json.dumps(run(n, seed, real)))
