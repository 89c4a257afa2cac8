"""Bus/CPU timing engine: when does each unit of work of one program phase finish?

Each CPU runs an ordered list of work units (segments) for one phase, starting at its own
start time (phases begin at a barrier). A unit is given by its compute cycles (operation
counts x ``Machine.op_cycles``, cache hits included) and the bus transactions it causes:
``mem_reads`` (L2 misses served by memory), ``c2c`` (cache-to-cache transfers, same path and
cost as a memory read: facts §5 "treat it as a bus data response"), ``writebacks`` (dirty
victims: address and data slot together) and ``upgrades`` (invalidate-only: address slot).
Every CPU request, write-backs included, holds one of the CPU's ``mshr_per_cpu`` request
slots until it completes (the R10000 interface tracks 4 of the CPU's own requests), and a
unit ends only when its compute and all its requests are done.

Three fidelity levels (``LEVELS``), same inputs and outputs:

``"analytic"``
    No events. A unit lasts ``max(C, c + S/m, C - c + L)`` (compute ``C``, ``c = C/(n+1)``,
    ``S`` its transactions' unloaded latencies, ``L`` their mean, ``m`` MSHRs); the phase is
    then stretched to the bus bound ``T = max(max_cpu_time, t0 + total bus busy time)`` by
    scaling each CPU's unit finish times in proportion.
``"unit"``
    simpy, one event per unit with bus work: at its first miss the unit reserves the bus, a
    FIFO single server, for its aggregate demand ``B = max(address busy, data busy, reads x
    L / max_outstanding_reads)``; it ends at ``max(compute end, unloaded memory time,
    bus grant + B + memory latency)``.
``"transaction"``
    simpy, events per bus transaction. A read waits for one of the bus's
    ``max_outstanding_reads`` tokens, takes an address slot, waits the memory latency, takes a
    data slot and then frees its token; write-backs take both buses for one slot; upgrades
    take an address slot. A unit's compute is split into ``n + 1`` equal chunks with one
    request issued after each; the CPU stalls only when its MSHRs are full and at the unit's
    end until all its requests are done.

The address bus, data bus (capacity-1 FIFO servers with fixed slot lengths) and the token
pool (a capacity-``R`` FIFO resource) are kept as "free-at" times and FIFO queues updated at
the simulated instant of each request; for fixed service times this gives the schedule of
``simpy.Resource`` (tests check it against a literal simpy.Resource model) at a fraction of
the cost. Completions need no events of their own: a request's end is known once its last
slot is reserved, and only a CPU or token that is actually waiting gets a wake-up event, so
a read costs about two events (its issue and its data slot) and a write-back or upgrade one.
Everything is deterministic; events at equal times are ordered by CPU index, then by
insertion.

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
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from heapq import heappop, heappush, nsmallest
from typing import Any

import numpy as np
import simpy
from simpy.core import EmptySchedule

from machine_models.base import Machine

LEVELS = ("analytic", "unit", "transaction")
READ, C2C, UPGRADE, WRITEBACK = 0, 1, 2, 3
_COUNT_FIELDS = ("mem_reads", "c2c", "writebacks", "upgrades")


@dataclass(frozen=True, eq=False)
class CpuWork:
    """One CPU's ordered work units for one phase (arrays of equal length, one per unit)."""

    compute_cycles: np.ndarray
    mem_reads: np.ndarray | None = None
    c2c: np.ndarray | None = None
    writebacks: np.ndarray | None = None
    upgrades: np.ndarray | None = None

    def __post_init__(self) -> None:
        cc = np.ascontiguousarray(self.compute_cycles, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(cc)) or np.any(cc < 0):
            raise ValueError("compute_cycles must be finite and >= 0")
        object.__setattr__(self, "compute_cycles", cc)
        for name in _COUNT_FIELDS:
            v = getattr(self, name)
            if v is None:
                a = np.zeros(cc.size, dtype=np.int64)
            else:
                raw = np.asarray(v).reshape(-1)
                if raw.size and not np.all(np.equal(np.mod(raw, 1), 0)):
                    raise ValueError(f"{name} must hold whole numbers")
                a = np.ascontiguousarray(raw, dtype=np.int64)
            if a.size != cc.size:
                raise ValueError(f"{name} has {a.size} entries, compute_cycles has {cc.size}")
            if np.any(a < 0):
                raise ValueError(f"{name} must be >= 0")
            object.__setattr__(self, name, a)

    @property
    def n_units(self) -> int:
        return int(self.compute_cycles.size)

    @property
    def n_transactions(self) -> int:
        return int(sum(getattr(self, f).sum() for f in _COUNT_FIELDS))


