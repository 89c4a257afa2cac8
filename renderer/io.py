"""Volume readers: headerless raw, VTK legacy, NRRD and NIfTI, each giving a float32 Volume.

Raw and VTK legacy are read here from the format specifications; NRRD and NIfTI headers are
parsed by pynrrd and nibabel (:mod:`renderer.medical_formats`).  Every reader returns
``data[z, y, x]`` holding the file's values unchanged (NIfTI ``scl_slope``/``scl_inter`` are
applied, as the format requires), and every failure is a :class:`VolumeError` that names the
file, the field and the fix.  Every read is bounded before it starts: the header is checked,
the memory budget (:mod:`renderer.budget`) is applied to the sizes it declares, and nothing is
read or decompressed past them (:mod:`renderer.gunzip`).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from renderer.budget import Budget, as_budget, default_max_bytes  # noqa: F401 (re-exported)
from renderer.gunzip import gunzip, has_gzip_suffix, looks_gzip
from renderer.volume import Volume, VolumeError


def _table(spec: str) -> dict[str, str]:
    """Parse 'name:code name:code ...' into a dict: keeps the type tables short."""
    return dict(item.split(":") for item in spec.split())


RAW_DTYPES = _table("uint8:u1 int8:i1 uint16:u2 int16:i2 uint32:u4 int32:i4 float32:f4 float64:f8")
FORMATS = ".raw .raw.gz .bin .bin.gz (with dims and dtype), .vtk, .nrrd, .nhdr, .nii, .nii.gz"
#: the longest ASCII number we accept per sample, separator included (bounds a text read), and
#: the memory per sample of parsing it (text, one bytes object per token, float64)
ASCII_BYTES_PER_SAMPLE = 40
ASCII_READ_BYTES = ASCII_BYTES_PER_SAMPLE + 72 + 8
_HEADER_LIMIT = 1 << 20  # a text header longer than this is not a header


def _check_budget(path: Path, dims, max_bytes: int | Budget | None, read_per_voxel: float) -> None:
    """Refuse before any voxel is read when reading (and using) ``dims`` would not fit."""
    as_budget(max_bytes).check(str(path), dims, read_per_voxel + 4)


def _require_file(path: Path) -> None:
    if not path.is_file():
        what = "is a directory, not a file" if path.is_dir() else "does not exist"
        raise VolumeError(
            f"volume file {path} {what}; check the path (relative paths start at {Path.cwd()})"
        )


def _read(path: Path, limit: int, gz: bool | None = None) -> tuple[bytes | bytearray, bool]:
    """At most ``limit`` bytes of the file's content (gunzipped when it is gzip), and whether it
    holds more.  Neither the file nor its decompression can make this read more than ``limit``."""
    _require_file(path)
    if looks_gzip(path) if gz is None else gz:
        return gunzip(path, limit)
    with open(path, "rb") as f:
        data = f.read(limit + 1)
    return data[:limit], len(data) > limit


def _dims3(dims, path: Path, field: str = "dims") -> tuple[int, int, int]:
    try:
        d = tuple(int(v) for v in dims if float(v) == int(v))
    except (TypeError, ValueError, OverflowError):
        d = ()
    if len(d) != 3 or min(d) < 1 or math.prod(d) >= 2**48:
        raise VolumeError(
            f"{path}: {field} must be three positive integers X Y Z (fewer than 2**48 voxels), "
            f"got {dims!r}; fix the header, or pass e.g. --dims 256 256 113 for a raw file"
        )
    return d  # type: ignore[return-value]


def _spacing3(values, path: Path, field: str, rule: str) -> tuple[float, float, float]:
    """Three header spacings, each finite and positive, or a VolumeError naming the file, the
    field and ``rule`` (what the format says of it), with the way out."""
    vals = tuple(float(v) for v in values)
    if len(vals) == 3 and all(math.isfinite(v) and v > 0 for v in vals):
        return vals  # type: ignore[return-value]
    bad = next((i for i, v in enumerate(vals) if not (math.isfinite(v) and v > 0)), None)
    which = "" if bad is None else f" (axis {bad}: {vals[bad]:g})"
    raise VolumeError(
        f"{path}: {field} = {' '.join(f'{v:g}' for v in vals)}{which} is not a voxel size: "
        f"{rule}; fix the header, or pass --spacing SX SY SZ"
    )


def _raw_dtype(dtype, byteorder: str, path: Path) -> np.dtype:
    try:
        name = np.dtype(dtype).name
    except TypeError:
        name = str(dtype)
    if name not in RAW_DTYPES:
        raise VolumeError(
            f"{path}: unsupported voxel dtype {dtype!r}; pass --dtype with one of "
            f"{', '.join(RAW_DTYPES)}"
        )
    if byteorder not in ("little", "big"):
        raise VolumeError(f"{path}: --byteorder must be 'little' or 'big', got {byteorder!r}")
    return np.dtype(("<" if byteorder == "little" else ">") + RAW_DTYPES[name])


def _size_error(path, actual, expected, header, dims, dt, gz) -> VolumeError:
    """Explain a byte count that does not fit dims x dtype, with the likely right arguments."""
    x, y, z = dims
    what = f"{x}x{y}x{z} {dt.name}" + (f" after a {header}-byte header" if header else "")
    held = (f"more than {actual - 1} bytes" if gz and actual > expected else f"{actual} bytes")
    held += " after gunzip" if gz else ""
    hints = []
    body = actual - header
    if 0 < body and body % (x * y * dt.itemsize) == 0 and body // (x * y * dt.itemsize) != z:
        hints.append(f"--dims {x} {y} {body // (x * y * dt.itemsize)}")
    for name, code in RAW_DTYPES.items():
        if np.dtype(code).itemsize != dt.itemsize and body == math.prod(dims) * int(code[1]):
            hints.append(f"--dtype {name}")
            break
    if actual < expected:
        head = f"{path} is truncated: {what} needs {expected} bytes but the file holds {held}"
        fix = "fetch the file again, or pass the right " + (" or ".join(hints) or "--dims/--dtype")
    elif gz:
        head = f"{path} has too many bytes: {what} needs {expected} bytes but the file holds {held}"
        fix = "pass the right --dims/--dtype (decompression stopped there)"
    else:
        extra = actual - expected
        head = (
            f"{path} has too many bytes: {what} needs {expected} bytes but the file holds "
            f"{held} ({extra} extra)"
        )
        hints.insert(0, f"--header-bytes {header + extra} (if the extra bytes are a header)")
        fix = "pass " + " or ".join(hints)
    return VolumeError(f"{head}; {fix}")


def _finish(arr: np.ndarray, dims, spacing, path: Path, fmt: str, **meta) -> Volume:
    """Reshape x-fastest samples to data[z, y, x] float32 and wrap them, noting lossy casts."""
    x, y, z = dims
    src = arr.reshape(z, y, x)
    with np.errstate(over="ignore", invalid="ignore"):
        data = src.astype(np.float32)
    if src.dtype.kind == "f" and src.dtype.itemsize > 4:
        bad = np.isinf(data) & np.isfinite(src)
        if bad.any():
            raise VolumeError(
                f"{path}: {int(bad.sum())} voxels (up to {float(np.abs(src[bad]).max()):g}) are "
                "beyond the float32 range the renderer works in; rescale the data first"
            )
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


def _ascii_samples(text: bytes, n: int, dt: np.dtype, path: Path, field: str) -> np.ndarray:
    """``n`` ASCII numbers as ``dt``, refusing any the type cannot hold (no silent wrap)."""
    tokens = bytes(text).split(maxsplit=n)[:n]
    try:
        vals = np.array(tokens, dtype=np.float64) if len(tokens) == n else np.zeros(len(tokens))
    except (ValueError, OverflowError):
        vals = None
    if vals is None or vals.size < n:
        got = "text that is not all numbers" if vals is None else f"{vals.size} numbers"
        raise VolumeError(
            f"{path}: {field} needs {n} ASCII numbers, the file has {got}; write the file "
            "again or fix its sizes"
        )
    vals = vals[:n]
    if dt.kind in "iu":
        info = np.iinfo(dt)
        ok = np.isfinite(vals) & (vals >= info.min) & (vals <= info.max) & (vals == np.round(vals))
        what = f"integers in {info.min}..{info.max}"
    else:
        ok = np.isfinite(vals) & (np.abs(vals) <= np.finfo(dt).max)
        what = f"finite numbers within the {dt.name} range"
    if not ok.all():
        i = int(np.argmin(ok))
        raise VolumeError(
            f"{path}: {field}: ASCII value #{i} ({vals[i]!r}) does not fit the declared type "
            f"{dt.name} ({what}); declare a wider type or fix the value"
        )
    return vals.astype(dt.newbyteorder("="))


def _samples(data, offset: int, dims, dt: np.dtype, text: bool, path: Path,
             field: str = "the data") -> np.ndarray:
    """The first X*Y*Z samples of ``data`` after ``offset``: binary ``dt``, or ASCII numbers."""
    n = math.prod(dims)
    if text:
        return _ascii_samples(data[offset:], n, dt, path, field)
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
    """Read a headerless x-fastest voxel array, gzip-compressed or not.

    A file is gzip when its name ends in ``.gz``; a file of any other name is read as it is
    when its size fits ``dims`` x ``dtype`` exactly, and as gzip only when it has a full, valid
    gzip header (two magic bytes alone happen in raw data).  ``header_bytes`` are skipped
    first (after decompression for gzip files); the rest must be exactly ``X*Y*Z`` samples.
    Decompression stops one byte past the expected size, so a small file can never expand
    into more memory than ``dims`` declare.
    """
    path = Path(path)
    _require_file(path)
    dims = _dims3(dims, path)
    dt = _raw_dtype(dtype, byteorder, path)
    budget = as_budget(max_bytes)
    try:
        header = int(header_bytes)
    except (TypeError, ValueError, OverflowError):
        header = -1
    if not 0 <= header <= budget.limit:
        raise VolumeError(
            f"{path}: --header-bytes must be a byte count from 0 to the memory budget "
            f"({budget.limit}), got {header_bytes!r}"
        )
    budget.check(str(path), dims, dt.itemsize + 4)
    expected = header + math.prod(dims) * dt.itemsize
    size = path.stat().st_size
    gz = has_gzip_suffix(path) or (size != expected and looks_gzip(path))
    if gz:
        buf, more = _read(path, expected, gz=True)
        actual = len(buf) + (1 if more else 0)
    else:
        actual = size
        buf = _read(path, expected, gz=False)[0] if actual == expected else b""
    if actual != expected:
        raise _size_error(path, actual, expected, header, dims, dt, gz)
    arr = np.frombuffer(buf, dt, offset=header)
    return _finish(arr, dims, spacing, path, "raw", byteorder=byteorder, header_bytes=header,
                   gzip=gz)


# ----------------------------------------------------------------------------- VTK legacy
def read_vtk(path: str | os.PathLike, max_bytes: int | Budget | None = None,
             spacing=None) -> Volume:
    """VTK legacy STRUCTURED_POINTS volume (see :mod:`renderer.vtk_legacy`); ``spacing``
    replaces the header's (which is then not checked)."""
    from renderer.vtk_legacy import read_vtk as _read

    return _read(path, max_bytes, spacing=spacing)


