"""D3Q19 lattice-Boltzmann kernels (float32, numba): regularised collision with Smagorinsky LES.

Memory layout: populations ``f`` are one flat float32 array, ``19 * nz * nx * ny`` values at
index ``q * ncell + z * plane + x * ny + y`` with ``plane = nx * ny`` (y fastest, z slowest), then a
tail: the inlet ghost equilibria (``19 * ny * nz``, :func:`write_inlet_ghosts`) and the saved and
scratch values of :func:`rewrite_slots`.
The lattice is cell-centred: node (i, j, k) sits at ``lower + (i + 0.5) * dx``; walls (ground,
buildings) lie half-way between a fluid node and a solid node (half-way bounce-back).

A step is a fused pull (stream from ``x - c_q``, then collide):

* pre-step (serial): the inlet ghosts, then ``rewrite_slots`` writes the wall values (ground and
  building bounce-back, top specular reflection) into the slots the bulk pass reads for ground, top
  and building-wall cells (slots whose own value nobody needs: solid cells', or populations leaving
  the domain in y that the flat y wrap brings in), so the bulk computes those cells correctly
  (``tests/lbm_reference.wall_shortcuts``); the old values of those slots are saved for the link table;
* bulk — one long branch-free inner loop over each z plane (z periodic by plane wrap);
* boundary — the plane's remaining fluid cells of ``boundary_cells`` (inlet and outlet rows and the
  few wall cells the bulk loop does not cover; 1.8 % of the cells at h/16), recomputed as branch-free
  gathers through a precomputed link table into ``f_in``: bounce-back at ground and buildings,
  free-slip (specular) top, equilibrium inlet, zero-gradient outlet. Solid cells are reset to rest
  equilibrium.

Bulk and boundary run in one parallel region (:func:`stream_collide`, prange over z planes).

``f`` holds post-collision populations after each step (the pre-step rewrites the previous state's
buffer, which then becomes the next output).
"""

from __future__ import annotations

import warnings

import numba as nb
import numpy as np
from numba import prange

from ..common.jit import CHECKED, EXACT


def _noalias_option() -> dict:
    """The jit option ``noalias=True`` (numba's ``Flags.noalias``: LLVM ``noalias`` on every pointer
    argument), registered through numba internals, or ``{}`` with a warning where they changed.

    numba has the compiler flag but no public jit option for it. Without ``noalias`` LLVM's
    vectoriser leaves the bulk loop scalar: it cannot rule out overlaps between the 19 output
    streams (sound here: the kernel's array arguments never share memory). In numba 0.68 the parfor
    lowering already sets the flag on the parallel loop body when its alias analysis finds no
    aliases, so this option is the fallback for a serial build or for a parfor change;
    ``tests/test_simulate.py::test_step_kernel_is_noalias_and_vectorised`` checks both.
    Tested with numba 0.68 / llvmlite 0.50 (bounded in pyproject.toml).
    """
    try:
        from numba.core import cpu, options
        from numba.core.compiler import Flags

        if not isinstance(getattr(Flags, "noalias", None), property):
            raise AttributeError("numba.core.compiler.Flags has no noalias flag")
        if not hasattr(cpu.CPUTargetOptions, "noalias"):
            cpu.CPUTargetOptions.noalias = options._mapping("noalias")
        return {"noalias": True}
    except (ImportError, AttributeError, TypeError) as exc:
        warnings.warn(f"urbannav_cli.simulate.lattice: numba {nb.__version__} has no usable noalias flag "
                      f"({exc}); the LBM step kernel is built without it and may not vectorise "
                      f"(slower, same results)", RuntimeWarning, stacklevel=2)
        return {}


NOALIAS = _noalias_option()

Q = 19
# Velocity set: rest, 6 faces, 12 edges; each q followed by its opposite.
C = np.array([(0, 0, 0), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1),
              (1, 1, 0), (-1, -1, 0), (1, -1, 0), (-1, 1, 0), (1, 0, 1), (-1, 0, -1),
              (1, 0, -1), (-1, 0, 1), (0, 1, 1), (0, -1, -1), (0, 1, -1), (0, -1, 1)], dtype=np.int64)
W = np.array([1 / 3] + [1 / 18] * 6 + [1 / 36] * 12, dtype=np.float32)
OPPOSITE = np.array([int(np.flatnonzero((C == -c).all(axis=1))[0]) for c in C], dtype=np.int64)
MIRROR_Y = np.array([int(np.flatnonzero((C == c * (1, -1, 1)).all(axis=1))[0]) for c in C], dtype=np.int64)

# No fastmath (common/jit.EXACT): every float32 operation is IEEE-rounded in program order (no
# reassociation, no reciprocal, no FMA contraction), so the same inputs give the same bits whatever
# LLVM does to the code: cold or warm numba cache, any thread count, any x86-64 CPU (docs/simulate.md,
# Determinism).
_F32 = np.float32
_ONE, _TWO, _THIRD, _HALF = _F32(1.0), _F32(2.0), _F32(1.0 / 3.0), _F32(0.5)
_W0, _W1, _W2 = _F32(1.0 / 3.0), _F32(1.0 / 18.0), _F32(1.0 / 36.0)
_THREE, _FOURHALF, _ONEHALF = _F32(3.0), _F32(4.5), _F32(1.5)
_SMAG_K = _F32(18.0 * np.sqrt(2.0))


def tau_from_viscosity(nu_lattice: float) -> float:
    """BGK relaxation time for lattice viscosity ``nu_lattice`` (cs² = 1/3, Δt = Δx = 1)."""
    return 3.0 * nu_lattice + 0.5


@nb.njit(inline="always", **EXACT)
def _feq_term(r, base1, cu):
    return r * (base1 + _THREE * cu + _FOURHALF * cu * cu)


