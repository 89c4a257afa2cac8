"""Shading choices the paper leaves open: the light, the Phong model's coefficients, and the
gradient filter that gives each sample its surface normal.

The paper shades with "a lighting model" and names none of these, so they are declared here
once; the renderer takes the light and the filter as settings so that a study can vary them.
"""

from __future__ import annotations

import numpy as np

from .camera import rotation

PHONG = (0.15, 0.7, 0.35, 20.0)  # ambient, diffuse, specular, shininess
LIGHT_EYE = (-0.35, -0.45, -1.0)  # towards the light, eye space (upper left, in front)
#: Gradient filters (``renderer.voxels.shading_gradients``): central differences, or the 3-D
#: Sobel operator (central differences smoothed by [1, 2, 1] along the two other axes).
GRADIENTS = ("central", "sobel")


def light_world(rotate, light_eye=None) -> np.ndarray:
    """The unit direction towards the light in world space, for a view rotated by ``rotate``;
    ``light_eye`` (eye space) defaults to ``LIGHT_EYE``."""
    le = np.asarray(LIGHT_EYE if light_eye is None else light_eye, np.float64)
    norm = float(np.linalg.norm(le))
    if not (np.isfinite(norm) and norm > 0):
        raise ValueError(f"the light direction must be a finite non-zero vector, got "
                         f"{tuple(le.tolist())}")
    lw = rotation(rotate).T @ le
    return lw / np.linalg.norm(lw)
