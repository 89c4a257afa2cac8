"""Volume readers: headerless raw, VTK legacy, NRRD and NIfTI-1, each giving a float32 Volume.

Written from the format specifications with numpy and the standard library only, so the
project needs no imaging package.  Every reader returns ``data[z, y, x]`` holding the file's
values unchanged (NIfTI ``scl_slope``/``scl_inter`` are applied, as the format requires), and
every failure is a :class:`VolumeError` that names the problem and the fix.
"""

from __future__ import annotations

import gzip
import math
import os
import re
import zlib
from pathlib import Path

import numpy as np

from renderer.volume import Volume, VolumeError


def _table(spec: str) -> dict[str, str]:
    """Parse 'name:code name:code ...' into a dict: keeps the type tables short."""
    return dict(item.split(":") for item in spec.split())


RAW_DTYPES = _table("uint8:u1 int8:i1 uint16:u2 int16:i2 uint32:u4 int32:i4 float32:f4 float64:f8")
FORMATS = ".raw .raw.gz .bin .bin.gz (with dims and dtype), .vtk, .nrrd, .nhdr, .nii, .nii.gz"
_GZIP_MAGIC = b"\x1f\x8b"
_GiB = 2**30


def default_max_bytes() -> int:
    """Memory budget for one float32 volume: $PRESENCE_SIM_MAX_BYTES, else half the RAM or 8 GiB."""
    env = os.environ.get("PRESENCE_SIM_MAX_BYTES", "").strip()
    if env:
        try:
            return int(float(env))
        except ValueError as e:
            raise VolumeError(
                f"PRESENCE_SIM_MAX_BYTES={env!r} is not a byte count; set it to e.g. 17179869184"
            ) from e
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        if pages > 0 and size > 0:
            return pages * size // 2
    except (ValueError, OSError, AttributeError):
        pass
    return 8 * _GiB


def _fmt_bytes(n: int) -> str:
    return f"{n / _GiB:.2f} GiB" if n >= _GiB else f"{n / 2**20:.1f} MiB"


def _check_budget(path: Path, dims: tuple[int, int, int], max_bytes: int | None) -> None:
    limit = default_max_bytes() if max_bytes is None else int(max_bytes)
    need = 4 * math.prod(dims)
    if need > limit:
        x, y, z = dims
        raise VolumeError(
            f"{path}: the {x}x{y}x{z} volume needs {_fmt_bytes(need)} ({need} bytes) as float32, "
            f"more than the memory budget of {_fmt_bytes(limit)}; raise the budget with "
            f"max_bytes={need} (or the PRESENCE_SIM_MAX_BYTES environment variable), "
            "or crop/downsample the file first"
        )


def _require_file(path: Path) -> None:
    if not path.is_file():
        what = "is a directory, not a file" if path.is_dir() else "does not exist"
        raise VolumeError(
            f"volume file {path} {what}; check the path (relative paths start at {Path.cwd()})"
        )


