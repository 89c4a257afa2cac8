"""A user's number as a finite float, or one line that names it.

Python raises ``OverflowError: int too large to convert to float`` for an integer beyond the
float range and numpy turns NaN into black frames; every numeric input of the renderer passes
through :func:`real` first, so either failure reads as the input's name and value instead.
"""

from __future__ import annotations

import math
import numbers


def real(value, name: str, positive: bool = False, allow_none: bool = False) -> float | None:
    """``value`` as a finite float (``positive``: also > 0); ValueError naming ``name``."""
    if value is None and allow_none:
        return None
    need = "a finite positive number" if positive else "a finite number"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be {need}, got {show(value)}")
    try:
        f = float(value)
    except (OverflowError, ValueError):
        f = math.nan
    if not math.isfinite(f) or (positive and not f > 0):
        raise ValueError(f"{name} must be {need}, got {show(value)}")
    return f


def reals(values, name: str, count: int, positive: bool = False) -> tuple[float, ...]:
    """``count`` finite floats (see :func:`real`), or ValueError naming ``name``."""
    try:
        items = tuple(values)
    except TypeError:
        items = ()
    if len(items) != count:
        raise ValueError(f"{name} must be {count} numbers, got {show(values)}")
    return tuple(real(v, f"{name}[{i}]", positive) for i, v in enumerate(items))


def show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else f"{text[:40]}... ({len(text)} characters)"
