"""numba-compiled cost rollout of a Zermelo plan on one frozen, trilinear snapshot.

A plan is a vector ``p`` of ``3 * n_cp + 1`` normalised decision variables:

====================  =========================================================  ========
slice                 meaning                                                    range
====================  =========================================================  ========
``p[0:n]``            control points of Δψ / turn_max (yaw change per env step)   [-1, 1]
``p[n:2n]``           control points of Δϑ / turn_max (pitch change per step)     [-1, 1]
``p[2n:3n]``          control points of V / speed_max (thrust)                    [-1, 1]
``p[3n]``             T_f / T_max (final time over the episode length)            (0, 1]
====================  =========================================================  ========

Each control is a clamped uniform cubic B-spline of normalised time s = t / T_f. The controls are
held constant over an env step (as the env applies them), step ``k`` taking the spline value at
the middle of the step. Because a B-spline lies in the convex hull of its control points, box
bounds on the control points are the control bounds |χ| ≤ χ_max.

The cost is the paper's
``J = T_f + ∫ (½ χᵀRχ + φ_obs(x)) dt + κ ‖x(T_f) − x_target‖²`` with
``φ_obs = Σ_i α exp(−β d_i)`` over the buildings and the ground, plus the penalty method for the
collision and domain constraints: ``w_c ∫ (max(0, m − d_i)² + outside(x)²) dt``.
The dynamics are the env's (same heading vector, RK4, pitch clipped to ±env.pitch_max after every substep)
with the flow frozen and trilinear (:func:`uav_rates`), as the paper's Zermelo planner sees it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..common.jit import EXACT
from ..env.kernels import heading_vector
from ..flow.kernels import catmull_rom_weights, velocity_at_trilinear


# Layout of the ``weights`` array handed to the kernels (float64).
W_YAW, W_PITCH, W_THRUST, W_ALPHA, W_BETA, W_KAPPA, W_COLLISION, W_MARGIN = range(8)
W_DT, W_SUBSTEPS, W_T_MAX, W_TURN_MAX, W_SPEED_MAX, W_TIME, W_PITCH_MAX = range(8, 15)
N_WEIGHTS = 15


@njit(inline="always", nogil=True, **EXACT)
def box_distance(x, y, z, box):
    """Signed distance from (x, y, z) to the box ``box`` (3, 2): negative inside (penetration)."""
    dx = max(box[0, 0] - x, x - box[0, 1])
    dy = max(box[1, 0] - y, y - box[1, 1])
    dz = max(box[2, 0] - z, z - box[2, 1])
    ox = max(dx, 0.0)
    oy = max(dy, 0.0)
    oz = max(dz, 0.0)
    outside = np.sqrt(ox * ox + oy * oy + oz * oz)
    inside = min(max(dx, max(dy, dz)), 0.0)
    return outside + inside


@njit(inline="always", nogil=True, **EXACT)
def bspline_value(cps, knots, s):
    """Clamped cubic B-spline with control points ``cps`` (n,) and ``knots`` (n + 4,) at s ∈ [0, 1]."""
    n = cps.shape[0]
    if s <= 0.0:
        return cps[0]
    if s >= 1.0:
        return cps[n - 1]
    span = 3
    while span < n - 1 and knots[span + 1] <= s:
        span += 1
    d0 = cps[span - 3]
    d1 = cps[span - 2]
    d2 = cps[span - 1]
    d3 = cps[span]
    # de Boor recursion, degree 3, unrolled over r = 1, 2, 3 (points j = 3..r, descending)
    for r in range(1, 4):
        for j in range(3, r - 1, -1):
            i = span - 3 + j
            a = (s - knots[i]) / (knots[i + 4 - r] - knots[i])
            if j == 3:
                d3 = (1.0 - a) * d2 + a * d3
            elif j == 2:
                d2 = (1.0 - a) * d1 + a * d2
            else:
                d1 = (1.0 - a) * d0 + a * d1
    return d3


def clamped_knots(n_cp: int) -> np.ndarray:
    """Knot vector (n_cp + 4,) of a clamped uniform cubic B-spline on [0, 1] (n_cp ≥ 4)."""
    interior = np.linspace(0.0, 1.0, n_cp - 2)[1:-1]
    return np.concatenate([np.zeros(4), interior, np.ones(4)])


@njit(nogil=True, **EXACT)
def plan_controls(params, knots, weights, n_steps, out):
    """Env actions (V, Δψ, Δϑ) of steps 0..n_steps-1 into ``out`` (n_steps, 3); after T_f the plan
    holds its final thrust with no turn. Returns the number of planned steps ceil(T_f / dt)."""
    n = knots.shape[0] - 4
    dt = weights[W_DT]
    t_final = params[3 * n] * weights[W_T_MAX]
    planned = int(np.ceil(t_final / dt - 1e-9))
    for k in range(n_steps):
        s = min((k + 0.5) * dt / t_final, 1.0)
        out[k, 0] = bspline_value(params[2 * n:3 * n], knots, s) * weights[W_SPEED_MAX]
        if k < planned:
            out[k, 1] = bspline_value(params[0:n], knots, s) * weights[W_TURN_MAX]
            out[k, 2] = bspline_value(params[n:2 * n], knots, s) * weights[W_TURN_MAX]
        else:
            out[k, 1] = 0.0
            out[k, 2] = 0.0
    return planned


@njit(inline="always", nogil=True, **EXACT)
def uav_rates(x, y, z, psi, theta, thrust, yaw_rate, pitch_rate, grid, origin, spacing):
    """Time derivative of (x, y, z, ψ, ϑ): thrust along the heading plus the frozen flow."""
    hx, hy, hz = heading_vector(psi, theta)
    uf, vf, wf = velocity_at_trilinear(grid, origin[0], origin[1], origin[2],
                                       spacing[0], spacing[1], spacing[2], x, y, z)
    return thrust * hx + uf, thrust * hy + vf, thrust * hz + wf, yaw_rate, pitch_rate


@njit(inline="always", nogil=True, **EXACT)
def running_cost(x, y, z, buildings, lower, upper, weights):
    """φ_obs plus the collision and domain penalties at one point (per unit time)."""
    alpha = weights[W_ALPHA]
    beta = weights[W_BETA]
    margin = weights[W_MARGIN]
    wc = weights[W_COLLISION]
    cost = alpha * np.exp(-beta * max(y - lower[1], 0.0))  # the ground
    for b in range(buildings.shape[0]):
        d = box_distance(x, y, z, buildings[b])
        cost += alpha * np.exp(-beta * max(d, 0.0))
        if d < margin:
            cost += wc * (margin - d) ** 2
    for a, q in enumerate((x, y, z)):
        lo = lower[a] + margin
        hi = upper[a] - margin
        if q < lo:
            cost += wc * (lo - q) ** 2
        elif q > hi:
            cost += wc * (q - hi) ** 2
    return cost


@njit(nogil=True, **EXACT)
def plan_cost(params, knots, state0, target, grid, origin, spacing, buildings, lower, upper, weights,
              path):
    """Cost J of plan ``params`` from ``state0`` = (x, y, z, ψ, ϑ) on the frozen ``grid``.

    Writes the positions at the end of each step into ``path`` (max_steps + 1, 3) (row 0: start;
    rows past the planned steps are left untouched) and returns J.
    """
    n = knots.shape[0] - 4
    dt = weights[W_DT]
    substeps = int(weights[W_SUBSTEPS])
    t_final = params[3 * n] * weights[W_T_MAX]
    planned = int(np.ceil(t_final / dt - 1e-9))
    x, y, z, psi, theta = state0[0], state0[1], state0[2], state0[3], state0[4]
    path[0, 0], path[0, 1], path[0, 2] = x, y, z
    ry, rp, rt = weights[W_YAW], weights[W_PITCH], weights[W_THRUST]
    pitch_max = weights[W_PITCH_MAX]
    c0 = running_cost(x, y, z, buildings, lower, upper, weights)
    cost = weights[W_TIME] * t_final
    for k in range(planned):
        step = min(dt, t_final - k * dt)
        s = min((k + 0.5) * dt / t_final, 1.0)
        yaw_rate = bspline_value(params[0:n], knots, s) * weights[W_TURN_MAX] / dt
        pitch_rate = bspline_value(params[n:2 * n], knots, s) * weights[W_TURN_MAX] / dt
        thrust = bspline_value(params[2 * n:3 * n], knots, s) * weights[W_SPEED_MAX]
        effort = 0.5 * (ry * yaw_rate ** 2 + rp * pitch_rate ** 2 + rt * thrust ** 2)
        h = step / substeps
        for _ in range(substeps):
            a1, b1, c1, d1, e1 = uav_rates(x, y, z, psi, theta, thrust, yaw_rate, pitch_rate, grid, origin, spacing)
            a2, b2, c2, d2, e2 = uav_rates(x + 0.5 * h * a1, y + 0.5 * h * b1, z + 0.5 * h * c1,
                                           psi + 0.5 * h * d1, theta + 0.5 * h * e1,
                                           thrust, yaw_rate, pitch_rate, grid, origin, spacing)
            a3, b3, c3, d3, e3 = uav_rates(x + 0.5 * h * a2, y + 0.5 * h * b2, z + 0.5 * h * c2,
                                           psi + 0.5 * h * d2, theta + 0.5 * h * e2,
                                           thrust, yaw_rate, pitch_rate, grid, origin, spacing)
            a4, b4, c4, d4, e4 = uav_rates(x + h * a3, y + h * b3, z + h * c3, psi + h * d3, theta + h * e3,
                                           thrust, yaw_rate, pitch_rate, grid, origin, spacing)
            x += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            y += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            z += h / 6.0 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
            psi += h / 6.0 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
            theta += h / 6.0 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
            theta = min(max(theta, -pitch_max), pitch_max)
            c1_ = running_cost(x, y, z, buildings, lower, upper, weights)
            cost += 0.5 * h * (c0 + c1_) + h * effort  # trapezoid on φ_obs, exact on the held control
            c0 = c1_
        path[k + 1, 0], path[k + 1, 1], path[k + 1, 2] = x, y, z
    ex, ey, ez = x - target[0], y - target[1], z - target[2]
    cost += weights[W_KAPPA] * (ex * ex + ey * ey + ez * ez)
    return cost


@njit(nogil=True, **EXACT)
def plan_cost_and_gradient(params, knots, state0, target, grid, origin, spacing, buildings, lower, upper,
                           weights, fd_step, grad, path):
    """J and its forward-difference gradient (written into ``grad``) in one compiled call."""
    j0 = plan_cost(params, knots, state0, target, grid, origin, spacing, buildings, lower, upper, weights, path)
    probe = params.copy()
    for i in range(params.shape[0]):
        # step inward at the upper bound so the probe stays feasible
        h = fd_step if probe[i] + fd_step <= 1.0 else -fd_step
        probe[i] = params[i] + h
        grad[i] = (plan_cost(probe, knots, state0, target, grid, origin, spacing, buildings, lower, upper,
                             weights, path) - j0) / h
        probe[i] = params[i]
    return j0


@njit(nogil=True, **EXACT)
def plan_costs_batch(params, knots, states, targets, grid, origin, spacing, buildings, lower, upper, weights,
                     out):
    """J for many plans at once: ``params`` (m, 3n+1), ``states`` (m, 5), ``targets`` (m, 3) → ``out`` (m,).
    Serial: it runs inside the planner's worker threads."""
    max_steps = int(weights[W_T_MAX] / weights[W_DT] + 0.5)
    for m in range(params.shape[0]):
        path = np.empty((max_steps + 1, 3))
        out[m] = plan_cost(params[m], knots, states[m], targets[m], grid, origin, spacing, buildings,
                           lower, upper, weights, path)


