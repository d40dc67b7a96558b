"""The urban-flow LBM run: lattice set-up from the config, time stepping, blow-up detection.

Units: the lattice spacing is ``dx = 1 / cells_per_h`` (h); U∞ is ``u_lattice`` lattice units per
step, so one step is ``dt_step = u_lattice * dx`` h/U∞. ``u_lattice`` is adjusted (down, by at most
a few %) so that a snapshot interval Δt_s is a whole number of steps:
``steps_per_snapshot = ceil(Δt_s / (u_lattice_requested * dx))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..common.errors import fail
from . import lattice as lbm
from .inflow import TurbulentInflow

U_MAX_LATTICE = 0.35   # |u| above this (lattice units, Mach ≈ 0.6) counts as a blow-up
# Limits checked before a run (lattice_spec; measured values in docs/simulate.md, "Limits"):
U_PEAK = 4.0           # U∞: bound on the flow's peak speed (3.3 U∞ measured: h/32, Re_h 1e4, WALE, t = 2.5)
TAU_MARGIN_MIN = 2.0 ** -24 / 0.02   # τ0 − 1/2 below this: float32 τ0 misses ν by more than 1 %
RE_CELL_NO_MODEL = 125.0   # U∞Δx/ν without a subgrid model: 125 stable, 187 blew up (h/8, 10 h/U∞)


@dataclass
class LatticeSpec:
    """Lattice geometry and time step derived from the config (all lengths in h, times in h/U∞)."""

    lower: np.ndarray          # (3,) domain lower corner
    cells_per_h: int
    shape: tuple               # (nx, ny, nz)
    solid: np.ndarray          # uint8 (nz, nx, ny) flattened order: 1 inside a building
    u_lattice: float           # U∞ in lattice units (adjusted)
    steps_per_snapshot: int
    re_h: float
    smagorinsky: float         # Smagorinsky constant Cs (used when sgs_model is "smagorinsky")
    sgs_model: str             # "smagorinsky" | "wale"
    wale_cw: float             # WALE constant Cw (used when sgs_model is "wale")
    buildings: list = field(default_factory=list)

    @property
    def dx(self) -> float:
        return 1.0 / self.cells_per_h

    @property
    def dt_step(self) -> float:
        """Physical time of one lattice step, h/U∞."""
        return self.u_lattice * self.dx

    @property
    def tau0(self) -> float:
        return lbm.tau_from_viscosity(self.u_lattice * self.cells_per_h / self.re_h)

    @property
    def ncell(self) -> int:
        return int(np.prod(self.shape))

    def node_coords(self, axis: int) -> np.ndarray:
        """Cell-centre coordinates (h) along ``axis``."""
        return self.lower[axis] + (np.arange(self.shape[axis]) + 0.5) * self.dx

    def cell_location(self, cell: int) -> str:
        """``"node (i, j, k) at (x, y, z) h"`` for flat cell id ``cell``."""
        nx, ny, nz = self.shape
        k, rest = divmod(int(cell), nx * ny)
        i, j = divmod(rest, ny)
        x, y, z = (self.lower + (np.array([i, j, k]) + 0.5) * self.dx)
        return f"lattice node (i={i}, j={j}, k={k}) at (x={x:.3f}, y={y:.3f}, z={z:.3f}) h"


def _cells_along(lo: float, hi: float, cells_per_h: int, what: str) -> int:
    n = (hi - lo) * cells_per_h
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        fail(f"config simulate.cells_per_h={cells_per_h}: {what} = {hi - lo:g} h is not a whole number of cells")
    return int(round(n))


def lattice_spec(cfg: dict, snapshot_dt: float | None = None) -> LatticeSpec:
    """Build the :class:`LatticeSpec` for ``cfg``; buildings must sit on whole element faces."""
    sim, dom = cfg["simulate"], cfg["domain"]
    n = int(sim["cells_per_h"])
    element = int(sim["element_cells"])
    lower = np.array([dom["x"][0], dom["y"][0], dom["z"][0]], float)
    upper = np.array([dom["x"][1], dom["y"][1], dom["z"][1]], float)
    shape = tuple(_cells_along(lower[a], upper[a], n, f"domain.{'xyz'[a]} length") for a in range(3))
    for a, size in enumerate(shape):
        if size % element:
            fail(f"config simulate.element_cells={element}: domain.{'xyz'[a]} has {size} cells, "
                 f"not a multiple of element_cells")
    if min(shape) < 4:
        fail(f"config simulate.cells_per_h={n}: lattice {shape} is too small (need >= 4 cells per axis)")
    nx, ny, nz = shape
    # solid[k, i, j] in flat (z, x, y) order.
    centres = [lower[a] + (np.arange(shape[a]) + 0.5) / n for a in range(3)]
    solid = np.zeros((nz, nx, ny), np.uint8)
    for b, box in enumerate(dom["buildings"]):
        for a in range(3):
            for face in box[a]:
                cells = (face - lower[a]) * n / element
                if abs(cells - round(cells)) > 1e-6:
                    fail(f"config domain.buildings[{b}]: face {'xyz'[a]} = {face:g} does not lie on an element "
                         f"face (simulate.cells_per_h={n}, element_cells={element})")
        inside = [(centres[a] > box[a][0]) & (centres[a] < box[a][1]) for a in range(3)]
        solid |= (inside[2][:, None, None] & inside[0][None, :, None] & inside[1][None, None, :]).astype(np.uint8)
    dt_s = float(snapshot_dt if snapshot_dt is not None else cfg["snapshots"]["dt"])
    steps = max(1, math.ceil(dt_s * n / float(sim["u_lattice"]) - 1e-9))
    check_limits(sim, u_lattice=dt_s * n / steps)
    return LatticeSpec(lower=lower, cells_per_h=n, shape=shape, solid=solid.ravel(),
                       u_lattice=dt_s * n / steps, steps_per_snapshot=steps, re_h=float(sim["re_h"]),
                       smagorinsky=float(sim["smagorinsky"]), sgs_model=str(sim["sgs_model"]),
                       wale_cw=float(sim["wale_cw"]), buildings=[list(map(list, b)) for b in dom["buildings"]])


def check_limits(sim: dict, u_lattice: float) -> None:
    """One-line error (``fail``) before the run when ``sim`` (the ``simulate`` section, with the
    effective ``u_lattice``) asks for what the solver cannot hold: a Mach number whose peak speeds
    pass the blow-up bound, a τ0 too close to 1/2 for float32, or, without a subgrid model, a cell
    Reynolds number above the measured stable one."""
    n, re_h = int(sim["cells_per_h"]), float(sim["re_h"])
    if u_lattice * U_PEAK > U_MAX_LATTICE:
        fail(f"config simulate.u_lattice={sim['u_lattice']:g}: U∞ = {u_lattice:.4g} lattice units puts the flow's "
             f"peak speed (~{U_PEAK:g} U∞) above the solver's {U_MAX_LATTICE} (Mach limit); use u_lattice <= "
             f"{U_MAX_LATTICE / U_PEAK:.4f}")
    margin = 3.0 * u_lattice * n / re_h
    if margin < TAU_MARGIN_MIN:
        fail(f"config simulate.re_h={re_h:g}: tau0 - 1/2 = {margin:.2g} at cells_per_h={n}, u_lattice={u_lattice:.4g} "
             f"is below {TAU_MARGIN_MIN:.2g}, where float32 cannot hold the molecular viscosity within 1 %")
    no_model = (float(sim["smagorinsky"]) == 0.0 if sim["sgs_model"] == "smagorinsky" else float(sim["wale_cw"]) == 0.0)
    if no_model and re_h / n > RE_CELL_NO_MODEL:
        key = "smagorinsky" if sim["sgs_model"] == "smagorinsky" else "wale_cw"
        fail(f"config simulate.re_h={re_h:g}: the cell Reynolds number re_h/cells_per_h = {re_h / n:.4g} is above "
             f"{RE_CELL_NO_MODEL:g}, the most the solver holds without a subgrid model (simulate.{key} = 0); "
             f"use a subgrid model or cells_per_h >= {math.ceil(re_h / RE_CELL_NO_MODEL)}")


def boundary_cell_ids(spec: LatticeSpec) -> np.ndarray:
    """Flat ids (int64) of cells the bulk pass gets wrong: domain faces (x, y), solid cells and
    fluid cells with a solid neighbour."""
    nx, ny, nz = spec.shape
    solid = spec.solid.reshape(nz, nx, ny).astype(bool)
    mark = solid.copy()
    mark[:, [0, -1], :] = True
    mark[:, :, [0, -1]] = True
    for cx, cy, cz in lbm.C[1:]:
        neighbour_solid = np.roll(solid, shift=(cz, cx, cy), axis=(0, 1, 2))  # solid at x - c
        mark |= neighbour_solid
    return np.flatnonzero(mark.ravel()).astype(np.int64)


def boundary_links(spec: LatticeSpec, cells: np.ndarray) -> np.ndarray:
    """Links (ncells, 19) int64 (see ``tests/lbm_reference.link_table`` for the kernel's form), entry (n, q):

    the flat index into the populations (and their inlet-ghost tail) of the value that streams into
    cell n along c_q; for the inlet ghost node (j, k) that is ``19·ncell + q·ny·nz + j·nz + k``
    (see :func:`lattice.write_inlet_ghosts`). Rules, in priority order: ground
    (half-way bounce-back), top (specular reflection, free slip), inlet ghost, outlet ghost
    (copy of the last plane: zero gradient), building (half-way bounce-back), plain pull. A building
    that reaches the outlet plane (a channel's upper wall) bounces back there too: the outlet copy of a
    solid cell would stream a solid's slot into the fluid (and, in the AA layout, a slot that another
    link's fix-up writes).
    """
    nx, ny, nz = spec.shape
    plane, ncell = nx * ny, spec.ncell
    z, rest = np.divmod(cells, plane)
    x, y = np.divmod(rest, ny)
    links = np.empty((cells.size, lbm.Q), np.int64)
    for q, (cx, cy, cz) in enumerate(lbm.C):
        sx, sy, sz = x - cx, y - cy, (z - cz) % nz
        inside = (sx >= 0) & (sy >= 0) & (sy < ny)                             # or past the outlet: its copy
        src_cell = sz * plane + np.clip(sx, 0, nx - 1) * ny + np.clip(sy, 0, ny - 1)
        link = q * ncell + src_cell                                            # plain pull / outlet copy
        link = np.where(inside & (spec.solid[src_cell] == 1), lbm.OPPOSITE[q] * ncell + cells, link)
        link = np.where(sx < 0, lbm.Q * ncell + q * ny * nz + np.clip(sy, 0, ny - 1) * nz + sz, link)
        top = lbm.MIRROR_Y[q] * ncell + sz * plane + np.clip(sx, 0, nx - 1) * ny + y
        link = np.where(sy >= ny, top, link)
        link = np.where(sy < 0, lbm.OPPOSITE[q] * ncell + cells, link)
        links[:, q] = link
    return links


class BlowUpError(Exception):
    """Raised by :meth:`LBMRun.check` with the step and lattice location in the message."""


def fluid_runs(spec: LatticeSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Runs of consecutive fluid cells along y, the units of the AA kernels' inner loop.

    Returns (run_m, run_len, run_nu, run_start), int64: padded in-plane index of each run's first
    cell (``(x + 1)·(ny + 2) + y + 1``), its length, its unpadded in-plane index ``x·ny + y``, and
    (nz + 1,) plane starts (runs of plane z are ``run_start[z]:run_start[z + 1]``)."""
    nx, ny, nz = spec.shape
    fluid = np.zeros((nz, nx, ny + 2), bool)
    fluid[:, :, 1:-1] = spec.solid.reshape(nz, nx, ny) == 0
    step = np.diff(fluid.astype(np.int8), axis=2)          # +1 where a run starts, -1 after it ends
    z, x, y0 = np.nonzero(step == 1)                       # y0: first fluid y of the run
    _, _, y1 = np.nonzero(step == -1)                      # y1: one past the last (same order)
    run_m = (x + 1) * (ny + 2) + y0 + 1
    run_start = np.searchsorted(z, np.arange(nz + 1)).astype(np.int64)
    return run_m.astype(np.int64), (y1 - y0).astype(np.int64), (x * ny + y0).astype(np.int64), run_start


def aa_fixups(spec: LatticeSpec, layout_odd: bool) -> tuple[np.ndarray, np.ndarray]:
    """The pre-step slot copies (src, dst), int64, that make every fluid cell's plain AA update see
    the boundary conditions of :func:`boundary_links`, before a step that starts from the layout
    after an odd (``layout_odd``) or even step (see ``lattice.aa_slot``).

    For each boundary link (cell x, population q) the step reads the slot where node x - c_q would
    have put post-collision population q; where the link names another value (bounce-back, free-slip
    top, outlet copy, inlet ghost equilibrium in the array's tail), that value is copied there. The
    targets are ghost-, solid- or link-owned slots, never a source: checked here."""
    nx, ny, nz = spec.shape
    ncell = spec.ncell
    ncp = (nx + 2) * (ny + 2) * nz
    cells = boundary_cell_ids(spec)
    cells = cells[spec.solid[cells] == 0]
    links = boundary_links(spec, cells)                    # (n, 19) indices in the pull layout
    z, rest = np.divmod(cells, nx * ny)
    x, y = np.divmod(rest, ny)
    src, dst = [], []
    for q, (cx, cy, cz) in enumerate(lbm.C):
        target = lbm.aa_slot(q, x - cx, y - cy, z - cz, layout_odd, spec.shape)
        link = links[:, q]
        lq, lcell = np.divmod(np.minimum(link, lbm.Q * ncell - 1), ncell)
        lz, lrest = np.divmod(lcell, nx * ny)
        lx, ly = np.divmod(lrest, ny)
        source = np.where(link >= lbm.Q * ncell, lbm.Q * ncp + link - lbm.Q * ncell,
                          lbm.aa_slot(lq, lx, ly, lz, layout_odd, spec.shape))
        keep = source != target
        src.append(source[keep])
        dst.append(target[keep])
    src, dst = np.concatenate(src).astype(np.int64), np.concatenate(dst).astype(np.int64)
    if np.unique(dst).size != dst.size or np.intersect1d(src, dst).size:
        raise AssertionError("aa_fixups: a slot is copied to twice, or is both a source and a target")
    order = np.argsort(dst, kind="stable")                 # ascending writes: fewer cache misses
    return src[order], dst[order]


class _Run:
    """What both step schemes share: spec, inflow, moments, subgrid parameters, blow-up check.
    ``t`` is in h/U∞ since the start."""

    def __init__(self, spec: LatticeSpec, inflow: TurbulentInflow):
        self.spec = spec
        self.inflow = inflow
        nx, ny, nz = spec.shape
        n = spec.ncell
        self.rho = np.empty(n, np.float32)
        self.u = np.empty((n, 3), np.float32)
        self.inlet_u = np.empty((ny, nz, 3), np.float32)
        self.step_count = 0
        self.tau0 = np.float32(spec.tau0)
        if spec.sgs_model not in ("smagorinsky", "wale"):
            raise ValueError(f"unknown sgs_model {spec.sgs_model!r}")
        self.wale = spec.sgs_model == "wale"
        self.smag2 = np.float32(0.0 if self.wale else spec.smagorinsky ** 2)
        self.cw2 = np.float32(spec.wale_cw ** 2)
        # Outside eddy viscosity for the step kernels, unpadded layout: WALE's field, or one zero
        # plane read with stride 0 for Smagorinsky.
        self.nu_t = np.zeros(n if self.wale else nx * ny, np.float32)
        self.nu_t_stride = nx * ny if self.wale else 0
        self._wale_u = np.empty((3, n if self.wale else 0), np.float32)   # velocity for WALE's gradient

    @property
    def t(self) -> float:
        return self.step_count * self.spec.dt_step

    def initial_populations(self) -> np.ndarray:
        """Equilibrium at ρ = 1 with the mean inlet profile everywhere, at rest inside buildings:
        (19·ncell,) float32 in the pull layout (q-major)."""
        nx, ny, nz = self.spec.shape
        u = np.zeros((nz, nx, ny, 3), np.float32)
        u[..., 0] = (self.inflow.mean * self.spec.u_lattice)[None, None, :]
        u = u.reshape(-1, 3)
        u[self.spec.solid.astype(bool)] = 0.0
        f = np.empty(lbm.Q * self.spec.ncell, np.float32)
        lbm.fill_equilibrium(f, self.spec.ncell, np.ones(self.spec.ncell, np.float32), u)
        return f

    def _inlet(self) -> np.ndarray:
        """The inlet velocity (ny·nz, 3) float32 (U∞) at the current time."""
        nx, ny, nz = self.spec.shape
        self.inflow.velocity(self.t, out=self.inlet_u)
        return self.inlet_u.reshape(ny * nz, 3)

    def update_wale_viscosity(self) -> None:
        """Fill ``nu_t`` (WALE, lattice units) from the velocity of the current populations."""
        nx, ny, nz = self.spec.shape
        ux, uy, uz = self._wale_u
        self._velocity(ux, uy, uz)
        lbm.wale_viscosity(ux, uy, uz, self.spec.solid, nx, ny, nz, self.cw2, self.nu_t)

    def check(self) -> None:
        """Raise :class:`BlowUpError` naming the step and lattice node if the flow is non-finite or
        faster than ``U_MAX_LATTICE``. Call after :meth:`update_macroscopic`."""
        bad = lbm.first_bad_cell(self.rho, self.u, self.spec.solid, np.float32(U_MAX_LATTICE))
        if bad >= 0:
            speed = float(np.linalg.norm(self.u[bad])) / self.spec.u_lattice
            raise BlowUpError(f"simulation blew up at step {self.step_count} (t = {self.t:.4f} h/U∞): "
                              f"rho = {self.rho[bad]:.4g}, |u| = {speed:.4g} U∞ at {self.spec.cell_location(bad)}")

    def velocity_field(self) -> np.ndarray:
        """Velocity in U∞ as (nx, ny, nz, 3) float32 (call after :meth:`update_macroscopic`)."""
        nx, ny, nz = self.spec.shape
        return (self.u.reshape(nz, nx, ny, 3) / np.float32(self.spec.u_lattice)).transpose(1, 2, 0, 3)

    def pressure_field(self) -> np.ndarray:
        """Kinematic pressure p/(ρ U∞²) = cs²(ρ - 1)/u_lattice², (nx, ny, nz) float32."""
        nx, ny, nz = self.spec.shape
        p = (self.rho.reshape(nz, nx, ny) - np.float32(1.0)) / np.float32(3.0 * self.spec.u_lattice ** 2)
        return p.transpose(1, 2, 0)


class LBMRun(_Run):
    """The production run: in-place AA streaming on one population array ``f`` (``lattice.aa_slot``
    gives its layout), bit-identical to the two-array pull scheme
    (``tests/lbm_reference.PullLBMRun``). ``f``: (19·ncp + 19·ny·nz,) float32."""

    def __init__(self, spec: LatticeSpec, inflow: TurbulentInflow):
        super().__init__(spec, inflow)
        nx, ny, nz = spec.shape
        self.nyp, self.pplane = ny + 2, (nx + 2) * (ny + 2)
        self.ncp = self.pplane * nz
        self.runs = fluid_runs(spec)
        self.fixups = (aa_fixups(spec, False), aa_fixups(spec, True))   # by the layout's parity
        self.f = np.zeros(lbm.Q * (self.ncp + ny * nz), np.float32)
        self._views = lbm.aa_views(self.f, self.ncp)
        self.initialise()

    @property
    def layout_odd(self) -> bool:
        """Whether ``f`` holds the layout after an odd step."""
        return self.step_count % 2 == 1

    def slot(self, q, cells):
        """Index in ``f`` of post-collision population ``q`` of unpadded flat cell ids ``cells``."""
        nx, ny, _ = self.spec.shape
        z, rest = np.divmod(np.asarray(cells, np.int64), nx * ny)
        x, y = np.divmod(rest, ny)
        return lbm.aa_slot(q, x, y, z, self.layout_odd, self.spec.shape)

    def set_populations(self, f: np.ndarray) -> None:
        """Load post-collision populations ``f`` (19·ncell,) in the pull layout (q-major)."""
        cells = np.arange(self.spec.ncell)
        n = self.spec.ncell
        for q in range(lbm.Q):
            self.f[self.slot(q, cells)] = f[q * n:(q + 1) * n]

    def populations(self) -> np.ndarray:
        """The post-collision populations (19·ncell,) in the pull layout; solid cells at rest (W)."""
        cells = np.arange(self.spec.ncell)
        n = self.spec.ncell
        solid = self.spec.solid == 1
        out = np.empty(lbm.Q * n, np.float32)
        for q in range(lbm.Q):
            out[q * n:(q + 1) * n] = np.where(solid, lbm.W[q], self.f[self.slot(q, cells)])
        return out

    def initialise(self) -> None:
        """Equilibrium at ρ = 1 with the mean inlet profile everywhere, at rest inside buildings."""
        self.step_count = 0
        self.set_populations(self.initial_populations())

    def advance(self, steps: int) -> None:
        """Advance ``steps`` lattice steps (inlet updated every step)."""
        nz = self.spec.shape[2]
        ul = np.float32(self.spec.u_lattice)
        for _ in range(steps):
            lbm.write_inlet_ghosts(self.f, self.ncp, self._inlet(), ul)
            if self.wale:   # eddy viscosity from the velocity of the current (previous step's) populations
                self.update_wale_viscosity()
            src, dst = self.fixups[self.step_count % 2]
            lbm.copy_slots(self.f, src, dst)
            lbm.aa_step(self._views, not self.layout_odd, self.nyp, self.pplane, nz, self.runs, self.tau0,
                        self.smag2, self.nu_t, self.nu_t_stride)
            self.step_count += 1

    def _velocity(self, ux, uy, uz) -> None:
        nx, ny, nz = self.spec.shape
        lbm.aa_moments(self.f, self.layout_odd, nx, ny, nz, self.spec.solid, self.rho, ux, uy, uz)

    def update_macroscopic(self) -> None:
        """Fill ``rho`` and ``u`` (lattice units) from the current populations."""
        self._velocity(self.u[:, 0], self.u[:, 1], self.u[:, 2])   # strided views: no transposing copy
