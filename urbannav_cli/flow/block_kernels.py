"""numba kernels of the block path: block lookup, tricubic/cubic evaluation, IDW blend, cache.

Packed parameters (so the scalar call pays for few arguments), read and filled by their named slots
(the ``F_*`` and ``I_*`` constants below, and :func:`pack_geometry`, :func:`pack_grid`):

* ``fp`` float64: ``[ox, oy, oz, hx, hy, hz, t_first, dt, Q]`` — grid origin and spacing (h), time of
  the split's first snapshot and snapshot spacing (h/U_inf), cache quantum ``Q = 10**precision``;
  ``fg``, the flow geometry of the env's sources, is its first :data:`FG_SIZE` slots.
* ``ip`` int64: ``[nx, ny, nz, nbx, nby, nbz, B, n_snap, linear, cache_on]`` — grid points and blocks
  per axis, block size (cells), snapshots in the split, trilinear mode, cache on; ``gp``, the env's
  block source's, is its first :data:`GP_SIZE` slots.
* ``block_int`` (nb, 6) / ``block_float`` (nb, 9) / ``axis_bounds`` (2, 3, nbmax): see
  :class:`urbannav_cli.blocks.layout.BlockLayout`.
* ``slot_table`` int32 (n_snap, nb): pool slot of (split-local snapshot, block), -1 if not resident.

Per-point status: 0 computed, 1 a needed block is not resident (nothing written), 2 cache hit.

The stencil core is inlined from :mod:`urbannav_cli.flow.kernels`; this file's cache folder is keyed
on its import closure (:mod:`urbannav_cli.common.numba_cache`), so changing that core recompiles these.

Compile time: :func:`point_velocity` and :func:`_block_value` are ordinary jitted functions that
:func:`evaluate_batch` and :func:`mark_needed` call, not numba-IR inlined into each caller
(``inline="always"``): inlined, each caller re-typed its own copy of the 4-level stencil, and a
cold-cache compile of the FlowField's batch path took 171 CPU s; called, 82 s (the KD-tree test,
Dec 20 2026), with the same bits (no fastmath, so inlining cannot change the arithmetic) and the
same throughput within the noise of a loaded machine.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from ..common.jit import CHECKED, EXACT
from .kernels import PARALLEL_MIN, UIDX, _cell, catmull_rom_weights, flat_view, grid_strides, \
    linear_weights, parallel_chunks, stencil_indices, stencil_sum, time_bracket, velocity_at

# Slots of the packed parameter vectors (module constants, which numba freezes into the kernels).
F_OX, F_OY, F_OZ = 0, 1, 2  # grid origin, h
F_HX, F_HY, F_HZ = 3, 4, 5  # grid spacing, h
F_T0, F_DT = 6, 7  # time of the split's first snapshot, snapshot spacing, h/U_inf
FG_SIZE = 8  # fg ends here
F_QUANTUM = 8  # fp only: the cache quantum Q = 10**precision
FP_SIZE = 9
I_NX, I_NY, I_NZ = 0, 1, 2  # grid points per axis
I_NBX, I_NBY, I_NBZ = 3, 4, 5  # blocks per axis
I_BLOCK, I_NSNAP = 6, 7  # block size B (cells), snapshots in the split
GP_SIZE = 8  # gp ends here
I_LINEAR, I_CACHE = 8, 9  # ip only: 1 for trilinear interpolation, 1 with the query cache on
IP_SIZE = 10


def pack_geometry(origin, spacing, t0: float, dt: float, quantum: float | None = None) -> np.ndarray:
    """``fg`` float64 (FG_SIZE,): origin (3,) and spacing (3,) in h, t0 and dt in h/U_inf; with
    ``quantum``, ``fp`` (FP_SIZE,)."""
    out = np.empty(FG_SIZE if quantum is None else FP_SIZE, np.float64)
    out[F_OX:F_OZ + 1] = origin
    out[F_HX:F_HZ + 1] = spacing
    out[F_T0], out[F_DT] = t0, dt
    if quantum is not None:
        out[F_QUANTUM] = quantum
    return out


def pack_grid(shape, blocks_per_axis, block_size: int, n_snap: int, linear: bool | None = None,
              cache_on: bool | None = None) -> np.ndarray:
    """``gp`` int64 (GP_SIZE,): grid points (3,) and blocks (3,) per axis, block size, snapshots; with
    ``linear`` and ``cache_on``, ``ip`` (IP_SIZE,)."""
    full = linear is not None
    out = np.empty(IP_SIZE if full else GP_SIZE, np.int64)
    out[I_NX:I_NZ + 1] = shape
    out[I_NBX:I_NBZ + 1] = blocks_per_axis
    out[I_BLOCK], out[I_NSNAP] = block_size, n_snap
    if full:
        out[I_LINEAR], out[I_CACHE] = int(bool(linear)), int(bool(cache_on))
    return out


COMPUTED, MISSING, CACHE_HIT = 0, 1, 2
MAX_KEYS = 32  # 8 containing blocks × 4 time levels
EMPTY_KEY = np.iinfo(np.int64).min
TIME_MARGIN = 1e-6  # snapshots: the residency time window's slack for rounding in the step's time sum


@njit(inline="always", **EXACT)
def _clampf(v, lo, hi):
    return lo if v < lo else (hi if v > hi else v)


@njit(inline="always", **EXACT)
def _local(idx, start, count):
    """Global stencil indices → block-local, clamped to the stored points."""
    out0 = min(max(idx[0] - start, 0), count - 1)
    out1 = min(max(idx[1] - start, 0), count - 1)
    out2 = min(max(idx[2] - start, 0), count - 1)
    out3 = min(max(idx[3] - start, 0), count - 1)
    return (out0, out1, out2, out3)


@njit(inline="always", **EXACT)
def clamp_query(fp, ip, x, y, z, t):
    """Clamp (x, y, z) to the grid box and t to the split; snap to the cache bucket if the cache is on.

    Returns (x, y, z, t, qx, qy, qz, qt) with q* the integer bucket (0 when the cache is off).
    """
    n_snap = ip[I_NSNAP]
    lo_t = fp[F_T0]
    hi_t = fp[F_T0] + (n_snap - 1) * fp[F_DT]
    x = _clampf(x, fp[F_OX], fp[F_OX] + (ip[I_NX] - 1) * fp[F_HX])
    y = _clampf(y, fp[F_OY], fp[F_OY] + (ip[I_NY] - 1) * fp[F_HY])
    z = _clampf(z, fp[F_OZ], fp[F_OZ] + (ip[I_NZ] - 1) * fp[F_HZ])
    t = _clampf(t, lo_t, hi_t)
    qx = qy = qz = qt = 0
    if ip[I_CACHE]:
        Q = fp[F_QUANTUM]
        qx = int(np.rint(x * Q))
        qy = int(np.rint(y * Q))
        qz = int(np.rint(z * Q))
        qt = int(np.rint(t * Q))
        x = _clampf(qx / Q, fp[F_OX], fp[F_OX] + (ip[I_NX] - 1) * fp[F_HX])
        y = _clampf(qy / Q, fp[F_OY], fp[F_OY] + (ip[I_NY] - 1) * fp[F_HY])
        z = _clampf(qz / Q, fp[F_OZ], fp[F_OZ] + (ip[I_NZ] - 1) * fp[F_HZ])
        t = _clampf(qt / Q, lo_t, hi_t)
    return x, y, z, t, qx, qy, qz, qt


@njit(inline="always", **EXACT)
def cache_slot(qx, qy, qz, qt, size):
    h = (qt * 73856093) ^ (qx * 19349663) ^ (qy * 83492791) ^ (qz * 2654435761)
    return (h & 0x7FFFFFFFFFFFFFFF) % size


@njit(inline="always", **EXACT)
def _axis_candidates(f, coord, a, B, nb, axis_bounds):
    """Blocks along axis ``a`` whose owned closed interval contains ``coord`` (at most 2): (c0, c1, n)."""
    bi = min(int(f // B), nb - 1)
    c0 = -1
    c1 = -1
    n = 0
    for c in range(max(bi - 1, 0), min(bi + 2, nb)):
        if axis_bounds[0, a, c] <= coord <= axis_bounds[1, a, c]:
            if n == 0:
                c0 = c
            else:
                c1 = c
            n += 1
    if n == 0:  # cannot happen for a clamped position; fall back to the arithmetic block
        c0 = bi
        n = 1
    return c0, c1, n


@njit(**EXACT)
def _block_value(pool, slot_table, stamps, stamp, block_int, b, ix, iy, iz, wx, wy, wz, s0, s1, s2, s3,
                 wt, single):
    """Evaluate block ``b`` at the 4 (or 1) time levels. Returns (u, v, w, ok)."""
    lx = _local(ix, block_int[b, 0], block_int[b, 3])
    ly = _local(iy, block_int[b, 1], block_int[b, 4])
    lz = _local(iz, block_int[b, 2], block_int[b, 5])
    stride_slot, stride_x, stride_y = grid_strides(pool)
    flat = flat_view(pool)
    if single:
        k1 = slot_table[s1, b]
        if k1 < 0:
            return 0.0, 0.0, 0.0, False
        stamps[k1] = stamp
        u, v, w = stencil_sum(flat, (UIDX(k1 * stride_slot),), (1.0,), lx, ly, lz, wx, wy, wz, stride_x, stride_y)
        return u, v, w, True
    k0 = slot_table[s0, b]
    k1 = slot_table[s1, b]
    k2 = slot_table[s2, b]
    k3 = slot_table[s3, b]
    if k0 < 0 or k1 < 0 or k2 < 0 or k3 < 0:
        return 0.0, 0.0, 0.0, False
    stamps[k0] = stamp
    stamps[k1] = stamp
    stamps[k2] = stamp
    stamps[k3] = stamp
    offsets = (UIDX(k0 * stride_slot), UIDX(k1 * stride_slot), UIDX(k2 * stride_slot), UIDX(k3 * stride_slot))
    u, v, w = stencil_sum(flat, offsets, wt, lx, ly, lz, wx, wy, wz, stride_x, stride_y)
    return u, v, w, True


@njit(inline="always", **EXACT)
def _space_weights(linear, sx, sy, sz):
    """Per-axis stencil weights (points -1, 0, 1, 2) of the fractions (sx, sy, sz): linear or Catmull-Rom."""
    if linear:
        return linear_weights(sx), linear_weights(sy), linear_weights(sz)
    return catmull_rom_weights(sx), catmull_rom_weights(sy), catmull_rom_weights(sz)


@njit(inline="always", **EXACT)
def _layout_candidates(fp, ip, axis_bounds, x, y, z):
    """Containing-block candidates of a clamped query on the regular layout, per axis.

    Returns (ax0, ax1, nax, ay0, ay1, nay, az0, az1, naz): along each axis the (at most 2) block
    indices whose owned closed interval contains the coordinate, ascending, and how many there are.
    """
    B = ip[I_BLOCK]
    fx = (x - fp[F_OX]) / fp[F_HX]
    fy = (y - fp[F_OY]) / fp[F_HY]
    fz = (z - fp[F_OZ]) / fp[F_HZ]
    ax0, ax1, nax = _axis_candidates(fx, x, 0, B, ip[I_NBX], axis_bounds)
    ay0, ay1, nay = _axis_candidates(fy, y, 1, B, ip[I_NBY], axis_bounds)
    az0, az1, naz = _axis_candidates(fz, z, 2, B, ip[I_NBZ], axis_bounds)
    return ax0, ax1, nax, ay0, ay1, nay, az0, az1, naz


@njit(inline="always", **EXACT)
def _layout_block(m, ip, ax0, ax1, ay0, ay1, nay, az0, az1, naz):
    """Block id of the ``m``-th combination of the per-axis candidates (x slowest): ascending block ids."""
    ia = m // (nay * naz)
    ib = (m // naz) % nay
    ic = m % naz
    bx = ax0 if ia == 0 else ax1
    by = ay0 if ib == 0 else ay1
    bz = az0 if ic == 0 else az1
    return (bx * ip[I_NBY] + by) * ip[I_NBZ] + bz


@njit(inline="always", **EXACT)
def _tree_candidate_contains(b, nb_total, block_float, x, y, z):
    """Whether KD-tree neighbour ``b`` is a block id (not -1 padding) whose owned box contains (x, y, z)."""
    if b < 0 or b >= nb_total:
        return False
    return (block_float[b, 0] <= x <= block_float[b, 3] and block_float[b, 1] <= y <= block_float[b, 4]
            and block_float[b, 2] <= z <= block_float[b, 5])


@njit(inline="always", **EXACT)
def _write_keys(keys, base, nb_total, b, s0, s1, s2, s3):
    """Write the 4 needed (snapshot * nb + block) keys of block ``b`` to ``keys[base:base + 4]``."""
    keys[base] = s0 * nb_total + b
    keys[base + 1] = s1 * nb_total + b
    keys[base + 2] = s2 * nb_total + b
    keys[base + 3] = s3 * nb_total + b


@njit(**EXACT)
def point_velocity(pool, slot_table, stamps, stamp, block_int, block_float, axis_bounds, fp, ip,
                   cand, nearest, use_tree, x, y, z, t, keys):
    """Velocity at one clamped query (Algorithm 2 without the cache) → (u, v, w, status).

    Containing blocks come from the regular layout (``use_tree`` False) or from ``cand`` (KD-tree
    neighbours, sorted ascending, -1 padded; ``nearest`` is the tree's nearest block). Blocks are
    visited in ascending id order on both paths, so both give identical numbers. If ``keys`` has
    room (MAX_KEYS) the needed (snapshot * nb + block) keys are written to it instead of evaluating.
    """
    nx, ny, nz = ip[I_NX], ip[I_NY], ip[I_NZ]
    linear = ip[I_LINEAR] != 0
    i, sx = _cell(x, fp[F_OX], fp[F_HX], nx)
    j, sy = _cell(y, fp[F_OY], fp[F_HY], ny)
    k, sz = _cell(z, fp[F_OZ], fp[F_HZ], nz)
    wx, wy, wz = _space_weights(linear, sx, sy, sz)
    ix = stencil_indices(i, nx)
    iy = stencil_indices(j, ny)
    iz = stencil_indices(k, nz)
    s0, s1, s2, s3, alpha = time_bracket(t, fp[F_T0], fp[F_DT], ip[I_NSNAP])
    single = alpha == 0.0
    wt = linear_weights(alpha) if linear else catmull_rom_weights(alpha)
    collect = keys.shape[0] >= MAX_KEYS
    nb_total = block_int.shape[0]

    n_found = 0
    u1 = v1 = w1 = 0.0
    su = sv = sw = swt = 0.0
    # enumerate containing blocks in ascending id order
    if use_tree:
        n_iter = cand.shape[0]
    else:
        ax0, ax1, nax, ay0, ay1, nay, az0, az1, naz = _layout_candidates(fp, ip, axis_bounds, x, y, z)
        n_iter = nax * nay * naz
    fallback = False
    m = 0
    while m < n_iter or fallback:
        if fallback:
            b = nearest
        elif use_tree:
            b = cand[m]
            if not _tree_candidate_contains(b, nb_total, block_float, x, y, z):
                m += 1
                if m == n_iter and n_found == 0:
                    fallback = True
                continue
        else:
            b = _layout_block(m, ip, ax0, ax1, ay0, ay1, nay, az0, az1, naz)
        if collect:
            _write_keys(keys, n_found * 4, nb_total, b, s0, s1, s2, s3)
            ok = True
            u = v = w = 0.0
        else:
            u, v, w, ok = _block_value(pool, slot_table, stamps, stamp, block_int, b, ix, iy, iz, wx, wy, wz,
                                       s0, s1, s2, s3, wt, single)
            if not ok:
                return 0.0, 0.0, 0.0, MISSING
        if n_found == 0:
            u1, v1, w1 = u, v, w
        dx = x - block_float[b, 6]
        dy = y - block_float[b, 7]
        dz = z - block_float[b, 8]
        inv = 1.0 / (np.sqrt(dx * dx + dy * dy + dz * dz) + 1e-12)
        su += inv * u
        sv += inv * v
        sw += inv * w
        swt += inv
        n_found += 1
        if fallback:
            break
        m += 1
        if use_tree and m == n_iter and n_found == 0:
            fallback = True
    if n_found == 1:
        return u1, v1, w1, COMPUTED
    return su / swt, sv / swt, sw / swt, COMPUTED


@njit(**EXACT)
def _evaluate_range(pool, slot_table, stamps, stamp, block_int, block_float, axis_bounds, fp, ip,
                    cand, nearest, use_tree, ckeys, cvals, points, times, todo, lo, hi, out, status):
    """Serial body of :func:`evaluate_batch` for ``todo[lo:hi]``."""
    no_keys = np.empty(0, np.int64)
    csize = ckeys.shape[0]
    for q in range(lo, hi):
        p = todo[q]
        x, y, z, t, qx, qy, qz, qt = clamp_query(fp, ip, points[p, 0], points[p, 1], points[p, 2], times[p])
        if ip[I_CACHE]:
            c = cache_slot(qx, qy, qz, qt, csize)
            if ckeys[c, 0] == qt and ckeys[c, 1] == qx and ckeys[c, 2] == qy and ckeys[c, 3] == qz:
                out[p, 0] = cvals[c, 0]
                out[p, 1] = cvals[c, 1]
                out[p, 2] = cvals[c, 2]
                status[p] = CACHE_HIT
                continue
        row = cand[q] if use_tree else cand[0]
        nr = nearest[q] if use_tree else -1
        u, v, w, st = point_velocity(pool, slot_table, stamps, stamp, block_int, block_float, axis_bounds, fp, ip,
                                     row, nr, use_tree, x, y, z, t, no_keys)
        status[p] = st
        if st == COMPUTED:
            out[p, 0] = u
            out[p, 1] = v
            out[p, 2] = w


@njit(parallel=True, **EXACT)
def evaluate_batch(pool, slot_table, stamps, stamp, block_int, block_float, axis_bounds, fp, ip,
                   cand, nearest, use_tree, ckeys, cvals, points, times, todo, out, status):
    """Evaluate the points ``todo`` (int64 indices) of ``points`` (n, 3), ``times`` (n,) into ``out``.

    Writes ``status`` per point (COMPUTED / MISSING / CACHE_HIT). Cache reads only (see cache_insert).
    Batches under PARALLEL_MIN run serially (no thread-pool wake-up).
    """
    n = todo.shape[0]
    if n < PARALLEL_MIN:
        _evaluate_range(pool, slot_table, stamps, stamp, block_int, block_float, axis_bounds, fp, ip, cand, nearest,
                        use_tree, ckeys, cvals, points, times, todo, 0, n, out, status)
        return
    n_chunks, chunk = parallel_chunks(n)
    for c in prange(n_chunks):
        _evaluate_range(pool, slot_table, stamps, stamp, block_int, block_float, axis_bounds, fp, ip, cand, nearest,
                        use_tree, ckeys, cvals, points, times, todo, c * chunk, min(n, (c + 1) * chunk), out, status)


@njit(**EXACT)
def _needed_row(block_int, block_float, axis_bounds, fp, ip, cand, nearest, use_tree, points, times, todo,
                q, row_keys, mark, dummy_pool, dummy_slots, dummy_stamps):
    """Mark the (snapshot, block) keys query ``todo[q]`` needs (own function: keeps the stencil code
    out of the parfor's array analysis)."""
    p = todo[q]
    x, y, z, t, _, _, _, _ = clamp_query(fp, ip, points[p, 0], points[p, 1], points[p, 2], times[p])
    row_keys[:] = -1
    row = cand[q] if use_tree else cand[0]
    nr = nearest[q] if use_tree else -1
    point_velocity(dummy_pool, dummy_slots, dummy_stamps, 0, block_int, block_float, axis_bounds, fp, ip,
                   row, nr, use_tree, x, y, z, t, row_keys)
    for m in range(MAX_KEYS):
        if row_keys[m] >= 0:
            mark[row_keys[m]] = 1  # benign race: every writer stores 1


@njit(parallel=True, **EXACT)
def _needed_chunk(block_int, block_float, axis_bounds, fp, ip, cand, nearest, use_tree, points, times, todo,
                  lo, hi, keys, mark):
    dummy_pool = np.empty((1, 1, 1, 1, 3), np.float32)
    dummy_slots = np.empty((1, 1), np.int32)
    dummy_stamps = np.empty(1, np.int64)
    for q in prange(lo, hi):
        _needed_row(block_int, block_float, axis_bounds, fp, ip, cand, nearest, use_tree, points, times, todo,
                    q, keys[q - lo], mark, dummy_pool, dummy_slots, dummy_stamps)


@njit(**EXACT)
def mark_needed(block_int, block_float, axis_bounds, fp, ip, cand, nearest, use_tree, points, times, todo, mark):
    """Set ``mark[snapshot * nb + block] = 1`` (uint8, (n_snap * nb,)) for every pair the points ``todo`` need."""
    chunk = 1 << 15
    keys = np.empty((min(todo.shape[0], chunk), MAX_KEYS), np.int64)
    for lo in range(0, todo.shape[0], chunk):
        hi = min(lo + chunk, todo.shape[0])
        _needed_chunk(block_int, block_float, axis_bounds, fp, ip, cand, nearest, use_tree, points, times, todo,
                      lo, hi, keys, mark)


@njit(**EXACT)
def cache_insert(ckeys, cvals, fp, ip, points, times, out, status):
    """Store the freshly computed values (status COMPUTED) under their (t, position) bucket. Serial."""
    csize = ckeys.shape[0]
    for p in range(points.shape[0]):
        if status[p] != COMPUTED:
            continue
        _, _, _, _, qx, qy, qz, qt = clamp_query(fp, ip, points[p, 0], points[p, 1], points[p, 2], times[p])
        c = cache_slot(qx, qy, qz, qt, csize)
        ckeys[c, 0] = qt
        ckeys[c, 1] = qx
        ckeys[c, 2] = qy
        ckeys[c, 3] = qz
        cvals[c, 0] = out[p, 0]
        cvals[c, 1] = out[p, 1]
        cvals[c, 2] = out[p, 2]


@njit(**EXACT)
def velocity_one(pool, slot_table, stamps, stamp, block_int, block_float, axis_bounds, fp, ip, ckeys, cvals,
                 counters, x, y, z, t):
    """Scalar query with the cache (regular block lookup) → (u, v, w, status). ``counters``: [hits, lookups]."""
    x, y, z, t, qx, qy, qz, qt = clamp_query(fp, ip, x, y, z, t)
    c = 0
    if ip[I_CACHE]:
        counters[1] += 1
        c = cache_slot(qx, qy, qz, qt, ckeys.shape[0])
        if ckeys[c, 0] == qt and ckeys[c, 1] == qx and ckeys[c, 2] == qy and ckeys[c, 3] == qz:
            counters[0] += 1
            return cvals[c, 0], cvals[c, 1], cvals[c, 2], CACHE_HIT
    no_keys = np.empty(0, np.int64)
    no_cand = np.empty(0, np.int64)
    u, v, w, st = point_velocity(pool, slot_table, stamps, stamp, block_int, block_float, axis_bounds, fp, ip,
                                 no_cand, -1, False, x, y, z, t, no_keys)
    if st == COMPUTED and ip[I_CACHE]:
        ckeys[c, 0] = qt
        ckeys[c, 1] = qx
        ckeys[c, 2] = qy
        ckeys[c, 3] = qz
        cvals[c, 0] = u
        cvals[c, 1] = v
        cvals[c, 2] = w
    if st == MISSING and ip[I_CACHE]:
        counters[1] -= 1
    return u, v, w, st


# ---------------------------------------------------------------------------------------------
# The env's block source: one owning block per query, read-only pool access inside numba kernels.
#
# ``src`` = (pool, slot_table, block_int, gp, flag): the pool (n_slots, P, P, P, 3) float32, its
# slot table int32 (n_snap, nb), the block table int64 (nb, 6), ``gp`` int64
# ``[nx, ny, nz, nbx, nby, nbz, B, n_snap]`` and ``flag`` int64 (1,), set to 1 by a query that finds
# a block it needs not resident (it then returns 0; the caller discards the result, loads the blocks
# and reruns). ``fg`` float64 ``[ox, oy, oz, hx, hy, hz, t0, dt]``: the DenseFlow geometry.


@njit(inline="always", **EXACT)
def _owning_block(i, B, nb):
    """Block along one axis that owns cell ``i`` (its stored points hold the cell's whole stencil)."""
    return min(i // B, nb - 1)


@njit(inline="always", **EXACT)
def block_velocity_at(pool, slot_table, block_int, gp, flag, fg, x, y, z, t):
    """Tricubic/cubic velocity at one point from the pool: bit-identical to ``kernels.velocity_at``
    on the assembled grid (same clamping, same weights, the same stencil core on a copy of the same
    values, read from the block that owns the point's cell). Returns (u, v, w)."""
    nx, ny, nz, B = gp[I_NX], gp[I_NY], gp[I_NZ], gp[I_BLOCK]
    i, sx = _cell(x, fg[F_OX], fg[F_HX], nx)
    j, sy = _cell(y, fg[F_OY], fg[F_HY], ny)
    k, sz = _cell(z, fg[F_OZ], fg[F_HZ], nz)
    b = ((_owning_block(i, B, gp[I_NBX]) * gp[I_NBY] + _owning_block(j, B, gp[I_NBY])) * gp[I_NBZ]
         + _owning_block(k, B, gp[I_NBZ]))
    ix = stencil_indices(i, nx)
    iy = stencil_indices(j, ny)
    iz = stencil_indices(k, nz)
    lx = (ix[0] - block_int[b, 0], ix[1] - block_int[b, 0], ix[2] - block_int[b, 0], ix[3] - block_int[b, 0])
    ly = (iy[0] - block_int[b, 1], iy[1] - block_int[b, 1], iy[2] - block_int[b, 1], iy[3] - block_int[b, 1])
    lz = (iz[0] - block_int[b, 2], iz[1] - block_int[b, 2], iz[2] - block_int[b, 2], iz[3] - block_int[b, 2])
    wx = catmull_rom_weights(sx)
    wy = catmull_rom_weights(sy)
    wz = catmull_rom_weights(sz)
    stride_slot, stride_x, stride_y = grid_strides(pool)
    flat = flat_view(pool)
    s0, s1, s2, s3, alpha = time_bracket(t, fg[F_T0], fg[F_DT], gp[I_NSNAP])
    if alpha == 0.0:
        k1 = slot_table[s1, b]
        if k1 < 0:
            flag[0] = 1
            return 0.0, 0.0, 0.0
        return stencil_sum(flat, (UIDX(k1 * stride_slot),), (1.0,), lx, ly, lz, wx, wy, wz, stride_x, stride_y)
    k0 = slot_table[s0, b]
    k1 = slot_table[s1, b]
    k2 = slot_table[s2, b]
    k3 = slot_table[s3, b]
    if k0 < 0 or k1 < 0 or k2 < 0 or k3 < 0:
        flag[0] = 1
        return 0.0, 0.0, 0.0
    offsets = (UIDX(k0 * stride_slot), UIDX(k1 * stride_slot), UIDX(k2 * stride_slot), UIDX(k3 * stride_slot))
    return stencil_sum(flat, offsets, catmull_rom_weights(alpha), lx, ly, lz, wx, wy, wz, stride_x, stride_y)


def flow_sample(data, fg, x, y, z, t):
    """Velocity (u, v, w) at one point from the env's flow source, inside numba code: ``data`` is the
    dense float32 (T, nx, ny, nz, 3) array (:func:`velocity_at`) or the block source tuple (see above,
    :func:`block_velocity_at`). numba compiles one specialisation per source type."""
    raise NotImplementedError("flow_sample is called from numba kernels only")


# numba passes jit_options on to jit, which takes cache; the stub of overload leaves cache out
@overload(flow_sample, jit_options=CHECKED)  # type: ignore[arg-type]
def _flow_sample_impl(data, fg, x, y, z, t):
    if isinstance(data, types.Array):
        def dense_impl(data, fg, x, y, z, t):
            return velocity_at(data, fg[F_OX], fg[F_OY], fg[F_OZ], fg[F_HX], fg[F_HY], fg[F_HZ], fg[F_T0], fg[F_DT],
                               x, y, z, t)
        return dense_impl
    if isinstance(data, types.BaseTuple):
        def block_impl(data, fg, x, y, z, t):
            return block_velocity_at(data[0], data[1], data[2], data[3], data[4], fg, x, y, z, t)
        return block_impl
    return None


@njit(inline="always", **EXACT)
def _axis_blocks(c, reach, o, h, n, B, nb):
    """Owning blocks [lo, hi] along one axis of the cells within ``reach`` of coordinate ``c``."""
    lo, _ = _cell(c - reach, o, h, n)
    hi, _ = _cell(c + reach, o, h, n)
    return _owning_block(lo, B, nb), _owning_block(hi, B, nb)


@njit(inline="always", **EXACT)
def _time_levels(ta, tb, t0, dt, n_snap):
    """Split-local snapshots [lo, hi] the cubic time stencil reads for any time in [ta, tb], widened by
    ``TIME_MARGIN`` snapshots each way: the step kernel reaches its end time by adding substeps, so it
    can land a few ulp past ``tb`` — onto the next snapshot's stencil when ``tb`` is on a snapshot (the
    env's Δt equal to the snapshot spacing puts every step's end there)."""
    if n_snap == 1:
        return 0, 0
    fa = (ta - t0) / dt - TIME_MARGIN
    fb = (tb - t0) / dt + TIME_MARGIN
    lo = 0 if not fa > 1.0 else min(int(np.floor(fa)) - 1, n_snap - 1)
    hi = 0 if not fb > 0.0 else min(int(np.floor(fb)) + 2, n_snap - 1)
    return lo, hi


@njit(**EXACT)
def neighbourhood_keys(rows, pos, time, fg, gp, reach, t_ahead, t_span, slot_table, stamps, tick, seen,
                       missing):
    """The (snapshot * nb + block) keys the queries of ``rows`` (int64 (k,)) may read in the coming step.

    Row r needs the blocks owning every cell within ``reach[r]`` (h, float64 (n, 3): per row and axis
    x, y, z) of ``pos[r, :3]`` (clamped to the grid), at every snapshot of the time stencil over
    [time[r] + t_ahead, time[r] + t_ahead + t_span].
    Resident keys get ``stamps[slot] = tick`` (``tick`` > 0: pinned against eviction this step); the
    keys not resident are listed once each in ``missing`` (``seen`` int64 (n_keys,) holds the tick of
    the last call that met a key, so it is never cleared). Returns (unique keys needed, keys missing).
    """
    nb = slot_table.shape[1]
    n_needed = 0
    n_missing = 0
    for q in range(rows.shape[0]):
        r = rows[q]
        bx0, bx1 = _axis_blocks(pos[r, 0], reach[r, 0], fg[F_OX], fg[F_HX], gp[I_NX], gp[I_BLOCK], gp[I_NBX])
        by0, by1 = _axis_blocks(pos[r, 1], reach[r, 1], fg[F_OY], fg[F_HY], gp[I_NY], gp[I_BLOCK], gp[I_NBY])
        bz0, bz1 = _axis_blocks(pos[r, 2], reach[r, 2], fg[F_OZ], fg[F_HZ], gp[I_NZ], gp[I_BLOCK], gp[I_NBZ])
        ta = time[r] + t_ahead
        s_lo, s_hi = _time_levels(ta, ta + t_span, fg[F_T0], fg[F_DT], gp[I_NSNAP])
        for s in range(s_lo, s_hi + 1):
            for bx in range(bx0, bx1 + 1):
                for by in range(by0, by1 + 1):
                    for bz in range(bz0, bz1 + 1):
                        b = (bx * gp[I_NBY] + by) * gp[I_NBZ] + bz
                        key = s * nb + b
                        if seen[key] == tick:
                            continue
                        seen[key] = tick
                        n_needed += 1
                        slot = slot_table[s, b]
                        if slot >= 0:
                            stamps[slot] = tick
                        else:
                            missing[n_missing] = key
                            n_missing += 1
    return n_needed, n_missing


@njit(**EXACT)
def block_velocity_batch(pool, slot_table, block_int, gp, flag, fg, points, times, out):
    """:func:`block_velocity_at` at ``points`` (n, 3), ``times`` (n,) into ``out`` (n, 3). Serial."""
    for p in range(points.shape[0]):
        u, v, w = block_velocity_at(pool, slot_table, block_int, gp, flag, fg, points[p, 0], points[p, 1],
                                    points[p, 2], times[p])
        out[p, 0] = u
        out[p, 1] = v
        out[p, 2] = w


@njit(nogil=True, **EXACT)
def scan_rows(rows, slots, peak):
    """The first q whose row ``rows[slots[q]]`` holds a non-finite value, or -1; a row is a block's
    points as consecutive (u, v, w) triples. Raises ``peak`` (float64 (4,)) in place to the largest
    speed √(u² + v² + w²) and the largest |u|, |v|, |w| over the rows scanned (U_inf).

    Serial and GIL-free: the prefetch thread runs it beside the env's parallel kernels (numba's
    workqueue layer refuses two parallel regions at once)."""
    peak2 = peak[0] * peak[0]
    for q in range(slots.shape[0]):
        row = rows[slots[q]]
        for e in range(0, row.shape[0], 3):
            u = np.float64(row[e])
            v = np.float64(row[e + 1])
            w = np.float64(row[e + 2])
            a2 = u * u + v * v + w * w  # float32 values: finite exactly when u, v and w are
            if not np.isfinite(a2):
                return q
            if a2 > peak2:
                peak2 = a2
                peak[0] = np.sqrt(a2)
            peak[1] = max(peak[1], abs(u))
            peak[2] = max(peak[2], abs(v))
            peak[3] = max(peak[3], abs(w))
    return -1