# ---- exact gradients: forward-mode through the same rollout, on a frozen or time-varying model ------
#
# A *model* is ``data`` (nt, nx, ny, nz, 3) float32 with snapshot ``m`` at time ``t0 + m * dts`` and
# the plan starting at flow time ``t_start``. nt == 1 is one frozen snapshot (the paper's planner);
# nt > 1 is the time-varying flow, interpolated in time with the env's clamped Catmull-Rom stencil
# (:func:`urbannav_cli.flow.kernels.time_bracket`) and trilinearly in space. With nt == 1 the velocity
# is bit-identical to :func:`velocity_at_trilinear` (same cells, weights and summation order).


@njit(inline="always", nogil=True, **EXACT)
def _knot_span(knots, s, n):
    """The knot span of s in (0, 1): the largest ``span`` in [3, n - 1] with knots[span] <= s."""
    span = 3
    while span < n - 1 and knots[span + 1] <= s:
        span += 1
    return span


@njit(inline="always", nogil=True, **EXACT)
def _basis_raise_degree(knots, s, span, d, prev, cur):
    """Cox-de Boor: the degree-``d`` basis values of indices span-d .. span into ``cur`` from the degree
    d-1 values of indices span-(d-1) .. span in ``prev``, then copied back into ``prev``."""
    for r in range(d + 1):
        idx = span - d + r
        val = 0.0
        if r > 0:
            den = knots[idx + d] - knots[idx]
            if den > 0.0:
                val += (s - knots[idx]) / den * prev[r - 1]
        if r < d:
            den = knots[idx + d + 1] - knots[idx + 1]
            if den > 0.0:
                val += (knots[idx + d + 1] - s) / den * prev[r]
        cur[r] = val
    for r in range(d + 1):
        prev[r] = cur[r]


