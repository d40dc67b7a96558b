"""Spectral-element → regular-grid interpolation: the plan (element + reference coordinates per
grid point) and the per-snapshot tensor-product Lagrange evaluation, both numba-parallel.

Shapes: SEM fields are (nel, ncomp, lz, ly, lx) with lx = ly = lz = n GLL points; grid points are
numbered C-order over (nx, ny, nz), so ``velocity.reshape(-1, 3)`` is (npts, 3).
"""

from __future__ import annotations

import hashlib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numba as nb
import numpy as np

from ..common.errors import fail
from ..nek.format import gll_points

BLOCK = 16  # grid points per block edge: unit of parallel work in plan building
INSIDE_TOL = 1e-6  # |r| <= 1 + INSIDE_TOL counts as inside an element
AFFINE_TOL = 1e-5  # relative deviation below which an element is treated as an axis-aligned box
CURVED_PAD = 0.1  # bounding-box padding (fraction of extent) for non-affine elements
PLAN_VERSION = 1


def lagrange_tables(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GLL nodes (n,), inverse barycentric denominators (n,), derivative matrix D[j, i] = l_i'(x_j)."""
    x = gll_points(n)
    diff = x[:, None] - x[None, :]
    np.fill_diagonal(diff, 1.0)
    inv_denom = 1.0 / diff.prod(axis=1)
    D = np.zeros((n, n))
    for j in range(n):
        for i in range(n):
            if i != j:
                D[j, i] = inv_denom[i] / inv_denom[j] / (x[j] - x[i])
        D[j, j] = -D[j].sum()
    return x, inv_denom, D


@nb.njit(cache=True, inline="always")
def _basis(r, nodes, inv_denom, out):
    """Lagrange basis l_i(r) on ``nodes`` into ``out`` (n,)."""
    n = nodes.size
    for i in range(n):
        w = inv_denom[i]
        for m in range(n):
            if m != i:
                w *= r - nodes[m]
        out[i] = w


# ------------------------------------------------------------------------------------------ plan

@nb.njit(cache=True)
def _index_ranges(lo, hi, origin, spacing, shape, tol):
    """Per element, the inclusive grid-index range [i0, i1] covered by [lo, hi] (nel, 3)."""
    nel = lo.shape[0]
    rng = np.empty((nel, 3, 2), np.int64)
    for e in range(nel):
        for a in range(3):
            h = spacing[a]
            i0 = int(np.ceil((lo[e, a] - origin[a]) / h - tol))
            i1 = int(np.floor((hi[e, a] - origin[a]) / h + tol))
            rng[e, a, 0] = max(i0, 0)
            rng[e, a, 1] = min(i1, shape[a] - 1)
    return rng


@nb.njit(cache=True)
def _block_lists(rng, nblocks):
    """CSR lists (start (nb+1,), elements) of the elements overlapping each block, ascending ids."""
    nbx, nby, nbz = nblocks[0], nblocks[1], nblocks[2]
    counts = np.zeros(nbx * nby * nbz + 1, np.int64)
    nel = rng.shape[0]
    for sweep in range(2):
        if sweep == 1:
            for b in range(counts.size - 1):
                counts[b + 1] += counts[b]
            elements = np.empty(counts[-1], np.int32)
            fill = counts[:-1].copy()
        for e in range(nel):
            if rng[e, 0, 0] > rng[e, 0, 1] or rng[e, 1, 0] > rng[e, 1, 1] or rng[e, 2, 0] > rng[e, 2, 1]:
                continue
            for bx in range(rng[e, 0, 0] // BLOCK, rng[e, 0, 1] // BLOCK + 1):
                for by in range(rng[e, 1, 0] // BLOCK, rng[e, 1, 1] // BLOCK + 1):
                    for bz in range(rng[e, 2, 0] // BLOCK, rng[e, 2, 1] // BLOCK + 1):
                        b = (bx * nby + by) * nbz + bz
                        if sweep == 0:
                            counts[b + 1] += 1
                        else:
                            elements[fill[b]] = e
                            fill[b] += 1
    return counts, elements


@nb.njit(cache=True)
def _newton(X, p, r0, nodes, inv_denom, D, lr, ls, lt, dr, ds, dt):
    """Invert the isoparametric map of element coords X (3, n, n, n) at point p (3,).

    Returns (r, s, t, q) with q = max|r_i| - 1 (q <= 0 inside); q = inf when Newton fails.
    """
    n = nodes.size
    r = r0.copy()
    for it in range(40):
        _basis(r[0], nodes, inv_denom, lr)
        _basis(r[1], nodes, inv_denom, ls)
        _basis(r[2], nodes, inv_denom, lt)
        for i in range(n):
            a = 0.0
            b = 0.0
            c = 0.0
            for j in range(n):
                a += lr[j] * D[j, i]
                b += ls[j] * D[j, i]
                c += lt[j] * D[j, i]
            dr[i] = a
            ds[i] = b
            dt[i] = c
        f = np.zeros(3)
        J = np.zeros((3, 3))
        for k in range(n):
            for j in range(n):
                for i in range(n):
                    w = lr[i] * ls[j] * lt[k]
                    wr = dr[i] * ls[j] * lt[k]
                    ws = lr[i] * ds[j] * lt[k]
                    wt = lr[i] * ls[j] * dt[k]
                    for c in range(3):
                        v = X[c, k, j, i]
                        f[c] += w * v
                        J[c, 0] += wr * v
                        J[c, 1] += ws * v
                        J[c, 2] += wt * v
        res = p - f
        det = (J[0, 0] * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
               - J[0, 1] * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
               + J[0, 2] * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]))
        if det == 0.0 or not np.isfinite(det):
            return r[0], r[1], r[2], np.inf
        step = np.empty(3)
        for col in range(3):  # Cramer's rule
            M = J.copy()
            for row in range(3):
                M[row, col] = res[row]
            step[col] = (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
                         - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
                         + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0])) / det
        big = 0.0
        for a in range(3):
            r[a] = min(max(r[a] + step[a], -2.0), 2.0)
            big = max(big, abs(step[a]))
        if big < 1e-11:
            q = max(abs(r[0]), max(abs(r[1]), abs(r[2]))) - 1.0
            return r[0], r[1], r[2], q
    return r[0], r[1], r[2], np.inf