@nb.njit(inline="always", **EXACT)
def collide(f0, f1, f2, f3, f4, f5, f6, f7, f8, f9, f10, f11, f12, f13, f14, f15, f16, f17, f18,
            tau0, smag2, nut):
    """Regularised BGK + LES eddy viscosity on one cell's 19 pre-collision populations (float32).

    ``tau0``: molecular relaxation time; ``smag2``: Smagorinsky constant squared (0 for WALE); ``nut``:
    an eddy viscosity given from outside (lattice units; WALE's, :func:`wale_viscosity`, else 0).
    Smagorinsky's comes from the non-equilibrium stress (Hou et al. 1996):
    τ = (τ0 + √(τ0² + 18√2 Cs² |Π|/ρ))/2 + 3 ν_t (with Cs = 0 and ν_t = 0 exactly τ0).
    Returns the 19 post-collision populations as a tuple.
    """
    rho = f0 + f1 + f2 + f3 + f4 + f5 + f6 + f7 + f8 + f9 + f10 + f11 + f12 + f13 + f14 + f15 + f16 + f17 + f18
    jx = f1 - f2 + f7 - f8 + f9 - f10 + f11 - f12 + f13 - f14
    jy = f3 - f4 + f7 - f8 - f9 + f10 + f15 - f16 + f17 - f18
    jz = f5 - f6 + f11 - f12 - f13 + f14 + f15 - f16 - f17 + f18
    inv_rho = _ONE / rho
    ux, uy, uz = jx * inv_rho, jy * inv_rho, jz * inv_rho
    p_third = rho * _THIRD
    # Non-equilibrium second moment Π_ab - ρ u_a u_b - ρ cs² δ_ab.
    pxx = f1 + f2 + f7 + f8 + f9 + f10 + f11 + f12 + f13 + f14 - jx * ux - p_third
    pyy = f3 + f4 + f7 + f8 + f9 + f10 + f15 + f16 + f17 + f18 - jy * uy - p_third
    pzz = f5 + f6 + f11 + f12 + f13 + f14 + f15 + f16 + f17 + f18 - jz * uz - p_third
    pxy = f7 + f8 - f9 - f10 - jx * uy
    pxz = f11 + f12 - f13 - f14 - jx * uz
    pyz = f15 + f16 - f17 - f18 - jy * uz
    pi_norm = np.sqrt(pxx * pxx + pyy * pyy + pzz * pzz + _TWO * (pxy * pxy + pxz * pxz + pyz * pyz))
    tau = _HALF * (tau0 + np.sqrt(tau0 * tau0 + _SMAG_K * smag2 * pi_norm * inv_rho)) + _THREE * nut
    k = (_ONE - _ONE / tau) * _FOURHALF
    tr3 = (pxx + pyy + pzz) * _THIRD
    ax, ay, az = pxx - tr3, pyy - tr3, pzz - tr3
    axy, axz, ayz = ax + pyy, ax + pzz, ay + pzz
    usq = _ONEHALF * (ux * ux + uy * uy + uz * uz)
    r0, r1, r2 = rho * _W0, rho * _W1, rho * _W2
    k1, k2 = k * _W1, k * _W2
    base1 = _ONE - usq
    feq = _feq_term
    return (r0 * base1 - k * _W0 * tr3,
            feq(r1, base1, ux) + k1 * ax, feq(r1, base1, -ux) + k1 * ax,
            feq(r1, base1, uy) + k1 * ay, feq(r1, base1, -uy) + k1 * ay,
            feq(r1, base1, uz) + k1 * az, feq(r1, base1, -uz) + k1 * az,
            feq(r2, base1, ux + uy) + k2 * (axy + _TWO * pxy), feq(r2, base1, -ux - uy) + k2 * (axy + _TWO * pxy),
            feq(r2, base1, ux - uy) + k2 * (axy - _TWO * pxy), feq(r2, base1, uy - ux) + k2 * (axy - _TWO * pxy),
            feq(r2, base1, ux + uz) + k2 * (axz + _TWO * pxz), feq(r2, base1, -ux - uz) + k2 * (axz + _TWO * pxz),
            feq(r2, base1, ux - uz) + k2 * (axz - _TWO * pxz), feq(r2, base1, uz - ux) + k2 * (axz - _TWO * pxz),
            feq(r2, base1, uy + uz) + k2 * (ayz + _TWO * pyz), feq(r2, base1, -uy - uz) + k2 * (ayz + _TWO * pyz),
            feq(r2, base1, uy - uz) + k2 * (ayz - _TWO * pyz), feq(r2, base1, uz - uy) + k2 * (ayz - _TWO * pyz))


@nb.njit(inline="always", **EXACT)
def equilibrium(q, rho, ux, uy, uz):
    """Second-order equilibrium population ``q`` at density ``rho`` and velocity (ux, uy, uz)."""
    return _equilibrium_of(W[q], _F32(C[q, 0]), _F32(C[q, 1]), _F32(C[q, 2]), rho, ux, uy, uz)


@nb.njit(inline="always", **EXACT)
def _equilibrium_of(w, cx, cy, cz, rho, ux, uy, uz):
    """Equilibrium for weight ``w`` and velocity vector (cx, cy, cz), all float32."""
    cu = cx * ux + cy * uy + cz * uz
    return w * rho * (_ONE + _THREE * cu + _FOURHALF * cu * cu - _ONEHALF * (ux * ux + uy * uy + uz * uz))


def output_views(f: np.ndarray, ncell: int) -> tuple:
    """The 19 per-population slices (ncell,) of flat populations ``f`` (arguments of the step kernel)."""
    return tuple(f[q * ncell:(q + 1) * ncell] for q in range(Q))


