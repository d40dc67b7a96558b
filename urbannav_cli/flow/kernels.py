"""numba kernels for Catmull-Rom interpolation on a uniform grid (the query hot path).

Data layout: ``data`` is float32 ``(T, nx, ny, nz, 3)`` (snapshots × grid points × (u, v, w)).
The grid is uniform: point ``(i, j, k)`` sits at ``origin + (i, j, k) * spacing``; snapshot ``n``
at time ``t0 + n * dt``. Positions are clamped to the grid box and stencil indices to the array
(edge replication), so no query ever reads out of bounds (docs/architecture.md,
"Reliability rules").

The stencil core (:func:`stencil_sum`) is shared with the block kernels of
:mod:`urbannav_cli.flow.block_kernels`, so blocks interpolate bit-identically to the global grid:
for fixed (time level, i, j) the 4 z-points × 3 components are 12 contiguous float32 values, which
are scaled by the hoisted weight product wt·wx·wy and accumulated in float64 (vectorised by LLVM);
the z weights are applied once at the end, and time levels with weight 0 are skipped.

These functions are ``@njit`` and may be called from other numba code (the batched env calls
:func:`velocity_at` inside its RK4 loop).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload

from ..common.jit import CHECKED, EXACT

UIDX = np.uintp  # unsigned array indices: numba skips the negative-index wraparound test on every load
SORT_MIN = 4096  # batches at least this large are evaluated in locality order (see locality_order)
PARALLEL_MIN = SORT_MIN  # smaller batches run serially
MAX_BUCKETS = 1 << 16  # most buckets of the locality sort (or as many as points, if more)


@njit(inline="always", **EXACT)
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


@njit(inline="always", **EXACT)
def linear_weights(s):
    """Linear interpolation written on the Catmull-Rom stencil (-1, 0, 1, 2): (0, 1-s, s, 0)."""
    return (0.0, 1.0 - s, s, 0.0)


@njit(inline="always", **EXACT)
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


@njit(inline="always", **EXACT)
def _clampi(i, n):
    if i < 0:
        return 0
    if i > n - 1:
        return n - 1
    return i


@njit(inline="always", **EXACT)
def stencil_indices(i, n):
    """The 4 Catmull-Rom stencil indices (i-1 .. i+2) of cell ``i``, clamped to [0, n-1]."""
    return (_clampi(i - 1, n), _clampi(i, n), _clampi(i + 1, n), _clampi(i + 2, n))


@njit(inline="always", **EXACT)
def _unsigned(idx):
    return (UIDX(idx[0]), UIDX(idx[1]), UIDX(idx[2]), UIDX(idx[3]))


def flat_view(a):
    """1-D view of a C-contiguous array (inside numba; a contiguous copy for other layouts)."""
    return np.ascontiguousarray(a).reshape(-1)


# numba passes jit_options on to jit, which takes cache; the stub of overload leaves cache out
@overload(flat_view, inline="always", jit_options=CHECKED)  # type: ignore[arg-type]
def _flat_view_impl(a):
    if a.layout == "C":
        return lambda a: a.reshape(a.size)
    return lambda a: np.ascontiguousarray(a).reshape(a.size)


@intrinsic
def columns_madd(typingctx, flat, col_offsets, col_weights, time_offsets, time_weights, z_offsets):
    """Σ_c Σ_t (time_weights[t] · col_weights[c]) · column (t, c) → 12 float64 (4 z-points × 3 components).

    Column (t, c) starts at ``flat[time_offsets[t] + col_offsets[c]]`` (``flat``: 1-D float32 array;
    offsets: tuples of uintp; weights: tuples of float64). ``z_offsets`` None: its 12 values are
    contiguous and read as three 4-wide float32 vectors; a tuple of 4 offsets: z-point c sits at
    ``+ z_offsets[c]`` (clamped stencils) and is gathered. Either way each lane is the fused
    multiply-add ``acc = fma(w, float64(value), acc)`` in the order (c, t), so both give identical
    bits. Loops are unrolled at IR level (numba runs no SLP vectoriser: scalar code stays scalar).
    """
    n_col, n_t = len(col_offsets), len(time_offsets)
    gather = not isinstance(z_offsets, (types.NoneType, types.Omitted))
    sig = types.UniTuple(types.float64, 12)(flat, col_offsets, col_weights, time_offsets, time_weights, z_offsets)

    def codegen(context, builder, signature, args):
        flat_v, col_off_v, col_w_v, time_off_v, time_w_v, z_off_v = args
        data = context.make_array(signature.args[0])(context, builder, flat_v).data
        f32 = ir.FloatType()
        v4f, v4d = ir.VectorType(f32, 4), ir.VectorType(ir.DoubleType(), 4)
        i32 = ir.IntType(32)
        fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(v4d, [v4d, v4d, v4d]), "llvm.fma.v4f64")
        splat_mask = ir.Constant(ir.VectorType(i32, 4), [0, 0, 0, 0])
        acc = [ir.Constant(v4d, [0.0] * 4)] * 3
        t_offs = [builder.extract_value(time_off_v, t) for t in range(n_t)]
        t_ws = [builder.extract_value(time_w_v, t) for t in range(n_t)]
        idx_ty = t_offs[0].type
        if gather:  # element offsets of the 12 lanes: z-point lane // 3, component lane % 3
            z_offs = [builder.extract_value(z_off_v, c) for c in range(4)]
            lane_offs = [builder.add(z_offs[lane // 3], ir.Constant(idx_ty, lane % 3)) for lane in range(12)]
        for c in range(n_col):
            c_off = builder.extract_value(col_off_v, c)
            c_w = builder.extract_value(col_w_v, c)
            for t in range(n_t):
                w = builder.fmul(t_ws[t], c_w)
                w_vec = builder.insert_element(ir.Constant(v4d, ir.Undefined), w, ir.Constant(i32, 0))
                w_vec = builder.shuffle_vector(w_vec, w_vec, splat_mask)
                column = builder.gep(data, [builder.add(t_offs[t], c_off)])
                for q in range(3):
                    if gather:
                        vec = ir.Constant(v4f, ir.Undefined)
                        for lane in range(4):
                            value = builder.load(builder.gep(column, [lane_offs[4 * q + lane]]))
                            vec = builder.insert_element(vec, value, ir.Constant(i32, lane))
                    else:
                        ptr = builder.gep(column, [ir.Constant(idx_ty, 4 * q)]) if q else column
                        vec = builder.load(builder.bitcast(ptr, v4f.as_pointer()), align=4)
                    acc[q] = builder.call(fma, [w_vec, builder.fpext(vec, v4d), acc[q]])
        lanes = [builder.extract_element(acc[q], ir.Constant(i32, lane)) for q in range(3) for lane in range(4)]
        return context.make_tuple(builder, signature.return_type, lanes)
    return sig, codegen


@njit(inline="always", **EXACT)
def _columns(ix, iy, wx, wy, sx, sy, z0):
    """The 16 (a, b) column offsets ``ix[a] sx + iy[b] sy + z0`` and weights ``wx[a] wy[b]``, a-major."""
    x0, x1, x2, x3 = ix[0] * sx + z0, ix[1] * sx + z0, ix[2] * sx + z0, ix[3] * sx + z0
    y0, y1, y2, y3 = iy[0] * sy, iy[1] * sy, iy[2] * sy, iy[3] * sy
    offsets = (x0 + y0, x0 + y1, x0 + y2, x0 + y3, x1 + y0, x1 + y1, x1 + y2, x1 + y3,
               x2 + y0, x2 + y1, x2 + y2, x2 + y3, x3 + y0, x3 + y1, x3 + y2, x3 + y3)
    weights = (wx[0] * wy[0], wx[0] * wy[1], wx[0] * wy[2], wx[0] * wy[3],
               wx[1] * wy[0], wx[1] * wy[1], wx[1] * wy[2], wx[1] * wy[3],
               wx[2] * wy[0], wx[2] * wy[1], wx[2] * wy[2], wx[2] * wy[3],
               wx[3] * wy[0], wx[3] * wy[1], wx[3] * wy[2], wx[3] * wy[3])
    return offsets, weights


@njit(inline="always", **EXACT)
def stencil_sum(flat, time_offsets, wt, ix, iy, iz, wx, wy, wz, stride_x, stride_y):
    """Σ_t wt[t] Σ_abc wx[a] wy[b] wz[c] g_t[ix[a], iy[b], iz[c], :] → (u, v, w) (the shared stencil core).

    ``flat``: 1-D float32 view of C-contiguous grids (.., ny, nz, 3); grid g_t starts at
    ``time_offsets[t]`` (a tuple of 1 or 4 offsets, ``wt`` their weights: pass only the levels with a
    non-zero weight). ``ix, iy, iz``: 4 indices per axis; ``wx, wy, wz``: 4 weights each;
    ``stride_x = ny * nz * 3``, ``stride_y = nz * 3``. The time-and-(x, y) weight products multiply
    the contiguous z-columns (12 float32 each), the z weights are applied once at the end.
    """
    ix, iy, iz = _unsigned(ix), _unsigned(iy), _unsigned(iz)
    sx, sy, three = UIDX(stride_x), UIDX(stride_y), UIDX(3)
    z0 = iz[0] * three
    col_offsets, col_weights = _columns(ix, iy, wx, wy, sx, sy, z0)
    # columns_madd is an intrinsic: numba supplies its typing context, so the stub's signature (and its
    # return type, for a call from Python) does not describe this call
    acc: tuple[float, ...]
    if iz[3] == iz[0] + UIDX(3):  # no z clamping: contiguous columns, vector loads
        acc = columns_madd(flat, col_offsets, col_weights, time_offsets, wt, None)  # type: ignore[call-arg]
    else:
        z_offsets = (UIDX(0), iz[1] * three - z0, iz[2] * three - z0, iz[3] * three - z0)
        acc = columns_madd(flat, col_offsets, col_weights, time_offsets, wt, z_offsets)  # type: ignore[call-arg]
    return (
        wz[0] * acc[0] + wz[1] * acc[3] + wz[2] * acc[6] + wz[3] * acc[9],
        wz[0] * acc[1] + wz[1] * acc[4] + wz[2] * acc[7] + wz[3] * acc[10],
        wz[0] * acc[2] + wz[1] * acc[5] + wz[2] * acc[8] + wz[3] * acc[11],
    )


@njit(inline="always", **EXACT)
def grid_strides(grids):
    """(stride_t, stride_x, stride_y) in elements of C-contiguous grids ``(n, nx, ny, nz, 3)``."""
    stride_y = grids.shape[3] * 3
    stride_x = grids.shape[2] * stride_y
    return grids.shape[1] * stride_x, stride_x, stride_y


@njit(inline="always", **EXACT)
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


@njit(**EXACT)
def velocity_at(data, ox, oy, oz, hx, hy, hz, t0, dt, x, y, z, t):
    """Tricubic-in-space, cubic-in-time velocity at one point. Returns (u, v, w) floats.

    A time with a zero Catmull-Rom offset (on a snapshot, or clamped to either end) reads one level.
    """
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
    stride_t, stride_x, stride_y = grid_strides(data)
    flat = flat_view(data)
    i0, i1, i2, i3, alpha = time_bracket(t, t0, dt, nt)
    if alpha == 0.0:
        return stencil_sum(flat, (UIDX(i1 * stride_t),), (1.0,), ix, iy, iz, wx, wy, wz, stride_x, stride_y)
    offsets = (UIDX(i0 * stride_t), UIDX(i1 * stride_t), UIDX(i2 * stride_t), UIDX(i3 * stride_t))
    return stencil_sum(flat, offsets, catmull_rom_weights(alpha), ix, iy, iz, wx, wy, wz, stride_x, stride_y)


@njit(**EXACT)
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


@njit(**EXACT)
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


@njit(parallel=True, **EXACT)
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


@njit(**EXACT)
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


@njit(**EXACT)
def parallel_chunks(n):
    """(number of chunks, chunk length) splitting n ≥ PARALLEL_MIN queries for the thread pool.

    A fixed bound (not get_num_threads(), which would make the callers uncacheable): 256 chunks
    balance up to dozens of threads.
    """
    n_chunks = min(n // 256 + 1, 256)
    return n_chunks, (n + n_chunks - 1) // n_chunks


@njit(parallel=True, **EXACT)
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
