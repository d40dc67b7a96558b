"""numba kernels for Catmull-Rom interpolation on a uniform grid (the query hot path).

Data layout: ``data`` is float32 ``(T, nx, ny, nz, 3)`` (snapshots × grid points × (u, v, w)).
The grid is uniform: point ``(i, j, k)`` sits at ``origin + (i, j, k) * spacing``; snapshot ``n``
at time ``t0 + n * dt``. Positions are clamped to the grid box and stencil indices to the array
(edge replication), so no query ever reads out of bounds (DESIGN §6).

The stencil core (:func:`stencil_sum_4t`) is shared with the block kernels of
:mod:`urbannav_cli.flow.block_kernels`: the 64 spatial weights are formed once and reused for the
4 time levels, and the (..., 3) velocity triplets are read contiguously.

These functions are ``@njit`` and may be called from other numba code (the batched env calls
:func:`velocity_at` inside its RK4 loop).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

NUMBA_OPTS = dict(cache=True, fastmath=False, error_model="numpy")
UIDX = np.uintp  # unsigned array indices: numba skips the negative-index wraparound test on every load
SORT_MIN = 4096  # batches at least this large are evaluated in locality order (see locality_order)
PARALLEL_MIN = SORT_MIN  # smaller batches run serially
MAX_BUCKETS = 1 << 16  # most buckets of the locality sort (or as many as points, if more)


@njit(inline="always", **NUMBA_OPTS)
def catmull_rom_weights(s):
    """Weights of points (-1, 0, 1, 2) for fractional offset ``s`` in [0, 1]. Exact for quadratics."""
    s2 = s * s
    s3 = s2 * s
    return (
        0.5 * (-s3 + 2.0 * s2 - s),
        0.5 * (3.0 * s3 - 5.0 * s2 + 2.0),
        0.5 * (-3.0 * s3 + 4.0 * s2 + s),
        0.5 * (s3 - s2),
    )


@njit(inline="always", **NUMBA_OPTS)
def linear_weights(s):
    """Linear interpolation written on the Catmull-Rom stencil (-1, 0, 1, 2): (0, 1-s, s, 0)."""
    return (0.0, 1.0 - s, s, 0.0)


@njit(inline="always", **NUMBA_OPTS)
def _cell(coord, origin, spacing, n):
    """Clamp ``coord`` to the axis, return (cell index i in [0, n-2], fraction s in [0, 1])."""
    f = (coord - origin) / spacing
    if f < 0.0:
        f = 0.0
    hi = n - 1.0
    if f > hi:
        f = hi
    i = int(np.floor(f))
    if i > n - 2:
        i = n - 2
    if i < 0:
        i = 0
    return i, f - i


@njit(inline="always", **NUMBA_OPTS)
def _clampi(i, n):
    if i < 0:
        return 0
    if i > n - 1:
        return n - 1
    return i


@njit(inline="always", **NUMBA_OPTS)
def stencil_indices(i, n):
    """The 4 Catmull-Rom stencil indices (i-1 .. i+2) of cell ``i``, clamped to [0, n-1]."""
    return (_clampi(i - 1, n), _clampi(i, n), _clampi(i + 1, n), _clampi(i + 2, n))


@njit(inline="always", **NUMBA_OPTS)
def _unsigned(idx):
    return (UIDX(idx[0]), UIDX(idx[1]), UIDX(idx[2]), UIDX(idx[3]))


@njit(inline="always", **NUMBA_OPTS)
def stencil_sum_4t(g0, g1, g2, g3, ix, iy, iz, wx, wy, wz, wt):
    """Σ_t wt[t] Σ_abc wx[a] wy[b] wz[c] g_t[ix[a], iy[b], iz[c], :] for 4 grids (nx, ny, nz, 3).

    ``ix, iy, iz``: 4 indices per axis; ``wx, wy, wz, wt``: 4 weights each. Returns (u, v, w).
    Spatial weights are computed once and shared by the 4 time levels.
    """
    ix, iy, iz = _unsigned(ix), _unsigned(iy), _unsigned(iz)
    m0, m1, m2 = UIDX(0), UIDX(1), UIDX(2)
    u0 = v0 = w0 = 0.0
    u1 = v1 = w1 = 0.0
    u2 = v2 = w2 = 0.0
    u3 = v3 = w3 = 0.0
    for a in range(4):
        ia = ix[a]
        wa = wx[a]
        for b in range(4):
            jb = iy[b]
            wab = wa * wy[b]
            for c in range(4):
                kc = iz[c]
                wgt = wab * wz[c]
                u0 += wgt * g0[ia, jb, kc, m0]
                v0 += wgt * g0[ia, jb, kc, m1]
                w0 += wgt * g0[ia, jb, kc, m2]
                u1 += wgt * g1[ia, jb, kc, m0]
                v1 += wgt * g1[ia, jb, kc, m1]
                w1 += wgt * g1[ia, jb, kc, m2]
                u2 += wgt * g2[ia, jb, kc, m0]
                v2 += wgt * g2[ia, jb, kc, m1]
                w2 += wgt * g2[ia, jb, kc, m2]
                u3 += wgt * g3[ia, jb, kc, m0]
                v3 += wgt * g3[ia, jb, kc, m1]
                w3 += wgt * g3[ia, jb, kc, m2]
    return (
        wt[0] * u0 + wt[1] * u1 + wt[2] * u2 + wt[3] * u3,
        wt[0] * v0 + wt[1] * v1 + wt[2] * v2 + wt[3] * v3,
        wt[0] * w0 + wt[1] * w1 + wt[2] * w2 + wt[3] * w3,
    )


@njit(inline="always", **NUMBA_OPTS)
def stencil_sum_1t(g, ix, iy, iz, wx, wy, wz):
    """Σ_abc wx[a] wy[b] wz[c] g[ix[a], iy[b], iz[c], :] on one grid (nx, ny, nz, 3) → (u, v, w)."""
    ix, iy, iz = _unsigned(ix), _unsigned(iy), _unsigned(iz)
    m0, m1, m2 = UIDX(0), UIDX(1), UIDX(2)
    u = v = w = 0.0
    for a in range(4):
        ia = ix[a]
        wa = wx[a]
        for b in range(4):
            jb = iy[b]
            wab = wa * wy[b]
            for c in range(4):
                kc = iz[c]
                wgt = wab * wz[c]
                u += wgt * g[ia, jb, kc, m0]
                v += wgt * g[ia, jb, kc, m1]
                w += wgt * g[ia, jb, kc, m2]
    return u, v, w


@njit(inline="always", **NUMBA_OPTS)
def tricubic_snapshot(grid, i, j, k, wx, wy, wz):
    """Catmull-Rom tensor product on one snapshot ``grid`` (nx, ny, nz, 3) around cell (i, j, k)."""
    nx, ny, nz = grid.shape[0], grid.shape[1], grid.shape[2]
    return stencil_sum_1t(grid, stencil_indices(i, nx), stencil_indices(j, ny), stencil_indices(k, nz),
                          wx, wy, wz)


@njit(inline="always", **NUMBA_OPTS)
def time_bracket(t, t0, dt, n_times):
    """Clamped Catmull-Rom time stencil: (i0, i1, i2, i3, alpha) as in the paper's Algorithm 1."""
    if n_times == 1:
        return 0, 0, 0, 0, 0.0
    f = (t - t0) / dt
    if f <= 0.0:
        return 0, 0, 0, 0, 0.0
    if f >= n_times - 1.0:
        last = n_times - 1
        return last, last, last, last, 0.0
    i = int(np.floor(f))
    alpha = f - i
    return max(0, i - 1), i, i + 1, min(n_times - 1, i + 2), alpha