def stream_collide(f_in, f_out_views, nx, ny, nz, tau0, smag2, nu_t, nu_t_stride, boundary_cells, plane_start,
                   links, solid_cells, solid_start):
    """One full step: pull-stream and collide every cell, then redo the boundary cells and reset the
    solid cells, plane by plane, all in one parallel region.

    ``f_in``: flat float32 (19·ncell + 19·ny·nz,): populations, then the inlet ghost populations written
    by :func:`write_inlet_ghosts`; ``f_out_views``: :func:`output_views` of the output.
    ``nu_t`` float32: the outside eddy viscosity of cell (z, m) is ``nu_t[z·nu_t_stride + m]``
    (m: in-plane index): a (ncell,) field with stride nx·ny (WALE), or one zero plane (nx·ny,) with
    stride 0 (Smagorinsky: it stays in cache, no memory traffic).
    ``boundary_cells`` (nb,) int64 sorted flat ids of fluid cells the bulk pass gets wrong;
    ``plane_start`` (nz + 1,) int64: those of plane z are ``boundary_cells[plane_start[z]:plane_start[z + 1]]``;
    ``links`` (19·nb,) int32: ``links[q·nb + n]`` is the index in ``f_in`` of the value streaming into
    boundary cell n along c_q (built by ``solver.boundary_links``); ``solid_cells`` / ``solid_start``:
    cells inside buildings (reset to rest equilibrium), indexed by plane likewise.
    With empty cell lists (and zero plane starts) it is the bulk pass alone.
    """
    _step_kernel(f_in, *f_out_views, nx, ny, nz, tau0, smag2, nu_t, np.uint64(nu_t_stride), boundary_cells,
                 plane_start, links, solid_cells, solid_start)


@nb.njit(parallel=True, **NOALIAS, **EXACT)
def _step_kernel(f_in, g0, g1, g2, g3, g4, g5, g6, g7, g8, g9, g10, g11, g12, g13, g14, g15, g16, g17, g18, nx, ny, nz, tau0, smag2, nu_t, nu_t_stride, boundary_cells, plane_start, links, solid_cells, solid_start):
    """See :func:`stream_collide`; ``g0..g18``: output population q (ncell,). Bulk inner loop: in-plane
    index m, unsigned, branch-free; then the plane's boundary cells (branch-free gathers through the
    link table) and solid cells."""
    plane = nx * ny
    ncell = plane * nz
    nb = boundary_cells.size
    lo, hi = np.uint64(ny + 1), np.uint64(plane - ny - 1)
    for z in prange(nz):
        zb = (z + nz - 1) % nz   # source plane for c_z = +1 (pull from z - 1)
        zf = (z + 1) % nz        # source plane for c_z = -1
        here, back, front = z * plane, zb * plane, zf * plane
        # base_q = q·ncell + source_plane·plane - (c_x·ny + c_y); all >= 0 for m >= lo.
        h = np.uint64(here)
        hn = np.uint64(z) * nu_t_stride
        b0 = np.uint64(here)
        b1 = np.uint64(1 * ncell + here - ny)
        b2 = np.uint64(2 * ncell + here + ny)
        b3 = np.uint64(3 * ncell + here - 1)
        b4 = np.uint64(4 * ncell + here + 1)
        b5 = np.uint64(5 * ncell + back)
        b6 = np.uint64(6 * ncell + front)
        b7 = np.uint64(7 * ncell + here - ny - 1)
        b8 = np.uint64(8 * ncell + here + ny + 1)
        b9 = np.uint64(9 * ncell + here - ny + 1)
        b10 = np.uint64(10 * ncell + here + ny - 1)
        b11 = np.uint64(11 * ncell + back - ny)
        b12 = np.uint64(12 * ncell + front + ny)
        b13 = np.uint64(13 * ncell + front - ny)
        b14 = np.uint64(14 * ncell + back + ny)
        b15 = np.uint64(15 * ncell + back - 1)
        b16 = np.uint64(16 * ncell + front + 1)
        b17 = np.uint64(17 * ncell + front - 1)
        b18 = np.uint64(18 * ncell + back + 1)
        for m in range(lo, hi):
            t = collide(f_in[b0 + m], f_in[b1 + m], f_in[b2 + m], f_in[b3 + m], f_in[b4 + m],
                        f_in[b5 + m], f_in[b6 + m], f_in[b7 + m], f_in[b8 + m], f_in[b9 + m],
                        f_in[b10 + m], f_in[b11 + m], f_in[b12 + m], f_in[b13 + m], f_in[b14 + m],
                        f_in[b15 + m], f_in[b16 + m], f_in[b17 + m], f_in[b18 + m], tau0, smag2, nu_t[hn + m])
            g0[h + m] = t[0]
            g1[h + m] = t[1]
            g2[h + m] = t[2]
            g3[h + m] = t[3]
            g4[h + m] = t[4]
            g5[h + m] = t[5]
            g6[h + m] = t[6]
            g7[h + m] = t[7]
            g8[h + m] = t[8]
            g9[h + m] = t[9]
            g10[h + m] = t[10]
            g11[h + m] = t[11]
            g12[h + m] = t[12]
            g13[h + m] = t[13]
            g14[h + m] = t[14]
            g15[h + m] = t[15]
            g16[h + m] = t[16]
            g17[h + m] = t[17]
            g18[h + m] = t[18]
        for n in range(plane_start[z], plane_start[z + 1]):
            cell = boundary_cells[n]
            t = collide(f_in[links[n]], f_in[links[1 * nb + n]], f_in[links[2 * nb + n]], f_in[links[3 * nb + n]],
                        f_in[links[4 * nb + n]], f_in[links[5 * nb + n]], f_in[links[6 * nb + n]], f_in[links[7 * nb + n]],
                        f_in[links[8 * nb + n]], f_in[links[9 * nb + n]], f_in[links[10 * nb + n]], f_in[links[11 * nb + n]],
                        f_in[links[12 * nb + n]], f_in[links[13 * nb + n]], f_in[links[14 * nb + n]], f_in[links[15 * nb + n]],
                        f_in[links[16 * nb + n]], f_in[links[17 * nb + n]], f_in[links[18 * nb + n]], tau0, smag2,
                        nu_t[np.uint64(z) * nu_t_stride + np.uint64(cell - z * plane)])
            g0[cell] = t[0]
            g1[cell] = t[1]
            g2[cell] = t[2]
            g3[cell] = t[3]
            g4[cell] = t[4]
            g5[cell] = t[5]
            g6[cell] = t[6]
            g7[cell] = t[7]
            g8[cell] = t[8]
            g9[cell] = t[9]
            g10[cell] = t[10]
            g11[cell] = t[11]
            g12[cell] = t[12]
            g13[cell] = t[13]
            g14[cell] = t[14]
            g15[cell] = t[15]
            g16[cell] = t[16]
            g17[cell] = t[17]
            g18[cell] = t[18]
        for n in range(solid_start[z], solid_start[z + 1]):
            cell = solid_cells[n]
            g0[cell] = W[0]
            g1[cell] = W[1]
            g2[cell] = W[2]
            g3[cell] = W[3]
            g4[cell] = W[4]
            g5[cell] = W[5]
            g6[cell] = W[6]
            g7[cell] = W[7]
            g8[cell] = W[8]
            g9[cell] = W[9]
            g10[cell] = W[10]
            g11[cell] = W[11]
            g12[cell] = W[12]
            g13[cell] = W[13]
            g14[cell] = W[14]
            g15[cell] = W[15]
            g16[cell] = W[16]
            g17[cell] = W[17]
            g18[cell] = W[18]


