"""Peer renderers run beside ours on the same volume, image size, view and classification.

* :mod:`experiments.peers.volpack` -- Lacroute's VolPack shear-warp renderer (Debian's
  libvolpack1), driven by our own small C program compiled with gcc at benchmark time.
* :mod:`experiments.peers.vtk_peer` -- VTK's CPU ray caster vtkFixedPointVolumeRayCastMapper
  (the ``vtk`` wheel), rendered off-screen.
* :mod:`experiments.peers.compare` -- ``run_peers``: time per frame and image error of each
  against a fine float64 reference, and the goal check.

Every peer is optional: ``availability()`` in each module says whether it can run here and,
if not, why; ``experiments/peers/setup.sh`` installs them on demand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class PeerUnavailable(RuntimeError):
    """A peer renderer cannot run on this machine; the message says what is missing."""


class PeerError(RuntimeError):
    """A peer renderer was found but failed; the message carries its own error text."""


@dataclass
class PeerFrame:
    """One view rendered by a peer: image (N, N, 3) float32 in [0, 1] (row 0 = our row 0),
    the median frame time, every timed repeat, and what the peer reported."""

    image: np.ndarray
    frame_s: float
    times_s: list[float]
    info: dict = field(default_factory=dict)


def rgb_from_bytes(raw: bytes | np.ndarray, n: int) -> np.ndarray:
    """An (n, n, 3) float32 image in [0, 1] from n*n*3 bytes of 8-bit RGB."""
    a = np.frombuffer(raw, np.uint8) if isinstance(raw, bytes | bytearray) else np.asarray(raw)
    if a.size != n * n * 3:
        raise PeerError(f"expected {n * n * 3} image bytes, got {a.size}")
    return (a.reshape(n, n, 3).astype(np.float32) / 255.0).copy()
