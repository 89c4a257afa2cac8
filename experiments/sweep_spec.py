"""A sweep's spec: a TOML grid of simulation points, checked up front, and each point's id.

A spec is a flat TOML file; every key but ``machine`` is an axis, a list of values (a single
value stands for a list of one), and the grid is every combination of them::

    datasets = ["hipip", "brain"]         # data set names or paper scene keys
    cpus = [1, 4, 8, 12, 16]
    policies = ["paper", "interleaved"]
    adaptive = [false]                    # true / false
    bus_factor = [1.0]                    # or bus_clock_hz = [...]: the bus clock
    l2_factor = [1.0]                     # or l2_size_bytes = [...]: the L2 size
    fidelity = ["unit"]
    image = [128]
    view = ["parallel"]
    machine = "power_challenge"           # one machine (a registry name)

Factors multiply the machine's own value; the point stores both the factor and the value it
resolves to, and its id is a hash of the resolved, canonical parameters (so factor 1.0 and
the machine's own value are the same point).  Every error in a spec is one line that names
the key (a ``ValueError``, which the CLI prints with exit status 2).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from experiments.validate import MAX_CPUS, MAX_IMAGE

#: axis -> its spec key(s); the plot's ``--x`` takes these names
AXES = ("scene", "cpus", "policy", "adaptive", "bus", "l2", "fidelity", "image", "view")
SPEC_KEYS = ("datasets", "cpus", "policies", "adaptive", "bus_factor", "bus_clock_hz",
             "l2_factor", "l2_size_bytes", "fidelity", "image", "view", "machine")
DEFAULTS = {"cpus": [1, 4, 8, 12, 16], "policies": ["paper"], "adaptive": [False],
            "fidelity": ["unit"], "image": [256], "view": ["parallel"]}
MAX_POINTS = 100_000


class SpecError(ValueError):
    """A sweep spec that cannot run; the message names the key and what it takes."""


@dataclass(frozen=True)
class Point:
    """One simulation of the grid: a scene on a machine variant with P CPUs and a policy."""

    scene: str
    view: str
    adaptive: bool
    image: int
    cpus: int
    policy: str
    fidelity: str
    machine: str
    bus_factor: float
    bus_clock_hz: float
    l2_factor: float
    l2_size_bytes: int
    machine_digest: str

    def params(self) -> dict:
        """The point's parameters as plain data (what each results line carries)."""
        return dataclasses.asdict(self)

    def canonical(self) -> dict:
        """What the result depends on: the factors are left out, their values kept."""
        p = self.params()
        del p["bus_factor"], p["l2_factor"]
        return p

    @property
    def id(self) -> str:
        return point_id(self.canonical())

    def variant(self) -> str:
        """The id of everything but the CPU count: the points one speedup curve joins."""
        c = self.canonical()
        del c["cpus"]
        return point_id(c)

    def label(self) -> str:
        return (f"{self.scene} {self.policy} P={self.cpus}"
                + (" adaptive" if self.adaptive else "")
                + (f" bus x{self.bus_factor:g}" if self.bus_factor != 1 else "")
                + (f" L2 x{self.l2_factor:g}" if self.l2_factor != 1 else ""))