@nb.njit(**EXACT)
def write_inlet_ghosts(f, ncell, inlet_u, u_lattice):
    """Inlet ghost populations: equilibrium at ρ = 1 and velocity ``u_lattice · inlet_u`` ((nj, 3)
    float32, U∞; nj = ny·nz inlet nodes) into ``f[19·ncell + q·nj + j]`` (q outer: vectorised)."""
    nj = inlet_u.shape[0]
    u = np.empty((3, nj), np.float32)   # (component, node): contiguous rows for the q loop
    for j in range(nj):
        for a in range(3):
            u[a, j] = inlet_u[j, a] * u_lattice
    for q in range(Q):
        base = Q * ncell + q * nj
        cx, cy, cz, w = _F32(C[q, 0]), _F32(C[q, 1]), _F32(C[q, 2]), W[q]
        for j in range(nj):
            f[base + j] = _equilibrium_of(w, cx, cy, cz, _ONE, u[0, j], u[1, j], u[2, j])


@nb.njit(**EXACT)
def rewrite_slots(f, src, dst, save_base):
    """Pre-step rewrite ``f[dst[k]] = old f[src[k]]`` (k < nr), after saving the old ``f[dst[k]]``
    at ``f[save_base + k]``; ``f[save_base + nr:]`` is scratch. See ``tests/lbm_reference.wall_shortcuts``.
    Serial (about 3 ns a slot): a parallel version adds two OpenMP barriers per step, which cost
    milliseconds when the machine is oversubscribed."""
    nr = dst.size
    scratch = save_base + nr
    for k in range(nr):
        f[save_base + k] = f[dst[k]]
        f[scratch + k] = f[src[k]]
    for k in range(nr):
        f[dst[k]] = f[scratch + k]


@nb.njit(parallel=True, **EXACT)
def macroscopic(f, ncell, rho_out, u_out):
    """Density (ncell,) and velocity (ncell, 3) in lattice units from populations ``f``."""
    for cell in prange(ncell):
        rho = _F32(0.0)
        jx = _F32(0.0)
        jy = _F32(0.0)
        jz = _F32(0.0)
        for q in range(Q):
            v = f[q * ncell + cell]
            rho += v
            jx += _F32(C[q, 0]) * v
            jy += _F32(C[q, 1]) * v
            jz += _F32(C[q, 2]) * v
        rho_out[cell] = rho
        u_out[cell, 0] = jx / rho
        u_out[cell, 1] = jy / rho
        u_out[cell, 2] = jz / rho


@nb.njit(**CHECKED)
def first_bad_cell(rho, u, solid, u_max):
    """Flat id of the first fluid cell with non-finite ρ or u, or |u| > ``u_max``; -1 if none."""
    lim2 = u_max * u_max
    for cell in range(rho.size):
        if solid[cell]:
            continue
        r = rho[cell]
        s = u[cell, 0] * u[cell, 0] + u[cell, 1] * u[cell, 1] + u[cell, 2] * u[cell, 2]
        if not (np.isfinite(r) and np.isfinite(s)) or s > lim2 or r <= 0.0:
            return cell
    return -1


@nb.njit(parallel=True, **EXACT)
def fill_equilibrium(f, ncell, rho, u):
    """Set ``f`` to the equilibrium of ``rho`` (ncell,) and ``u`` (ncell, 3)."""
    for cell in prange(ncell):
        for q in range(Q):
            f[q * ncell + cell] = equilibrium(q, rho[cell], u[cell, 0], u[cell, 1], u[cell, 2])


@nb.njit(inline="always", **EXACT)
def _wale_nut(g00, g01, g02, g10, g11, g12, g20, g21, g22, cw2):
    """WALE eddy viscosity (Nicoud & Ducros 1999) of the velocity gradient ``g_ij = ∂u_i/∂x_j``
    (lattice units, Δ = 1): ν_t = Cw² (Sd:Sd)^{3/2} / ((S:S)^{5/2} + (Sd:Sd)^{5/4}), with
    S = (g + gᵀ)/2 and Sd = (g² + (g²)ᵀ)/2 − tr(g²) I/3; 0 where both vanish."""
    # g² = g·g
    h00 = g00 * g00 + g01 * g10 + g02 * g20
    h01 = g00 * g01 + g01 * g11 + g02 * g21
    h02 = g00 * g02 + g01 * g12 + g02 * g22
    h10 = g10 * g00 + g11 * g10 + g12 * g20
    h11 = g10 * g01 + g11 * g11 + g12 * g21
    h12 = g10 * g02 + g11 * g12 + g12 * g22
    h20 = g20 * g00 + g21 * g10 + g22 * g20
    h21 = g20 * g01 + g21 * g11 + g22 * g21
    h22 = g20 * g02 + g21 * g12 + g22 * g22
    tr3 = (h00 + h11 + h22) * _THIRD
    d00, d11, d22 = h00 - tr3, h11 - tr3, h22 - tr3
    d01, d02, d12 = _HALF * (h01 + h10), _HALF * (h02 + h20), _HALF * (h12 + h21)
    sd2 = d00 * d00 + d11 * d11 + d22 * d22 + _TWO * (d01 * d01 + d02 * d02 + d12 * d12)
    s01, s02, s12 = _HALF * (g01 + g10), _HALF * (g02 + g20), _HALF * (g12 + g21)
    ss = g00 * g00 + g11 * g11 + g22 * g22 + _TWO * (s01 * s01 + s02 * s02 + s12 * s12)
    sd_half = np.sqrt(sd2)                                # (Sd:Sd)^{1/2}
    den = ss * ss * np.sqrt(ss) + sd2 * np.sqrt(sd_half)  # (S:S)^{5/2} + (Sd:Sd)^{5/4}
    pos = den > _F32(0.0)
    nut = cw2 * sd2 * sd_half / (den if pos else _ONE)     # selects, no branch: the loop vectorises
    return nut if pos else _F32(0.0)


