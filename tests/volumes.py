"""Small synthetic volumes shared by the tests (imported as a plain module from tests/)."""

import numpy as np

from renderer.volume import Volume


def sphere_volume(n: int = 28) -> Volume:
    """A smooth Gaussian blob, 250 at the centre: every threshold gives a sphere."""
    z, y, x = np.mgrid[0:n, 0:n, 0:n]
    d = np.sqrt((x - n / 2) ** 2 + (y - n / 2) ** 2 + (z - n / 2) ** 2)
    return Volume((250 * np.exp(-((d / (n / 4)) ** 2))).astype(np.float32))


def blob_volume(shape, seed: int = 0, smooth: bool = True) -> Volume:
    """Seeded random voxels in [0, 255), box-smoothed along each axis unless ``smooth=False``."""
    rng = np.random.default_rng(seed)
    data = rng.random(shape).astype(np.float32) * 255
    if smooth:
        for ax in range(3):
            data = (data + np.roll(data, 1, ax) + np.roll(data, -1, ax)) / 3
    return Volume(data.astype(np.float32))