@njit(**NUMBA_OPTS)
def velocity_at(data, ox, oy, oz, hx, hy, hz, t0, dt, x, y, z, t):
    """Tricubic-in-space, cubic-in-time velocity at one point. Returns (u, v, w) floats."""
    nt, nx, ny, nz = data.shape[0], data.shape[1], data.shape[2], data.shape[3]
    i, sx = _cell(x, ox, hx, nx)
    j, sy = _cell(y, oy, hy, ny)
    k, sz = _cell(z, oz, hz, nz)
    wx = catmull_rom_weights(sx)
    wy = catmull_rom_weights(sy)
    wz = catmull_rom_weights(sz)
    ix = stencil_indices(i, nx)
    iy = stencil_indices(j, ny)
    iz = stencil_indices(k, nz)
    i0, i1, i2, i3, alpha = time_bracket(t, t0, dt, nt)
    if alpha == 0.0:
        return stencil_sum_1t(data[i1], ix, iy, iz, wx, wy, wz)
    return stencil_sum_4t(data[i0], data[i1], data[i2], data[i3], ix, iy, iz, wx, wy, wz,
                          catmull_rom_weights(alpha))


@njit(**NUMBA_OPTS)
def velocity_at_trilinear(grid, ox, oy, oz, hx, hy, hz, x, y, z):
    """Trilinear velocity on one frozen snapshot ``grid`` (nx, ny, nz, 3) (Zermelo's model)."""
    nx, ny, nz = grid.shape[0], grid.shape[1], grid.shape[2]
    i, sx = _cell(x, ox, hx, nx)
    j, sy = _cell(y, oy, hy, ny)
    k, sz = _cell(z, oz, hz, nz)
    i, j, k = UIDX(i), UIDX(j), UIDX(k)
    m0, m1, m2 = UIDX(0), UIDX(1), UIDX(2)
    u = 0.0
    v = 0.0
    w = 0.0
    for a in range(2):
        wa = sx if a else 1.0 - sx
        for b in range(2):
            wb = wa * (sy if b else 1.0 - sy)
            for c in range(2):
                wgt = wb * (sz if c else 1.0 - sz)
                ia, jb, kc = i + UIDX(a), j + UIDX(b), k + UIDX(c)
                u += wgt * grid[ia, jb, kc, m0]
                v += wgt * grid[ia, jb, kc, m1]
                w += wgt * grid[ia, jb, kc, m2]
    return u, v, w


