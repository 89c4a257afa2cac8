"""A sweep's results file: one JSON object per line, appended and synced as each point ends.

Durability rules:

* each line is written whole with one ``write`` of ``json + "\\n"``, then flushed and
  ``fsync``-ed before the next point is written, so a finished point survives any crash;
* a line without its newline at the end of the file is a write cut short (the sweep was
  killed mid-line): :func:`open_results` drops it by truncating the file back to the last
  whole line, so that the rerun redoes that point and the file never holds half a line
  followed by a whole one;
* any other line that is not a JSON object with an ``id`` (a file edited by hand, or not a
  results file) is refused with its line number rather than overwritten;
* one sweep at a time writes a file: the writer holds an exclusive ``flock`` on it.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
from pathlib import Path

from sim.speedup import frame_speedup


class ResultsError(ValueError):
    """A results file that cannot be read or appended to (one line, names the file)."""


def _json_default(x):
    import numpy as np

    if isinstance(x, np.integer | np.bool_):
        return x.item()
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def dumps_line(record: dict) -> str:
    """One record as one JSON line (floats as their shortest exact repr; no NaN)."""
    return json.dumps(record, sort_keys=True, default=_json_default, allow_nan=False) + "\n"


def read_lines(path: str | Path) -> tuple[list[dict], int, bool]:
    """The whole records of a results file, the byte length they take, and whether a torn
    last line follows them.  Raises ResultsError on a bad line that is not the last."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], 0, False
    records, good = [], 0
    lines = data.split(b"\n")
    for k, raw in enumerate(lines):
        last = k == len(lines) - 1
        if last:  # after the final newline: empty, or a line cut short
            return records, good, bool(raw)
        try:
            rec = json.loads(raw)
        except ValueError:
            rec = None
        if not isinstance(rec, dict) or not isinstance(rec.get("id"), str):
            raise ResultsError(f"{path}: line {k + 1} is not a sweep result (a JSON object "
                               "with an id); not appending to a file this sweep did not write")
        records.append(rec)
        good += len(raw) + 1
    return records, good, False  # not reached: split() always yields a last element


class ResultsFile:
    """The open results file of a running sweep: ``done`` ids, ``append(record)``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fh = open(self.path, "ab")  # held (and locked) for the sweep's duration
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fh.close()
            raise ResultsError(f"{self.path}: another sweep is writing it; wait for it or "
                               "choose another --out") from None
        try:
            records, good, torn = read_lines(self.path)
        except BaseException:
            self.close()
            raise
        self.dropped_torn = torn
        if torn:  # a line cut short by a kill: drop it, that point is redone
            os.truncate(self.path, good)
            os.fsync(self.fh.fileno())
        self.records: dict[str, dict] = {}
        for rec in records:
            self.records.setdefault(rec["id"], rec)
        self.duplicates = len(records) - len(self.records)

    @property
    def done(self) -> set[str]:
        return set(self.records)

    def append(self, record: dict) -> None:
        """Write one record as one line and make it durable before returning."""
        if record["id"] in self.records:
            raise ResultsError(f"{self.path}: point {record['id']} is already in the file")
        self.fh.write(dumps_line(record).encode())
        self.fh.flush()
        os.fsync(self.fh.fileno())
        self.records[record["id"]] = record

    def close(self) -> None:
        if not self.fh.closed:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_UN)
            self.fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def one_cpu_totals(records) -> dict[str, float]:
    """Each variant's 1-CPU frame time, from the records that have one."""
    return {r["variant"]: r["results"]["total_s"] for r in records
            if r["params"]["cpus"] == 1}


def speedup_of(record: dict, base: dict[str, float]) -> float | None:
    """``sim.speedup.FRAME`` of a record against its variant's 1-CPU point, None if absent."""
    one = base.get(record["variant"])
    if one is None:
        return None
    s = frame_speedup(one, record["results"]["total_s"])
    return s if math.isfinite(s) else None


def load_results(path: str | Path) -> list[dict]:
    """The whole records of a results file (a torn last line left out, not truncated), each
    with its speedup filled in from the file where its line has none."""
    records, _, _ = read_lines(path)
    seen, out = set(), []
    for r in records:
        if r["id"] not in seen:
            seen.add(r["id"])
            out.append(r)
    base = one_cpu_totals(out)
    for r in out:
        if r.get("speedup") is None:
            r["speedup"] = speedup_of(r, base)
    return out