@nb.njit(parallel=True, **EXACT)
def velocity_planes(f, nx, ny, nz, ux, uy, uz):
    """Velocity (lattice units) of populations ``f`` into ``ux``, ``uy``, ``uz`` (ncell,) float32 each:
    the same arithmetic as :func:`macroscopic`, laid out for a vectorised loop per z plane."""
    plane = nx * ny
    ncell = plane * nz
    for z in prange(nz):
        for c in range(z * plane, (z + 1) * plane):
            f0, f1, f2, f3, f4 = f[c], f[ncell + c], f[2 * ncell + c], f[3 * ncell + c], f[4 * ncell + c]
            f5, f6, f7, f8 = f[5 * ncell + c], f[6 * ncell + c], f[7 * ncell + c], f[8 * ncell + c]
            f9, f10, f11, f12 = f[9 * ncell + c], f[10 * ncell + c], f[11 * ncell + c], f[12 * ncell + c]
            f13, f14, f15, f16 = f[13 * ncell + c], f[14 * ncell + c], f[15 * ncell + c], f[16 * ncell + c]
            f17, f18 = f[17 * ncell + c], f[18 * ncell + c]
            rho = (f0 + f1 + f2 + f3 + f4 + f5 + f6 + f7 + f8 + f9 + f10 + f11 + f12 + f13 + f14 + f15 + f16
                   + f17 + f18)
            ux[c] = (f1 - f2 + f7 - f8 + f9 - f10 + f11 - f12 + f13 - f14) / rho
            uy[c] = (f3 - f4 + f7 - f8 - f9 + f10 + f15 - f16 + f17 - f18) / rho
            uz[c] = (f5 - f6 + f11 - f12 - f13 + f14 + f15 - f16 - f17 + f18) / rho


@nb.njit(inline="always", **EXACT)
def _neighbour(u, solid, a, c, sign):
    """u at neighbour ``a`` of node ``c``, or the ghost ``sign · u[c]`` where ``a`` is solid. Both
    values are loaded unconditionally and then selected, so a loop over cells stays branch-free
    (vectorisable); the result is the same."""
    at_a = u[a]
    ghost = sign * u[c]
    return at_a if solid[a] == 0 else ghost


@nb.njit(inline="always", **EXACT)
def _one_sided(ux, uy, uz, solid, a, b, c, m1):
    """Forward (to neighbour ``b``) and backward (from neighbour ``a``) differences of (u_x, u_y, u_z)
    at node ``c``, ghost values as in :func:`_neighbour`: (p0, p1, p2, m0, m1, m2)."""
    u0, v0, w0 = ux[c], uy[c], uz[c]
    return (_neighbour(ux, solid, b, c, m1) - u0, _neighbour(uy, solid, b, c, m1) - v0,
            _neighbour(uz, solid, b, c, m1) - w0, u0 - _neighbour(ux, solid, a, c, m1),
            v0 - _neighbour(uy, solid, a, c, m1), w0 - _neighbour(uz, solid, a, c, m1))


@nb.njit(inline="always", **EXACT)
def _wale_cell(ux, uy, uz, solid, c, dxm, dxp, inlet, outlet, cz_m, cz_p, bottom, top, cw2):
    """ν_t of node ``c`` (see :func:`wale_viscosity`): ``dxm``/``dxp`` the offsets to its x
    neighbours (0 at the inlet/outlet face, ``inlet``/``outlet`` say which), ``cz_m``/``cz_p`` its
    periodic z neighbours, ``bottom``/``top`` whether it is in the first (y = 0) or last row; 0 for
    a solid node."""
    m1 = _F32(-1.0)
    u0, v0, w0 = ux[c], uy[c], uz[c]
    # x: at the inlet and outlet faces the missing one-sided difference is replaced by the other one
    px0, px1, px2, mx0, mx1, mx2 = _one_sided(ux, uy, uz, solid, c - dxm, c + dxp, c, m1)
    qx0 = mx0 if not inlet else px0
    qx1 = mx1 if not inlet else px1
    qx2 = mx2 if not inlet else px2
    px0 = px0 if not outlet else mx0
    px1 = px1 if not outlet else mx1
    px2 = px2 if not outlet else mx2
    # y: the ground below y = 0 is a no-slip wall (ghost −u); the top is free slip (mirror)
    if not bottom:
        my0 = u0 - _neighbour(ux, solid, c - 1, c, m1)
        my1 = v0 - _neighbour(uy, solid, c - 1, c, m1)
        my2 = w0 - _neighbour(uz, solid, c - 1, c, m1)
    else:
        my0, my1, my2 = u0 + u0, v0 + v0, w0 + w0
    if not top:
        py0 = _neighbour(ux, solid, c + 1, c, m1) - u0
        py1 = _neighbour(uy, solid, c + 1, c, m1) - v0
        py2 = _neighbour(uz, solid, c + 1, c, m1) - w0
    else:
        py0, py1, py2 = _F32(0.0), -v0 - v0, _F32(0.0)
    # z: periodic
    pz0, pz1, pz2, mz0, mz1, mz2 = _one_sided(ux, uy, uz, solid, cz_m, cz_p, c, m1)
    nu_p = _wale_nut(px0, py0, pz0, px1, py1, pz1, px2, py2, pz2, cw2)
    nu_m = _wale_nut(qx0, my0, mz0, qx1, my1, mz1, qx2, my2, mz2, cw2)
    nu = _HALF * (nu_p + nu_m)
    return nu if solid[c] == 0 else _F32(0.0)