@njit(inline="always", nogil=True, **EXACT)
def _basis_and_derivative(knots, span, cubic, deg2, basis, dbasis):
    """The cubic basis values ``cubic`` into ``basis`` and their s-derivatives, from the degree-2 values
    ``deg2`` of indices span-2 .. span, into ``dbasis``."""
    for r in range(4):
        idx = span - 3 + r
        basis[r] = cubic[r]
        dv = 0.0
        if r > 0:  # N_{idx,2} is deg2[r - 1]
            den = knots[idx + 3] - knots[idx]
            if den > 0.0:
                dv += 3.0 * deg2[r - 1] / den
        if r < 3:  # N_{idx+1,2} is deg2[r]
            den = knots[idx + 4] - knots[idx + 1]
            if den > 0.0:
                dv -= 3.0 * deg2[r] / den
        dbasis[r] = dv


@njit(inline="always", nogil=True, **EXACT)
def bspline_basis(knots, s, basis, dbasis, work):
    """The 4 nonzero cubic basis functions at s and their s-derivatives into ``basis``/``dbasis`` (4,)
    (``work``: scratch (3, 4)).

    Returns the first control-point index they belong to (span - 3). Matches :func:`bspline_value`:
    s <= 0 → control point 0, s >= 1 → the last one (derivative 0 there).
    """
    n = knots.shape[0] - 4
    for r in range(4):
        basis[r] = 0.0
        dbasis[r] = 0.0
    if s <= 0.0:
        basis[0] = 1.0
        return 0
    if s >= 1.0:
        basis[3] = 1.0
        return n - 4
    span = _knot_span(knots, s, n)
    prev, cur, deg2 = work[0], work[1], work[2]  # prev: degree d-1 values of indices span-(d-1) .. span
    prev[:] = 0.0
    prev[0] = 1.0
    for d in range(1, 4):
        _basis_raise_degree(knots, s, span, d, prev, cur)
        if d == 2:
            for r in range(3):
                deg2[r] = cur[r]
    _basis_and_derivative(knots, span, prev, deg2, basis, dbasis)
    return span - 3