def _is_gzip(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(2) == _GZIP_MAGIC or path.name.lower().endswith(".gz")


def _read(path: Path, limit: int | None = None) -> bytes:
    """The file's bytes, gunzipped when it is gzip (by suffix or magic); at most ``limit``."""
    _require_file(path)
    try:
        if _is_gzip(path):
            with gzip.open(path, "rb") as g:
                return g.read() if limit is None else g.read(limit)
        with open(path, "rb") as f:
            return f.read() if limit is None else f.read(limit)
    except (EOFError, zlib.error, gzip.BadGzipFile) as e:
        raise VolumeError(
            f"{path}: the gzip data is damaged or truncated ({e}); check it with `gzip -t`, "
            "fetch the file again, or drop the .gz suffix if it is not compressed"
        ) from e


def _dims3(dims, path: Path) -> tuple[int, int, int]:
    try:
        d = tuple(int(v) for v in dims)
    except (TypeError, ValueError):
        d = ()
    if len(d) != 3 or min(d) < 1:
        raise VolumeError(
            f"{path}: dims must be three positive integers (X, Y, Z), got {dims!r}; "
            "pass e.g. dims=(256, 256, 113)"
        )
    return d  # type: ignore[return-value]


def _raw_dtype(dtype, byteorder: str) -> np.dtype:
    try:
        name = np.dtype(dtype).name
    except TypeError:
        name = str(dtype)
    if name not in RAW_DTYPES:
        raise VolumeError(f"unsupported voxel dtype {dtype!r}; use one of {', '.join(RAW_DTYPES)}")
    if byteorder not in ("little", "big"):
        raise VolumeError(f"byteorder must be 'little' or 'big', got {byteorder!r}")
    return np.dtype(("<" if byteorder == "little" else ">") + RAW_DTYPES[name])


def _size_error(path, actual, expected, header, dims, dt, gz) -> VolumeError:
    """Explain a byte count that does not fit dims x dtype, with the likely right arguments."""
    x, y, z = dims
    what = f"{x}x{y}x{z} {dt.name}" + (f" after a {header}-byte header" if header else "")
    held = f"{actual} bytes" + (" after gunzip" if gz else "")
    hints = []
    body = actual - header
    if 0 < body and body % (x * y * dt.itemsize) == 0 and body // (x * y * dt.itemsize) != z:
        hints.append(f"dims=({x}, {y}, {body // (x * y * dt.itemsize)})")
    for name, code in RAW_DTYPES.items():
        if np.dtype(code).itemsize != dt.itemsize and body == math.prod(dims) * int(code[1]):
            hints.append(f"dtype={name!r}")
            break
    if actual < expected:
        head = f"{path} is truncated: {what} needs {expected} bytes but the file holds {held}"
        fix = "fetch the file again, or pass the right " + (" or ".join(hints) or "dims/dtype")
    else:
        extra = actual - expected
        head = (
            f"{path} has too many bytes: {what} needs {expected} bytes but the file holds "
            f"{held} ({extra} extra)"
        )
        hints.insert(0, f"header_bytes={header + extra} (if the extra bytes are a header)")
        fix = "pass " + " or ".join(hints)
    return VolumeError(f"{head}; {fix}")


def _finish(arr: np.ndarray, dims, spacing, path: Path, fmt: str, **meta) -> Volume:
    """Reshape x-fastest samples to data[z, y, x] float32 and wrap them, noting lossy casts."""
    x, y, z = dims
    src = arr.reshape(z, y, x)
    data = src.astype(np.float32)
    if src.dtype.itemsize >= 4 and src.dtype.kind in "iuf":
        meta["float32_exact"] = bool(np.array_equal(data, src))
    meta.update(format=fmt, file_dtype=src.dtype.name)
    name = re.sub(r"(\.(raw|bin|vtk|nrrd|nhdr|nii))?(\.gz)?$", "", path.name, flags=re.I)
    return Volume(data, tuple(float(s) for s in spacing), name or path.name, str(path), meta)


def _line(buf: bytes, pos: int) -> tuple[str, int]:
    """The text line starting at ``pos`` (without its line end) and where the next one starts."""
    end = buf.find(b"\n", pos)
    end = len(buf) if end < 0 else end
    return buf[pos:end].decode("latin-1").rstrip("\r"), end + 1


def _samples(data: bytes, offset: int, dims, dt: np.dtype, text: bool, path: Path) -> np.ndarray:
    """The first X*Y*Z samples of ``data`` after ``offset``: binary ``dt``, or ASCII numbers."""
    n = math.prod(dims)
    if text:
        tokens = data[offset:].split(maxsplit=n)[:n]
        if len(tokens) < n:
            raise VolumeError(
                f"{path} is truncated: {dims} voxels need {n} numbers, the file has "
                f"{len(tokens)}; write the file again or fix its sizes"
            )
        return np.array(tokens, dtype=np.float64).astype(dt.newbyteorder("="))
    if len(data) - offset < n * dt.itemsize:
        raise _size_error(path, len(data), offset + n * dt.itemsize, offset, dims, dt, False)
    return np.frombuffer(data, dt, count=n, offset=offset)


def read_raw(
    path: str | os.PathLike,
    dims: tuple[int, int, int],
    dtype: str = "uint8",
    byteorder: str = "little",
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0),
    header_bytes: int = 0,
    max_bytes: int | None = None,
) -> Volume:
    """Read a headerless x-fastest voxel array (gzip detected by suffix or magic bytes).

    ``header_bytes`` are skipped first (after decompression for gzip files); the rest must be
    exactly ``X*Y*Z`` samples of ``dtype``.
    """
    path = Path(path)
    _require_file(path)
    dims = _dims3(dims, path)
    dt = _raw_dtype(dtype, byteorder)
    if int(header_bytes) < 0:
        raise VolumeError(f"header_bytes must be >= 0, got {header_bytes}")
    header = int(header_bytes)
    _check_budget(path, dims, max_bytes)
    expected = header + math.prod(dims) * dt.itemsize
    gz = _is_gzip(path)
    if gz:  # read a little past the end so that "too many bytes" can be reported
        buf = _read(path, limit=max(2 * expected, expected + 2**20))
        actual = len(buf)
    else:
        actual = path.stat().st_size
        buf = _read(path, limit=expected) if actual == expected else b""
    if actual != expected:
        raise _size_error(path, actual, expected, header, dims, dt, gz)
    arr = np.frombuffer(buf, dt, offset=header)
    return _finish(arr, dims, spacing, path, "raw", byteorder=byteorder, header_bytes=header)


