"""``python -m experiments.cli``: the ``presence-sim`` command without the installed script."""

from experiments.cli import main

raise SystemExit(main())
