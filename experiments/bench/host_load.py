"""How busy the machine is with other work, so a timing can say whether it measured the
hardware or the share of it that other processes left.

Three signals, each read where Linux keeps it:

- ``/proc/stat``: CPU time every process used (all but idle and iowait) and the time the
  hypervisor ran other guests on our virtual CPUs (``steal``); this process's own CPU time
  taken out, the rest is other processes. Its tick is 10 ms, so it is coarse per frame.
- ``/proc/self/task/<tid>/schedstat`` (``renderer.parallel.run_delay_s``): the nanoseconds
  each of our threads sat runnable while another task held its CPU. Precise per thread.
- ``os.getloadavg()``: the run-queue length the user sees in ``uptime``.

- a thread's wall time less its CPU time and its run delay: time neither on a CPU nor
  waiting for one, which for a compute kernel is the hypervisor's steal, precisely.

A timed repetition waits (up to a deadline) for a window in which other processes keep
less than ``QUIET_CPUS`` busy; it is *clean* when, while it ran, our threads spent less
than ``CLEAN_WAIT`` of their time off the CPU and other processes kept less than
``QUIET_CPUS`` busy. Only clean repetitions give a verdict.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

#: other processes' CPUs busy (whole box) below which the box counts as quiet
QUIET_CPUS = 0.25
#: share of our threads' time spent off the CPU (waiting or stolen), below which a frame is clean
CLEAN_WAIT = 0.03
#: length of one look at the box while waiting for quiet
WINDOW_S = 0.1


@dataclass(frozen=True)
class BoxSample:
    """Cumulative CPU-seconds busy and stolen (whole box), our CPU-seconds, a wall clock."""

    busy_s: float | None
    steal_s: float | None
    own_s: float
    t: float

    def others_since(self, before: BoxSample) -> dict:
        """Other processes' CPUs busy and CPUs stolen between ``before`` and now."""
        wall = self.t - before.t
        if self.busy_s is None or before.busy_s is None or wall <= 0:
            return {"other_cpus": None, "steal_cpus": None, "wall_s": wall}
        own = self.own_s - before.own_s
        return {"other_cpus": max(0.0, (self.busy_s - before.busy_s - own) / wall),
                "steal_cpus": (self.steal_s - before.steal_s) / wall, "wall_s": wall}


def read_stat(stat: str | os.PathLike = "/proc/stat") -> tuple[float, float] | tuple[None, None]:
    """(busy CPU-s, stolen CPU-s) since boot over all CPUs; (None, None) if unreadable."""
    try:
        v = [int(x) for x in Path(stat).read_text().splitlines()[0].split()[1:9]]
    except (OSError, ValueError, IndexError):
        return None, None
    hz = os.sysconf("SC_CLK_TCK")
    steal = v[7] if len(v) > 7 else 0
    return (sum(v) - v[3] - v[4] - steal) / hz, steal / hz


def sample() -> BoxSample:
    busy, steal = read_stat()
    return BoxSample(busy, steal, time.process_time(), time.perf_counter())


def loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def wait_quiet(deadline_s: float, quiet: float = QUIET_CPUS) -> dict:
    """Look at the box in ``WINDOW_S`` windows until other processes keep fewer than
    ``quiet`` CPUs busy, or ``deadline_s`` passes. Returns whether it got quiet, how long
    it waited and the last window's figures."""
    t0 = time.perf_counter()
    while True:
        a = sample()
        time.sleep(WINDOW_S)
        o = sample().others_since(a)
        busy = o["other_cpus"]
        if busy is None or busy + max(o["steal_cpus"] or 0.0, 0.0) < quiet:
            return {"quiet": True, "waited_s": time.perf_counter() - t0, **o}
        if time.perf_counter() - t0 >= deadline_s:
            return {"quiet": False, "waited_s": time.perf_counter() - t0, **o}


def is_clean(waited_s: float, thread_s: float, other_cpus: float | None,
             steal_cpus: float | None) -> bool:
    """Clean: our threads hardly waited for a CPU and the rest of the box was quiet."""
    if thread_s > 0 and waited_s > CLEAN_WAIT * thread_s:
        return False
    return (other_cpus or 0.0) + max(steal_cpus or 0.0, 0.0) < QUIET_CPUS
