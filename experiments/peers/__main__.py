"""``python -m experiments.peers``: ``presence-sim peers``, with its checks and one-line
errors (exit status 2)."""

import sys

from experiments.cli import main


def peers_main(argv: list[str] | None = None) -> int:
    return main(["peers", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(peers_main())