@njit(**NUMBA_OPTS)
def counting_order(keys, n_keys):
    """Stable counting sort: indices (n,) int64 that visit ``keys`` (n,) in [0, n_keys) in ascending order."""
    counts = np.zeros(n_keys + 1, np.int64)
    for p in range(keys.shape[0]):
        counts[keys[p] + 1] += 1
    for k in range(n_keys):
        counts[k + 1] += counts[k]
    order = np.empty(keys.shape[0], np.int64)
    for p in range(keys.shape[0]):
        k = keys[p]
        order[counts[k]] = p
        counts[k] += 1
    return order


@njit(parallel=True, **NUMBA_OPTS)
def locality_order(points, times, origin, spacing, shape, t0, dt, n_times, tile):
    """Visit order (n,) int64 of ``points`` (n, 3) / ``times`` (n,) grouped by (time cell, spatial tile).

    Tiles are ``tile`` cells per axis (doubled until there are at most max(n, MAX_BUCKETS) buckets),
    so consecutive queries share the same few snapshots' cache-resident data. Only the evaluation
    order changes, never a result.
    """
    n = points.shape[0]
    n_time = max(n_times - 1, 1)
    nt = (shape[0] - 1 + tile - 1) // tile, (shape[1] - 1 + tile - 1) // tile, (shape[2] - 1 + tile - 1) // tile
    limit = max(n, MAX_BUCKETS)
    while n_time * max(nt[0], 1) * max(nt[1], 1) * max(nt[2], 1) > limit and tile < 1 << 20:
        tile *= 2
        nt = (shape[0] - 1 + tile - 1) // tile, (shape[1] - 1 + tile - 1) // tile, (shape[2] - 1 + tile - 1) // tile
    tx, ty, tz = max(nt[0], 1), max(nt[1], 1), max(nt[2], 1)
    keys = np.empty(n, np.int64)
    for p in prange(n):
        i, _ = _cell(points[p, 0], origin[0], spacing[0], shape[0])
        j, _ = _cell(points[p, 1], origin[1], spacing[1], shape[1])
        k, _ = _cell(points[p, 2], origin[2], spacing[2], shape[2])
        f = (times[p] - t0) / dt
        it = 0
        if f > 0.0:  # NaN-safe: NaN stays in bucket 0
            it = min(int(f), n_time - 1)
        keys[p] = ((it * tx + min(i // tile, tx - 1)) * ty + min(j // tile, ty - 1)) * tz + min(k // tile, tz - 1)
    return counting_order(keys, n_time * tx * ty * tz)


@njit(**NUMBA_OPTS)
def _batch_range(data, origin, spacing, t0, dt, points, times, order, lo, hi, out):
    """Serial :func:`velocity_at` for the queries ``order[lo:hi]`` (the body of :func:`velocity_batch`)."""
    ox, oy, oz = origin[0], origin[1], origin[2]
    hx, hy, hz = spacing[0], spacing[1], spacing[2]
    for q in range(lo, hi):
        p = order[q]
        u, v, w = velocity_at(data, ox, oy, oz, hx, hy, hz, t0, dt, points[p, 0], points[p, 1], points[p, 2],
                              times[p])
        out[p, 0] = u
        out[p, 1] = v
        out[p, 2] = w


@njit(**NUMBA_OPTS)
def parallel_chunks(n):
    """(number of chunks, chunk length) splitting n ≥ PARALLEL_MIN queries for the thread pool.

    A fixed bound (not get_num_threads(), which would make the callers uncacheable): 256 chunks
    balance up to dozens of threads.
    """
    n_chunks = min(n // 256 + 1, 256)
    return n_chunks, (n + n_chunks - 1) // n_chunks


@njit(parallel=True, **NUMBA_OPTS)
def velocity_batch(data, origin, spacing, t0, dt, points, times, out):
    """Batched :func:`velocity_at`: ``points`` (n, 3), ``times`` (n,), writes ``out`` (n, 3).

    Large batches are evaluated in :func:`locality_order` (same results, far fewer cache misses);
    small ones serially (waking the thread pool costs more than they do, and much more when the
    machine is loaded).
    """
    n = points.shape[0]
    if n < PARALLEL_MIN:
        _batch_range(data, origin, spacing, t0, dt, points, times, np.arange(n), 0, n, out)
        return
    shape = np.array([data.shape[1], data.shape[2], data.shape[3]], np.int64)
    order = locality_order(points, times, origin, spacing, shape, t0, dt, data.shape[0], 8)
    n_chunks, chunk = parallel_chunks(n)
    for c in prange(n_chunks):
        _batch_range(data, origin, spacing, t0, dt, points, times, order, c * chunk, min(n, (c + 1) * chunk), out)