@nb.njit(parallel=True, cache=True)
def _locate(coords, affine, lo, hi, rng, starts, elements, origin, spacing, shape, nblocks, my_blocks,
            nodes, inv_denom, D, elem_out, ref_out):
    """Fill elem_out (npts,) / ref_out (npts, 3) for the points of ``my_blocks``; -1 where none holds them."""
    n = nodes.size
    nx, ny, nz = shape[0], shape[1], shape[2]
    nby, nbz = nblocks[1], nblocks[2]
    for ib in nb.prange(my_blocks.size):
        b = my_blocks[ib]
        bz = b % nbz
        by = (b // nbz) % nby
        bx = b // (nbz * nby)
        lr = np.empty(n)
        ls = np.empty(n)
        lt = np.empty(n)
        dr = np.empty(n)
        ds = np.empty(n)
        dt = np.empty(n)
        p = np.empty(3)
        r0 = np.empty(3)
        # best q so far for each point of this block
        bxs, bys, bzs = bx * BLOCK, by * BLOCK, bz * BLOCK
        best = np.full((BLOCK, BLOCK, BLOCK), np.inf)
        for m in range(starts[b], starts[b + 1]):
            e = elements[m]
            i0, i1 = max(rng[e, 0, 0], bxs), min(rng[e, 0, 1], bxs + BLOCK - 1)
            j0, j1 = max(rng[e, 1, 0], bys), min(rng[e, 1, 1], bys + BLOCK - 1)
            k0, k1 = max(rng[e, 2, 0], bzs), min(rng[e, 2, 1], bzs + BLOCK - 1)
            for i in range(i0, i1 + 1):
                p[0] = origin[0] + i * spacing[0]
                for j in range(j0, j1 + 1):
                    p[1] = origin[1] + j * spacing[1]
                    for k in range(k0, k1 + 1):
                        if best[i - bxs, j - bys, k - bzs] <= 0.0:
                            continue
                        p[2] = origin[2] + k * spacing[2]
                        if affine[e]:
                            # exact inverse of x = lo + (r + 1)/2 (hi - lo) on each axis
                            r = 2.0 * (p[0] - coords[e, 0, 0, 0, 0]) / (coords[e, 0, 0, 0, n - 1] - coords[e, 0, 0, 0, 0]) - 1.0
                            s = 2.0 * (p[1] - coords[e, 1, 0, 0, 0]) / (coords[e, 1, 0, n - 1, 0] - coords[e, 1, 0, 0, 0]) - 1.0
                            t = 2.0 * (p[2] - coords[e, 2, 0, 0, 0]) / (coords[e, 2, n - 1, 0, 0] - coords[e, 2, 0, 0, 0]) - 1.0
                            q = max(abs(r), max(abs(s), abs(t))) - 1.0
                        else:
                            for a in range(3):
                                r0[a] = min(max(2.0 * (p[a] - lo[e, a]) / (hi[e, a] - lo[e, a]) - 1.0, -1.0), 1.0)
                            r, s, t, q = _newton(coords[e], p, r0, nodes, inv_denom, D, lr, ls, lt, dr, ds, dt)
                        if q < best[i - bxs, j - bys, k - bzs] and q <= INSIDE_TOL:
                            best[i - bxs, j - bys, k - bzs] = q
                            idx = (i * ny + j) * nz + k
                            elem_out[idx] = e
                            ref_out[idx, 0] = min(max(r, -1.0), 1.0)
                            ref_out[idx, 1] = min(max(s, -1.0), 1.0)
                            ref_out[idx, 2] = min(max(t, -1.0), 1.0)


def affine_elements(coords: np.ndarray) -> np.ndarray:
    """(nel,) bool: element is an axis-aligned box with r ↔ x, s ↔ y, t ↔ z, linear in the GLL nodes."""
    nel, _, n = coords.shape[0], coords.shape[1], coords.shape[-1]
    g = (gll_points(n) + 1.0) / 2.0
    c = coords.astype(np.float64)
    x0, x1 = c[:, 0, 0, 0, 0], c[:, 0, 0, 0, -1]
    y0, y1 = c[:, 1, 0, 0, 0], c[:, 1, 0, -1, 0]
    z0, z1 = c[:, 2, 0, 0, 0], c[:, 2, -1, 0, 0]
    ex = x0[:, None, None, None] + (x1 - x0)[:, None, None, None] * g[None, None, None, :]
    ey = y0[:, None, None, None] + (y1 - y0)[:, None, None, None] * g[None, None, :, None]
    ez = z0[:, None, None, None] + (z1 - z0)[:, None, None, None] * g[None, :, None, None]
    size = np.maximum.reduce([np.abs(x1 - x0), np.abs(y1 - y0), np.abs(z1 - z0)])
    dev = np.maximum.reduce([np.abs(c[:, 0] - ex).max(axis=(1, 2, 3)), np.abs(c[:, 1] - ey).max(axis=(1, 2, 3)),
                             np.abs(c[:, 2] - ez).max(axis=(1, 2, 3))])
    nonzero = (np.abs(x1 - x0) > 0) & (np.abs(y1 - y0) > 0) & (np.abs(z1 - z0) > 0)
    return nonzero & (dev <= AFFINE_TOL * size)


@dataclass
class InterpolationPlan:
    """For every grid point (C order over (nx, ny, nz)): the element holding it (-1 = solid) and its
    reference coordinates (r, s, t) in [-1, 1]^3 (float32)."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    lx1: int
    element: np.ndarray  # int32 (npts,)
    ref: np.ndarray  # float32 (npts, 3)
    mesh_digest: str
    n_outside: int  # points outside the mesh's bounding box (solid)
    n_affine: int = 0
    nelgt: int = 0

    @property
    def shape(self) -> tuple[int, int, int]:
        return (len(self.x), len(self.y), len(self.z))

    @property
    def solid(self) -> np.ndarray:
        """uint8 (nx, ny, nz): 1 where no element holds the point."""
        return (self.element < 0).astype(np.uint8).reshape(self.shape)

    def save(self, path: Path) -> None:
        """Write an ``.npz`` with fixed zip timestamps, so equal plans give equal bytes."""
        arrays = dict(x=self.x, y=self.y, z=self.z, element=self.element, ref=self.ref,
                      meta=np.array([PLAN_VERSION, self.lx1, self.n_outside, self.n_affine, self.nelgt]),
                      mesh_digest=np.array(self.mesh_digest))
        with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
            for name, arr in arrays.items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                with zf.open(info, "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.asarray(arr), allow_pickle=False)

    @classmethod
    def load(cls, path: Path) -> "InterpolationPlan":
        try:
            with np.load(path) as d:
                version, lx1, n_outside, n_affine, nelgt = (int(v) for v in d["meta"])
                if version != PLAN_VERSION:
                    fail(f"{path}: interpolation plan version {version}, expected {PLAN_VERSION}")
                return cls(d["x"], d["y"], d["z"], lx1, d["element"], d["ref"], str(d["mesh_digest"]),
                           n_outside, n_affine, nelgt)
        except (OSError, KeyError, ValueError) as exc:
            fail(f"{path}: unreadable interpolation plan ({exc})")

    def matches(self, digest: str, axes) -> bool:
        return self.mesh_digest == digest and all(np.array_equal(a, b) for a, b in zip((self.x, self.y, self.z), axes))


def mesh_digest(coords: np.ndarray) -> str:
    """sha256 of the mesh coordinates (the plan is valid for exactly this mesh)."""
    h = hashlib.sha256(str(coords.shape).encode())
    h.update(np.ascontiguousarray(coords).tobytes())
    return h.hexdigest()


def grid_axes(bounds, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform axes: ``bounds`` ((x0, x1), (y0, y1), (z0, z1)), ``shape`` (nx, ny, nz)."""
    return tuple(np.linspace(float(b[0]), float(b[1]), int(n)) for b, n in zip(bounds, shape))


def plan_blocks(shape) -> tuple[np.ndarray, int]:
    nblocks = np.array([(s + BLOCK - 1) // BLOCK for s in shape], np.int64)
    return nblocks, int(nblocks.prod())


def build_plan(coords: np.ndarray, axes, blocks: np.ndarray | None = None, digest: str | None = None) -> InterpolationPlan:
    """Locate every grid point of ``axes`` in the mesh ``coords`` (nel, 3, n, n, n).

    ``blocks`` restricts the work to those block numbers (MPI ranks split them; points of other
    blocks stay -1). Candidates come from element bounding boxes binned into 16³-point blocks;
    axis-aligned elements are inverted exactly, others by Newton on the isoparametric map.
    """
    if coords.ndim != 5 or coords.shape[1] != 3:
        fail(f"mesh coordinates have shape {coords.shape}, expected (nel, 3, n, n, n) (3D only)")
    n = coords.shape[-1]
    c64 = np.ascontiguousarray(coords, dtype=np.float64)
    shape = np.array([len(a) for a in axes], np.int64)
    origin = np.array([a[0] for a in axes], np.float64)
    spacing = np.array([(a[1] - a[0]) if len(a) > 1 else 1.0 for a in axes], np.float64)
    affine = affine_elements(c64)
    lo, hi = c64.min(axis=(2, 3, 4)), c64.max(axis=(2, 3, 4))
    pad = CURVED_PAD * (hi - lo) * (~affine)[:, None]
    lo_pad, hi_pad = lo - pad, hi + pad
    rng = _index_ranges(lo_pad, hi_pad, origin, spacing, shape, 1e-6)
    nblocks, nbtotal = plan_blocks(shape)
    starts, elements = _block_lists(rng, nblocks)
    if blocks is None:
        blocks = np.arange(nbtotal, dtype=np.int64)
    npts = int(shape.prod())
    element = np.full(npts, -1, np.int32)
    ref = np.zeros((npts, 3), np.float32)
    nodes, inv_denom, D = lagrange_tables(n)
    _locate(c64, affine, lo_pad, hi_pad, rng, starts, elements, origin, spacing, shape, nblocks,
            np.asarray(blocks, np.int64), nodes, inv_denom, D, element, ref)
    mlo, mhi = lo.min(axis=0), hi.max(axis=0)
    tol = 1e-6 * (mhi - mlo)
    outside = np.zeros(tuple(shape), bool)
    for a, axis in enumerate(axes):
        bad = (axis < mlo[a] - tol[a]) | (axis > mhi[a] + tol[a])
        sl = [None, None, None]
        sl[a] = slice(None)
        outside |= bad[tuple(sl)] if a == 0 else np.broadcast_to(bad[tuple(sl)], outside.shape)
    return InterpolationPlan(*[np.asarray(a, np.float64) for a in axes], lx1=n, element=element, ref=ref,
                             mesh_digest=digest or mesh_digest(coords), n_outside=int(outside.sum()),
                             n_affine=int(affine.sum()), nelgt=coords.shape[0])


# ------------------------------------------------------------------------------------ evaluation

EVAL_CHUNK = 2048


@nb.njit(parallel=True, fastmath=True, cache=True)
def _evaluate(field, element, ref, nodes, inv_denom, out):
    """out[p, c] = sum_{kji} field[e, c, k, j, i] l_i(r) l_j(s) l_k(t) (0 where element[p] < 0)."""
    n = nodes.size
    ncomp = field.shape[1]
    npts = element.size
    nchunks = (npts + EVAL_CHUNK - 1) // EVAL_CHUNK
    for chunk in nb.prange(nchunks):
        lr64 = np.empty(n)
        ls64 = np.empty(n)
        lt64 = np.empty(n)
        lr = np.empty(n, np.float32)
        for p in range(chunk * EVAL_CHUNK, min(npts, (chunk + 1) * EVAL_CHUNK)):
            e = element[p]
            if e < 0:
                for c in range(ncomp):
                    out[p, c] = 0.0
                continue
            _basis(np.float64(ref[p, 0]), nodes, inv_denom, lr64)
            _basis(np.float64(ref[p, 1]), nodes, inv_denom, ls64)
            _basis(np.float64(ref[p, 2]), nodes, inv_denom, lt64)
            for i in range(n):
                lr[i] = lr64[i]
            for c in range(ncomp):
                acc = np.float32(0.0)
                for k in range(n):
                    for j in range(n):
                        a = np.float32(0.0)
                        for i in range(n):
                            a += lr[i] * field[e, c, k, j, i]
                        acc += np.float32(lt64[k] * ls64[j]) * a
                out[p, c] = acc


def evaluate(plan: InterpolationPlan, field: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Interpolate ``field`` (nel, ncomp, n, n, n) onto the grid → float32 (nx, ny, nz, ncomp)."""
    n = plan.lx1
    if field.ndim != 5 or field.shape[2:] != (n, n, n) or field.shape[0] != plan.nelgt:
        fail(f"field of shape {field.shape} does not match the plan's mesh ({plan.nelgt} elements, lx1 = {n})")
    field = np.ascontiguousarray(field, dtype=np.float32)
    nodes, inv_denom, _ = lagrange_tables(n)
    if out is None:
        out = np.empty(plan.shape + (field.shape[1],), np.float32)
    _evaluate(field, plan.element, plan.ref, nodes, inv_denom, out.reshape(-1, field.shape[1]))
    return out
