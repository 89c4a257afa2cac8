"""Results are written atomically: to a temporary file beside the target, then renamed."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

from renderer.atomic import atomic_write_bytes


def save_image(path: str | os.PathLike, image: np.ndarray) -> Path:
    """``.png`` (8-bit RGB) or ``.npy`` (the float RGB image, shape (N, N, 3))."""
    path = Path(path)
    buf = io.BytesIO()
    if path.suffix == ".npy":
        np.save(buf, np.asarray(image, np.float32))
    elif path.suffix == ".png":
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        plt.imsave(buf, np.clip(image, 0, 1), format="png")
    else:
        raise ValueError(f"--out must end in .png or .npy, got {path.name!r}")
    return atomic_write_bytes(path, buf.getvalue())


def save_json(path: str | os.PathLike, obj) -> Path:
    return atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())
