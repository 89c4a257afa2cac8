"""Results are written atomically: to a temporary file beside the target, then renamed."""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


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
