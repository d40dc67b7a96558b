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

from ..env.kernels import heading_vector
from ..flow.kernels import velocity_at_trilinear

NUMBA = dict(cache=True, nogil=True, error_model="numpy")

# Layout of the ``weights`` array handed to the kernels (float64).
W_YAW, W_PITCH, W_THRUST, W_ALPHA, W_BETA, W_KAPPA, W_COLLISION, W_MARGIN = range(8)
W_DT, W_SUBSTEPS, W_T_MAX, W_TURN_MAX, W_SPEED_MAX, W_TIME, W_PITCH_MAX = range(8, 15)
N_WEIGHTS = 15


@njit(inline="always", **NUMBA)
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


@njit(inline="always", **NUMBA)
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


@njit(**NUMBA)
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


@njit(inline="always", **NUMBA)
def uav_rates(x, y, z, psi, theta, thrust, yaw_rate, pitch_rate, grid, origin, spacing):
    """Time derivative of (x, y, z, ψ, ϑ): thrust along the heading plus the frozen flow."""
    hx, hy, hz = heading_vector(psi, theta)
    uf, vf, wf = velocity_at_trilinear(grid, origin[0], origin[1], origin[2],
                                       spacing[0], spacing[1], spacing[2], x, y, z)
    return thrust * hx + uf, thrust * hy + vf, thrust * hz + wf, yaw_rate, pitch_rate


@njit(inline="always", **NUMBA)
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


@njit(**NUMBA)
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


@njit(**NUMBA)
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


@njit(**NUMBA)
def plan_costs_batch(params, knots, states, targets, grid, origin, spacing, buildings, lower, upper, weights,
                     out):
    """J for many plans at once: ``params`` (m, 3n+1), ``states`` (m, 5), ``targets`` (m, 3) → ``out`` (m,).
    Serial: it runs inside the planner's worker threads."""
    max_steps = int(weights[W_T_MAX] / weights[W_DT] + 0.5)
    for m in range(params.shape[0]):
        path = np.empty((max_steps + 1, 3))
        out[m] = plan_cost(params[m], knots, states[m], targets[m], grid, origin, spacing, buildings,
                           lower, upper, weights, path)
