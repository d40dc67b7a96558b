"""Spectral-element → regular-grid interpolation: the plan (element + reference coordinates per
grid point) and the per-snapshot tensor-product Lagrange evaluation, both numba-parallel.

Shapes: SEM fields are (nel, ncomp, lz, ly, lx) with lx = ly = lz = n GLL points; grid points are
numbered C-order over (nx, ny, nz), so ``velocity.reshape(-1, 3)`` is (npts, 3).
"""

from __future__ import annotations

import hashlib
import zipfile
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import numba as nb
import numpy as np

from ..common.errors import fail
from ..common.jit import CHECKED, FAST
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


@nb.njit(inline="always", **CHECKED)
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

@nb.njit(**CHECKED)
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


@nb.njit(**CHECKED)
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


@nb.njit(**CHECKED)
def _newton(X, p, r0, nodes, inv_denom, D, lr, ls, lt, dr, ds, dt):
    """Invert the isoparametric map of element coords X (3, n, n, n) at point p (3,).

    Returns (r, s, t, q) with q = max|r_i| - 1 (q <= 0 inside); q = inf when Newton fails.
    """
    n = nodes.size
    r = r0.copy()
    for _ in range(40):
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


@nb.njit(parallel=True, **CHECKED)
def _locate(coords, affine, lo, hi, rng, starts, elements, origin, spacing, shape, nblocks, my_blocks,
            nodes, inv_denom, D, elem_out, ref_out):
    """Fill elem_out (npts,) / ref_out (npts, 3) for the points of ``my_blocks``; -1 where none holds them."""
    n = nodes.size
    ny, nz = shape[1], shape[2]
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
                            r = 2.0 * (p[0] - coords[e, 0, 0, 0, 0]) / (
                                coords[e, 0, 0, 0, n - 1] - coords[e, 0, 0, 0, 0]) - 1.0
                            s = 2.0 * (p[1] - coords[e, 1, 0, 0, 0]) / (
                                coords[e, 1, 0, n - 1, 0] - coords[e, 1, 0, 0, 0]) - 1.0
                            t = 2.0 * (p[2] - coords[e, 2, 0, 0, 0]) / (
                                coords[e, 2, n - 1, 0, 0] - coords[e, 2, 0, 0, 0]) - 1.0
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
    n = coords.shape[-1]
    g = (gll_points(n) + 1.0) / 2.0
    c = np.asarray(coords, dtype=np.float64)  # no copy when already float64 (build_plan passes it so)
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
    schedule: "EvalSchedule | None" = dc_field(default=None, repr=False, compare=False)  # see eval_schedule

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
            with np.load(path, allow_pickle=False) as d:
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
#
# Each snapshot is evaluated from an :class:`EvalSchedule` derived once from the plan:
#
# * "box" elements: the grid points an element holds form a full index box (i0:i0+px, j0:j0+py,
#   k0:k0+pz) and their reference coordinates are separable (r depends only on i, s on j, t on k:
#   exactly so for axis-aligned elements). They are evaluated by sum factorisation, contracting
#   x, then y, then z with 1D Lagrange weights stored per box: ncomp (n³ px + n² px py + n px py pz)
#   multiply-adds per element instead of ncomp n³ per point.
# * every other point (deformed/curved elements, partial boxes) goes through a per-point
#   tensor-product path, its points sorted by element so the element's data stays in cache;
#   solid points (element -1) are zeroed on the same path.
#
# Both paths compute each grid point from its own plan entry only, in a fixed order, so the
# result does not depend on the number of threads or MPI ranks.

BOX_MAX_PLANE = 1 << 16  # px * py above this: the element's scratch would be large; use the per-point path
BOX_CHUNK = 8  # boxes per parallel work item (scratch is allocated once per item)
POINT_CHUNK = 2048  # per-point path: points per parallel work item