# ----------------------------------------------------------------------------- VTK legacy
_VTK_TYPES = _table(
    "unsigned_char:u1 char:i1 short:i2 unsigned_short:u2 int:i4 unsigned_int:u4 long:i8 "
    "unsigned_long:u8 float:f4 double:f8"
)


def _vtk_numbers(tokens: list[str], n: int, what: str, path: Path) -> list[float]:
    try:
        vals = [float(t) for t in tokens[1 : 1 + n]]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise VolumeError(f"{path}: bad VTK line {' '.join(tokens)!r}; {what} needs {n} numbers")
    return vals


def read_vtk(path: str | os.PathLike, max_bytes: int | None = None) -> Volume:
    """Read a VTK legacy STRUCTURED_POINTS file, BINARY (big-endian) or ASCII."""
    path = Path(path)
    buf = _read(path)
    first, pos = _line(buf, 0)
    if not first.lower().startswith("# vtk datafile"):
        raise VolumeError(f"{path} is not a VTK legacy file (no '# vtk DataFile' line 1)")
    _, pos = _line(buf, pos)  # title
    mode, pos = _line(buf, pos)
    mode = mode.strip().upper()
    if mode not in ("BINARY", "ASCII"):
        raise VolumeError(f"{path}: VTK line 3 must be BINARY or ASCII, got {mode!r}")
    dims = spacing = scalars = None
    origin = (0.0, 0.0, 0.0)
    while pos < len(buf) and scalars is None:
        text, pos = _line(buf, pos)
        tok = text.split()
        key = tok[0].upper() if tok else ""
        if key == "DATASET" and (len(tok) < 2 or tok[1].upper() != "STRUCTURED_POINTS"):
            raise VolumeError(
                f"{path}: VTK dataset {' '.join(tok[1:])!r} is not supported; only "
                "STRUCTURED_POINTS (a regular grid) is; convert it with VTK/ParaView"
            )
        if key == "DIMENSIONS":
            dims = tuple(int(v) for v in _vtk_numbers(tok, 3, key, path))
        elif key in ("SPACING", "ASPECT_RATIO"):
            spacing = tuple(_vtk_numbers(tok, 3, key, path))
        elif key == "ORIGIN":
            origin = tuple(_vtk_numbers(tok, 3, key, path))
        elif key == "SCALARS":
            scalars = tok
        elif key in ("CELL_DATA", "VECTORS", "FIELD", "COLOR_SCALARS", "TENSORS", "NORMALS"):
            raise VolumeError(
                f"{path}: VTK section {key} comes before any POINT_DATA SCALARS; only point "
                "scalars can be read: re-save the volume as point scalars"
            )
    if dims is None or scalars is None:
        raise VolumeError(f"{path}: VTK file lacks DIMENSIONS or SCALARS; it holds no volume")
    if len(scalars) < 3 or scalars[2].lower() not in _VTK_TYPES:
        got = scalars[2] if len(scalars) > 2 else "nothing"
        raise VolumeError(
            f"{path}: VTK scalar type {got!r} is not supported; use one of {', '.join(_VTK_TYPES)}"
        )
    ncomp = int(scalars[3]) if len(scalars) > 3 else 1
    if ncomp != 1:
        raise VolumeError(
            f"{path}: VTK SCALARS {scalars[1]} has {ncomp} components; a volume needs one: "
            "save a single component"
        )
    if buf.startswith(b"LOOKUP_TABLE", pos):
        _, pos = _line(buf, pos)
    dims = _dims3(dims, path)
    _check_budget(path, dims, max_bytes)
    dt = np.dtype(">" + _VTK_TYPES[scalars[2].lower()])
    arr = _samples(buf, pos, dims, dt, mode == "ASCII", path)
    spacing = spacing or (1.0, 1.0, 1.0)
    return _finish(arr, dims, spacing, path, "vtk", origin=origin, scalars=scalars[1])