@njit(inline="always", nogil=True, **EXACT)
def _axis(coord, origin, spacing, n):
    """Cell, fraction and d(fraction)/d(coord) of one axis, clamped like ``_cell`` (derivative 0 outside)."""
    f = (coord - origin) / spacing
    inside = 1.0
    if f < 0.0:
        f = 0.0
        inside = 0.0
    hi = n - 1.0
    if f > hi:
        f = hi
        inside = 0.0
    i = int(np.floor(f))
    if i > n - 2:
        i = n - 2
    if i < 0:
        i = 0
    return i, f - i, inside / spacing


@njit(inline="always", nogil=True, **EXACT)
def _trilinear_into(data, m, i, j, k, sx, sy, sz, gx, gy, gz, weight, out):
    """out[c, 0:3] += weight ∇u_c, out[c, 4] += weight u_c, for snapshot ``m`` of ``data``.

    Sums in scalars (corners in the order a, b, c) and adds to ``out`` once; ``weight`` is 1 at every
    call, so the bits equal summing into ``out`` corner by corner."""
    u0 = u1 = u2 = 0.0
    x0 = x1 = x2 = 0.0
    y0 = y1 = y2 = 0.0
    z0 = z1 = z2 = 0.0
    for a in range(2):
        wa = sx if a else 1.0 - sx
        da = gx if a else -gx
        for b in range(2):
            wyb = sy if b else 1.0 - sy
            dyb = gy if b else -gy
            wb = wa * wyb
            for c in range(2):
                wzc = sz if c else 1.0 - sz
                dzc = gz if c else -gz
                wgt = wb * wzc
                wdx = da * wyb * wzc
                wdy = wa * dyb * wzc
                wdz = wb * dzc
                g0 = np.float64(data[m, i + a, j + b, k + c, 0])
                g1 = np.float64(data[m, i + a, j + b, k + c, 1])
                g2 = np.float64(data[m, i + a, j + b, k + c, 2])
                u0 += wgt * g0
                u1 += wgt * g1
                u2 += wgt * g2
                x0 += wdx * g0
                x1 += wdx * g1
                x2 += wdx * g2
                y0 += wdy * g0
                y1 += wdy * g1
                y2 += wdy * g2
                z0 += wdz * g0
                z1 += wdz * g1
                z2 += wdz * g2
    out[0, 4] += weight * u0
    out[1, 4] += weight * u1
    out[2, 4] += weight * u2
    out[0, 0] += weight * x0
    out[1, 0] += weight * x1
    out[2, 0] += weight * x2
    out[0, 1] += weight * y0
    out[1, 1] += weight * y1
    out[2, 1] += weight * y2
    out[0, 2] += weight * z0
    out[1, 2] += weight * z1
    out[2, 2] += weight * z2


@njit(inline="always", nogil=True, **EXACT)
def flow_jacobian(data, t0, dts, origin, spacing, x, y, z, t, out, tmp):
    """Velocity of the model at (x, y, z, t) and its derivatives into ``out`` (3, 5):
    out[c] = (∂u_c/∂x, ∂u_c/∂y, ∂u_c/∂z, ∂u_c/∂t, u_c) (``tmp``: scratch (3, 5))."""
    nt, nx, ny, nz = data.shape[0], data.shape[1], data.shape[2], data.shape[3]
    i, sx, gx = _axis(x, origin[0], spacing[0], nx)
    j, sy, gy = _axis(y, origin[1], spacing[1], ny)
    k, sz, gz = _axis(z, origin[2], spacing[2], nz)
    for c in range(3):
        for q in range(5):
            out[c, q] = 0.0
    if nt == 1:
        _trilinear_into(data, 0, i, j, k, sx, sy, sz, gx, gy, gz, 1.0, out)
        return
    f = (t - t0) / dts
    if f <= 0.0 or f >= nt - 1.0:  # clamped to an end: constant in time
        m = 0 if f <= 0.0 else nt - 1
        _trilinear_into(data, m, i, j, k, sx, sy, sz, gx, gy, gz, 1.0, out)
        return
    it = int(np.floor(f))
    al = f - it
    idx = (max(0, it - 1), it, it + 1, min(nt - 1, it + 2))
    w = catmull_rom_weights(al)
    a2 = al * al
    dw = (0.5 * (-3.0 * a2 + 4.0 * al - 1.0), 0.5 * (9.0 * a2 - 10.0 * al),
          0.5 * (-9.0 * a2 + 8.0 * al + 1.0), 0.5 * (3.0 * a2 - 2.0 * al))
    for q in range(4):
        if w[q] == 0.0 and dw[q] == 0.0:
            continue
        for c in range(3):
            for r in range(5):
                tmp[c, r] = 0.0
        _trilinear_into(data, idx[q], i, j, k, sx, sy, sz, gx, gy, gz, 1.0, tmp)
        for c in range(3):
            for r in range(3):
                out[c, r] += w[q] * tmp[c, r]
            out[c, 4] += w[q] * tmp[c, 4]
            out[c, 3] += dw[q] / dts * tmp[c, 4]