@nb.njit(**CHECKED)
def _element_extents(element, shape, nel):
    """Per element: index bounding box lo/hi (nel, 3) and point count (nel,)."""
    ny, nz = shape[1], shape[2]
    lo = np.full((nel, 3), np.iinfo(np.int64).max, np.int64)
    hi = np.full((nel, 3), -1, np.int64)
    count = np.zeros(nel, np.int64)
    for p in range(element.size):
        e = element[p]
        if e < 0:
            continue
        i, j, k = p // (ny * nz), (p // nz) % ny, p % nz
        lo[e, 0], hi[e, 0] = min(lo[e, 0], i), max(hi[e, 0], i)
        lo[e, 1], hi[e, 1] = min(lo[e, 1], j), max(hi[e, 1], j)
        lo[e, 2], hi[e, 2] = min(lo[e, 2], k), max(hi[e, 2], k)
        count[e] += 1
    return lo, hi, count


@nb.njit(**CHECKED)
def _separable(e, lo, hi, element, ref, shape):
    """True if every point of the index box lo..hi belongs to ``e`` with r = r(i), s = s(j), t = t(k)."""
    ny, nz = shape[1], shape[2]
    i0, j0, k0 = lo[0], lo[1], lo[2]
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            for k in range(lo[2], hi[2] + 1):
                p = (i * ny + j) * nz + k
                if (element[p] != e or ref[p, 0] != ref[(i * ny + j0) * nz + k0, 0]
                        or ref[p, 1] != ref[(i0 * ny + j) * nz + k0, 1]
                        or ref[p, 2] != ref[(i0 * ny + j0) * nz + k, 2]):
                    return False
    return True


@nb.njit(**CHECKED)
def _build_schedule(element, ref, shape, nel, nodes, inv_denom):
    """Split the plan into box elements (boxes (nbox, 7): e, i0, j0, k0, px, py, pz; offsets
    (nbox, 3) into the 1D weight tables w (sum p, n) float32 per axis) and the remaining points,
    sorted by element with solid points first (points (m,) int64)."""
    n = nodes.size
    ny, nz = shape[1], shape[2]
    lo, hi, count = _element_extents(element, shape, nel)
    is_box = np.zeros(nel, np.bool_)
    nbox = 0
    tot = np.zeros(3, np.int64)
    for e in range(nel):
        if count[e] == 0:
            continue
        ext = hi[e] - lo[e] + 1
        if ext[0] * ext[1] * ext[2] != count[e] or ext[0] * ext[1] > BOX_MAX_PLANE:
            continue
        if _separable(e, lo[e], hi[e], element, ref, shape):
            is_box[e] = True
            nbox += 1
            tot += ext
    boxes = np.empty((nbox, 7), np.int64)
    offsets = np.empty((nbox, 3), np.int64)
    wx = np.empty((tot[0], n), np.float32)
    wy = np.empty((tot[1], n), np.float32)
    wz = np.empty((tot[2], n), np.float32)
    basis = np.empty(n)
    b = 0
    off = np.zeros(3, np.int64)
    for e in range(nel):
        if not is_box[e]:
            continue
        i0, j0, k0 = lo[e, 0], lo[e, 1], lo[e, 2]
        ext = hi[e] - lo[e] + 1
        boxes[b, 0] = e
        boxes[b, 1:4] = lo[e]
        boxes[b, 4:7] = ext
        offsets[b] = off
        for q in range(ext[0]):
            _basis(np.float64(ref[((i0 + q) * ny + j0) * nz + k0, 0]), nodes, inv_denom, basis)
            wx[off[0] + q] = basis
        for q in range(ext[1]):
            _basis(np.float64(ref[(i0 * ny + j0 + q) * nz + k0, 1]), nodes, inv_denom, basis)
            wy[off[1] + q] = basis
        for q in range(ext[2]):
            _basis(np.float64(ref[(i0 * ny + j0) * nz + k0 + q, 2]), nodes, inv_denom, basis)
            wz[off[2] + q] = basis
        off += ext
        b += 1
    # counting sort of the other points by element + 1 (solid first)
    start = np.zeros(nel + 2, np.int64)
    for p in range(element.size):
        e = element[p]
        if e < 0 or not is_box[e]:
            start[e + 2] += 1
    for e in range(nel + 1):
        start[e + 1] += start[e]
    points = np.empty(start[-1], np.int64)
    for p in range(element.size):
        e = element[p]
        if e < 0 or not is_box[e]:
            points[start[e + 1]] = p
            start[e + 1] += 1
    return boxes, offsets, wx, wy, wz, points


