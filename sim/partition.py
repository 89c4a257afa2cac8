"""Re-export of :mod:`renderer.partition`, where the section-3 partitions now live.

The partitions are part of the algorithm (the threaded renderer uses them as well as the
simulator), so they moved below both packages.  This alias only keeps branches that were
written against ``sim.partition`` importing; new code imports ``renderer.partition``.
"""

from renderer.partition import *  # noqa: F401,F403