@njit(inline="always", nogil=True, **EXACT)
def box_distance_gradient(x, y, z, box, out):
    """Signed distance to ``box`` (as :func:`box_distance`) and its gradient into ``out`` (3,)."""
    d = (max(box[0, 0] - x, x - box[0, 1]), max(box[1, 0] - y, y - box[1, 1]), max(box[2, 0] - z, z - box[2, 1]))
    sgn = (-1.0 if box[0, 0] - x > x - box[0, 1] else 1.0, -1.0 if box[1, 0] - y > y - box[1, 1] else 1.0,
           -1.0 if box[2, 0] - z > z - box[2, 1] else 1.0)
    o2 = 0.0
    for a in range(3):
        if d[a] > 0.0:
            o2 += d[a] * d[a]
    outside = np.sqrt(o2)
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    if outside > 0.0:
        for a in range(3):
            if d[a] > 0.0:
                out[a] = sgn[a] * d[a] / outside
        return outside
    am = 0
    for a in range(1, 3):
        if d[a] > d[am]:
            am = a
    out[am] = sgn[am]
    return d[am]


@njit(inline="always", nogil=True, **EXACT)
def running_cost_gradient(x, y, z, buildings, lower, upper, weights, grad, g):
    """:func:`running_cost` at one point and its gradient w.r.t. (x, y, z) into ``grad`` (3,)
    (``g``: scratch (3,))."""
    alpha = weights[W_ALPHA]
    beta = weights[W_BETA]
    margin = weights[W_MARGIN]
    wc = weights[W_COLLISION]
    grad[0] = 0.0
    grad[1] = 0.0
    grad[2] = 0.0
    hy = y - lower[1]
    if hy > 0.0:
        e = alpha * np.exp(-beta * hy)
        grad[1] += -beta * e
    else:
        e = alpha * np.exp(-beta * 0.0)
    cost = e
    for b in range(buildings.shape[0]):
        d = box_distance_gradient(x, y, z, buildings[b], g)
        if d > 0.0:
            e = alpha * np.exp(-beta * d)
            cost += e
            for a in range(3):
                grad[a] += -beta * e * g[a]
        else:
            cost += alpha * np.exp(-beta * 0.0)
        if d < margin:
            cost += wc * (margin - d) ** 2
            for a in range(3):
                grad[a] += -2.0 * wc * (margin - d) * g[a]
    for a, q in enumerate((x, y, z)):
        lo = lower[a] + margin
        hi = upper[a] - margin
        if q < lo:
            cost += wc * (lo - q) ** 2
            grad[a] += -2.0 * wc * (lo - q)
        elif q > hi:
            cost += wc * (q - hi) ** 2
            grad[a] += 2.0 * wc * (q - hi)
    return cost


@njit(inline="always", nogil=True, **EXACT)
def _rates_tangent(q, dq, thrust, dthrust, yaw_rate, dyaw, pitch_rate, dpitch, t, dtt, data, t0, dts, origin,
                   spacing, jac, tmp, k, dk, n_active):
    """k = f(q) (5,) and its tangent dk[:, :n_active] = ∂f/∂q dq + ∂f/∂u du + ∂f/∂t dt (none when
    ``n_active`` is 0; ``jac``, ``tmp``: scratch (3, 5))."""
    psi = q[3]
    th = q[4]
    cp, sp = np.cos(psi), np.sin(psi)
    ct, st = np.cos(th), np.sin(th)
    flow_jacobian(data, t0, dts, origin, spacing, q[0], q[1], q[2], t, jac, tmp)
    k[0] = thrust * ct * cp + jac[0, 4]
    k[1] = thrust * st + jac[1, 4]
    k[2] = thrust * ct * sp + jac[2, 4]
    k[3] = yaw_rate
    k[4] = pitch_rate
    for p in range(n_active):
        dx, dy, dz, dpsi, dth = dq[0, p], dq[1, p], dq[2, p], dq[3, p], dq[4, p]
        flow0 = jac[0, 0] * dx + jac[0, 1] * dy + jac[0, 2] * dz + jac[0, 3] * dtt[p]
        flow1 = jac[1, 0] * dx + jac[1, 1] * dy + jac[1, 2] * dz + jac[1, 3] * dtt[p]
        flow2 = jac[2, 0] * dx + jac[2, 1] * dy + jac[2, 2] * dz + jac[2, 3] * dtt[p]
        dk[0, p] = dthrust[p] * ct * cp + thrust * (-st * cp * dth - ct * sp * dpsi) + flow0
        dk[1, p] = dthrust[p] * st + thrust * ct * dth + flow1
        dk[2, p] = dthrust[p] * ct * sp + thrust * (-st * sp * dth + ct * cp * dpsi) + flow2
        dk[3, p] = dyaw[p]
        dk[4, p] = dpitch[p]