@nb.njit(inline="always", **FAST)
def _max_box_extents(boxes):
    """The largest y and z extents (py, pz) over the boxes (at least 1): the scratch sizes of
    :func:`_evaluate_boxes`."""
    pym = 1
    pzm = 1
    for b in range(boxes.shape[0]):
        pym = max(pym, boxes[b, 5])
        pzm = max(pzm, boxes[b, 6])
    return pym, pzm


@nb.njit(inline="always", **FAST)
def _contract_zy(field, e, c, py, pz, oy, oz, wy, wz, A, B):
    """The z then y contractions of component ``c`` of element ``e`` (see :func:`_evaluate_boxes`):
    A[c, iz, j, i] = Σ_k wz[iz, k] f[c, k, j, i], then B[c, iz, iy, i] = Σ_j wy[iy, j] A[c, iz, j, i]."""
    n = field.shape[2]
    nn = n * n
    for iz in range(pz):
        w = wz[oz + iz, 0]
        for t in range(nn):
            A[c, iz, t] = w * field[e, c, 0, t]
        for k in range(1, n):
            w = wz[oz + iz, k]
            for t in range(nn):
                A[c, iz, t] += w * field[e, c, k, t]
        for iy in range(py):
            w = wy[oy + iy, 0]
            for i in range(n):
                B[c, iz, iy, i] = w * A[c, iz, i]
            for j in range(1, n):
                w = wy[oy + iy, j]
                for i in range(n):
                    B[c, iz, iy, i] += w * A[c, iz, j * n + i]


@nb.njit(inline="always", **FAST)
def _contract_x(B, wx, ox, i0, j0, k0, px, py, pz, ny, nz, out):
    """The x contraction out[ix, iy, iz, c] = Σ_i wx[ix, i] B[c, iz, iy, i] of one box into its rows
    of ``out`` (the box's corner grid point is (i0, j0, k0) of a grid with ny, nz points)."""
    ncomp = B.shape[0]
    n = B.shape[3]
    for ix in range(px):
        for iy in range(py):
            row = ((i0 + ix) * ny + j0 + iy) * nz + k0
            for iz in range(pz):
                for c in range(ncomp):
                    acc = np.float32(0.0)
                    for i in range(n):
                        acc += wx[ox + ix, i] * B[c, iz, iy, i]
                    out[row + iz, c] = acc


@nb.njit(parallel=True, **FAST)
def _evaluate_boxes(field, boxes, offsets, wx, wy, wz, shape, out):
    """Sum factorisation over the box elements; ``field`` (nel, ncomp, n, n*n) float32, out (npts, ncomp).

    Contracts the outermost axis first, so the two big contractions run over contiguous rows:
    A[c, iz, j, i] = Σ_k wz[iz, k] f[c, k, j, i];  B[c, iz, iy, i] = Σ_j wy[iy, j] A[c, iz, j, i];
    out[ix, iy, iz, c] = Σ_i wx[ix, i] B[c, iz, iy, i].
    """
    ncomp = field.shape[1]
    n = field.shape[2]
    nn = n * n
    ny, nz = shape[1], shape[2]
    nbox = boxes.shape[0]
    pym, pzm = _max_box_extents(boxes)
    nchunks = (nbox + BOX_CHUNK - 1) // BOX_CHUNK
    for chunk in nb.prange(nchunks):
        A = np.empty((ncomp, pzm, nn), np.float32)
        B = np.empty((ncomp, pzm, pym, n), np.float32)
        for b in range(chunk * BOX_CHUNK, min(nbox, (chunk + 1) * BOX_CHUNK)):
            e = boxes[b, 0]
            i0, j0, k0 = boxes[b, 1], boxes[b, 2], boxes[b, 3]
            px, py, pz = boxes[b, 4], boxes[b, 5], boxes[b, 6]
            ox, oy, oz = offsets[b, 0], offsets[b, 1], offsets[b, 2]
            for c in range(ncomp):
                _contract_zy(field, e, c, py, pz, oy, oz, wy, wz, A, B)
            _contract_x(B, wx, ox, i0, j0, k0, px, py, pz, ny, nz, out)