@dataclass(frozen=True)
class BusStats:
    """Bus figures of one phase; ``None`` where a level does not model the quantity.

    Utilizations are busy time over the phase span (earliest start to barrier).
    ``mean_queue_delay_s``: per transaction, time spent waiting for tokens and bus slots
    ('transaction'); per unit, the wait of its aggregate bus block ('unit'); None
    ('analytic'). ``max_outstanding_reads`` and ``mean_read_latency_s`` (issue to end of data
    slot) are measured by 'transaction' only.
    """

    address_busy_s: float
    data_busy_s: float
    address_utilization: float
    data_utilization: float
    n_reads: int
    n_c2c: int
    n_writebacks: int
    n_upgrades: int
    mean_queue_delay_s: float | None
    max_outstanding_reads: int | None
    mean_read_latency_s: float | None

    @property
    def n_transactions(self) -> int:
        return self.n_reads + self.n_c2c + self.n_writebacks + self.n_upgrades


@dataclass(frozen=True, eq=False)
class PhaseResult:
    """Timing of one phase. Times are absolute simulated seconds."""

    level: str
    start_s: np.ndarray  # (P,) phase start per CPU
    finish_s: tuple[np.ndarray, ...]  # per CPU, finish time of each unit
    end_s: np.ndarray  # (P,) last unit's finish (start if no units)
    busy_s: np.ndarray  # (P,) compute time
    stall_s: np.ndarray  # (P,) end - start - busy: waiting for the memory system
    bus: BusStats
    wall_s: float  # wall-clock seconds this engine took
    n_events: int  # simpy events processed (0 for "analytic")

    @property
    def phase_end_s(self) -> float:
        """Barrier time: when the last CPU finishes."""
        return float(self.end_s.max()) if self.end_s.size else 0.0

    @property
    def phase_time_s(self) -> float:
        """Barrier time minus the earliest start."""
        return self.phase_end_s - float(self.start_s.min()) if self.start_s.size else 0.0

    @property
    def events_per_s(self) -> float:
        return self.n_events / self.wall_s if self.wall_s > 0 else float("nan")


def barrier(finish_times: Sequence[Any], default: float = 0.0) -> float:
    """Time at which every CPU has finished: the max over CPUs of their finish times.

    ``finish_times`` holds, per CPU, a scalar end time or an array of unit finish times
    (empty arrays are skipped); ``default`` is returned if nothing remains.

    >>> barrier([np.array([1.0, 2.0]), np.array([]), 1.5])
    2.0
    """
    best = None
    for f in finish_times:
        a = np.asarray(f, dtype=np.float64)
        if a.size:
            v = float(a.max())
            best = v if best is None else max(best, v)
    return default if best is None else best


def deviation(result: PhaseResult, reference: PhaseResult) -> dict[str, float]:
    """How far ``result`` is from ``reference`` (usually the 'transaction' level).

    Returns the relative phase-time error, the largest unit finish-time error (seconds) and
    the wall-time ratio.
    """
    worst = 0.0
    for a, b in zip(result.finish_s, reference.finish_s, strict=True):
        if a.size:
            worst = max(worst, float(np.max(np.abs(a - b))))
    ref_t = reference.phase_time_s
    return {
        "phase_time_rel": (result.phase_time_s - ref_t) / ref_t if ref_t > 0 else 0.0,
        "max_finish_abs_s": worst,
        "wall_ratio": result.wall_s / reference.wall_s if reference.wall_s > 0 else float("nan"),
    }


