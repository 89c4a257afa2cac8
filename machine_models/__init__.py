"""Declarative machine descriptions (see ``base.Machine``).

``MACHINES`` maps a registry name to a factory ``f(**overrides) -> Machine``;
``get_machine(name, **overrides)`` calls it; ``resolve_machine(name_or_file, **overrides)``
also takes a machine file (``machine_file``), and is what the commands call.
``power_challenge`` is the calibrated machine (the committed fitted op costs,
``calibrated.py``); ``power_challenge_estimates`` the same hardware with the
first-principles op-cost estimates; ``host`` this machine.

>>> from machine_models import get_machine
>>> get_machine("power_challenge").n_cpus
16
"""

from __future__ import annotations

from .base import OP_KEYS, BusSpec, CacheLevelSpec, FrozenDict, Machine, MachineSpecError
from .calibrated import calibrated_power_challenge
from .host import host_machine
from .machine_file import MachineFileError, load_machine, resolve_machine
from .power_challenge import POWER_CHALLENGE, R10K_OP_CYCLES, power_challenge
from .registry import MACHINE_HELP, MACHINES, get_machine, machine_help

__all__ = [
    "OP_KEYS",
    "BusSpec",
    "CacheLevelSpec",
    "FrozenDict",
    "MACHINES",
    "MACHINE_HELP",
    "machine_help",
    "Machine",
    "MachineFileError",
    "MachineSpecError",
    "POWER_CHALLENGE",
    "R10K_OP_CYCLES",
    "calibrated_power_challenge",
    "get_machine",
    "host_machine",
    "load_machine",
    "power_challenge",
    "resolve_machine",
]