@nb.njit(parallel=True, **FAST)
def _evaluate_points(field, element, ref, points, nodes, inv_denom, out):
    """Per-point tensor-product evaluation of ``points`` (0 where element < 0); ``field``
    (nel, ncomp, n, n*n) float32, out (npts, ncomp)."""
    n = nodes.size
    nn = n * n
    ncomp = field.shape[1]
    m = points.size
    nchunks = (m + POINT_CHUNK - 1) // POINT_CHUNK
    for chunk in nb.prange(nchunks):
        basis = np.empty(n)
        lr = np.empty(n, np.float32)
        ls = np.empty(n, np.float32)
        lt = np.empty(n, np.float32)
        a = np.empty(nn, np.float32)
        for q in range(chunk * POINT_CHUNK, min(m, (chunk + 1) * POINT_CHUNK)):
            p = points[q]
            e = element[p]
            if e < 0:
                for c in range(ncomp):
                    out[p, c] = 0.0
                continue
            _basis(np.float64(ref[p, 0]), nodes, inv_denom, basis)
            for i in range(n):
                lr[i] = basis[i]
            _basis(np.float64(ref[p, 1]), nodes, inv_denom, basis)
            for i in range(n):
                ls[i] = basis[i]
            _basis(np.float64(ref[p, 2]), nodes, inv_denom, basis)
            for i in range(n):
                lt[i] = basis[i]
            for c in range(ncomp):
                w = lt[0]
                for t in range(nn):
                    a[t] = w * field[e, c, 0, t]
                for k in range(1, n):
                    w = lt[k]
                    for t in range(nn):
                        a[t] += w * field[e, c, k, t]
                acc = np.float32(0.0)
                for j in range(n):
                    row = np.float32(0.0)
                    for i in range(n):
                        row += lr[i] * a[j * n + i]
                    acc += ls[j] * row
                out[p, c] = acc


@dataclass
class EvalSchedule:
    """Derived from a plan once (see the comment above): box elements and their 1D weights, the
    other points sorted by element."""

    boxes: np.ndarray  # int64 (nbox, 7): element, i0, j0, k0, px, py, pz
    offsets: np.ndarray  # int64 (nbox, 3): first row of each box in wx, wy, wz
    wx: np.ndarray  # float32 (Σ px, n)
    wy: np.ndarray
    wz: np.ndarray
    points: np.ndarray  # int64 (m,): grid points of the per-point path (solid first, then by element)

    @property
    def n_box_points(self) -> int:
        return int((self.boxes[:, 4] * self.boxes[:, 5] * self.boxes[:, 6]).sum())

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.boxes, self.offsets, self.wx, self.wy, self.wz, self.points))


def eval_schedule(plan: InterpolationPlan) -> EvalSchedule:
    """The plan's evaluation schedule, built on first use and kept on the plan."""
    if plan.schedule is None:
        nodes, inv_denom, _ = lagrange_tables(plan.lx1)
        plan.schedule = EvalSchedule(*_build_schedule(plan.element, plan.ref, np.array(plan.shape, np.int64),
                                                      plan.nelgt, nodes, inv_denom))
    return plan.schedule


def evaluate(plan: InterpolationPlan, field: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Interpolate ``field`` (nel, ncomp, n, n, n) onto the grid → float32 (nx, ny, nz, ncomp).

    All ``ncomp`` components (e.g. u, v, w and p stacked) are evaluated in one pass.
    """
    n = plan.lx1
    if field.ndim != 5 or field.shape[2:] != (n, n, n) or field.shape[0] != plan.nelgt:
        fail(f"field of shape {field.shape} does not match the plan's mesh ({plan.nelgt} elements, lx1 = {n})")
    field = np.ascontiguousarray(field, dtype=np.float32)
    ncomp = field.shape[1]
    if out is None:
        out = np.empty(plan.shape + (ncomp,), np.float32)
    sched = eval_schedule(plan)
    flat = out.reshape(-1, ncomp)
    nodes, inv_denom, _ = lagrange_tables(n)
    shape = np.array(plan.shape, np.int64)
    rows = field.reshape(field.shape[0], ncomp, n, n * n)
    _evaluate_boxes(rows, sched.boxes, sched.offsets, sched.wx, sched.wy, sched.wz, shape, flat)
    _evaluate_points(rows, plan.element, plan.ref, sched.points, nodes, inv_denom, flat)
    return out