@nb.njit(**EXACT, **NOALIAS)
def _wale_row(ux, uy, uz, solid, row, ny, dxm, dxp, inlet, outlet, row_zm, row_zp, cw2, nu_out):
    """ν_t of the ``ny`` nodes of one x row starting at flat index ``row`` (uint64; ``row_zm``,
    ``row_zp``: the same row in the z planes below and above). The first and last rows of y are
    peeled off, so the loop over the others has no branch and unsigned indices (no negative-index
    wraparound): LLVM vectorises it (3.9× faster than the branchy loop, same bits)."""
    nu_out[row] = _wale_cell(ux, uy, uz, solid, row, dxm, dxp, inlet, outlet, row_zm, row_zp, True, ny == 1, cw2)
    for k in range(1, ny - 1):
        y = np.uint64(k)
        nu_out[row + y] = _wale_cell(ux, uy, uz, solid, row + y, dxm, dxp, inlet, outlet, row_zm + y, row_zp + y,
                                     False, False, cw2)
    if ny > 1:
        y = np.uint64(ny - 1)
        nu_out[row + y] = _wale_cell(ux, uy, uz, solid, row + y, dxm, dxp, inlet, outlet, row_zm + y, row_zp + y,
                                     False, True, cw2)


@nb.njit(parallel=True, **EXACT, **NOALIAS)
def wale_viscosity(ux, uy, uz, solid, nx, ny, nz, cw2, nu_out):
    """WALE eddy viscosity (ncell,) float32 (lattice units) from the velocity ``ux, uy, uz`` (ncell,)
    float32 each (lattice units; :func:`velocity_planes` of the current populations, i.e. the
    previous step's velocity). ``solid`` (ncell,) uint8; ``cw2``: WALE constant Cw² (float32).

    ν_t = ½ (ν_WALE(g⁺) + ν_WALE(g⁻)): the mean of the WALE operator on the forward-difference
    gradient g⁺_ij = u_i(x + e_j) − u_i(x) and on the backward one g⁻_ij = u_i(x) − u_i(x − e_j)
    (Δ = 1: the links the lattice streams along). On smooth fields this is the WALE value of the
    central gradient to O(Δ²), exact on linear fields, and 0 in pure shear (each one-sided gradient
    of u_x(y) is pure shear). Unlike central differences, which are blind to the grid-scale
    (odd-even, k = π) modes that go unstable in an LBM at τ0 → ½, the one-sided gradients see them,
    so WALE damps them where the resolved flow gives it no viscosity (issue 11: WALE with central
    differences blew up at Re_h = 10⁴ on h/32; docs/simulate.md).

    Neighbours that are not fluid nodes get ghost values: across the ground and building walls
    (half-way between nodes, no slip) ``−u`` of the node itself, across the free-slip top its
    mirror image (u_x, −u_y, u_z); at the inlet and outlet faces the missing one-sided difference is
    the other one; z is periodic. Solid cells get 0.
    """
    plane = nx * ny
    for z in prange(nz):
        zm, zp = ((z + nz - 1) % nz) * plane, ((z + 1) % nz) * plane
        for x in range(nx):
            dxm = np.uint64(ny if x > 0 else 0)
            dxp = np.uint64(ny if x < nx - 1 else 0)
            _wale_row(ux, uy, uz, solid, np.uint64(z * plane + x * ny), ny, dxm, dxp, x == 0, x == nx - 1,
                      np.uint64(zm + x * ny), np.uint64(zp + x * ny), cw2, nu_out)


# --- In-place streaming: the AA pattern (Bailey et al. 2009), one population array --------------
#
# Layout: ``a`` is one flat float32 array, ``19 * ncp`` values at ``q * ncp + z * pplane + xp * nyp
# + yp`` on the lattice padded by one ghost node on each side in x and y (xp = x + 1, yp = y + 1,
# nyp = ny + 2, pplane = (nx + 2) * nyp, ncp = pplane * nz; z periodic, not padded), then a tail of
# 19·ny·nz inlet ghost equilibria (:func:`write_inlet_ghosts` with ``ncell = ncp``).
# Post-collision population q of cell x after step n lives at
#   n even:  a[opp(q)][x]       (the even step reads and writes its own node only, swapped)
#   n odd:   a[q][x + c_q]      (the odd step reads from and pushes to its neighbours)
# so each step reads and writes the same 19 slots per cell, in place. Only fluid cells are computed
# (runs of consecutive fluid cells along y, ``solver.fluid_runs``). Ghost and solid slots are never
# computed: before each step :func:`copy_slots` writes into them, and into the slots the boundary
# links read, the values the two-array pull scheme's link table names (bounce-back, free-slip top,
# inlet equilibrium, zero-gradient outlet), so every fluid cell does the same plain update.

def aa_views(a, ncp):
    """The 19 per-population slices (ncp,) of AA populations ``a`` (arguments of the AA kernels)."""
    return tuple(a[q * ncp:(q + 1) * ncp] for q in range(Q))


