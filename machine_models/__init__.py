"""Declarative machine descriptions (see ``base.Machine``).

``MACHINES`` maps a registry name to a factory ``f(**overrides) -> Machine``;
``get_machine(name, **overrides)`` calls it.

>>> from machine_models import get_machine
>>> get_machine("power_challenge").n_cpus
16
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .base import OP_KEYS, BusSpec, CacheLevelSpec, FrozenDict, Machine, MachineSpecError
from .host import host_machine
from .power_challenge import POWER_CHALLENGE, R10K_OP_CYCLES, power_challenge

MACHINES: dict[str, Callable[..., Machine]] = {
    "power_challenge": power_challenge,
    "host": host_machine,
}


def get_machine(name: str, **overrides: Any) -> Machine:
    """The machine registered as ``name``, with ``Machine.with_`` overrides (``n_cpus=...``)."""
    try:
        factory = MACHINES[name]
    except KeyError:
        raise KeyError(f"unknown machine {name!r}; known machines: {sorted(MACHINES)}") from None
    return factory(**overrides)


__all__ = [
    "OP_KEYS",
    "BusSpec",
    "CacheLevelSpec",
    "FrozenDict",
    "MACHINES",
    "Machine",
    "MachineSpecError",
    "POWER_CHALLENGE",
    "R10K_OP_CYCLES",
    "get_machine",
    "host_machine",
    "power_challenge",
]