# --------------------------------------------------------------------------- preparation
@dataclass(frozen=True)
class _Consts:
    cyc: float  # CPU cycle, s
    A: float  # address slot, s
    D: float  # data slot, s
    W: float  # write-back joint slot, s
    lat: float  # memory latency between slots, s
    L: float  # unloaded read: A + lat + D
    R: int  # bus-wide outstanding reads
    m: int  # MSHRs per CPU

    @classmethod
    def of(cls, mc: Machine) -> _Consts:
        A, D = mc.bus.address_slot_s, mc.bus.data_slot_s
        lat = mc.mem_latency_s
        return cls(mc.cycle_s, A, D, max(A, D), lat, A + lat + D, mc.bus.max_outstanding_reads,
                   mc.mshr_per_cpu)  # fmt: skip


def _unit_terms(w: CpuWork, k: _Consts) -> dict[str, np.ndarray]:
    """Per-unit quantities shared by the 'analytic' and 'unit' levels (seconds)."""
    n_mem = w.mem_reads + w.c2c
    n_tx = n_mem + w.writebacks + w.upgrades
    addr = k.A * (n_mem + w.upgrades) + k.W * w.writebacks
    data = k.D * n_mem + k.W * w.writebacks
    tok = n_mem * (k.L / k.R)
    lat_sum = k.L * n_mem + k.W * w.writebacks + k.A * w.upgrades
    comp_s = w.compute_cycles * k.cyc
    has = n_tx > 0
    safe_n = np.where(has, n_tx, 1)
    chunk_s = comp_s / (n_tx + 1)
    mem_alone = np.maximum(chunk_s + lat_sum / k.m, comp_s - chunk_s + lat_sum / safe_n)
    return {
        "has": has,
        "addr": addr,
        "data": data,
        "tok": tok,
        "demand": np.maximum(np.maximum(addr, data), tok),
        "chunk_s": chunk_s,
        "mem_alone": np.where(has, mem_alone, 0.0),
        "tail": np.where(n_mem > 0, k.lat, 0.0),
    }


def _counts(works: Sequence[CpuWork]) -> tuple[int, int, int, int]:
    return tuple(int(sum(getattr(w, f).sum() for w in works)) for f in _COUNT_FIELDS)  # type: ignore[return-value]


def _bus_stats(addr, data, span, counts, qdelay=None, max_out=None, read_lat=None) -> BusStats:
    nr, nc, nw, nu = counts
    util = lambda b: b / span if span > 0 else 0.0  # noqa: E731
    return BusStats(addr, data, util(addr), util(data), nr, nc, nw, nu, qdelay, max_out, read_lat)


# --------------------------------------------------------------------------- analytic
def _analytic(mc: Machine, works: Sequence[CpuWork], start: np.ndarray):
    k = _Consts.of(mc)
    finishes, totals = [], np.zeros(3)
    for w, s in zip(works, start, strict=True):
        t = _unit_terms(w, k)
        dur_cyc = np.where(t["has"], np.maximum(w.compute_cycles, t["mem_alone"] / k.cyc),
                           w.compute_cycles)  # fmt: skip
        finishes.append(s + np.cumsum(dur_cyc) * k.cyc)
        totals += [t["addr"].sum(), t["data"].sum(), t["tok"].sum()]
    ends = np.array([f[-1] if f.size else s for f, s in zip(finishes, start, strict=True)])
    t0 = float(start.min())
    bus_end = t0 + float(totals.max())
    cpu_end = float(ends.max())
    if bus_end > cpu_end:  # bandwidth-bound: stretch every CPU's timeline in proportion
        dur = ends - start
        factor = min((bus_end - s) / d for s, d in zip(start, dur, strict=True) if d > 0)
        finishes = [s + (f - s) * factor for f, s in zip(finishes, start, strict=True)]
        ends = np.array([f[-1] if f.size else s for f, s in zip(finishes, start, strict=True)])
    span = float(ends.max()) - t0
    return finishes, _bus_stats(float(totals[0]), float(totals[1]), span, _counts(works)), 0