@nb.njit(parallel=True, **NOALIAS, **EXACT)
def _aa_even_kernel(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18, pplane,
                    nz, run_m, run_len, run_nu, run_start, tau0, smag2, nu_t, nu_t_stride):
    """Even AA step: each fluid cell reads its own 19 slots, collides, writes population q into slot
    opp(q) of the same node. ``run_m`` / ``run_len`` / ``run_nu`` (nruns,) int64: padded in-plane index,
    length and unpadded in-plane index (for ``nu_t``) of each run; ``run_start`` (nz + 1,): runs of plane z
    are ``run_start[z]:run_start[z + 1]``. ``nu_t[z·nu_t_stride + unpadded in-plane index]``."""
    for z in prange(nz):
        h = np.uint64(z * pplane)
        hn = np.uint64(z) * nu_t_stride
        for k in range(run_start[z], run_start[z + 1]):
            s = h + np.uint64(run_m[k])
            sn = hn + np.uint64(run_nu[k])
            for i in range(np.uint64(run_len[k])):
                c = s + i
                t = collide(a0[c], a1[c], a2[c], a3[c], a4[c], a5[c], a6[c], a7[c], a8[c], a9[c], a10[c], a11[c],
                            a12[c], a13[c], a14[c], a15[c], a16[c], a17[c], a18[c], tau0, smag2, nu_t[sn + i])
                a0[c] = t[0]
                a2[c] = t[1]
                a1[c] = t[2]
                a4[c] = t[3]
                a3[c] = t[4]
                a6[c] = t[5]
                a5[c] = t[6]
                a8[c] = t[7]
                a7[c] = t[8]
                a10[c] = t[9]
                a9[c] = t[10]
                a12[c] = t[11]
                a11[c] = t[12]
                a14[c] = t[13]
                a13[c] = t[14]
                a16[c] = t[15]
                a15[c] = t[16]
                a18[c] = t[17]
                a17[c] = t[18]


@nb.njit(parallel=True, **NOALIAS, **EXACT)
def _aa_odd_kernel(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18, nyp, pplane,
                   nz, run_m, run_len, run_nu, run_start, tau0, smag2, nu_t, nu_t_stride):
    """Odd AA step: each fluid cell x reads population q from slot opp(q) of x - c_q, collides, and
    pushes population q into slot q of x + c_q (the same 19 slots). Arguments as
    :func:`_aa_even_kernel`; ``nyp``: padded y length."""
    for z in prange(nz):
        zb = ((z + nz - 1) % nz) * pplane   # plane z - 1
        zf = ((z + 1) % nz) * pplane        # plane z + 1
        zh = z * pplane
        hn = np.uint64(z) * nu_t_stride
        for k in range(run_start[z], run_start[z + 1]):
            m = run_m[k]
            # o_q: index of slot q at x + c_q for the run's first cell (always >= 0: padded lattice)
            o0 = np.uint64(zh + m)
            o1 = np.uint64(zh + m + nyp)
            o2 = np.uint64(zh + m - nyp)
            o3 = np.uint64(zh + m + 1)
            o4 = np.uint64(zh + m - 1)
            o5 = np.uint64(zf + m)
            o6 = np.uint64(zb + m)
            o7 = np.uint64(zh + m + nyp + 1)
            o8 = np.uint64(zh + m - nyp - 1)
            o9 = np.uint64(zh + m + nyp - 1)
            o10 = np.uint64(zh + m - nyp + 1)
            o11 = np.uint64(zf + m + nyp)
            o12 = np.uint64(zb + m - nyp)
            o13 = np.uint64(zb + m + nyp)
            o14 = np.uint64(zf + m - nyp)
            o15 = np.uint64(zf + m + 1)
            o16 = np.uint64(zb + m - 1)
            o17 = np.uint64(zb + m + 1)
            o18 = np.uint64(zf + m - 1)
            sn = hn + np.uint64(run_nu[k])
            for i in range(np.uint64(run_len[k])):
                t = collide(a0[o0 + i], a2[o2 + i], a1[o1 + i], a4[o4 + i], a3[o3 + i], a6[o6 + i], a5[o5 + i],
                            a8[o8 + i], a7[o7 + i], a10[o10 + i], a9[o9 + i], a12[o12 + i], a11[o11 + i],
                            a14[o14 + i], a13[o13 + i], a16[o16 + i], a15[o15 + i], a18[o18 + i], a17[o17 + i],
                            tau0, smag2, nu_t[sn + i])
                a0[o0 + i] = t[0]
                a1[o1 + i] = t[1]
                a2[o2 + i] = t[2]
                a3[o3 + i] = t[3]
                a4[o4 + i] = t[4]
                a5[o5 + i] = t[5]
                a6[o6 + i] = t[6]
                a7[o7 + i] = t[7]
                a8[o8 + i] = t[8]
                a9[o9 + i] = t[9]
                a10[o10 + i] = t[10]
                a11[o11 + i] = t[11]
                a12[o12 + i] = t[12]
                a13[o13 + i] = t[13]
                a14[o14 + i] = t[14]
                a15[o15 + i] = t[15]
                a16[o16 + i] = t[16]
                a17[o17 + i] = t[17]
                a18[o18 + i] = t[18]


def aa_step(views, odd, nyp, pplane, nz, runs, tau0, smag2, nu_t, nu_t_stride):
    """One in-place AA step on :func:`aa_views` ``views``: the odd (neighbour) or even (own node) kind.
    ``runs``: (run_m, run_len, run_nu, run_start) of ``solver.fluid_runs``. The ghost and wall slots
    must have been filled by :func:`copy_slots` first."""
    stride = np.uint64(nu_t_stride)
    if odd:
        _aa_odd_kernel(*views, nyp, pplane, nz, *runs, tau0, smag2, nu_t, stride)
    else:
        _aa_even_kernel(*views, pplane, nz, *runs, tau0, smag2, nu_t, stride)


@nb.njit(**EXACT)
def copy_slots(a, src, dst):
    """Pre-step boundary fill ``a[dst[k]] = a[src[k]]`` (k < n). The targets are slots no fluid cell
    owns (ghost and solid nodes', or a boundary link's), disjoint from the sources, so the order does
    not matter. Serial: see :func:`rewrite_slots`."""
    for k in range(dst.size):
        a[dst[k]] = a[src[k]]