# ----------------------------------------------------------------------------- NRRD
def read_nrrd(path: str | os.PathLike, max_bytes: int | None = None) -> Volume:
    """NRRD volume (see :mod:`renderer.medical_formats`)."""
    from renderer.medical_formats import read_nrrd as _read

    return _read(path, max_bytes)


def read_nifti(path: str | os.PathLike, max_bytes: int | None = None) -> Volume:
    """NIfTI-1 volume (see :mod:`renderer.medical_formats`)."""
    from renderer.medical_formats import read_nifti as _read

    return _read(path, max_bytes)


_NAME_DIMS = re.compile(r"(\d+)x(\d+)x(\d+)")
_NAME_DTYPE = re.compile(r"(u?int(?:8|16|32)|float(?:32|64))(le|be)?(?![a-z0-9])", re.I)


def load_volume(
    path: str | os.PathLike,
    dims: tuple[int, int, int] | None = None,
    dtype: str | None = None,
    byteorder: str = "little",
    spacing: tuple[float, float, float] | None = None,
    max_bytes: int | None = None,
    header_bytes: int = 0,
) -> Volume:
    """Read any supported volume file, choosing the reader by suffix.

    Raw files (.raw, .raw.gz, .bin, .bin.gz) need ``dims`` and ``dtype``; when omitted they are
    taken from a name such as ``ct_head_256x256x113_uint16le.raw.gz``.  ``spacing`` overrides
    the file's own spacing.
    """
    path = Path(path)
    _require_file(path)
    low = path.name.lower()
    if low.endswith((".raw", ".raw.gz", ".bin", ".bin.gz")):
        if dims is None and (m := _NAME_DIMS.search(low)):
            dims = tuple(int(g) for g in m.groups())
        if dtype is None and (m := _NAME_DTYPE.search(low)):
            dtype = m.group(1).lower()
            byteorder = "big" if (m.group(2) or "").lower() == "be" else "little"
        if dims is None or dtype is None:
            raise VolumeError(
                f"{path} is a headerless raw file: pass dims=(X, Y, Z) and dtype= (one of "
                f"{', '.join(RAW_DTYPES)}), or name it like head_256x256x113_uint16le.raw"
            )
        vol = read_raw(
            path, dims, dtype, byteorder, spacing or (1.0, 1.0, 1.0), header_bytes, max_bytes
        )
    elif low.endswith((".vtk", ".vtk.gz")):
        vol = read_vtk(path, max_bytes)
    elif low.endswith((".nrrd", ".nhdr")):
        vol = read_nrrd(path, max_bytes)
    elif low.endswith((".nii", ".nii.gz")):
        vol = read_nifti(path, max_bytes)
    else:
        raise VolumeError(f"{path}: unsupported volume format; supported files: {FORMATS}")
    if dims is not None and tuple(int(d) for d in dims) != vol.dims:
        raise VolumeError(f"{path} holds a {vol.dims} volume, not the dims={tuple(dims)} asked for")
    if spacing is not None and tuple(spacing) != vol.spacing:
        vol = Volume(vol.data, tuple(spacing), vol.name, vol.source, dict(vol.meta))
    return vol