# --------------------------------------------------------------------------- simpy helpers
class _Tick(simpy.events.Event):
    """A timeout with a heap priority (CPU-index tie-breaking), a callback and a payload.

    ``delay=None`` creates it unscheduled; ``fire_in(delay)`` schedules it later.
    """

    def __init__(self, env, delay: float | None, prio: int, cb=None, a=None, b=None) -> None:
        # Inlined as simpy's own Timeout.__init__ is, for speed.
        self.env = env
        self.callbacks = [cb] if cb is not None else []
        self._value = None
        self._ok = True
        self.prio, self.a, self.b = prio, a, b
        if delay is not None:
            env.schedule(self, prio, delay)

    def fire_in(self, delay: float) -> None:
        self.env.schedule(self, self.prio, delay)


def _run(env: simpy.Environment) -> int:
    step, n = env.step, 0
    try:
        while True:
            step()
            n += 1
    except EmptySchedule:
        return n


# --------------------------------------------------------------------------- unit level
class _AggregateBus:
    """FIFO single server for whole units' bus demand."""

    def __init__(self) -> None:
        self.free = 0.0
        self.wait_sum = 0.0
        self.n = 0

    def reserve(self, now: float, demand: float) -> float:
        g = self.free if self.free > now else now
        self.free = g + demand
        self.wait_sum += g - now
        self.n += 1
        return g


def _unit_cpu(env, prio, bus, k, start, cc, t, out):
    """One CPU at the 'unit' level: one event per unit that uses the bus."""
    has, demand, chunk, alone, tail = t
    t_anchor, c_anchor, cum, now_t = start, 0.0, 0.0, start
    for u in range(len(cc)):
        cum += cc[u]
        t_comp = t_anchor + (cum - c_anchor) * k.cyc
        if has[u]:
            e = now_t + chunk[u]
            if e > env.now:
                yield _Tick(env, e - env.now, prio)
            g = bus.reserve(env.now, demand[u])
            end = max(t_comp, now_t + alone[u], g + demand[u] + tail[u])
            if end > t_comp:
                t_anchor, c_anchor = end, cum
        else:
            end = t_comp
        out[u] = now_t = end


def _unit(mc: Machine, works: Sequence[CpuWork], start: np.ndarray):
    k = _Consts.of(mc)
    env, bus = simpy.Environment(), _AggregateBus()
    outs, totals = [], np.zeros(2)
    for p, (w, s) in enumerate(zip(works, start, strict=True)):
        t = _unit_terms(w, k)
        totals += [t["addr"].sum(), t["data"].sum()]
        terms = [t[x].tolist() for x in ("has", "demand", "chunk_s", "mem_alone", "tail")]
        out = [0.0] * w.n_units
        outs.append(out)
        env.process(_unit_cpu(env, 2 + p, bus, k, float(s), w.compute_cycles.tolist(), terms, out))
    n_events = _run(env)
    finishes = [np.array(o, dtype=np.float64) for o in outs]
    ends = np.array([f[-1] if f.size else s for f, s in zip(finishes, start, strict=True)])
    span = float(ends.max()) - float(start.min())
    q = bus.wait_sum / bus.n if bus.n else 0.0
    return (
        finishes,
        _bus_stats(float(totals[0]), float(totals[1]), span, _counts(works), q),
        n_events,
    )


