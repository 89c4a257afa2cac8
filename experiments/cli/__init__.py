"""The ``presence-sim`` command line.  Every command is a module with ``add_parser(sub)``
beside the work it runs; :data:`COMMANDS` lists them in the order ``--help`` shows."""

from __future__ import annotations

import argparse
import importlib
import sys

import numpy as np

from renderer.volume import VolumeError

#: the modules that register commands, each through its own ``add_parser``
COMMANDS = (
    "experiments.cli.frames",          # render, simulate
    "experiments.bench.command",       # bench
    "experiments.reproduce",           # reproduce
    "experiments.studies.whatif",      # whatif
    "experiments.cli.machine",         # machine show
    "experiments.studies.machine_check",  # machine-check
    "experiments.peers.compare",       # peers
    "experiments.studies.stability",   # stability
    "experiments.studies.study",       # study
    "experiments.sweep.run",           # sweep
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="presence-sim", description=__doc__.split("  ")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in COMMANDS:
        importlib.import_module(name).add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; every expected failure is one line on stderr and exit status 2."""
    from experiments.support.signals import Terminated, terminate_cleanly
    from experiments.support.validate import check_args

    parser = build_parser()
    args = parser.parse_args(argv)
    defaults = parser.parse_args([args.cmd]) if args.cmd in ("render", "simulate") else None
    try:
        with terminate_cleanly():
            check_args(args, defaults)
            return args.func(args)
    except Terminated as t:
        print(f"presence-sim: stopped by signal {t.signum}; no partial output was kept",
              file=sys.stderr)
        return 128 + t.signum
    except MemoryError:
        print("presence-sim: error: out of memory; lower --image or use a smaller volume, and "
              "set PRESENCE_SIM_MAX_BYTES below the free memory so that such runs are refused "
              "up front", file=sys.stderr)
        return 2
    except (VolumeError, ValueError, OSError, OverflowError) as exc:
        print(f"presence-sim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("presence-sim: interrupted; no partial output was kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())

