"""The previous two-array pull scheme of the LBM (``PullLBMRun``) and the link tables only it uses: the
reference that ``simulate.solver.LBMRun`` (in-place AA streaming) is tested against bit for bit
(``tests/test_simulate.py``) and timed against (``benchmarks/bench_lbm.py``). Test-only code, kept
out of the package; it runs the pull kernels of ``simulate/lattice.py`` (``stream_collide``,
``rewrite_slots``, ``velocity_planes``, ``macroscopic``)."""

from __future__ import annotations

import numpy as np

from urbannav_cli.common.errors import fail
from urbannav_cli.simulate import lattice as lbm
from urbannav_cli.simulate.inflow import TurbulentInflow
from urbannav_cli.simulate.solver import LatticeSpec, _Run, boundary_cell_ids, boundary_links


def link_table(links: np.ndarray) -> np.ndarray:
    """(ncells, 19) links as the q-major int32 table of :func:`lattice.stream_collide`."""
    if links.size and links.max() >= 2**31:
        fail(f"{links.max()} populations are too many for 32-bit link indices")
    return np.ascontiguousarray(links.T).ravel().astype(np.int32)


def bulk_addresses(spec: LatticeSpec, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the bulk pass reads each population of ``cells``: (ncells, 19) int64 flat indices
    ``q·ncell + source_plane·plane + m - (c_x·ny + c_y)`` (m: in-plane index, no wrap handling), and
    a mask (ncells, 19) of those that stay inside the source plane."""
    nx, ny, nz = spec.shape
    plane, ncell = nx * ny, spec.ncell
    z, m = np.divmod(cells, plane)
    addr = np.empty((cells.size, lbm.Q), np.int64)
    in_plane = np.empty((cells.size, lbm.Q), bool)
    for q, (cx, cy, cz) in enumerate(lbm.C):
        src_m = m - (cx * ny + cy)
        in_plane[:, q] = (src_m >= 0) & (src_m < plane)
        addr[:, q] = q * ncell + ((z - cz) % nz) * plane + src_m
    return addr, in_plane


def wall_shortcuts(spec: LatticeSpec, cells: np.ndarray, links: np.ndarray):
    """Boundary cells the bulk pass can compute itself once some source slots are rewritten.

    For a fluid boundary cell that the bulk loop covers (in-plane index in [ny+1, plane-ny-1)), a
    population whose link differs from the bulk address can be fixed before the step by writing the
    link's value into that address, when the address stays in its plane: then it is a slot whose true
    value nobody needs (a solid cell's, or a ground/top cell's population leaving the domain in y,
    reached through the flat y wrap). ``links``: (ncells, 19) from :func:`boundary_links` (untransposed).
    Returns (mask of such cells, src, dst): the pre-step rewrite ``f[dst] = old f[src]``.
    """
    nx, ny, nz = spec.shape
    plane = nx * ny
    addr, in_plane = bulk_addresses(spec, cells)
    m = cells % plane
    differs = links != addr
    ok = (m >= ny + 1) & (m < plane - ny - 1) & (in_plane | ~differs).all(axis=1)
    src, dst = links[ok][differs[ok]], addr[ok][differs[ok]]
    if np.unique(dst).size != dst.size:
        raise AssertionError("wall_shortcuts: a bulk source slot is claimed twice")
    return ok, src.astype(np.int64), dst.astype(np.int64)


class PullLBMRun(_Run):
    """The previous two-array pull scheme (``lattice.stream_collide``), kept as the reference that
    ``LBMRun`` is tested against bit for bit and timed against (``benchmarks/bench_lbm.py``)."""

    def __init__(self, spec: LatticeSpec, inflow: TurbulentInflow):
        super().__init__(spec, inflow)
        nx, ny, nz = spec.shape
        n = spec.ncell
        cells = boundary_cell_ids(spec)
        solid = spec.solid[cells] == 1
        plane_edges = np.arange(nz + 1) * nx * ny
        fluid = cells[~solid]
        links = boundary_links(spec, fluid)
        # Ground, top and building-wall cells the bulk pass computes after a pre-step rewrite of the
        # slots it reads (lattice.rewrite_slots); the old values of those slots are saved for the links.
        shortcut, self.rewrite_src, self.rewrite_dst = wall_shortcuts(spec, fluid, links)
        self.boundary = fluid[~shortcut]
        links = links[~shortcut]
        # Populations (19·ncell), inlet ghost populations (19·ny·nz), saved old values of the
        # rewritten slots (nr), scratch (nr).
        self.save_base = lbm.Q * (n + ny * nz)
        nr = self.rewrite_dst.size
        order = np.argsort(self.rewrite_dst)
        hit = np.searchsorted(self.rewrite_dst[order], links).clip(0, max(nr - 1, 0))
        rewritten = (nr > 0) & (self.rewrite_dst[order][hit] == links) if nr else np.zeros(links.shape, bool)
        links = np.where(rewritten, self.save_base + order[hit], links)
        self.links = link_table(links)
        self.f = np.zeros(self.save_base + 2 * nr, np.float32)
        self.f_next = np.zeros_like(self.f)
        self._views = {id(a): lbm.output_views(a, n) for a in (self.f, self.f_next)}
        self.plane_start = np.searchsorted(self.boundary, plane_edges).astype(np.int64)
        self.solid_cells = cells[solid]
        self.solid_start = np.searchsorted(self.solid_cells, plane_edges).astype(np.int64)
        self.initialise()

    def initialise(self) -> None:
        """Equilibrium at ρ = 1 with the mean inlet profile everywhere, at rest inside buildings."""
        self.f[:lbm.Q * self.spec.ncell] = self.initial_populations()
        self.step_count = 0

    def populations(self) -> np.ndarray:
        """The post-collision populations (19·ncell,) (a view)."""
        return self.f[:lbm.Q * self.spec.ncell]

    def advance(self, steps: int) -> None:
        """Advance ``steps`` lattice steps (inlet updated every step)."""
        nx, ny, nz = self.spec.shape
        ul = np.float32(self.spec.u_lattice)
        for _ in range(steps):
            lbm.write_inlet_ghosts(self.f, self.spec.ncell, self._inlet(), ul)
            if self.wale:   # eddy viscosity from the velocity of the current (previous step's) populations
                self.update_wale_viscosity()
            lbm.rewrite_slots(self.f, self.rewrite_src, self.rewrite_dst, self.save_base)
            lbm.stream_collide(self.f, self._views[id(self.f_next)], nx, ny, nz, self.tau0, self.smag2,
                               self.nu_t, self.nu_t_stride, self.boundary, self.plane_start, self.links, self.solid_cells,
                               self.solid_start)
            self.f, self.f_next = self.f_next, self.f
            self.step_count += 1

    def _velocity(self, ux, uy, uz) -> None:
        nx, ny, nz = self.spec.shape
        lbm.velocity_planes(self.f, nx, ny, nz, ux, uy, uz)

    def update_macroscopic(self) -> None:
        """Fill ``rho`` and ``u`` (lattice units) from the current populations."""
        lbm.macroscopic(self.f, self.spec.ncell, self.rho, self.u)
