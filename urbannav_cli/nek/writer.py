"""Write Nek5000 ``#std`` field files and ``<case>.nek5000`` series files."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..common.atomic import atomic_file
from ..common.errors import fail
from .format import ENDIAN_TAG, HEADER_BYTES, float_dtype, gll_points, int_dtype

__all__ = ["write_std", "write_series", "gll_points"]


def _fortran_e(value: float, width: int = 20, digits: int = 13) -> str:
    """Fortran ``E20.13`` formatting: ``0.3141592653590E+01``."""
    if value == 0.0:
        mant, exp = 0.0, 0
    else:
        exp = int(np.floor(np.log10(abs(value)))) + 1
        mant = value / 10.0 ** exp
        if abs(round(mant, digits)) >= 1.0:  # rounding carried into the next decade
            mant, exp = mant / 10.0, exp + 1
    sign = "-" if mant < 0 else ""
    text = f"{sign}0.{int(round(abs(mant) * 10 ** digits)):0{digits}d}E{exp:+03d}"
    return text.rjust(width)


def _header(wdsz, lx1, ly1, lz1, nel, nelgt, time, istep, fid, nfiles, rdcode) -> bytes:
    text = (f"#std {wdsz:1d} {lx1:2d} {ly1:2d} {lz1:2d} {nel:10d} {nelgt:10d} {_fortran_e(time)} "
            f"{istep:9d} {fid:6d} {nfiles:6d} {rdcode:<10s}")
    if len(text) > HEADER_BYTES:
        fail(f"#std header too long ({len(text)} > {HEADER_BYTES} bytes): {text!r}")
    return text.ljust(HEADER_BYTES).encode("ascii")


def _check(name: str, array, shape: tuple) -> np.ndarray:
    arr = np.asarray(array)
    if arr.shape != shape:
        fail(f"write_std: {name} has shape {arr.shape}, expected {shape}")
    return arr


def write_std(path, *, lx1: int, ly1: int, lz1: int, time: float, istep: int, element_ids,
              coords=None, velocity=None, pressure=None, temperature=None, scalars: Sequence = (),
              nelgt: int | None = None, fid: int = 0, nfiles: int = 1, wdsz: int = 4,
              big_endian: bool = False, metadata: bool = True) -> None:
    """Write one ``#std`` file holding ``nel`` elements.

    Vector fields (``coords``, ``velocity``) are (nel, ndim, lz1, ly1, lx1) with ndim = 3, or 2 when
    ``lz1 == 1`` (2D); scalar fields (``pressure``, ``temperature``, each of ``scalars``) are
    (nel, lz1, ly1, lx1). ``element_ids`` (nel,) are the global ids written to the element map
    (1-based for Nek5000). ``wdsz`` 4 or 8 bytes per value. In 3D the float32 per-element min/max
    metadata is appended as Nek5000 does (``metadata=False`` omits it). The file appears atomically.
    """
    if wdsz not in (4, 8):
        fail(f"write_std: wdsz must be 4 or 8, got {wdsz}")
    ids = np.asarray(element_ids)
    if ids.ndim != 1:
        fail(f"write_std: element_ids must be 1-D, got shape {ids.shape}")
    nel = ids.size
    ndim = 2 if lz1 == 1 else 3
    vshape, sshape = (nel, ndim, lz1, ly1, lx1), (nel, lz1, ly1, lx1)
    blocks: list[np.ndarray] = []  # each (nel, ncomp, npts)
    rdcode = ""
    for letter, arr, shape in (("X", coords, vshape), ("U", velocity, vshape),
                               ("P", pressure, sshape), ("T", temperature, sshape)):
        if arr is not None:
            rdcode += letter
            blocks.append(_check(letter, arr, shape).reshape(nel, -1, lx1 * ly1 * lz1))
    scalars = list(scalars)
    if scalars:
        if len(scalars) > 99:
            fail(f"write_std: at most 99 passive scalars, got {len(scalars)}")
        rdcode += f"S{len(scalars):02d}"
        blocks.extend(_check(f"scalar {k}", s, sshape).reshape(nel, 1, -1) for k, s in enumerate(scalars))
    if not blocks:
        fail("write_std: no field to write")
    if nelgt is None:
        nelgt = nel
    fdt, idt = float_dtype(wdsz, big_endian), int_dtype(big_endian)
    with atomic_file(path) as tmp, open(tmp, "wb") as f:
        f.write(_header(wdsz, lx1, ly1, lz1, nel, nelgt, float(time), int(istep), fid, nfiles, rdcode))
        f.write(np.array([ENDIAN_TAG], dtype=np.dtype("f4").newbyteorder(">" if big_endian else "<")).tobytes())
        f.write(ids.astype(idt).tobytes())
        for block in blocks:
            f.write(np.ascontiguousarray(block, dtype=fdt).tobytes())
        if ndim == 3 and metadata:
            for block in blocks:
                # (nel, ncomp, 2): min and max of each element and component, float32.
                mm = np.stack([block.min(axis=2), block.max(axis=2)], axis=2)
                f.write(np.ascontiguousarray(mm, dtype=float_dtype(4, big_endian)).tobytes())


def write_series(path_nek5000, filetemplate: str, firsttimestep: int, numtimesteps: int) -> None:
    """Write a ``<case>.nek5000`` series file (VisIt/ParaView format).

    ``filetemplate`` is like ``case%01d.f%05d`` (file id, step), relative to the series file's folder.
    """
    path = Path(path_nek5000)
    text = (f" filetemplate: {filetemplate}\n firsttimestep: {int(firsttimestep)}\n"
            f" numtimesteps: {int(numtimesteps)}\n")
    with atomic_file(path) as tmp:
        tmp.write_text(text)
        os.chmod(tmp, 0o644)