@njit(inline="always", nogil=True, **EXACT)
def _step_timing(kstep, dt, t_final, t_max):
    """Step ``kstep`` of :func:`rollout`: (last, step length, spline parameter s of its midpoint,
    ds/d params[it_f]). The last step is shortened to end at T_f; s is clipped at 1 (derivative 0)."""
    last = t_final - kstep * dt < dt
    step = t_final - kstep * dt if last else dt
    s = (kstep + 0.5) * dt / t_final
    ds_dp = 0.0  # ds/d params[it_f]
    if s >= 1.0:
        s = 1.0
    else:
        ds_dp = -(kstep + 0.5) * dt / (t_final * t_final) * t_max
    return last, step, s, ds_dp


@njit(inline="always", nogil=True, **EXACT)
def _spline_controls(params, knots, n, s, basis, dbasis, work):
    """The yaw, pitch and thrust splines of ``params`` at s and their s-derivatives (basis into
    ``basis``/``dbasis``): (first control point, vy, vp, vt, dvy, dvp, dvt)."""
    first = bspline_basis(knots, s, basis, dbasis, work)
    vy = 0.0
    vp = 0.0
    vt = 0.0
    dvy = 0.0
    dvp = 0.0
    dvt = 0.0
    for r in range(4):
        vy += basis[r] * params[first + r]
        vp += basis[r] * params[n + first + r]
        vt += basis[r] * params[2 * n + first + r]
        dvy += dbasis[r] * params[first + r]
        dvp += dbasis[r] * params[n + first + r]
        dvt += dbasis[r] * params[2 * n + first + r]
    return first, vy, vp, vt, dvy, dvp, dvt


@njit(inline="always", nogil=True, **EXACT)
def _control_tangents(na, first, basis, dvy, dvp, dvt, ds_dp, turn_scale, speed_max, last, t_max, substeps,
                      dyaw, dpitch, dthrust, dh):
    """Tangents of the step's held controls and substep length over the first ``na`` variables
    (internal order: T_f, then per control point yaw, pitch, thrust) into ``dyaw``, ``dpitch``,
    ``dthrust`` and ``dh``."""
    for p in range(na):
        dyaw[p] = 0.0
        dpitch[p] = 0.0
        dthrust[p] = 0.0
        dh[p] = 0.0
    for r in range(4):
        cp = 1 + 3 * (first + r)
        dyaw[cp] = basis[r] * turn_scale
        dpitch[cp + 1] = basis[r] * turn_scale
        dthrust[cp + 2] = basis[r] * speed_max
    dyaw[0] = dvy * ds_dp * turn_scale
    dpitch[0] = dvp * ds_dp * turn_scale
    dthrust[0] = dvt * ds_dp * speed_max
    if last:
        dh[0] = t_max / substeps


@njit(inline="always", nogil=True, **EXACT)
def _effort_tangent(na, ry, rp, rt, yaw_rate, pitch_rate, thrust, dyaw, dpitch, dthrust, effort, h, substeps,
                    dh, dcost):
    """dcost[:na] += the tangent of the held control's effort over the step (substeps * h * effort)."""
    for p in range(na):
        deff = ry * yaw_rate * dyaw[p] + rp * pitch_rate * dpitch[p] + rt * thrust * dthrust[p]
        dcost[p] += substeps * (dh[p] * effort + h * deff)


@njit(inline="always", nogil=True, **EXACT)
def _stage_point(stage, c, sub, h, s_now, ds_now, ks, dks, dh, na, q, dq, dtt):
    """The state ``q`` at which RK4 stage ``stage`` (node c) evaluates the rates, its tangent ``dq`` and
    the tangent ``dtt`` of the stage's flow time, over the first ``na`` variables."""
    for a in range(5):
        q[a] = s_now[a] if stage == 0 else s_now[a] + c * h * ks[stage - 1, a]
    for p in range(na):
        dtt[p] = (sub + c) * dh[p]
        for a in range(5):
            if stage == 0:
                dq[a, p] = ds_now[a, p]
            else:
                dq[a, p] = ds_now[a, p] + c * (h * dks[stage - 1, a, p] + dh[p] * ks[stage - 1, a])


@njit(inline="always", nogil=True, **EXACT)
def _rk4_update(h, pitch_max, s_now, ds_now, ks, dks, dh, na):
    """Advance ``s_now`` one RK4 substep from the stage rates ``ks``, clip the pitch, and advance its
    tangent ``ds_now`` over the first ``na`` variables (a clipped pitch has zero tangent)."""
    for a in range(5):
        s_now[a] += h / 6.0 * (ks[0, a] + 2.0 * ks[1, a] + 2.0 * ks[2, a] + ks[3, a])
    clipped = s_now[4] < -pitch_max or s_now[4] > pitch_max
    s_now[4] = min(max(s_now[4], -pitch_max), pitch_max)
    for p in range(na):
        for a in range(5):
            incr = ks[0, a] + 2.0 * ks[1, a] + 2.0 * ks[2, a] + ks[3, a]
            dincr = dks[0, a, p] + 2.0 * dks[1, a, p] + 2.0 * dks[2, a, p] + dks[3, a, p]
            ds_now[a, p] += (dh[p] * incr + h * dincr) / 6.0
        if clipped:
            ds_now[4, p] = 0.0