@nb.njit(inline="always", **EXACT)
def _moments(f0, f1, f2, f3, f4, f5, f6, f7, f8, f9, f10, f11, f12, f13, f14, f15, f16, f17, f18):
    """(ρ, u_x, u_y, u_z) of one cell's 19 populations: the float32 arithmetic of :func:`macroscopic`
    and :func:`velocity_planes` (left-to-right sums in q order, then one division each)."""
    rho = f0 + f1 + f2 + f3 + f4 + f5 + f6 + f7 + f8 + f9 + f10 + f11 + f12 + f13 + f14 + f15 + f16 + f17 + f18
    return (rho, (f1 - f2 + f7 - f8 + f9 - f10 + f11 - f12 + f13 - f14) / rho,
            (f3 - f4 + f7 - f8 - f9 + f10 + f15 - f16 + f17 - f18) / rho,
            (f5 - f6 + f11 - f12 - f13 + f14 + f15 - f16 - f17 + f18) / rho)


@nb.njit(inline="always", **EXACT)
def _slot_base(q, odd, z, nz, pplane, nyp, ncp):
    """Index of post-collision population ``q`` of the cell at padded in-plane index 0 of plane ``z``
    (add the cell's padded in-plane index), after an odd or even step (see :func:`aa_slot`)."""
    if odd:
        return np.uint64(q * ncp + ((z + C[q, 2] + nz) % nz) * pplane + C[q, 0] * nyp + C[q, 1] + nyp + 1)
    return np.uint64(OPPOSITE[q] * ncp + z * pplane + nyp + 1)


@nb.njit(parallel=True, **NOALIAS, **EXACT)
def aa_moments(a, odd, nx, ny, nz, solid, rho_out, ux, uy, uz):
    """Density and velocity (lattice units) of the post-collision populations held in AA array ``a``
    after an even (``odd`` False) or odd step, on the unpadded lattice: ``rho_out``, ``ux``, ``uy``,
    ``uz`` (ncell,) float32 each (contiguous, or strided columns of one (ncell, 3) array). Solid cells
    (``solid`` (ncell,) uint8) are at rest equilibrium W. Same float32 arithmetic as
    :func:`macroscopic` and :func:`velocity_planes`; the inner loop over y is branch-free (solid
    cells are overwritten after it)."""
    nyp = ny + 2
    pplane = (nx + 2) * nyp
    ncp = pplane * nz
    rw, uxw, uyw, uzw = _moments(W[0], W[1], W[2], W[3], W[4], W[5], W[6], W[7], W[8], W[9], W[10], W[11], W[12],
                                 W[13], W[14], W[15], W[16], W[17], W[18])
    for z in prange(nz):
        o0, o1, o2, o3 = (_slot_base(0, odd, z, nz, pplane, nyp, ncp), _slot_base(1, odd, z, nz, pplane, nyp, ncp),
                          _slot_base(2, odd, z, nz, pplane, nyp, ncp), _slot_base(3, odd, z, nz, pplane, nyp, ncp))
        o4, o5, o6, o7 = (_slot_base(4, odd, z, nz, pplane, nyp, ncp), _slot_base(5, odd, z, nz, pplane, nyp, ncp),
                          _slot_base(6, odd, z, nz, pplane, nyp, ncp), _slot_base(7, odd, z, nz, pplane, nyp, ncp))
        o8, o9, o10, o11 = (_slot_base(8, odd, z, nz, pplane, nyp, ncp), _slot_base(9, odd, z, nz, pplane, nyp, ncp),
                            _slot_base(10, odd, z, nz, pplane, nyp, ncp), _slot_base(11, odd, z, nz, pplane, nyp, ncp))
        o12, o13, o14, o15 = (_slot_base(12, odd, z, nz, pplane, nyp, ncp), _slot_base(13, odd, z, nz, pplane, nyp, ncp),
                              _slot_base(14, odd, z, nz, pplane, nyp, ncp), _slot_base(15, odd, z, nz, pplane, nyp, ncp))
        o16, o17, o18 = (_slot_base(16, odd, z, nz, pplane, nyp, ncp), _slot_base(17, odd, z, nz, pplane, nyp, ncp),
                         _slot_base(18, odd, z, nz, pplane, nyp, ncp))
        for x in range(nx):
            c0 = np.uint64((z * nx + x) * ny)
            m0 = np.uint64(x * nyp)
            for y in range(np.uint64(ny)):
                m = m0 + y
                c = c0 + y
                rho_out[c], ux[c], uy[c], uz[c] = _moments(
                    a[o0 + m], a[o1 + m], a[o2 + m], a[o3 + m], a[o4 + m], a[o5 + m], a[o6 + m], a[o7 + m],
                    a[o8 + m], a[o9 + m], a[o10 + m], a[o11 + m], a[o12 + m], a[o13 + m], a[o14 + m],
                    a[o15 + m], a[o16 + m], a[o17 + m], a[o18 + m])
            for y in range(ny):
                c = (z * nx + x) * ny + y
                if solid[c]:
                    rho_out[c], ux[c], uy[c], uz[c] = rw, uxw, uyw, uzw


def aa_slot(q, x, y, z, odd, shape):
    """Index in the AA array of post-collision population ``q`` of node (x, y, z) (unpadded
    coordinates, x in [-1, nx], y in [-1, ny] for ghost nodes, z taken modulo nz; ints or int64
    arrays) after an even (``odd`` False) or odd step, on a lattice of ``shape`` (nx, ny, nz)."""
    nx, ny, nz = shape
    nyp, pplane = ny + 2, (nx + 2) * (ny + 2)
    q = np.asarray(q)
    if odd:
        x, y, z = x + C[q, 0], y + C[q, 1], z + C[q, 2]
        return q * pplane * nz + (z % nz) * pplane + (x + 1) * nyp + y + 1
    return OPPOSITE[q] * pplane * nz + (z % nz) * pplane + (x + 1) * nyp + y + 1
