"""The progress display: a bar redrawn in place on a terminal, plain lines in a log."""

from __future__ import annotations

import io

from experiments.support.progress import Progress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def run(stream, steps=40):
    p = Progress(steps, stream)
    for i in range(steps):
        p.step(f"step {i}")
    p.close()
    return stream.getvalue()


def test_log_gets_one_short_line_per_step():
    text = run(io.StringIO())
    lines = text.splitlines()
    assert "\r" not in text
    assert len(lines) == 41 and lines[0].startswith("[1/40] step 0")
    assert lines[-1].startswith("[done] 40 steps")
    assert max(map(len, lines)) < 80


def test_terminal_gets_a_redrawn_bar():
    text = run(Terminal())
    assert "\r" in text and "40/40" in text and "done" in text
