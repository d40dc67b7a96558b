"""The LBM flow as a Nek5000 case: hexahedral elements on the lattice, fields at GLL points.

Elements are cubes of ``element_cells`` lattice cells, aligned with the building faces; those inside
a building are absent (as in a body-fitted mesh). Each has ``lx1³`` GLL points, ordered x fastest
(Nek5000 ``[lz][ly][lx]``). Fields are sampled from the cell-centred lattice by trilinear
interpolation: spanwise periodic, clamped at inlet/outlet/top; solid nodes (buildings, the ghost row
below the ground) count as velocity 0 and are left out of the pressure average.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numba as nb
import numpy as np

from ..common.jit import EXACT
from ..nek.writer import gll_points, write_series, write_std
from .solver import LatticeSpec

CASE_NAME = "urban"
FILE_TEMPLATE = f"{CASE_NAME}%01d.f%05d"


def field_file_name(index: int) -> str:
    """Name of the ``index``-th (1-based) field file: ``urban0.f00001``."""
    return FILE_TEMPLATE % (0, index)


@dataclass
class ElementSampler:
    """GLL sampling of lattice fields. ``coords``: (nel, 3, lx1, lx1, lx1) float32 in h;
    ``element_ids``: (nel,) 1-based; ``cells``/``w_velocity``/``w_pressure``: (npts, 8) stencils."""

    lx1: int
    coords: np.ndarray
    element_ids: np.ndarray
    cells: np.ndarray
    w_velocity: np.ndarray
    w_pressure: np.ndarray

    @property
    def nel(self) -> int:
        return self.element_ids.size

    def sample(self, u_lattice_cells: np.ndarray, rho_cells: np.ndarray, u_scale: float):
        """Velocity (nel, 3, lz, ly, lx) in U∞ and pressure (nel, lz, ly, lx) in ρU∞² at the GLL points,
        from lattice ``u`` (ncell, 3) and ``rho`` (ncell,) in lattice units (``u_scale`` = u_lattice)."""
        npts = self.cells.shape[0]
        vel = np.empty((3, npts), np.float32)
        pres = np.empty(npts, np.float32)
        _sample(self.cells, self.w_velocity, self.w_pressure, u_lattice_cells, rho_cells,
                np.float32(1.0 / u_scale), np.float32(1.0 / (3.0 * u_scale ** 2)), vel, pres)
        n, lx = self.nel, self.lx1
        velocity = vel.reshape(3, n, lx, lx, lx).transpose(1, 0, 2, 3, 4)
        return velocity, pres.reshape(n, lx, lx, lx)


@nb.njit(parallel=True, **EXACT)
def _sample(cells, w_vel, w_p, u, rho, inv_u, p_scale, vel, pres):
    for p in nb.prange(cells.shape[0]):
        ux = np.float32(0.0)
        uy = np.float32(0.0)
        uz = np.float32(0.0)
        pr = np.float32(0.0)
        for c in range(8):
            cell = cells[p, c]
            wv = w_vel[p, c]
            ux += wv * u[cell, 0]
            uy += wv * u[cell, 1]
            uz += wv * u[cell, 2]
            pr += w_p[p, c] * (rho[cell] - np.float32(1.0))
        vel[0, p] = ux * inv_u
        vel[1, p] = uy * inv_u
        vel[2, p] = uz * inv_u
        pres[p] = pr * p_scale


def element_sampler(spec: LatticeSpec, element_cells: int, lx1: int) -> ElementSampler:
    """Elements of ``element_cells``³ cells outside the buildings, with their GLL stencils."""
    ne = np.array(spec.shape) // element_cells
    size = element_cells * spec.dx
    ex, ey, ez = np.meshgrid(*(np.arange(n) for n in ne), indexing="ij")
    corner = spec.lower[None, :] + np.stack([ex.ravel(), ey.ravel(), ez.ravel()], axis=1) * size  # (ne, 3)
    centre = corner + 0.5 * size
    keep = np.ones(len(corner), bool)
    for box in spec.buildings:
        inside = np.ones(len(corner), bool)
        for a in range(3):
            inside &= (centre[:, a] > box[a][0]) & (centre[:, a] < box[a][1])
        keep &= ~inside
    # Order elements z slowest, then y, then x (Nek5000-like lexicographic order).
    order = np.lexsort((ex.ravel(), ey.ravel(), ez.ravel()))
    order = order[keep[order]]
    corner = corner[order]
    nel = len(corner)
    r = 0.5 * (gll_points(lx1) + 1.0) * size                                       # (lx1,)
    # Points (nel, lz, ly, lx, 3) with x fastest.
    pz, py, px = np.meshgrid(r, r, r, indexing="ij")
    pts = corner[:, None, None, None, :] + np.stack([px, py, pz], -1)[None]
    coords = np.ascontiguousarray(np.moveaxis(pts, -1, 1), dtype=np.float32)      # (nel, 3, lz, ly, lx)
    cells, w_vel, w_p = _stencils(spec, pts.reshape(-1, 3))
    return ElementSampler(lx1=lx1, coords=coords, element_ids=np.arange(1, nel + 1, dtype=np.int32),
                          cells=cells, w_velocity=w_vel, w_pressure=w_p)


def _stencils(spec: LatticeSpec, points: np.ndarray):
    """Trilinear stencils (npts, 8) of flat cell ids and weights for ``points`` (npts, 3) in h."""
    nx, ny, nz = spec.shape
    xi = (points - spec.lower) / spec.dx - 0.5                                     # node coordinates
    i0 = np.floor(xi).astype(np.int64)
    frac = (xi - i0).astype(np.float32)
    solid = spec.solid.astype(bool)
    cells = np.empty((len(points), 8), np.int64)
    weights = np.empty((len(points), 8), np.float32)
    fluid = np.empty((len(points), 8), bool)
    for c in range(8):
        o = np.array([(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1])
        idx = i0 + o
        w = np.prod(np.where(o == 1, frac, 1.0 - frac), axis=1)
        ghost = idx[:, 1] < 0                                                       # below the ground
        ix = np.clip(idx[:, 0], 0, nx - 1)
        iy = np.clip(idx[:, 1], 0, ny - 1)
        iz = idx[:, 2] % nz
        cell = iz * nx * ny + ix * ny + iy
        cells[:, c] = cell
        weights[:, c] = w
        fluid[:, c] = ~ghost & ~solid[cell]
    w_vel = np.where(fluid, weights, 0.0).astype(np.float32)
    total = np.where(fluid, weights, 0.0).sum(axis=1, keepdims=True)
    w_p = (np.where(fluid, weights, 0.0) / np.maximum(total, 1e-12)).astype(np.float32)
    return cells, w_vel, w_p


def write_snapshot(case_dir: Path, index: int, sampler: ElementSampler, velocity, pressure,
                   time: float, istep: int) -> Path:
    """Write field file ``index`` (1-based); geometry only in the first file, as Nek5000 does."""
    path = Path(case_dir) / field_file_name(index)
    lx = sampler.lx1
    write_std(path, lx1=lx, ly1=lx, lz1=lx, time=time, istep=istep, element_ids=sampler.element_ids,
              coords=sampler.coords if index == 1 else None, velocity=velocity, pressure=pressure)
    return path


def write_case(case_dir: Path, count: int) -> Path:
    """Write the ``urban.nek5000`` series file for ``count`` field files in ``case_dir``."""
    path = Path(case_dir) / f"{CASE_NAME}.nek5000"
    write_series(path, FILE_TEMPLATE, 1, count)
    return path
