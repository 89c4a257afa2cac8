"""Progress of a long job on stderr: a tqdm bar on a terminal, one plain line per step in a log.

A bar redrawn with carriage returns is right on a terminal and wrong in a log file (one line
of thousands of characters), so the bar is drawn only when stderr is a terminal; otherwise
each step is one line with its number and the elapsed time.
"""

from __future__ import annotations

import sys
import time

from tqdm import tqdm


class Progress:
    """``step(label)`` as each step starts, ``close()`` at the end."""

    def __init__(self, total: int, stream=None):
        self.stream = sys.stderr if stream is None else stream
        self.total, self.done, self.t0 = total, 0, time.perf_counter()
        isatty = getattr(self.stream, "isatty", lambda: False)
        self.bar = tqdm(total=total, file=self.stream, leave=True, dynamic_ncols=True,
                        bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}]") \
            if isatty() else None

    def step(self, label: str) -> None:
        if self.bar is not None:
            if self.done:
                self.bar.update(1)
            self.bar.set_description_str(f"{label:<24.24s}")
        else:
            self.stream.write(f"[{self.done + 1}/{self.total}] {label} "
                              f"({time.perf_counter() - self.t0:.1f} s)\n")
            self.stream.flush()
        self.done += 1

    def close(self) -> None:
        if self.bar is not None:
            self.bar.update(self.total - self.bar.n)
            self.bar.set_description_str("done")
            self.bar.close()
        else:
            self.stream.write(f"[done] {self.total} steps in "
                              f"{time.perf_counter() - self.t0:.1f} s\n")
            self.stream.flush()