def point_id(canonical: dict) -> str:
    """A stable id: the first 16 hex digits of the SHA-256 of the sorted-key JSON."""
    text = json.dumps(canonical, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def machine_digest(machine) -> str:
    """A digest of a machine's numbers (not its provenance notes), so that a rerun after the
    calibration changed does not reuse points simulated on the old machine."""
    d = dataclasses.asdict(machine)
    d.pop("sources", None)
    return point_id(d)


def _axis(spec: dict, key: str) -> list:
    v = spec.get(key, DEFAULTS.get(key))
    vals = v if isinstance(v, list) else [v]
    if not vals:
        raise SpecError(f"sweep spec: {key} is an empty list; give at least one value")
    if len(set(map(repr, vals))) != len(vals):
        raise SpecError(f"sweep spec: {key} lists a value twice: {vals!r}")
    return vals


def _check(key: str, vals: list, ok, what: str) -> None:
    bad = [v for v in vals if not ok(v)]
    if bad:
        raise SpecError(f"sweep spec: {key} = {bad[0]!r}: {what}")


def _real(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def parse_spec(spec: dict) -> list[Point]:
    """The points of a parsed spec, in grid order; raises SpecError on any bad key or value."""
    from experiments.scenes import DEFAULT_SCENE, SCENE_KEYS
    from machine_models import MACHINES, get_machine
    from sim.phases import FIDELITIES
    from sim.simulate import POLICIES

    unknown = sorted(set(spec) - set(SPEC_KEYS))
    if unknown:
        raise SpecError(f"sweep spec: unknown key {unknown[0]!r}; the keys are "
                        f"{', '.join(SPEC_KEYS)}")
    if "datasets" not in spec:
        raise SpecError("sweep spec: datasets is missing; list data sets or scene keys, "
                        "e.g. datasets = [\"hipip\", \"brain\"]")
    for a, b in (("bus_factor", "bus_clock_hz"), ("l2_factor", "l2_size_bytes")):
        if a in spec and b in spec:
            raise SpecError(f"sweep spec: give {a} or {b}, not both")
    name = spec.get("machine", "power_challenge")
    if not isinstance(name, str) or name not in MACHINES:
        raise SpecError(f"sweep spec: machine = {name!r}: choose one of {', '.join(MACHINES)}")
    scenes = _axis(spec, "datasets")
    known = {**DEFAULT_SCENE, **{k: k for k in SCENE_KEYS}}
    _check("datasets", scenes, lambda v: isinstance(v, str) and v in known,
           f"not a data set or scene; choose from {', '.join(sorted(known))}")
    scenes = [known[s] for s in scenes]
    if len(set(scenes)) != len(scenes):
        raise SpecError("sweep spec: datasets names one scene twice (a data set name stands "
                        f"for its main scene: {DEFAULT_SCENE})")
    cpus = _axis(spec, "cpus")
    _check("cpus", cpus, lambda v: isinstance(v, int) and not isinstance(v, bool)
           and 1 <= v <= MAX_CPUS, f"CPU counts are integers from 1 to {MAX_CPUS}")
    policies = _axis(spec, "policies")
    _check("policies", policies, lambda v: v in POLICIES, f"choose from {', '.join(POLICIES)}")
    adaptive = _axis(spec, "adaptive")
    _check("adaptive", adaptive, lambda v: isinstance(v, bool), "true or false")
    fidelity = _axis(spec, "fidelity")
    _check("fidelity", fidelity, lambda v: v in FIDELITIES, f"choose from {', '.join(FIDELITIES)}")
    image = _axis(spec, "image")
    _check("image", image, lambda v: isinstance(v, int) and not isinstance(v, bool)
           and 8 <= v <= MAX_IMAGE, f"image sizes are integers from 8 to {MAX_IMAGE}")
    view = _axis(spec, "view")
    _check("view", view, lambda v: v in ("parallel", "perspective"), "parallel or perspective")

    base = get_machine(name)
    buses = _factors(spec, "bus_factor", "bus_clock_hz", base.bus.clock_hz, float)
    l2s = _factors(spec, "l2_factor", "l2_size_bytes", base.l2.size_bytes, int)
    variants = []
    for (bf, hz), (lf, size) in itertools.product(buses, l2s):
        try:
            m = get_machine(name, bus_clock_hz=hz, l2_size_bytes=size)
        except ValueError as exc:
            raise SpecError(f"sweep spec: bus clock {hz:g} Hz with L2 {size} bytes: "
                            f"{exc}") from None
        variants.append((bf, hz, lf, size, machine_digest(m)))
    n = (len(scenes) * len(view) * len(adaptive) * len(image) * len(cpus) * len(policies)
         * len(fidelity) * len(variants))
    if n > MAX_POINTS:
        raise SpecError(f"sweep spec: {n} points, more than {MAX_POINTS}; split the sweep")
    return [Point(sc, vw, ad, im, p, pol, fid, name, bf, hz, lf, size, dg)
            for sc, vw, ad, im, (bf, hz, lf, size, dg), fid, pol, p in itertools.product(
                scenes, view, adaptive, image, variants, fidelity, policies, cpus)]


def _factors(spec, fkey, vkey, base, cast) -> list[tuple[float, float | int]]:
    """(factor, value) pairs of one machine axis, from factors or from values."""
    if vkey in spec:
        vals = _axis(spec, vkey)
        _check(vkey, vals, lambda v: _real(v) and v > 0, "values must be positive numbers")
        if cast is int:
            _check(vkey, vals, lambda v: float(v).is_integer(), "sizes are whole bytes")
        return [(float(v) / base, cast(v)) for v in vals]
    vals = _axis(spec, fkey) if fkey in spec else [1.0]
    _check(fkey, vals, lambda v: _real(v) and 0 < v <= 1e6, "factors must be positive numbers")
    out = []
    for f in vals:
        v = base * f
        if cast is int:
            if not float(v).is_integer():
                raise SpecError(f"sweep spec: {fkey} = {f!r}: {base} x {f!r} is not whole bytes")
            v = int(v)
        out.append((float(f), v))
    return out


def load_spec(path: str | Path) -> list[Point]:
    """Read and check a spec file; every problem is one-line SpecError."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError(f"sweep spec {path}: cannot read it ({exc.strerror or exc})") from None
    try:
        spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"sweep spec {path}: not valid TOML ({exc})") from None
    if any(isinstance(v, dict) for v in spec.values()):
        raise SpecError(f"sweep spec {path}: tables are not taken; write the axes as "
                        "top-level keys (datasets = [...], cpus = [...], ...)")
    try:
        return parse_spec(spec)
    except SpecError as exc:
        raise SpecError(str(exc).replace("sweep spec:", f"sweep spec {path}:", 1)) from None
