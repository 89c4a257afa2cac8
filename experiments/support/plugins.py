"""``simulate --policy module:function``: a plug-in traversal partition named on the command line.

The module is imported from the current directory first, then from ``sys.path``; the
function is looked up in it (a dotted name reaches into a class or submodule object).  See
:mod:`sim.plugin` for what the function takes and returns.
"""

from __future__ import annotations

import importlib
import os
import sys

from sim.plugin import PLUGIN_FAULTS, PartitionPolicy, raised


def is_plugin_spec(text: str) -> bool:
    """Whether a ``--policy`` entry names a plug-in (``module:function``)."""
    return ":" in text


def load_policy(spec: str) -> PartitionPolicy:
    """Import ``module:function`` and wrap it as a plug-in policy named ``spec``.

    Raises ValueError (one line) if the module cannot be imported or has no such function.

    Example
    -------
    >>> load_policy("renderer.partition:image_partition").name
    'renderer.partition:image_partition'
    """
    mod_name, _, attr = spec.partition(":")
    if not mod_name or not attr:
        raise ValueError(f"--policy {spec!r}: a plug-in is named module:function, e.g. "
                         "mypartition:halves")
    cwd = os.getcwd()
    if cwd not in sys.path:
        sys.path.insert(0, cwd)
    try:
        obj = importlib.import_module(mod_name)
    except ModuleNotFoundError as exc:
        if exc.name and mod_name.startswith(exc.name):
            raise ValueError(f"--policy {spec!r}: no module named {mod_name!r} in the current "
                             f"directory ({cwd}) or on sys.path") from None
        raise ValueError(f"--policy {spec!r}: importing {mod_name!r} failed: "
                         f"{raised(exc)}") from None
    except PLUGIN_FAULTS as exc:  # a module that raises, or exits, on import
        raise ValueError(f"--policy {spec!r}: importing {mod_name!r} failed: "
                         f"{raised(exc)}") from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ValueError(f"--policy {spec!r}: module {mod_name!r} has no {attr!r}") from None
        except PLUGIN_FAULTS as exc:
            raise ValueError(f"--policy {spec!r}: looking up {attr!r} in {mod_name!r} failed: "
                             f"{raised(exc)}") from None
    if not callable(obj):
        raise ValueError(f"--policy {spec!r}: {attr!r} is not a function (it is "
                         f"{type(obj).__name__} {obj!r})")
    return PartitionPolicy(obj, spec)


def resolve_policies(text: str) -> tuple:
    """``--policy`` (comma-separated) as the simulator's policies: built-in names as they
    are, ``module:function`` entries loaded."""
    return tuple(load_policy(p) if is_plugin_spec(p) else p for p in text.split(","))
