"""NRRD and NIfTI-1 readers (the self-describing formats of medical imaging).

Split from :mod:`renderer.io`, whose helpers they share; import them from there.
"""

from __future__ import annotations

import bz2
import gzip
import math
import os
import re
import struct
import zlib
from pathlib import Path

import numpy as np

from renderer.io import (
    _GZIP_MAGIC,
    _check_budget,
    _dims3,
    _finish,
    _line,
    _read,
    _require_file,
    _samples,
    _table,
)
from renderer.volume import Volume, VolumeError

_NRRD_TYPES = _table(  # spelled as _nrrd_type() normalises them: spaces to "_", no "_t"
    "signed_char:i1 int8:i1 uchar:u1 unsigned_char:u1 uint8:u1 short:i2 signed_short:i2 "
    "int16:i2 ushort:u2 unsigned_short:u2 uint16:u2 int:i4 signed_int:i4 int32:i4 uint:u4 "
    "unsigned_int:u4 uint32:u4 longlong:i8 long_long:i8 signed_long_long:i8 int64:i8 "
    "ulonglong:u8 unsigned_long_long:u8 uint64:u8 float:f4 double:f8"
)
_NRRD_ENCODINGS = "raw, gzip (gz), bzip2 (bz2), ascii (text, txt)"


def _nrrd_header(buf: bytes, path: Path) -> tuple[dict, int]:
    if not buf.startswith(b"NRRD000"):
        raise VolumeError(f"{path} is not a NRRD file (line 1 must be NRRD000x)")
    fields, pos = {}, buf.find(b"\n") + 1
    while 0 < pos < len(buf):
        text, pos = _line(buf, pos)
        if not text.strip():
            break  # a blank line ends the header; inline data follow
        if text.startswith("#"):
            continue
        key, sep, value = text.partition(": ")
        if sep and ":=" not in key:
            fields[key.strip().lower().replace("datafile", "data file")] = value.strip()
    return fields, (pos if pos > 0 else len(buf))


def _nrrd_spacing(fields: dict, ndim: int, path: Path) -> list[float]:
    if "spacings" in fields:
        vals = [float(v) for v in fields["spacings"].split()]
    elif "space directions" in fields:
        vecs = re.findall(r"\(([^)]*)\)|none", fields["space directions"])
        vals = [
            float(np.linalg.norm([float(c) for c in v.split(",")])) if v else math.nan for v in vecs
        ]
        vals = vals if len(vals) == ndim else [math.nan] * (ndim - len(vals)) + vals
    else:
        vals = [1.0] * ndim
    if len(vals) != ndim:
        raise VolumeError(f"{path}: NRRD spacings have {len(vals)} entries for {ndim} axes")
    return [v if math.isfinite(v) and v > 0 else 1.0 for v in vals]


def read_nrrd(path: str | os.PathLike, max_bytes: int | None = None) -> Volume:
    """Read a NRRD volume: inline or detached (``data file:``) data, raw/gzip/bzip2/ascii."""
    path = Path(path)
    _require_file(path)
    buf = path.read_bytes()
    fields, pos = _nrrd_header(buf, path)
    for need in ("type", "sizes", "encoding"):
        if need not in fields:
            raise VolumeError(f"{path}: NRRD header lacks the required '{need}:' field; add it")
    kind = re.sub(r"(short|long) int$", r"\1", fields["type"].lower().removesuffix("_t"))
    code = _NRRD_TYPES.get(kind.replace(" ", "_"))
    if code is None:
        raise VolumeError(
            f"{path}: NRRD type {fields['type']!r} is not supported; use one of "
            "int8, uint8, int16, uint16, int32, uint32, int64, uint64, float, double"
        )
    sizes = [int(s) for s in fields["sizes"].split()]
    spacing = _nrrd_spacing(fields, len(sizes), path)
    while len(sizes) > 3 and sizes[0] == 1:  # a leading length-1 axis (e.g. a 1-vector)
        sizes, spacing = sizes[1:], spacing[1:]
    if len(sizes) != 3:
        raise VolumeError(f"{path}: NRRD sizes {fields['sizes']!r} are not a 3-D volume")
    dims = _dims3(sizes, path)
    _check_budget(path, dims, max_bytes)
    enc = fields["encoding"].lower()
    endian = fields.get("endian", "little").lower()
    dt = np.dtype(("<" if endian == "little" else ">") + code)
    if code[1] != "1" and "endian" not in fields and enc not in ("ascii", "text", "txt"):
        raise VolumeError(f"{path}: NRRD {fields['type']} data need an 'endian:' field; add it")
    if "data file" in fields:
        spec = fields["data file"]
        if spec.upper().startswith("LIST") or len(spec.split()) > 1:
            raise VolumeError(
                f"{path}: multi-file NRRD data ({spec!r}) is not supported; concatenate the "
                "slices into one file and name it in 'data file:'"
            )
        data_path = Path(spec) if Path(spec).is_absolute() else path.parent / spec
        _require_file(data_path)
        data = data_path.read_bytes()
    else:
        data = buf[pos:]
    for _ in range(int(fields.get("line skip", 0))):
        data = data[data.find(b"\n") + 1 :]
    if enc not in ("raw", "ascii", "text", "txt", "gzip", "gz", "bzip2", "bz2"):
        raise VolumeError(f"{path}: NRRD encoding {enc!r} is not supported; use {_NRRD_ENCODINGS}")
    try:
        if enc in ("gzip", "gz"):
            data = gzip.decompress(data) if data[:2] == _GZIP_MAGIC else zlib.decompress(data)
        elif enc in ("bzip2", "bz2"):
            data = bz2.decompress(data)
    except (OSError, EOFError, ValueError, zlib.error) as e:
        raise VolumeError(
            f"{path}: NRRD {enc} data cannot be decompressed ({e}); the data are damaged "
            "or truncated: write the file again"
        ) from e
    text = enc in ("ascii", "text", "txt")
    skip = int(fields.get("byte skip", 0))
    if skip == -1 and not text:  # -1: the data are the last bytes of the file
        skip = max(0, len(data) - math.prod(dims) * dt.itemsize)
    arr = _samples(data, max(skip, 0), dims, dt, text, path)
    return _finish(arr, dims, spacing, path, "nrrd", encoding=enc)