# ----------------------------------------------------------------------------- NRRD
def read_nrrd(path: str | os.PathLike, max_bytes: int | Budget | None = None,
              data_anywhere: bool = False, spacing=None) -> Volume:
    """NRRD volume (see :mod:`renderer.medical_formats`); ``spacing`` as for :func:`read_vtk`."""
    from renderer.medical_formats import read_nrrd as _read

    return _read(path, max_bytes, data_anywhere, spacing=spacing)


def read_nifti(path: str | os.PathLike, max_bytes: int | Budget | None = None,
               spacing=None) -> Volume:
    """NIfTI-1 volume (see :mod:`renderer.medical_formats`); ``spacing`` as for
    :func:`read_vtk`."""
    from renderer.medical_formats import read_nifti as _read

    return _read(path, max_bytes, spacing=spacing)


_NAME_DIMS = re.compile(r"(\d+)x(\d+)x(\d+)")
_NAME_DTYPE = re.compile(r"(u?int(?:8|16|32)|float(?:32|64))(le|be)?(?![a-z0-9])", re.I)


def load_volume(
    path: str | os.PathLike,
    dims: tuple[int, int, int] | None = None,
    dtype: str | None = None,
    byteorder: str = "little",
    spacing: tuple[float, float, float] | None = None,
    max_bytes: int | Budget | None = None,
    header_bytes: int = 0,
    data_anywhere: bool = False,
) -> Volume:
    """Read any supported volume file, choosing the reader by suffix.

    Raw files (.raw, .raw.gz, .bin, .bin.gz) need ``dims`` and ``dtype``; when omitted they are
    taken from a name such as ``ct_head_256x256x113_uint16le.raw.gz``.  ``spacing`` overrides
    the file's own spacing.  ``max_bytes`` is the memory budget (a :class:`Budget` to count a
    whole frame); ``data_anywhere`` lets a detached NRRD header name a data file outside its
    own folder.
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
                f"{path} is a headerless raw file: pass --dims X Y Z and --dtype (one of "
                f"{', '.join(RAW_DTYPES)}), or name it like head_256x256x113_uint16le.raw"
            )
        vol = read_raw(
            path, dims, dtype, byteorder, spacing or (1.0, 1.0, 1.0), header_bytes, max_bytes
        )
    elif low.endswith((".vtk", ".vtk.gz")):
        vol = read_vtk(path, max_bytes, spacing=spacing)
    elif low.endswith((".nrrd", ".nhdr")):
        vol = read_nrrd(path, max_bytes, data_anywhere, spacing=spacing)
    elif low.endswith((".nii", ".nii.gz")):
        vol = read_nifti(path, max_bytes, spacing=spacing)
    else:
        raise VolumeError(f"{path}: unsupported volume format; supported files: {FORMATS}")
    if dims is not None and tuple(int(d) for d in dims) != vol.dims:
        raise VolumeError(f"{path} holds a {'x'.join(map(str, vol.dims))} volume, not the "
                          f"--dims {' '.join(map(str, dims))} asked for; drop --dims or fix it")
    if spacing is not None and tuple(spacing) != vol.spacing:
        vol = Volume(vol.data, tuple(spacing), vol.name, vol.source, dict(vol.meta))
    return vol
