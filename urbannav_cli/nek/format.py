"""Byte layout of a Nek5000 ``#std`` field file, shared by the reader and the writer.

::

    bytes 0-131   ASCII header  "#std wdsz lx1 ly1 lz1 nel nelgt time istep fid nfiles rdcode ..."
    bytes 132-135 endian tag    float32 6.54321 in the file's byte order
    nel int32     element map   global element ids (1-based Nek5000, 0-based Neko)
    data blocks   rdcode order X U P T Snn; per element: comp0[lz][ly][lx], comp1, (comp2)
    3D only       float32 (min, max) per element and component, per field, in the same order
"""

from __future__ import annotations

import numpy as np

HEADER_BYTES = 132
TAG_BYTES = 4
ENDIAN_TAG = np.float32(6.54321)
MAGIC = b"#std"


def gll_points(n: int) -> np.ndarray:
    """The ``n`` Gauss-Lobatto-Legendre nodes on [-1, 1], ascending, float64 (n >= 2).

    Interior nodes are the roots of P'_{n-1}, found by Newton iteration from Chebyshev-Gauss-Lobatto
    guesses; the result is symmetrised so x[i] == -x[n-1-i] exactly.
    """
    if n < 2:
        raise ValueError(f"gll_points: need n >= 2, got {n}")
    N = n - 1
    x = -np.cos(np.pi * np.arange(n) / N)
    for _ in range(100):
        # Legendre recursion for P_N and P_{N-1} at x.
        p_prev, p = np.ones_like(x), x.copy()
        for k in range(2, N + 1):
            p_prev, p = p, ((2 * k - 1) * x * p - (k - 1) * p_prev) / k
        # Newton on (1 - x^2) P'_N = N (P_{N-1} - x P_N)  (standard LGL iteration).
        dx = (x * p - p_prev) / (n * p)
        x = x - dx
        if np.max(np.abs(dx)) < 1e-16:
            break
    x[0], x[-1] = -1.0, 1.0
    x = 0.5 * (x - x[::-1])
    return x


def field_components(rdcode: str, ndim: int) -> list[tuple[str, int]]:
    """``[(name, ncomp)]`` in file order for an rdcode like ``XUPTS02`` (names X U P T S01 S02 ...)."""
    out: list[tuple[str, int]] = []
    i = 0
    while i < len(rdcode):
        c = rdcode[i]
        if c in "XU":
            out.append((c, ndim))
        elif c in "PT":
            out.append((c, 1))
        elif c == "S":
            digits = rdcode[i + 1:i + 3]
            if len(digits) != 2 or not digits.isdigit():
                raise ValueError(f"rdcode {rdcode!r}: 'S' must be followed by two digits")
            out.extend((f"S{k + 1:02d}", 1) for k in range(int(digits)))
            i += 2
        else:
            raise ValueError(f"rdcode {rdcode!r}: unknown field letter {c!r}")
        i += 1
    return out


def float_dtype(wdsz: int, big_endian: bool) -> np.dtype:
    return np.dtype(("f4" if wdsz == 4 else "f8")).newbyteorder(">" if big_endian else "<")


def int_dtype(big_endian: bool) -> np.dtype:
    return np.dtype("i4").newbyteorder(">" if big_endian else "<")
