"""Bus/CPU timing engine: when does each unit of work of one program phase finish?

Each CPU runs an ordered list of work units (segments) for one phase, starting at its own
start time (phases begin at a barrier). A unit is given by its compute cycles (operation
counts x ``Machine.op_cycles``, cache hits included) and the bus transactions it causes:
``mem_reads`` (L2 misses served by memory), ``c2c`` (cache-to-cache transfers, same path and
cost as a memory read: docs/machine.md §5, a dirty line crosses the bus as a data response),
``writebacks`` (dirty victims: address and data slot together) and ``upgrades``
(invalidate-only: address slot).
Every CPU request, write-backs included, holds one of the CPU's ``mshr_per_cpu`` request
slots until it completes (the R10000 interface tracks 4 of the CPU's own requests).  The
blocking requests (reads, transfers, upgrades) come in epochs (``CpuWork.read_epochs``,
``upgrade_epochs``; ``sim.overlap`` derives them): the core issues an epoch, works on for
the unit's ``slack_cycles``, then waits until the epoch's requests are done.  Write-backs do
not block: the write-back buffer takes them.

Three fidelity levels (``LEVELS``), same inputs and outputs:

``"analytic"``
    No events. A unit lasts its compute plus, per epoch, the latency of a read (``L``) or an
    upgrade (an address slot) less the slack, plus one slot for each further read of an
    epoch; a read also waits for the other CPUs' traffic on each bus as an M/D/1 queue at
    its utilisation over the phase (solved for the span where the two agree).  The phase is
    then stretched to the bus bound ``T = max(max_cpu_time, t0 + total bus busy time)`` by
    scaling each CPU's unit finish times in proportion.
``"unit"``
    simpy, one event per unit with bus work: at its first epoch the unit reserves the bus, a
    FIFO single server, for its aggregate demand ``B = max(address busy, data busy, reads x
    L / max_outstanding_reads)``; it ends at ``max(start + its unloaded time + the wait for
    the grant, bus grant + B + memory latency)``.
``"transaction"``
    simpy, events per bus transaction. A read waits for one of the bus's
    ``max_outstanding_reads`` tokens, takes an address slot, waits the memory latency, takes a
    data slot and then frees its token; write-backs take both buses for one slot; upgrades
    take an address slot. A unit's compute is split into ``epochs + 1`` equal chunks with one
    epoch issued after each (write-backs spread over them); the CPU stalls when its MSHRs are
    full and after each epoch's slack until the epoch is done.

The address bus, data bus (capacity-1 FIFO servers with fixed slot lengths) and the token
pool (a capacity-``R`` FIFO resource) are kept as "free-at" times and FIFO queues updated at
the simulated instant of each request; for fixed service times this gives the schedule of
``simpy.Resource`` (tests check it against a literal simpy.Resource model) at a fraction of
the cost. Completions need no events of their own: a request's end is known once its last
slot is reserved, and only a CPU or token that is actually waiting gets a wake-up event, so
a read costs about two events (its issue and its data slot) and a write-back or upgrade one.
Everything is deterministic; events at equal times are ordered by CPU index, then by
insertion.

Package layout: ``common`` (inputs, results and helpers shared by the levels), ``analytic``,
``unit`` and ``transaction`` (one engine per level); this module dispatches between them
(``simulate_phase``) and holds the benchmark (``python -m sim.timing``).

Example
-------
>>> import numpy as np
>>> from machine_models import POWER_CHALLENGE
>>> w = [CpuWork(np.full(10, 100.0), mem_reads=np.full(10, 4))] * 4
>>> r = simulate_phase(POWER_CHALLENGE, w, level="transaction")
>>> bool(r.stall_s.min() > 0), r.bus.n_reads
(True, 160)
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from machine_models.base import Machine

from .analytic import _analytic
from .common import (
    _COUNT_FIELDS,
    C2C,
    LEVELS,
    READ,
    UPGRADE,
    WRITEBACK,
    BusStats,
    CpuWork,
    PhaseResult,
    barrier,
    deviation,
)
from .common import _Consts as _Consts  # re-exported: tests use it
from .transaction import _groups as _groups  # re-exported: tests use it
from .transaction import _transaction
from .unit import _unit

__all__ = [
    "LEVELS",
    "READ",
    "C2C",
    "UPGRADE",
    "WRITEBACK",
    "CpuWork",
    "PhaseResult",
    "BusStats",
    "simulate_phase",
    "barrier",
    "deviation",
    "benchmark_work",
    "main",
]

# doctest.testmod(sim.timing) only collects objects defined in this module: list barrier's
# example (defined in .common) so it is still run.
__test__ = {"barrier": barrier}

_ENGINES = {"analytic": _analytic, "unit": _unit, "transaction": _transaction}


# --------------------------------------------------------------------------- entry point
def _as_work(w: CpuWork | Mapping[str, Any]) -> CpuWork:
    if isinstance(w, CpuWork):
        return w
    if isinstance(w, Mapping):
        unknown = set(w) - {"compute_cycles", *_COUNT_FIELDS}
        if unknown:
            raise ValueError(f"unknown work fields {sorted(unknown)}")
        return CpuWork(**w)
    raise TypeError(f"work entries must be CpuWork or mappings, got {type(w).__name__}")


def simulate_phase(
    machine: Machine,
    work: Sequence[CpuWork | Mapping[str, Any]],
    start_s: float | Sequence[float] | np.ndarray = 0.0,
    level: str = "transaction",
) -> PhaseResult:
    """Time one phase of ``len(work)`` CPUs on ``machine``.

    Parameters
    ----------
    machine : the machine (``len(work) <= machine.n_cpus``).
    work : per CPU, a ``CpuWork`` (or a mapping of its fields) of equal-length arrays.
    start_s : phase start, one value for all CPUs or one per CPU (seconds).
    level : one of ``LEVELS``.

    Returns
    -------
    PhaseResult with per-CPU unit finish times, busy/stall split and bus statistics.

    >>> import numpy as np
    >>> from machine_models import POWER_CHALLENGE as pc
    >>> simulate_phase(pc, [CpuWork(np.array([195.0]))], level="analytic").phase_end_s
    1e-06
    """
    t_wall = time.perf_counter()
    if level not in _ENGINES:
        raise ValueError(f"unknown level {level!r}; choose one of {LEVELS}")
    works = [_as_work(w) for w in work]
    if not works:
        raise ValueError("work must hold at least one CPU")
    if len(works) > machine.n_cpus:
        raise ValueError(f"{len(works)} CPUs of work for a {machine.n_cpus}-CPU machine")
    start = np.broadcast_to(np.asarray(start_s, dtype=np.float64), (len(works),)).copy()
    if not np.all(np.isfinite(start)) or np.any(start < 0):
        raise ValueError("start_s must be finite and >= 0")
    finishes, stats, n_events = _ENGINES[level](machine, works, start)
    ends = np.array([f[-1] if f.size else s for f, s in zip(finishes, start, strict=True)])
    busy = np.array([w.compute_cycles.sum() * machine.cycle_s for w in works])
    return PhaseResult(
        level=level,
        start_s=start,
        finish_s=tuple(finishes),
        end_s=ends,
        busy_s=busy,
        stall_s=np.maximum(ends - start - busy, 0.0),
        bus=stats,
        wall_s=time.perf_counter() - t_wall,
        n_events=n_events,
    )


# --------------------------------------------------------------------------- benchmark
def benchmark_work(
    n_cpus: int = 16, n_units: int = 100_000, tx_per_unit: float = 10.0, seed: int = 1999
) -> list[CpuWork]:
    """A synthetic ray-traversal-like phase: ``n_units`` units over ``n_cpus`` CPUs."""
    rng = np.random.default_rng(seed)
    per = n_units // n_cpus
    out = []
    for _ in range(n_cpus):
        cc = rng.gamma(4.0, 1000.0, per)  # ~4000 cycles: a ray of ~100 samples
        out.append(
            CpuWork(
                cc,
                mem_reads=rng.poisson(0.7 * tx_per_unit, per),
                c2c=rng.poisson(0.05 * tx_per_unit, per),
                writebacks=rng.poisson(0.2 * tx_per_unit, per),
                upgrades=rng.poisson(0.05 * tx_per_unit, per),
            )
        )
    return out


def main() -> None:
    """Print wall time and event rate per level for a 16-CPU, ~1e5-unit, ~1e6-request phase."""
    from machine_models import POWER_CHALLENGE

    works = benchmark_work()
    n_units = sum(w.n_units for w in works)
    n_tx = sum(w.n_transactions for w in works)
    print(f"16-CPU phase: {n_units} units, {n_tx} transactions, machine {POWER_CHALLENGE.name}")
    print(f"{'level':12s} {'wall s':>8s} {'events':>9s} {'events/s':>9s} {'tx/s':>9s}"
          f" {'phase ms':>9s} {'vs tx':>7s} {'data util':>9s}")  # fmt: skip
    results = {lv: simulate_phase(POWER_CHALLENGE, works, level=lv) for lv in LEVELS}
    for level, r in results.items():
        dev = deviation(r, results["transaction"])["phase_time_rel"]
        print(f"{level:12s} {r.wall_s:8.3f} {r.n_events:9d} {r.events_per_s:9.3g} "
              f"{n_tx / r.wall_s:9.3g} {r.phase_time_s * 1e3:9.3f} {dev:+7.2%} "
              f"{r.bus.data_utilization:9.3f}")  # fmt: skip