# ----------------------------------------------------------------------------- NIfTI-1
_NIFTI_TYPES = {2: "u1", 4: "i2", 8: "i4", 16: "f4", 64: "f8", 256: "i1", 512: "u2", 768: "u4"}
_NIFTI_NAMES = "2 uint8, 4 int16, 8 int32, 16 float32, 64 float64, 256 int8, 512 uint16, 768 uint32"


def read_nifti(path: str | os.PathLike, max_bytes: int | None = None) -> Volume:
    """Read a single-file NIfTI-1 volume (.nii or .nii.gz), either byte order."""
    path = Path(path)
    head = _read(path, limit=352)
    if len(head) < 348:
        raise VolumeError(
            f"{path} is truncated: a NIfTI-1 header needs 348 bytes, found {len(head)}"
        )
    for o in "<>":
        if struct.unpack_from(o + "i", head, 0)[0] == 348:
            break
    else:
        raise VolumeError(
            f"{path} is not NIfTI-1 (sizeof_hdr is not 348); NIfTI-2 and ANALYZE files need "
            "converting to NIfTI-1 first (e.g. with nibabel or fslchfiletype)"
        )
    dim = struct.unpack_from(o + "8h", head, 40)
    datatype = struct.unpack_from(o + "h", head, 70)[0]
    pixdim = struct.unpack_from(o + "8f", head, 76)
    vox_offset, slope, inter = struct.unpack_from(o + "3f", head, 108)
    if head[344:348] != b"n+1\x00":  # 'ni1' marks a .hdr/.img pair
        raise VolumeError(
            f"{path}: NIfTI magic {head[344:348]!r} is not 'n+1' (one-file .nii); convert "
            ".hdr/.img pairs to .nii (e.g. with nibabel), or the header is damaged"
        )
    if not 3 <= dim[0] <= 7 or any(d != 1 for d in dim[4 : dim[0] + 1]):
        raise VolumeError(
            f"{path}: NIfTI dim={dim[: dim[0] + 1]} is not one 3-D volume; extract one volume"
        )
    if datatype not in _NIFTI_TYPES:
        raise VolumeError(
            f"{path}: NIfTI datatype {datatype} is not supported; use one of {_NIFTI_NAMES}"
        )
    dims = _dims3(dim[1:4], path)
    _check_budget(path, dims, max_bytes)
    dt = np.dtype(o + _NIFTI_TYPES[datatype])
    offset = max(int(vox_offset), 352)
    arr = _samples(
        _read(path, limit=offset + math.prod(dims) * dt.itemsize), offset, dims, dt, False, path
    )
    meta = dict(byteorder="little" if o == "<" else "big")
    if slope != 0 and math.isfinite(slope) and (slope, inter) != (1.0, 0.0):
        arr = arr.astype(np.float64) * slope + (inter if math.isfinite(inter) else 0.0)
        meta.update(scl_slope=slope, scl_inter=inter)
    spacing = [abs(p) if math.isfinite(p) and p != 0 else 1.0 for p in pixdim[1:4]]
    return _finish(arr, dims, spacing, path, "nifti", **meta)


# ----------------------------------------------------------------------------- dispatch