@njit(inline="always", nogil=True, **EXACT)
def _running_cost_tangent(na, g3, ds_now, dh, h, c0, c1, dc0, dcost):
    """dcost[:na] += the tangent of the substep's trapezoid on φ_obs (running cost c0 → c1, gradient
    ``g3`` at the new point); ``dc0`` becomes the new point's running-cost tangent."""
    for p in range(na):
        dc1 = g3[0] * ds_now[0, p] + g3[1] * ds_now[1, p] + g3[2] * ds_now[2, p]
        dcost[p] += 0.5 * dh[p] * (c0 + c1) + 0.5 * h * (dc0[p] + dc1)
        dc0[p] = dc1


@njit(inline="always", nogil=True, **EXACT)
def _write_gradient(n, n_par, it_f, kappa, ex, ey, ez, dcost, ds_now, grad):
    """dJ/dparams into ``grad``: the accumulated ``dcost`` plus the terminal miss term, mapped from the
    internal order (T_f, cp 0 yaw/pitch/thrust, cp 1 ...) to the params order."""
    for p in range(n_par):
        dest = it_f if p == 0 else ((p - 1) % 3) * n + (p - 1) // 3
        grad[dest] = dcost[p] + 2.0 * kappa * (ex * ds_now[0, p] + ey * ds_now[1, p] + ez * ds_now[2, p])


@njit(nogil=True, **EXACT)
def rollout(params, knots, state0, target, data, t_start, t0, dts, origin, spacing, buildings, lower, upper,
            weights, want_grad, grad, path):
    """Cost J of plan ``params`` (see the module docstring) in the model ``data`` (nt, nx, ny, nz, 3)
    from ``state0`` at flow time ``t_start``, and, when ``want_grad``, its exact gradient dJ/dparams
    (forward mode over the 3 n_cp + 1 variables, through every RK4 stage) into ``grad``.

    Same discretisation as :func:`plan_cost`: the last step is shortened to end at T_f, the controls of
    step k are the splines at its midpoint, the pitch is clipped after every substep (a clipped pitch
    has zero tangent), φ_obs by the trapezoid rule. Writes the end-of-step positions into ``path``.

    The tangents are held in the order (T_f, then per control point j its yaw, pitch and thrust
    entries): control point j only enters once step k's spline span reaches it, and the spans only
    move forward, so before that its tangents are exactly zero and only the first
    ``1 + 3 (first + 4)`` tangents are propagated (about 3/4 of them on average, n_cp = 8).
    """
    n = knots.shape[0] - 4
    n_par = 3 * n + 1
    it_f = 3 * n
    dt = weights[W_DT]
    substeps = int(weights[W_SUBSTEPS])
    t_max = weights[W_T_MAX]
    t_final = params[it_f] * t_max
    planned = int(np.ceil(t_final / dt - 1e-9))
    ry, rp, rt = weights[W_YAW], weights[W_PITCH], weights[W_THRUST]
    pitch_max = weights[W_PITCH_MAX]
    turn_scale = weights[W_TURN_MAX] / dt
    speed_max = weights[W_SPEED_MAX]
    npg = n_par if want_grad else 1
    s_now = np.empty(5)
    s_now[:] = state0[:5]
    ds_now = np.zeros((5, npg))
    q = np.empty(5)
    dq = np.zeros((5, npg))
    ks = np.empty((4, 5))
    dks = np.zeros((4, 5, npg))
    jac = np.empty((3, 5))
    tmp = np.empty((3, 5))
    g3 = np.empty(3)
    gb = np.empty(3)
    dthrust = np.zeros(npg)
    dyaw = np.zeros(npg)
    dpitch = np.zeros(npg)
    dtt = np.zeros(npg)
    dh = np.zeros(npg)
    dc0 = np.zeros(npg)
    dcost = np.zeros(npg)
    basis = np.empty(4)
    dbasis = np.empty(4)
    work = np.empty((3, 4))
    path[0, 0], path[0, 1], path[0, 2] = s_now[0], s_now[1], s_now[2]
    c0 = running_cost_gradient(s_now[0], s_now[1], s_now[2], buildings, lower, upper, weights, g3, gb)
    cost = weights[W_TIME] * t_final
    if want_grad:
        dcost[0] += weights[W_TIME] * t_max
    half = (0.0, 0.5, 0.5, 1.0)
    na = 0  # tangents propagated this step (0: no gradient)
    for kstep in range(planned):
        last, step, s, ds_dp = _step_timing(kstep, dt, t_final, t_max)
        first, vy, vp, vt, dvy, dvp, dvt = _spline_controls(params, knots, n, s, basis, dbasis, work)
        yaw_rate = vy * turn_scale
        pitch_rate = vp * turn_scale
        thrust = vt * speed_max
        effort = 0.5 * (ry * yaw_rate ** 2 + rp * pitch_rate ** 2 + rt * thrust ** 2)
        h = step / substeps
        if want_grad:
            na = max(na, 1 + 3 * (first + 4))
            _control_tangents(na, first, basis, dvy, dvp, dvt, ds_dp, turn_scale, speed_max, last, t_max,
                              substeps, dyaw, dpitch, dthrust, dh)
            # the held control's effort over the step: step * effort
            _effort_tangent(na, ry, rp, rt, yaw_rate, pitch_rate, thrust, dyaw, dpitch, dthrust, effort, h,
                            substeps, dh, dcost)
        t_step = t_start + kstep * dt
        for sub in range(substeps):
            t_sub = t_step + sub * h
            for stage in range(4):
                c = half[stage]
                _stage_point(stage, c, sub, h, s_now, ds_now, ks, dks, dh, na, q, dq, dtt)
                _rates_tangent(q, dq, thrust, dthrust, yaw_rate, dyaw, pitch_rate, dpitch, t_sub + c * h, dtt,
                               data, t0, dts, origin, spacing, jac, tmp, ks[stage], dks[stage], na)
            _rk4_update(h, pitch_max, s_now, ds_now, ks, dks, dh, na)
            c1 = running_cost_gradient(s_now[0], s_now[1], s_now[2], buildings, lower, upper, weights, g3, gb)
            cost += 0.5 * h * (c0 + c1) + h * effort
            _running_cost_tangent(na, g3, ds_now, dh, h, c0, c1, dc0, dcost)
            c0 = c1
        path[kstep + 1, 0], path[kstep + 1, 1], path[kstep + 1, 2] = s_now[0], s_now[1], s_now[2]
    ex, ey, ez = s_now[0] - target[0], s_now[1] - target[1], s_now[2] - target[2]
    kappa = weights[W_KAPPA]
    cost += kappa * (ex * ex + ey * ey + ez * ez)
    if want_grad:
        _write_gradient(n, n_par, it_f, kappa, ex, ey, ez, dcost, ds_now, grad)
    return cost


