"""Persistent worker threads that hand a frame's phases over by spinning, not sleeping.

Why: on this machine (a KVM guest) a thread that sleeps takes tens of microseconds to
wake, and a frame has three phases, each handed to the workers and joined.  Measured
through a ``ThreadPoolExecutor``, a phase of two empty shares took 76 us, and two 500 us
shares took 166 us more than one.  Here a worker, after its share, waits for the next
one in compiled code without the GIL, with the CPU's ``pause`` between looks at a shared
counter, and the caller waits for the workers' ends the same way; a worker that sees no
work for ``SPIN_S`` sleeps on a condition, so an idle process burns no CPU.  What a share
computes does not depend on which thread runs it, nor on how it was handed over.
"""

from __future__ import annotations

import os
import platform
import threading
import time

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

PAUSE_S = 20e-6  # a waiter looks with pause between looks this long, then yields the CPU
SPIN_S = 0.0005  # a worker waits this long for the next share before it sleeps
JOIN_SPIN_S = 0.0005  # the caller waits this long for the workers' ends, then sleeps
_X86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")
_I64 = ir.IntType(64)


def _slot(context, builder, arr_ty, arr, i):
    a = context.make_array(arr_ty)(context, builder, arr)
    return builder.gep(a.data, [i])


@intrinsic
def _load(typingctx, arr, i):
    """ctl[i] with acquire order (never hoisted out of a loop)."""
    sig = types.int64(arr, i)

    def codegen(context, builder, sig, args):
        return builder.load_atomic(_slot(context, builder, sig.args[0], *args), "acquire", 8)

    return sig, codegen


@intrinsic
def _store(typingctx, arr, i, v):
    """ctl[i] = v with release order."""
    sig = types.void(arr, i, v)

    def codegen(context, builder, sig, args):
        builder.store_atomic(args[2], _slot(context, builder, sig.args[0], args[0], args[1]),
                             "release", 8)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _pause(typingctx):
    """The spin-wait hint (x86 ``pause``): yields the core's pipeline to a sibling."""
    sig = types.void()

    def codegen(context, builder, sig, args):
        if _X86:
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(
                ir.VoidType(), []), "llvm.x86.sse2.pause")
            builder.call(fn, [])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _yield(typingctx):
    """libc's ``sched_yield``: the CPU to any other runnable thread (our own worker waiting
    for this CPU, or another process), back at once when there is none."""
    sig = types.void()

    def codegen(context, builder, sig, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(
            ir.IntType(32), []), "sched_yield")
        builder.call(fn, [])
        return context.get_dummy_value()

    return sig, codegen


@nb.njit(cache=True, nogil=True)
def _wait(ctl, i, value, spins, yields):  # pragma: no cover - compiled
    """Whether ctl[i] reached ``value``: ``spins`` looks with ``pause`` between them, then
    ``yields`` with ``sched_yield``, so that a waiter never holds a CPU that a runnable
    thread wants (measured with another process busy on one of two CPUs: a head frame on
    two threads took 35 ms with pause alone, 31 ms on one thread)."""
    for _ in range(spins):
        if _load(ctl, i) >= value:
            return True
        _pause()
    for _ in range(yields):
        if _load(ctl, i) >= value:
            return True
        _yield()
    return _load(ctl, i) >= value


@nb.njit(cache=True, nogil=True)
def _done_then_wait(ctl, i, value, j, target, spins, yields):  # pragma: no cover - compiled
    """ctl[i] = value (a share is done), then :func:`_wait` for ctl[j] >= target: one
    call, so the GIL is already free when the caller sees the share done."""
    _store(ctl, i, value)
    return _wait(ctl, j, target, spins, yields)


def _rates() -> tuple[float, float]:
    """Looks per second of :func:`_wait`'s two loops on this machine."""
    ctl = np.zeros(1, np.int64)
    _wait(ctl, 0, 1, 1, 1)  # compiled before timing
    out = []
    for spins, yields in ((20_000, 0), (0, 2_000)):
        t = time.perf_counter()
        _wait(ctl, 0, 1, spins, yields)
        out.append((spins + yields) / max(time.perf_counter() - t, 1e-9))
    return out[0], out[1]


class Team:
    """``threads - 1`` workers and the calling thread, running ``fn(k)`` for k < threads.

    ``ctl[0]`` counts the shares posted, ``ctl[k]`` the share worker k finished last.
    One caller at a time: a second caller (another thread, or a share itself) finds the
    team busy and runs its shares in turn on its own thread.
    """

    def __init__(self, threads: int):
        self.threads = threads
        self.ctl = np.zeros(threads, np.int64)
        self.seq = 0
        pause, yields = _rates()
        self.spins = max(1, int(PAUSE_S * pause))
        self.yields = max(1, int((SPIN_S - PAUSE_S) * yields))
        self.join_yields = max(1, int((JOIN_SPIN_S - PAUSE_S) * yields))
        self.task = None
        self.out: list = [None] * threads
        self.err: list = [None] * threads
        self.busy = threading.Lock()
        self.cond = threading.Condition()
        self.workers = [threading.Thread(target=self._work, args=(k,), daemon=True,
                                         name=f"presence{threads}-{k}")
                        for k in range(1, threads)]
        for w in self.workers:
            w.start()

    def _work(self, k: int) -> None:
        ctl, seen = self.ctl, 0
        while True:
            if not _done_then_wait(ctl, k, seen, 0, seen + 1, self.spins, self.yields):
                with self.cond:
                    while ctl[0] <= seen:
                        self.cond.wait()
            seen += 1
            try:
                self.out[k] = self.task(k)
            except BaseException as e:  # handed to the caller
                self.err[k] = e

    def run(self, fn) -> list:
        """``[fn(0), ..., fn(threads - 1)]``, fn(0) on the calling thread."""
        if not self.busy.acquire(blocking=False):
            return [fn(k) for k in range(self.threads)]
        try:
            self.task, self.out, self.err = fn, [None] * self.threads, [None] * self.threads
            self.seq += 1
            with self.cond:
                self.ctl[0] = self.seq
                self.cond.notify_all()
            try:
                first = fn(0)
            finally:
                for k in range(1, self.threads):
                    if not _wait(self.ctl, k, self.seq, self.spins, self.join_yields):
                        while self.ctl[k] < self.seq:
                            time.sleep(50e-6)
            for e in self.err:
                if e is not None:
                    raise e
            return [first] + self.out[1:]
        finally:
            self.task = None
            self.busy.release()


_TEAMS: dict = {}
_MADE = threading.Lock()


def team(threads: int) -> Team:
    """The team of ``threads`` (made, and its workers started, once per process)."""
    t = _TEAMS.get(threads)
    if t is None:
        with _MADE:
            t = _TEAMS.get(threads)
            if t is None:
                t = _TEAMS[threads] = Team(threads)
    return t


if hasattr(os, "register_at_fork"):  # a forked child has none of the parent's workers
    os.register_at_fork(after_in_child=_TEAMS.clear)
