"""The regular, overlapping block layout shared by ``decompose``, ``index`` and the FlowField.

Along each axis with ``n`` grid points (``n - 1`` cells), block ``b`` *owns* the cells
``[b*B, min((b+1)*B, n-1))`` (``B`` = ``blocks.size``), i.e. the closed box between grid points
``b*B`` and ``min((b+1)*B, n-1)``. It *stores* the points ``[b*B - GHOST_LO, (b+1)*B + GHOST_HI]``
clipped to ``[0, n-1]``, so the full 4-point Catmull-Rom stencil (cell i uses points i-1 .. i+2) of
any position inside the owned box lies in the block. At the domain edges the stencil is clamped
to ``[0, n-1]`` exactly as the global kernel clamps it, so a block interpolates bit-for-bit as the
global grid would. Every block array is padded (edge-replicated) to the same
``(B + GHOST_LO + GHOST_HI + 1)`` points per axis so the pool holds one uniform array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ..common.jit import CHECKED

GHOST_LO = 1
GHOST_HI = 2


@dataclass(frozen=True)
class BlockLayout:
    """Block geometry of a grid with ``shape`` points, ``origin``/``spacing`` (h), ``size`` cells."""

    shape: tuple[int, int, int]
    origin: tuple[float, float, float]
    spacing: tuple[float, float, float]
    size: int

    @property
    def blocks_per_axis(self) -> tuple[int, int, int]:
        return tuple(max(1, -(-(n - 1) // self.size)) for n in self.shape)

    @property
    def n_blocks(self) -> int:
        a, b, c = self.blocks_per_axis
        return a * b * c

    @property
    def block_points(self) -> int:
        """Points per axis of every stored (padded) block array."""
        return self.size + GHOST_LO + GHOST_HI + 1

    def axis_owned(self, axis: int) -> tuple[np.ndarray, np.ndarray]:
        """First and last owned grid point index of each block along ``axis`` → two (nb_axis,) int64."""
        n = self.shape[axis]
        first = np.arange(self.blocks_per_axis[axis], dtype=np.int64) * self.size
        last = np.minimum(first + self.size, n - 1)
        return first, last

    def axis_bounds(self) -> np.ndarray:
        """Physical owned bounds, float64 (2, 3, max_nb): [lo/hi, axis, block index along axis]."""
        nbmax = max(self.blocks_per_axis)
        out = np.full((2, 3, nbmax), np.nan)
        for a in range(3):
            first, last = self.axis_owned(a)
            out[0, a, :len(first)] = self.origin[a] + first * self.spacing[a]
            out[1, a, :len(first)] = self.origin[a] + last * self.spacing[a]
        return out

    def block_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-block integer and float tables, block id = (bx * nby + by) * nbz + bz.

        int64 (nb, 6): stored-array start point (3) and stored point count (3) per axis;
        float64 (nb, 9): owned lower bound (3), owned upper bound (3), center (3), in h.
        """
        nbs = self.blocks_per_axis
        bounds = self.axis_bounds()
        ints = np.empty((self.n_blocks, 6), np.int64)
        floats = np.empty((self.n_blocks, 9), np.float64)
        idx = np.indices(nbs).reshape(3, -1).T  # (nb, 3) in id order
        for a in range(3):
            first, last = self.axis_owned(a)
            start = np.maximum(first - GHOST_LO, 0)
            stop = np.minimum(last + GHOST_HI, self.shape[a] - 1)
            ints[:, a] = start[idx[:, a]]
            ints[:, 3 + a] = (stop - start + 1)[idx[:, a]]
            floats[:, a] = bounds[0, a, idx[:, a]]
            floats[:, 3 + a] = bounds[1, a, idx[:, a]]
        floats[:, 6:9] = 0.5 * (floats[:, 0:3] + floats[:, 3:6])
        return ints, floats


@njit(parallel=True, **CHECKED)
def gather_blocks(grid, starts, counts, out):
    """Copy every block of one snapshot ``grid`` (nx, ny, nz, 3) into ``out`` (nb, P, P, P, 3).

    Indices past a block's stored count are edge-replicated (padding only; never read by a query).
    """
    P = out.shape[1]
    for b in prange(starts.shape[0]):
        for a in range(P):
            ia = starts[b, 0] + min(a, counts[b, 3] - 1)
            for c in range(P):
                jc = starts[b, 1] + min(c, counts[b, 4] - 1)
                for d in range(P):
                    kd = starts[b, 2] + min(d, counts[b, 5] - 1)
                    for m in range(3):
                        out[b, a, c, d, m] = grid[ia, jc, kd, m]


@njit(parallel=True, **CHECKED)
def scatter_blocks(blocks, ids, starts, counts, out):
    """Inverse of :func:`gather_blocks` for the blocks ``ids``: write stored points into ``out`` grid."""
    for q in prange(ids.shape[0]):
        b = ids[q]
        for a in range(counts[b, 3]):
            for c in range(counts[b, 4]):
                for d in range(counts[b, 5]):
                    for m in range(3):
                        out[starts[b, 0] + a, starts[b, 1] + c, starts[b, 2] + d, m] = blocks[q, a, c, d, m]