# --------------------------------------------------------------------------- transaction level
class _Cpu:
    """A CPU's request slots (MSHRs), tracked lazily.

    A request's completion time becomes known when its last bus slot is reserved: at issue
    for write-backs and upgrades, at the data slot for reads. ``known`` is a heap of those
    times, ``unknown`` counts reads not yet given a data slot. A blocked CPU sleeps until the
    earliest instant its condition (``outstanding <= limit``) is certain to hold, and is woken
    earlier if a newly known completion brings that instant forward; no completion needs an
    event of its own.
    """

    __slots__ = ("env", "prio", "unknown", "known", "limit", "wait_ev", "wait_at")

    def __init__(self, env: simpy.Environment, prio: int) -> None:
        self.env, self.prio, self.unknown, self.known = env, prio, 0, []
        self.limit, self.wait_ev, self.wait_at = -1, None, None

    def outstanding(self, now: float) -> int:
        known = self.known
        while known and known[0] <= now:
            heappop(known)
        return self.unknown + len(known)

    def _ready_at(self) -> float | None:
        """Earliest time with ``outstanding <= limit`` given what is known now (None: wait)."""
        q = self.limit - self.unknown
        if q < 0:
            return None
        n_done = len(self.known) - q
        return self.env.now if n_done <= 0 else nsmallest(n_done, self.known)[-1]

    def block(self, limit: int) -> simpy.events.Event:
        self.limit = limit
        self.wait_ev = ev = _Tick(self.env, None, self.prio)
        self.wait_at = t = self._ready_at()
        if t is not None:
            ev.fire_in(t - self.env.now)
        return ev

    def resumed(self) -> None:
        self.wait_ev = self.wait_at = None

    def completion_known(self, t_end: float) -> None:
        """A read of this CPU got its data slot, ending at ``t_end``."""
        self.unknown -= 1
        heappush(self.known, t_end)
        if self.wait_ev is None:
            return
        t = self._ready_at()
        if t is None or (self.wait_at is not None and t >= self.wait_at):
            return
        if self.wait_at is None:
            self.wait_ev.fire_in(t - self.env.now)
        else:  # bring the wake-up forward: move the sleeper to a new, earlier event
            new = _Tick(self.env, t - self.env.now, self.prio)
            new.callbacks, self.wait_ev.callbacks = self.wait_ev.callbacks, []
            self.wait_ev = new
        self.wait_at = t


class _SplitBus:
    """Address bus, data bus and read tokens of a split-transaction bus.

    Buses are "free-at" times (FIFO, fixed slots, reserved at the instant of the request).
    Tokens are held from request to the end of the data slot; like MSHRs, releases are
    tracked lazily: ``tok_known`` holds known release times (increasing, since data slots are
    FIFO), a request that finds all ``R`` tokens taken claims the earliest known release, or
    queues until a release becomes known.
    """

    def __init__(self, env: simpy.Environment, k: _Consts) -> None:
        self.env, self.k = env, k
        self.addr_free = self.data_free = 0.0
        self.tok_known: deque = deque()
        self.tok_unknown = self.tok_claimed = 0
        self.tok_waiters: deque = deque()
        self.max_out = 0
        self.qdelay = self.read_lat = 0.0
        self.addr_busy = self.data_busy = 0.0

    def issue(self, cpu: _Cpu, kind: int, now: float) -> None:
        k = self.k
        if kind <= C2C:
            cpu.unknown += 1
            self._want_token(cpu, now)
            return
        if kind == WRITEBACK:  # address and data bus together for one slot
            s = max(now, self.addr_free, self.data_free)
            self.addr_free = self.data_free = e = s + k.W
            self.addr_busy += k.W
            self.data_busy += k.W
        else:  # UPGRADE: address bus only
            s = self.addr_free if self.addr_free > now else now
            self.addr_free = e = s + k.A
            self.addr_busy += k.A
        self.qdelay += s - now
        heappush(cpu.known, e)

    def _want_token(self, cpu: _Cpu, now: float) -> None:
        known = self.tok_known
        while known and known[0] <= now:
            known.popleft()
        held = self.tok_unknown + len(known) + self.tok_claimed
        if held < self.k.R:
            self.tok_unknown += 1
            if held + 1 > self.max_out:
                self.max_out = held + 1
            self._address(cpu, now, now)
        elif known:
            self.tok_claimed += 1
            _Tick(self.env, known.popleft() - now, cpu.prio, self._got_token, cpu, now)
        else:
            self.tok_waiters.append((cpu, now))

    def _got_token(self, ev: _Tick) -> None:
        self.tok_claimed -= 1
        self.tok_unknown += 1
        self._address(ev.a, ev.b, self.env.now)

    def _address(self, cpu: _Cpu, t_req: float, now: float) -> None:
        k = self.k
        s = self.addr_free if self.addr_free > now else now
        self.addr_free = s + k.A
        self.addr_busy += k.A
        self.qdelay += s - t_req
        _Tick(self.env, s + k.A + k.lat - now, cpu.prio, self._data, cpu, t_req)

    def _data(self, ev: _Tick) -> None:
        k, now, cpu = self.k, self.env.now, ev.a
        s = self.data_free if self.data_free > now else now
        self.data_free = e = s + k.D
        self.data_busy += k.D
        self.qdelay += s - now
        self.read_lat += e - ev.b
        self.tok_unknown -= 1
        if self.tok_waiters:  # hand the token straight to the first waiter
            nxt, t_req = self.tok_waiters.popleft()
            self.tok_claimed += 1
            _Tick(self.env, e - now, nxt.prio, self._got_token, nxt, t_req)
        else:
            self.tok_known.append(e)
        cpu.completion_known(e)