@njit(nogil=True, **EXACT)
def replay_outcome(params, knots, state0, target, data, t_start, t0, dts, origin, spacing, buildings, lower,
                   upper, weights, target_radius, max_steps):
    """Replay plan ``params`` open loop in the model (the env's action table: full steps of dt, after
    T_f the final thrust with no turn) and apply the env's events after every substep: success inside
    ``target_radius``, crash at or below the ground / inside or on a building, out of bounds.

    Returns (outcome code as :mod:`urbannav_cli.env.kernels` RUNNING/SUCCESS/CRASH/OUT_OF_BOUNDS/
    TIMEOUT = 0..4, steps taken).
    """
    actions = np.empty((max_steps, 3))
    plan_controls(params, knots, weights, max_steps, actions)
    dt = weights[W_DT]
    substeps = int(weights[W_SUBSTEPS])
    pitch_max = weights[W_PITCH_MAX]
    h = dt / substeps
    s = np.empty(5)
    s[:] = state0[:5]
    q = np.empty(5)
    ks = np.empty((4, 5))
    dks = np.zeros((4, 5, 1))
    dq = np.zeros((5, 1))
    zero = np.zeros(1)
    jac = np.empty((3, 5))
    tmp = np.empty((3, 5))
    half = (0.0, 0.5, 0.5, 1.0)
    r2 = target_radius * target_radius
    for kstep in range(max_steps):
        thrust = actions[kstep, 0]
        yaw_rate = actions[kstep, 1] / dt
        pitch_rate = actions[kstep, 2] / dt
        t_step = t_start + kstep * dt
        for sub in range(substeps):
            for stage in range(4):
                c = half[stage]
                for a in range(5):
                    q[a] = s[a] if stage == 0 else s[a] + c * h * ks[stage - 1, a]
                _rates_tangent(q, dq, thrust, zero, yaw_rate, zero, pitch_rate, zero, t_step + (sub + c) * h,
                               zero, data, t0, dts, origin, spacing, jac, tmp, ks[stage], dks[stage], 0)
            for a in range(5):
                s[a] += h / 6.0 * (ks[0, a] + 2.0 * ks[1, a] + 2.0 * ks[2, a] + ks[3, a])
            s[4] = min(max(s[4], -pitch_max), pitch_max)
            x, y, z = s[0], s[1], s[2]
            solid = y <= lower[1]
            for b in range(buildings.shape[0]):
                if box_distance(x, y, z, buildings[b]) <= 0.0:
                    solid = True
            if solid:
                return 2, kstep + 1
            if x < lower[0] or x > upper[0] or y > upper[1] or z < lower[2] or z > upper[2]:
                return 3, kstep + 1
            ex, ey, ez = x - target[0], y - target[1], z - target[2]
            if ex * ex + ey * ey + ez * ez <= r2:
                return 1, kstep + 1
    return 4, max_steps
