"""Per-CPU L1/L2 caches kept coherent by MESI snooping, for the trace-driven Power Challenge model.

Each CPU has a private L1 data cache and a private unified L2 that includes it; both are
set-associative with true LRU, write-back and write-allocate. The bus sees only L2 traffic.
A directory (L2 line -> bitmask of the CPUs holding it) stands in for the duplicate bus tags, so
a private hit costs O(assoc) and only a coherence event visits the sharers. A line's mask is
W = ceil(n_cpus / 64) int64 words (CPU c is bit c % 64 of word c // 64), fixed at construction;
W = 1 up to 64 CPUs. The directory is a two-level table over the simulated physical address
space (< 2**40, as on the R10000): one top entry per 4096 L2 lines points into a pool of mask
chunks allocated on first touch, so memory follows the touched address range (8 * W bytes per L2
line of it). ``contents()`` and ``directory()`` expose the state for checks;
``python -m sim.cache`` prints the kernel's speed (``sim.cache_bench``).

Rules (``sim.cache_reference.ReferenceCache`` is a slow, plain-Python twin used by the tests):

- L1 line states: SHARED (read-only), CLEAN_EXCL (writable, same data as L2), DIRTY_EXCL (newer
  than L2). They mirror the L2 line's permission. L2 states are the R10000 I/S/CE/DE (MESI).
- LRU: an L1 line is refreshed on every access to it; an L2 line only when L1 misses (the L2
  never sees L1 hits). A fill takes an invalid way first, else the least recently used way.
- Read miss in L2: another CPU's DIRTY_EXCL copy -> C2C, both SHARED (memory updated, not counted
  as a write-back; the owner's INTERVENTIONS grows); otherwise MEM_READ, SHARED if anyone else
  holds it (a CLEAN_EXCL holder drops to SHARED), else CLEAN_EXCL.
- Write: a miss invalidates every other copy (C2C if one was dirty, else MEM_READ); a hit on a
  SHARED L2 line is UPGRADE (bus invalidate, no data), also when the L1 hits. The writer ends
  DIRTY_EXCL. Each CPU losing a line counts one INVALIDATIONS_RECEIVED.
- Eviction of an L2 line first removes its L1 sub-lines (inclusion). Dirty L1 data is merged into
  the L2 victim (one L1_WRITEBACK per dirty sub-line), then one WRITEBACK if the L2 line is dirty.
  Snoop-induced L1 merges (downgrade or invalidation by another CPU) are part of the bus
  transaction and are not counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import llvmlite.binding as llvm
import numba as nb
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.core.options import DefaultOptions
from numba.extending import intrinsic, overload

# Outcome codes of ``CacheSystem.access``; they are also the first columns of ``counts``.
L1_HIT, L2_HIT, MEM_READ, C2C, UPGRADE = 0, 1, 2, 3, 4
# Further per-CPU counters.
WRITEBACK, L1_WRITEBACK, INVALIDATIONS_RECEIVED, INTERVENTIONS = 5, 6, 7, 8
N_COUNTS = 9
COUNT_NAMES = tuple(
    "L1_HIT L2_HIT MEM_READ C2C UPGRADE WRITEBACK L1_WRITEBACK INVALIDATIONS_RECEIVED "
    "INTERVENTIONS".split()
)
# Line states (R10000 names for Invalid / Shared / Exclusive / Modified).
INVALID, SHARED, CLEAN_EXCL, DIRTY_EXCL = 0, 1, 2, 3
MAX_CPUS = 1024  # a sanity bound: the directory keeps ceil(n_cpus / 64) int64 words per line
ADDRESS_BITS = 40  # R10000 physical addresses; bounds the directory's top array
_CB = 12  # a directory chunk covers 2**_CB L2 lines
_CMASK = (1 << _CB) - 1


@dataclass(frozen=True)
class CacheLevel:
    """Geometry of one cache level; all three numbers must be powers of two."""

    size_bytes: int
    assoc: int
    line_bytes: int

    def __post_init__(self) -> None:
        for name in ("size_bytes", "assoc", "line_bytes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v <= 0 or v & (v - 1):
                raise ValueError(f"CacheLevel.{name}={v!r}: use a positive power of two")
        if self.size_bytes < self.assoc * self.line_bytes:
            raise ValueError(
                f"CacheLevel.size_bytes={self.size_bytes} < assoc*line_bytes="
                f"{self.assoc * self.line_bytes}: raise size_bytes or lower assoc/line_bytes"
            )

    @property
    def n_sets(self) -> int:
        return self.size_bytes // (self.assoc * self.line_bytes)

    @property
    def n_lines(self) -> int:
        return self.size_bytes // self.line_bytes


POWER_CHALLENGE_L1 = CacheLevel(32 * 1024, 2, 32)
POWER_CHALLENGE_L2 = CacheLevel(2 * 1024 * 1024, 2, 128)


# ---------------------------------------------------------------- numba kernel
# Layout: a level is one int64 array of entries (cpu, set, way); entry e holds the tag-and-state
# word a[2e] = line * 4 + state (-1 when invalid) and the LRU stamp a[2e + 1], so a 2-way set is
# 32 contiguous bytes. Directory: word k of line l's mask is pool[_dslot(top, l, W) + k]. W is
# _words(g): ``g`` gets an 8th entry only beyond 64 CPUs, so the one-word kernels are compiled with
# W = 1 as a constant and keep the speed of a plain one-mask directory; W > 1 compiles separately.
# The kernel allocates nothing, so it runs without NRT (numba's private "_nrt" option): array
# arguments then cost no atomic reference counting per helper call, which otherwise took most of
# the time. Small helpers are inlined by numba; the coherence ones are left to LLVM (faster build).
_JIT = {"cache": True, **({"_nrt": False} if hasattr(DefaultOptions, "_nrt") else {})}
_INL = {**_JIT, "inline": "always"}
_AHEAD = 16  # prefetch the sets and directory slot of the access this far ahead


@intrinsic
def _prefetch(typingctx, arr, idx):
    """Software prefetch of ``arr[idx]`` (for write): random traces miss the host caches."""

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, sig.args[0], ary, [args[1]])
        i32 = ir.IntType(32)
        if llvm.llvm_version_info[0] >= 15:  # opaque pointers
            pty, name = ptr.type, "llvm.prefetch.p0"
        else:
            pty, name = ir.IntType(8).as_pointer(), "llvm.prefetch.p0i8"
            ptr = builder.bitcast(ptr, pty)
        fnty = ir.FunctionType(ir.VoidType(), [pty, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, name)
        builder.call(fn, [ptr, i32(1), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.void(arr, idx), codegen


@intrinsic
def _ctz(typingctx, x):
    """Index of the lowest set bit of a non-zero int64 (walks sharer masks bit by bit)."""

    def codegen(context, builder, sig, args):
        return builder.cttz(args[0], ir.IntType(1)(1))

    return types.int64(types.int64), codegen


@nb.njit(**_INL)
def _find(a, base, assoc, tag):
    if assoc == 2:  # the Power Challenge case, written without a data-dependent loop
        hit0, hit1 = a[2 * base] >> 2 == tag, a[2 * base + 2] >> 2 == tag
        return base if hit0 else (base + 1 if hit1 else -1)
    for e in range(base, base + assoc):
        if a[2 * e] >> 2 == tag:
            return e
    return -1


@nb.njit(**_INL)
def _victim(a, base, assoc):
    """Least recently used way; invalid ways carry stamp -1, so they are taken first."""
    if assoc == 2:
        return base + np.int64(a[2 * base + 3] < a[2 * base + 1])
    best = base
    for e in range(base + 1, base + assoc):
        if a[2 * e + 1] < a[2 * best + 1]:
            best = e
    return best


@nb.njit(**_INL)
def _drop(a, e):
    a[2 * e] = -1
    a[2 * e + 1] = -1


@nb.njit(**_INL)
def _set_state(a, e, state):
    a[2 * e] = (a[2 * e] & ~3) | state


def _words(g):
    """Directory words per L2 line: ``g[7]``; a 7-entry ``g`` (<= 64 CPUs) compiles to 1."""


@overload(_words, inline="always")
def _words_impl(g):
    return (lambda g: g[7]) if g.count > 7 else (lambda g: 1)


@nb.njit(**_INL)
def _dslot(top, l2a, nw):
    """Pool index of the first of the ``nw`` mask words of L2 line ``l2a``; its chunk must exist
    (lines in some L2 do)."""
    return (top[l2a >> _CB] * (_CMASK + 1) + (l2a & _CMASK)) * nw


@nb.njit(**_JIT)
def _l1_subs(c, l2a, state, a1, g):
    """Set every L1 sub-line of ``l2a`` held by CPU ``c`` to ``state`` (INVALID drops it).

    Returns how many of them were dirty before.
    """
    rsh, sets1, as1 = g[0], g[1], g[2]
    dirty = 0
    for k in range(1 << rsh):
        l1a = (l2a << rsh) + k
        e = _find(a1, (c * sets1 + (l1a & (sets1 - 1))) * as1, as1, l1a)
        if e >= 0:
            if a1[2 * e] & 3 == DIRTY_EXCL:
                dirty += 1
            if state == INVALID:
                _drop(a1, e)
            else:
                _set_state(a1, e, state)
    return dirty


@nb.njit(**_INL)  # inlined by numba, so that the one-word _snoop compiles as it did before
def _walk(m, q0, l2a, write, a1, a2, counts, g):
    """Apply a bus request for ``l2a`` to CPU ``q0 + i`` for every set bit ``i`` of ``m``.

    Returns 0 if ``m`` is empty, 1 if those CPUs held the line clean, 2 if one held it dirty.
    """
    sets2, as2 = g[3], g[4]
    found = np.int64(m != 0)
    while m != 0:
        q = q0 + _ctz(m)
        m &= m - 1
        e = _find(a2, (q * sets2 + (l2a & (sets2 - 1))) * as2, as2, l2a)
        st = a2[2 * e] & 3
        if st == DIRTY_EXCL:
            found = 2
            counts[q, INTERVENTIONS] += 1
        if write:
            _drop(a2, e)
            _l1_subs(q, l2a, INVALID, a1, g)
            counts[q, INVALIDATIONS_RECEIVED] += 1
        elif st != SHARED:
            _set_state(a2, e, SHARED)
            _l1_subs(q, l2a, SHARED, a1, g)
    return found


@nb.njit(**_JIT)
def _snoop(c, l2a, slot, write, a1, a2, pool, counts, g):
    """Apply CPU ``c``'s bus request for ``l2a`` to every other holder and record ``c``.

    Returns 0 if nobody else held the line, 1 if others held it clean, 2 if one held it dirty.
    """
    nw = _words(g)
    if nw == 1:  # decided at compile time: the plain one-mask walk
        bit = np.int64(1) << c
        found = _walk(pool[slot] & ~bit, 0, l2a, write, a1, a2, counts, g)
        pool[slot] = bit if write else pool[slot] | bit
        return found
    cw, bit = c >> 6, np.int64(1) << (c & 63)  # c's word and bit
    found = 0
    for k in range(nw):
        m = pool[slot + k] & ~(bit if k == cw else 0)
        found = max(found, _walk(m, k << 6, l2a, write, a1, a2, counts, g))
        if write:
            pool[slot + k] = bit if k == cw else 0
    if not write:
        pool[slot + cw] |= bit
    return found


@nb.njit(**_JIT)
def _upgrade(c, l2a, a1, a2, top, pool, counts, g):
    """Write hit on a SHARED line: invalidate the other copies; own L1 sub-lines turn writable."""
    _snoop(c, l2a, _dslot(top, l2a, _words(g)), True, a1, a2, pool, counts, g)
    _l1_subs(c, l2a, CLEAN_EXCL, a1, g)
    return UPGRADE


@nb.njit(**_JIT)
def _evict_l2(c, e, a1, a2, top, pool, counts, g):
    v = a2[2 * e]
    if v < 0:
        return
    counts[c, L1_WRITEBACK] += _l1_subs(c, v >> 2, INVALID, a1, g)
    if v & 3 == DIRTY_EXCL:
        counts[c, WRITEBACK] += 1
    nw = _words(g)
    pool[_dslot(top, v >> 2, nw) + (c >> 6 if nw > 1 else 0)] &= ~(np.int64(1) << (c & 63))
    _drop(a2, e)


@nb.njit(**_JIT)
def _run(cpus, addrs, writes, out, start, a1, a2, top, pool, nchunk, counts, g, clk):
    """Process accesses from ``start`` on; ``g`` = geometry tuple.

    Returns (accesses done, LRU clock, chunks used); it stops early when the pool is full.
    """
    rsh, sets1, as1, sets2, as2, sh1, nw = g[0], g[1], g[2], g[3], g[4], g[6], _words(g)
    for n in range(start, cpus.shape[0]):
        m = n + _AHEAD
        if m < cpus.shape[0]:
            cm, l1m = np.int64(cpus[m]), addrs[m] >> sh1
            bm = (cm * sets1 + (l1m & (sets1 - 1))) * as1
            if _find(a1, bm, as1, l1m) < 0:  # likely an L1 miss: fetch what it will need
                l2m = l1m >> rsh
                bm = (cm * sets2 + (l2m & (sets2 - 1))) * as2
                _prefetch(a2, 2 * bm)
                if top[l2m >> _CB] >= 0:
                    _prefetch(pool, _dslot(top, l2m, nw))
                    if nw > 1:  # a mask may straddle two host cache lines
                        _prefetch(pool, _dslot(top, l2m, nw) + nw - 1)
        m = n + _AHEAD // 2  # second stage, on the set prefetched above: the victim's directory
        if m < cpus.shape[0]:
            cm, l1m = np.int64(cpus[m]), addrs[m] >> sh1
            bm = (cm * sets2 + ((l1m >> rsh) & (sets2 - 1))) * as2
            if _find(a2, bm, as2, l1m >> rsh) < 0:
                v = a2[2 * _victim(a2, bm, as2)] >> 2
                if v >= 0:  # the eviction clears only the evicting CPU's word
                    _prefetch(pool, _dslot(top, v, nw) + (cm >> 6 if nw > 1 else 0))
        c = np.int64(cpus[n])
        w = writes[n]
        l1a = addrs[n] >> sh1
        l2a = l1a >> rsh
        if top[l2a >> _CB] < 0:  # first touch of this part of the address space
            if ((nchunk + 1) << _CB) * nw > pool.shape[0]:
                return n, clk, nchunk
            top[l2a >> _CB] = nchunk
            nchunk += 1
        clk += 1
        b1 = (c * sets1 + (l1a & (sets1 - 1))) * as1
        b2 = (c * sets2 + (l2a & (sets2 - 1))) * as2
        e1 = _find(a1, b1, as1, l1a)
        if e1 >= 0:
            a1[2 * e1 + 1] = clk
            res = L1_HIT
            st = a1[2 * e1] & 3
            if w and st != DIRTY_EXCL:
                e2 = _find(a2, b2, as2, l2a)
                if st == SHARED:
                    res = _upgrade(c, l2a, a1, a2, top, pool, counts, g)
                _set_state(a2, e2, DIRTY_EXCL)
                _set_state(a1, e1, DIRTY_EXCL)
            out[n] = res
            counts[c, res] += 1
            continue
        e2 = _find(a2, b2, as2, l2a)
        if e2 >= 0:
            res = L2_HIT
            if w:
                if a2[2 * e2] & 3 == SHARED:
                    res = _upgrade(c, l2a, a1, a2, top, pool, counts, g)
                _set_state(a2, e2, DIRTY_EXCL)
        else:
            e2 = _victim(a2, b2, as2)
            _evict_l2(c, e2, a1, a2, top, pool, counts, g)
            found = _snoop(c, l2a, _dslot(top, l2a, nw), w, a1, a2, pool, counts, g)
            res = C2C if found == 2 else MEM_READ
            a2[2 * e2] = l2a * 4 + (DIRTY_EXCL if w else (SHARED if found else CLEAN_EXCL))
        a2[2 * e2 + 1] = clk
        st2 = a2[2 * e2] & 3
        e1 = _victim(a1, b1, as1)
        if a1[2 * e1] >= 0 and a1[2 * e1] & 3 == DIRTY_EXCL:
            counts[c, L1_WRITEBACK] += 1
        a1[2 * e1] = l1a * 4 + (DIRTY_EXCL if w else (SHARED if st2 == SHARED else CLEAN_EXCL))
        a1[2 * e1 + 1] = clk
        out[n] = res
        counts[c, res] += 1
    return cpus.shape[0], clk, nchunk


@nb.njit(**_JIT)
def _invalidate_range(lo2, hi2, write_back, a1, a2, top, pool, counts, g):
    per_cpu = g[3] * g[4]
    for e in range(g[5] * per_cpu):
        v = a2[2 * e] >> 2
        if v >= lo2 and v <= hi2:
            c = e // per_cpu
            if not write_back:  # discard the data: mark it clean so nothing is written back
                _set_state(a2, e, SHARED)
                _l1_subs(c, v, SHARED, a1, g)
            _evict_l2(c, e, a1, a2, top, pool, counts, g)


# ---------------------------------------------------------------- Python front end
class CacheSystem:
    """Caches of ``n_cpus`` CPUs; state persists across ``access`` calls (warm program phases)."""

    def __init__(self, n_cpus: int, l1: CacheLevel, l2: CacheLevel) -> None:
        if not 1 <= n_cpus <= MAX_CPUS:
            raise ValueError(f"n_cpus={n_cpus} must be in 1..{MAX_CPUS}")
        if l1.line_bytes > l2.line_bytes:
            raise ValueError(
                f"l1.line_bytes={l1.line_bytes} > l2.line_bytes={l2.line_bytes}: an L1 line must "
                "fit inside one L2 line for inclusion; use a smaller L1 line or a larger L2 line"
            )
        self.n_cpus, self.l1, self.l2 = int(n_cpus), l1, l2
        rsh = (l2.line_bytes // l1.line_bytes).bit_length() - 1
        self._nw = (self.n_cpus + 63) // 64  # directory words per L2 line
        self._g = (rsh, l1.n_sets, l1.assoc, l2.n_sets, l2.assoc, self.n_cpus,
                   l1.line_bytes.bit_length() - 1)  # fmt: skip
        if self._nw > 1:  # else the kernels are compiled for one word (see _words)
            self._g += (self._nw,)
        self._sh2 = l2.line_bytes.bit_length() - 1
        self._a1 = np.empty(2 * self.n_cpus * l1.n_lines, np.int64)
        self._a2 = np.empty(2 * self.n_cpus * l2.n_lines, np.int64)
        self._top = np.full(16, -1, np.int64)  # grown to cover the highest address seen
        self._pool = np.zeros(self._nw * 16 << _CB, np.int64)  # doubled when chunks run out
        self._nchunk = 0
        self.counts = np.zeros((self.n_cpus, N_COUNTS), np.int64)
        self.flush()

    def flush(self) -> None:
        """Drop every line without write-backs (cold start); counters are kept."""
        for a in (self._a1, self._a2):
            a.fill(-1)  # tag word and LRU stamp -1: invalid, and older than any valid line
        self._pool.fill(0)  # chunk assignments stay; they hold no cache state
        self._clock = 0

    def reset_counts(self) -> None:
        self.counts.fill(0)

    def access(self, cpu: np.ndarray, addr: np.ndarray, is_write: np.ndarray) -> np.ndarray:
        """Run accesses in the given global order; returns one outcome code (uint8) per access."""
        cpu, addr, is_write = np.asarray(cpu), np.asarray(addr), np.asarray(is_write)
        if not (cpu.ndim == addr.ndim == is_write.ndim == 1) or not (
            cpu.shape == addr.shape == is_write.shape
        ):
            raise ValueError("cpu, addr and is_write must be 1-D arrays of the same length")
        out = np.empty(cpu.shape[0], np.uint8)
        if cpu.shape[0] == 0:
            return out
        if cpu.min() < 0 or cpu.max() >= self.n_cpus:
            raise ValueError(f"cpu ids must be in 0..{self.n_cpus - 1}")
        cpu = np.ascontiguousarray(cpu, dtype=np.int32)
        addr = np.ascontiguousarray(addr, dtype=np.int64)
        is_write = np.ascontiguousarray(is_write, dtype=np.bool_)
        if addr.min() < 0 or addr.max() >> ADDRESS_BITS:
            raise ValueError(f"addresses must be byte addresses in [0, 2**{ADDRESS_BITS})")
        need = (int(addr.max()) >> (self._sh2 + _CB)) + 1
        if need > self._top.size:
            grown = np.full(1 << (need - 1).bit_length(), -1, np.int64)
            grown[: self._top.size] = self._top
            self._top = grown
        done = 0
        while True:
            done, self._clock, self._nchunk = _run(
                cpu, addr, is_write, out, done, self._a1, self._a2, self._top, self._pool,
                self._nchunk, self.counts, self._g, self._clock)  # fmt: skip
            if done == cpu.shape[0]:
                return out
            self._pool = np.concatenate([self._pool, np.zeros_like(self._pool)])

    def invalidate_all_copies(self, addr_lo: int, addr_hi: int, write_back: bool = True) -> None:
        """Remove every L2 line overlapping bytes [addr_lo, addr_hi) from all CPUs.

        Models a device taking the data (e.g. a finished frame): dirty lines are counted as
        write-backs, as at an eviction, unless ``write_back`` is False (data discarded).
        """
        if addr_hi > addr_lo:
            lo2, hi2 = max(0, int(addr_lo)) >> self._sh2, (int(addr_hi) - 1) >> self._sh2
            _invalidate_range(lo2, hi2, bool(write_back), self._a1, self._a2, self._top,
                              self._pool, self.counts, self._g)  # fmt: skip

    def contents(self) -> dict[tuple[int, int], dict[int, int]]:
        """``{(cpu, level): {line_address: state}}`` (line address = byte address // line size)."""
        res: dict[tuple[int, int], dict[int, int]] = {}
        for level, a in ((1, self._a1), (2, self._a2)):
            words = a[0::2].reshape(self.n_cpus, -1)
            for c in range(self.n_cpus):
                v = words[c][words[c] >= 0]
                res[(c, level)] = dict(zip((v >> 2).tolist(), (v & 3).tolist(), strict=True))
        return res

    def directory(self) -> dict[int, int]:
        """``{l2_line: bitmask of CPUs}`` for every line the directory lists (for checks)."""
        res: dict[int, int] = {}
        masks = self._pool.reshape(-1, 1 << _CB, self._nw)  # [chunk, line, word]
        for i in np.flatnonzero(self._top >= 0).tolist():
            chunk = masks[self._top[i]]
            for off in np.flatnonzero(chunk.any(axis=1)).tolist():
                res[(i << _CB) + off] = int.from_bytes(chunk[off].astype("<u8").tobytes(), "little")
        return res


if __name__ == "__main__":  # the benchmark lives in sim.cache_bench
    from sim.cache_bench import main

    main()