@lru_cache(maxsize=4096)
def _interleave(nr: int, nc: int, nu: int, nw: int) -> tuple[int, ...]:
    """Kinds of a unit's requests, each kind spread evenly over the unit (ties by kind)."""
    counts = ((READ, nr), (C2C, nc), (UPGRADE, nu), (WRITEBACK, nw))
    present = [(kd, n) for kd, n in counts if n]
    if len(present) == 1:
        return (present[0][0],) * present[0][1]
    keys = sorted(((2 * j + 1) / (2 * n), kd) for kd, n in present for j in range(n))
    return tuple(kd for _, kd in keys)


def _tx_cpu(env, cpu: _Cpu, bus: _SplitBus, k: _Consts, start: float, w, out):
    """One CPU at the 'transaction' level: compute chunks, one request after each."""
    cc, nr, nc, nu, nw = w
    m1, cyc, prio, known, issue = k.m - 1, k.cyc, cpu.prio, cpu.known, bus.issue
    t_anchor, c_anchor, cum = start, 0.0, 0.0
    for u in range(len(cc)):
        c = cc[u]
        n = nr[u] + nc[u] + nu[u] + nw[u]
        if n == 0:
            cum += c
            out[u] = t_anchor + (cum - c_anchor) * cyc
            continue
        chunk = c / (n + 1)
        for j, kind in enumerate(_interleave(nr[u], nc[u], nu[u], nw[u]), 1):
            x = cum + j * chunk
            t = t_anchor + (x - c_anchor) * cyc
            now = env.now
            if t > now:
                yield _Tick(env, t - now, prio)
                now = env.now
            while known and known[0] <= now:
                heappop(known)
            if cpu.unknown + len(known) > m1:  # MSHRs full: stall
                yield cpu.block(m1)
                cpu.resumed()
                now = env.now
                t_anchor, c_anchor = now, x
            issue(cpu, kind, now)
        cum += c
        t = t_anchor + (cum - c_anchor) * cyc
        if t > env.now:
            yield _Tick(env, t - env.now, prio)
        if cpu.outstanding(env.now):  # the unit ends when all its requests are done
            yield cpu.block(0)
            cpu.resumed()
            t_anchor, c_anchor, t = env.now, cum, env.now
        out[u] = t


def _transaction(mc: Machine, works: Sequence[CpuWork], start: np.ndarray):
    k = _Consts.of(mc)
    env = simpy.Environment()
    bus = _SplitBus(env, k)
    outs = []
    for p, (w, s) in enumerate(zip(works, start, strict=True)):
        cols = [getattr(w, f).tolist() for f in ("compute_cycles", "mem_reads", "c2c")]
        cols += [w.upgrades.tolist(), w.writebacks.tolist()]
        out = [0.0] * w.n_units
        outs.append(out)
        env.process(_tx_cpu(env, _Cpu(env, 2 + p), bus, k, float(s), cols, out))
    n_events = _run(env)
    finishes = [np.array(o, dtype=np.float64) for o in outs]
    ends = np.array([f[-1] if f.size else s for f, s in zip(finishes, start, strict=True)])
    span = float(ends.max()) - float(start.min())
    counts = _counts(works)
    n_tx, n_rd = sum(counts), counts[0] + counts[1]
    stats = _bus_stats(bus.addr_busy, bus.data_busy, span, counts,
                       bus.qdelay / n_tx if n_tx else 0.0, bus.max_out,
                       bus.read_lat / n_rd if n_rd else None)  # fmt: skip
    return finishes, stats, n_events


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


if __name__ == "__main__":
    main()
