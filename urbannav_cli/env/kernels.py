"""numba kernels of the UrbanFlowNav env: RK4 point-mass dynamics, ray sensors, reward, observations.

One call of :func:`step_batch` advances N UAVs by one env step Δt (``substeps`` RK4 substeps, the
flow sampled with :func:`urbannav_cli.flow.kernels.velocity_at` at every RK4 stage), checks success,
collision and leaving the domain after every substep, casts the rays, evaluates every reward term
and writes the observations. The single env calls the same kernels with N = 1.

Conventions (lengths in h, velocity in U_inf, time in h/U_inf, angles in rad):

- y is vertical. Heading unit vector ``e(ψ, ϑ) = (cos ϑ cos ψ, sin ϑ, cos ϑ sin ψ)``: yaw ψ turns
  about the vertical axis (ψ = 0 flies downstream, +x; ψ = π/2 flies towards +z), pitch ϑ > 0 climbs.
- Ground velocity ``u_g = V e(ψ, ϑ) + u_flow(x, t)``; ``ψ̇ = Δψ/Δt``, ``ϑ̇ = Δϑ/Δt``.
- Pitch is clipped to [-ϑ_max, ϑ_max] (``env.pitch_max``) after every substep; yaw is wrapped to [-π, π).

``params`` is a float64 vector; its slots are the ``P_*`` constants below (built by
:func:`urbannav_cli.env.params.env_spec` into ``EnvSpec.params``). ``flow_geom`` is ``fg``,
``[ox, oy, oz, hx, hy, hz, t0, dt]`` (slots ``F_*`` of :mod:`urbannav_cli.flow.block_kernels`, filled
by :func:`urbannav_cli.flow.source.kernel_geometry`) of the flow (``data`` its float32
(T, nx, ny, nz, 3) array, or a BlockFlow's block source tuple, which sets its miss flag instead of
reading a block that is not resident). ``buildings`` is ``(nb, 6)`` rows ``[x0, x1, y0, y1, z0, z1]``.
The reward terms are the rows of :data:`REWARD_TERMS`, columns ``T_*`` of ``terms``.

numba's cache of these kernels embeds :func:`urbannav_cli.flow.kernels.velocity_at` (and the block
kernels); numba itself
keys it on this file only, so :mod:`urbannav_cli.common.numba_cache` keys this file's cache folder
on a digest of the file and of every package module it imports (docs/architecture.md, "numba cache").
"""

from __future__ import annotations

import math
from typing import NamedTuple

from numba import njit, prange

from ..common.jit import EXACT
from ..common.vocabulary import Outcome
from ..flow.block_kernels import flow_sample

# The reward terms: the one table a term is added to (docs/architecture.md, "Adding a reward term").
# Row k is column k of the ``terms`` array and of the info and evaluation columns (in this order): the
# term's info name, the ``reward``-section config keys its formula in ``_step_row`` reads (each gets a
# params slot, in table order from P_REWARD on: REWARD_KEYS) and the formula, for the env's docstring.
# The config schema and defaults.yaml state the same keys (tests/test_env.py checks they agree).
class RewardTerm(NamedTuple):
    name: str
    keys: tuple[str, ...]
    formula: str


REWARD_TERMS = (
    RewardTerm("r_trans", ("sigma",), "σ (d_{t-1} − d_t)"),
    RewardTerm("r_obs", ("xi", "beta"), "−ξ exp(−β d_min), d_min the shortest ray (h)"),
    RewardTerm("r_free", ("r_free",), "R_free if the forward ray is unobstructed within the sensor range"),
    RewardTerm("r_best", ("best_direction_coef",), "−c (|Δψ*| + |Δϑ*|) when the forward ray is not free, "
               "(Δψ*, Δϑ*) the offset of the free ray closest to the heading (the longest ray if none is free)"),
    RewardTerm("r_step", ("r_step",), "−r_step"),
    RewardTerm("r_prox", ("prox_coef", "prox_radius"), "−prox_coef ‖u_g‖ when d_t ≤ prox_radius"),
    RewardTerm("r_energy", ("energy_coef",), "−energy_coef ‖u_g − u_flow(x_t)‖ (= −energy_coef |V|)"),
    RewardTerm("r_terminal", ("target_bonus", "collision_penalty", "out_of_bounds_penalty", "near_target_bonus",
                              "near_target_band"),
               "+target_bonus on success, collision_penalty on a crash, out_of_bounds_penalty on leaving "
               "the domain, plus near_target_bonus at any episode end with |d_t − R_target| < near_target_band"),
)
TERM_NAMES = tuple(term.name for term in REWARD_TERMS)
N_TERMS = len(TERM_NAMES)
# columns of the terms array, as the kernels write them (an unpacking error here: a row without its name)
T_TRANS, T_OBS, T_FREE, T_BEST, T_STEP, T_PROX, T_ENERGY, T_TERMINAL = range(N_TERMS)

# slots of the params vector
P_DT, P_SUBSTEPS, P_TARGET_RADIUS, P_SPEED_MAX, P_TURN_MAX = 0, 1, 2, 3, 4
P_XLO, P_YLO, P_ZLO, P_XHI, P_YHI, P_ZHI = 5, 6, 7, 8, 9, 10
P_RAY_MAX = 11
P_REWARD = 12  # the reward keys' slots, in REWARD_TERMS order
REWARD_KEYS = {key: P_REWARD + k for k, key in enumerate(key for term in REWARD_TERMS for key in term.keys)}
(P_SIGMA, P_XI, P_BETA, P_R_FREE, P_BEST_COEF, P_R_STEP, P_PROX_COEF, P_PROX_RADIUS, P_ENERGY_COEF,
 P_TARGET_BONUS, P_COLLISION, P_OOB, P_NEAR_BONUS, P_NEAR_BAND) = REWARD_KEYS.values()
P_MAX_STEPS = P_REWARD + len(REWARD_KEYS)
P_PATCH_SPACING, P_FLOW_CLIP, P_PITCH_MAX = P_MAX_STEPS + 1, P_MAX_STEPS + 2, P_MAX_STEPS + 3
P_FLOW_OBS = P_MAX_STEPS + 4  # 0: flow_obs/flow_patch hold the simulated flow; 1: onboard (see observe_one)
N_PARAMS = P_MAX_STEPS + 5


def reward_doc() -> str:
    """The reward terms of :data:`REWARD_TERMS` as docstring lines (``name = formula``)."""
    return "\n".join(f"    - ``{term.name}`` = {term.formula}" for term in REWARD_TERMS)


# outcome codes: plain ints (numba freezes a module's globals as constants), from the one definition
RUNNING, SUCCESS, CRASH, OUT_OF_BOUNDS, TIMEOUT = (int(Outcome.RUNNING), int(Outcome.SUCCESS), int(Outcome.CRASH),
                                                  int(Outcome.OUT_OF_BOUNDS), int(Outcome.TIMEOUT))
N_PROPRIO = 8


@njit(inline="always", **EXACT)
def heading_vector(psi, theta):
    """Unit heading ``(cos ϑ cos ψ, sin ϑ, cos ϑ sin ψ)`` (y vertical)."""
    c = math.cos(theta)
    return c * math.cos(psi), math.sin(theta), c * math.sin(psi)


@njit(inline="always", **EXACT)
def wrap_angle(a):
    """Wrap an angle to [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(inline="always", **EXACT)
def flow_at(data, fg, x, y, z, t):
    """Local flow (u, v, w) at (x, y, z, t): ``data`` the DenseFlow array or a BlockFlow's
    ``kernel_source`` tuple (:func:`urbannav_cli.flow.block_kernels.flow_sample`; same bits)."""
    return flow_sample(data, fg, x, y, z, t)


@njit(inline="always", **EXACT)
def in_solid(x, y, z, buildings):
    """True below/at the ground (y <= 0) or inside (or on the surface of) a building."""
    if y <= 0.0:
        return True
    for b in range(buildings.shape[0]):
        if (buildings[b, 0] <= x <= buildings[b, 1] and buildings[b, 2] <= y <= buildings[b, 3]
                and buildings[b, 4] <= z <= buildings[b, 5]):
            return True
    return False


@njit(inline="always", **EXACT)
def outside_domain(x, y, z, p):
    return (x < p[P_XLO] or x > p[P_XHI] or y < p[P_YLO] or y > p[P_YHI]
            or z < p[P_ZLO] or z > p[P_ZHI])


@njit(inline="always", **EXACT)
def _slab(o, d, lo, hi, tmin, tmax):
    """Clip the ray parameter interval [tmin, tmax] by one slab lo <= o + t d <= hi."""
    if abs(d) < 1e-12:  # parallel to the slab: inside it or never
        if o < lo or o > hi:
            return 1.0, 0.0
        return tmin, tmax
    t1 = (lo - o) / d
    t2 = (hi - o) / d
    if t1 > t2:
        t1, t2 = t2, t1
    return max(tmin, t1), min(tmax, t2)


@njit(**EXACT)
def ray_distance(px, py, pz, dx, dy, dz, buildings, p):
    """Distance (h) along unit direction d to the first building, the ground or the domain wall, capped at ray_max."""
    best = p[P_RAY_MAX]
    # domain box, seen from inside: the exit distance (the ground is the domain's lower y wall)
    for o, d, lo, hi in ((px, dx, p[P_XLO], p[P_XHI]), (py, dy, p[P_YLO], p[P_YHI]),
                         (pz, dz, p[P_ZLO], p[P_ZHI])):
        if d > 1e-12:
            best = min(best, max(0.0, (hi - o) / d))
        elif d < -1e-12:
            best = min(best, max(0.0, (lo - o) / d))
    for b in range(buildings.shape[0]):
        tmin, tmax = 0.0, best
        tmin, tmax = _slab(px, dx, buildings[b, 0], buildings[b, 1], tmin, tmax)
        tmin, tmax = _slab(py, dy, buildings[b, 2], buildings[b, 3], tmin, tmax)
        tmin, tmax = _slab(pz, dz, buildings[b, 4], buildings[b, 5], tmin, tmax)
        if tmin <= tmax and tmin < best:
            best = tmin
    return best


@njit(inline="always", **EXACT)
def pick_direction(dist, ray_max, azimuth, elevation, any_free, best_cost, best_len, best_dpsi, best_dth):
    """One ray (distance ``dist`` h at offset (``azimuth``, ``elevation``)) into :func:`sense`'s choice of
    the best direction: the free ray nearest the heading, else the longest. Returns the updated
    (any_free, best_cost, best_len, best_dpsi, best_dth)."""
    cost = abs(azimuth) + abs(elevation)
    if dist >= ray_max:
        if not any_free or cost < best_cost:
            return True, cost, best_len, azimuth, elevation
    elif not any_free and dist > best_len:
        return any_free, best_cost, dist, azimuth, elevation
    return any_free, best_cost, best_len, best_dpsi, best_dth


@njit(inline="always", **EXACT)
def sense(px, py, pz, psi, theta, buildings, p, elevations, azimuths, rays_out):
    """Cast the ray fan (elevation-major) into ``rays_out`` (distances / ray_max in [0, 1]).

    Returns (d_min in h, forward_free, best_dpsi, best_dtheta): the forward ray (the heading itself)
    is free when nothing is within ray_max; the best free direction is the free ray with the
    smallest |Δψ| + |Δϑ| offset from the heading (the longest ray when none is free).
    """
    ray_max = p[P_RAY_MAX]
    d_min = ray_max
    best_cost = 1e30
    best_len = -1.0
    best_dpsi = 0.0
    best_dth = 0.0
    any_free = False
    na = azimuths.shape[0]
    for i in range(elevations.shape[0]):
        for j in range(na):
            ex, ey, ez = heading_vector(psi + azimuths[j], theta + elevations[i])
            dist = ray_distance(px, py, pz, ex, ey, ez, buildings, p)
            rays_out[i * na + j] = dist / ray_max
            d_min = min(d_min, dist)
            any_free, best_cost, best_len, best_dpsi, best_dth = pick_direction(
                dist, ray_max, azimuths[j], elevations[i], any_free, best_cost, best_len, best_dpsi, best_dth)
    ex, ey, ez = heading_vector(psi, theta)
    forward = ray_distance(px, py, pz, ex, ey, ez, buildings, p)
    return d_min, forward >= ray_max, best_dpsi, best_dth


@njit(inline="always", **EXACT)
def write_main_obs(obs_row, x, y, z, psi, theta, target, p, rays):
    """Fill the flat observation row: 8 proprioceptive values (see the env docstring) then the rays."""
    tx = target[0] - x
    ty = target[1] - y
    tz = target[2] - z
    horiz = math.sqrt(tx * tx + tz * tz)
    d = math.sqrt(tx * tx + ty * ty + tz * tz)
    yaw_t = math.atan2(tz, tx)
    pitch_t = math.atan2(ty, horiz)
    lx = p[P_XHI] - p[P_XLO]
    ly = p[P_YHI] - p[P_YLO]
    lz = p[P_ZHI] - p[P_ZLO]
    diag = math.sqrt(lx * lx + ly * ly + lz * lz)
    obs_row[0] = wrap_angle(psi) / math.pi
    obs_row[1] = theta / p[P_PITCH_MAX]
    obs_row[2] = wrap_angle(yaw_t - psi) / math.pi
    obs_row[3] = (pitch_t - theta) / math.pi
    obs_row[4] = min(d / diag, 1.0)
    obs_row[5] = min(max(2.0 * (x - p[P_XLO]) / lx - 1.0, -1.0), 1.0)
    obs_row[6] = min(max(2.0 * (y - p[P_YLO]) / ly - 1.0, -1.0), 1.0)
    obs_row[7] = min(max(2.0 * (z - p[P_ZLO]) / lz - 1.0, -1.0), 1.0)
    for r in range(rays.shape[0]):
        obs_row[N_PROPRIO + r] = rays[r]
    return d


@njit(inline="always", **EXACT)
def write_flow_patch(patch, x, y, z, psi, t, data, fg, p):
    """Fill ``patch`` (C, P, P) with the flow on a horizontal P×P slice through the UAV.

    ``patch[c, a, b]``: component c of (u, v, w) (world frame, U_inf, clipped to ±flow_clip) at
    ``x + (a - (P-1)/2) s f + (b - (P-1)/2) s l``, f = (cos ψ, 0, sin ψ) the horizontal heading,
    l = (-sin ψ, 0, cos ψ) the lateral unit vector (the UAV's right, with y up), s = flow_patch_spacing.
    """
    n_ch = patch.shape[0]
    size = patch.shape[1]
    s = p[P_PATCH_SPACING]
    clip = p[P_FLOW_CLIP]
    fx = math.cos(psi)
    fz = math.sin(psi)
    half = 0.5 * (size - 1)
    for a in range(size):
        for b in range(size):
            oa = (a - half) * s
            ob = (b - half) * s
            uvw = flow_at(data, fg, x + oa * fx - ob * fz, y, z + oa * fz + ob * fx, t)
            for c in range(n_ch):
                patch[c, a, b] = min(max(uvw[c], -clip), clip)


@njit(inline="always", **EXACT)
def _rhs(x, y, z, psi, theta, t, speed, yaw_rate, pitch_rate, data, fg):
    """State derivative, the propulsion speed ‖u_g − u_flow‖ and the air velocity V e at one RK4 stage."""
    ex, ey, ez = heading_vector(psi, theta)
    uf, vf, wf = flow_at(data, fg, x, y, z, t)
    ax, ay, az = speed * ex, speed * ey, speed * ez
    return ax + uf, ay + vf, az + wf, yaw_rate, pitch_rate, math.sqrt(ax * ax + ay * ay + az * az), ax, ay, az


@njit(inline="always", **EXACT)
def integrate_step(state, target, t_start, speed, dpsi, dtheta, data, fg, buildings, p):
    """Advance ``state`` = [x, y, z, ψ, ϑ] in place over one Δt with RK4 substeps.

    Events are checked after every substep: success (inside the target sphere) keeps the substep;
    a collision or leaving the domain discards it, so the UAV stops at its last free position (within
    one substep, ≤ (V_max + |u|) Δt / substeps, of the wall) and never passes through.
    Returns (outcome, time reached, energy ∫‖u_g − u_flow‖dt, path length, air displacement
    ∫ V e(ψ, ϑ) dt (3 values, h) over the kept substeps, from the same RK4 stages as the position).
    """
    n_sub = int(p[P_SUBSTEPS])
    dt = p[P_DT]
    h = dt / n_sub
    yaw_rate = dpsi / dt
    pitch_rate = dtheta / dt
    radius = p[P_TARGET_RADIUS]
    pitch_max = p[P_PITCH_MAX]
    x, y, z, psi, th = state[0], state[1], state[2], state[3], state[4]
    t = t_start
    energy = 0.0
    path = 0.0
    air_x = 0.0
    air_y = 0.0
    air_z = 0.0
    outcome = RUNNING
    for _ in range(n_sub):
        k1 = _rhs(x, y, z, psi, th, t, speed, yaw_rate, pitch_rate, data, fg)
        k2 = _rhs(x + 0.5 * h * k1[0], y + 0.5 * h * k1[1], z + 0.5 * h * k1[2], psi + 0.5 * h * k1[3],
                  th + 0.5 * h * k1[4], t + 0.5 * h, speed, yaw_rate, pitch_rate, data, fg)
        k3 = _rhs(x + 0.5 * h * k2[0], y + 0.5 * h * k2[1], z + 0.5 * h * k2[2], psi + 0.5 * h * k2[3],
                  th + 0.5 * h * k2[4], t + 0.5 * h, speed, yaw_rate, pitch_rate, data, fg)
        k4 = _rhs(x + h * k3[0], y + h * k3[1], z + h * k3[2], psi + h * k3[3], th + h * k3[4],
                  t + h, speed, yaw_rate, pitch_rate, data, fg)
        w6 = h / 6.0
        nx = x + w6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        ny = y + w6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        nz = z + w6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        npsi = psi + w6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        nth = th + w6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
        nth = min(max(nth, -pitch_max), pitch_max)
        if in_solid(nx, ny, nz, buildings):
            outcome = CRASH
            break
        if outside_domain(nx, ny, nz, p):
            outcome = OUT_OF_BOUNDS
            break
        energy += w6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
        path += math.sqrt((nx - x) ** 2 + (ny - y) ** 2 + (nz - z) ** 2)
        air_x += w6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6])
        air_y += w6 * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7])
        air_z += w6 * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8])
        x, y, z, psi, th = nx, ny, nz, npsi, nth
        t += h
        tx = x - target[0]
        ty = y - target[1]
        tz = z - target[2]
        if tx * tx + ty * ty + tz * tz <= radius * radius:
            outcome = SUCCESS
            break
    state[0], state[1], state[2], state[3], state[4] = x, y, z, wrap_angle(psi), th
    return outcome, t, energy, path, air_x, air_y, air_z


@njit(inline="always", **EXACT)
def observe_one(i, state, target, time, data, fg, buildings, p, elevations, azimuths,
                rays, obs, flow_hist, patch, with_flow, fresh, mx, my, mz):
    """Sense and write env i's observation; ``fresh`` (reset) fills the flow history with the current flow.

    The newest flow-history entry is the simulated flow at the UAV, or with ``p[P_FLOW_OBS] = 1``
    (onboard) the wind the UAV measured over the step just flown, ``(mx, my, mz)`` in U_inf
    (:func:`_step_row`), and the patch stays zeros. At a reset both modes fill the history with the
    flow at the start point: the UAV starts at rest relative to the air (u_g = u_flow), so its
    ground velocity minus its zero air velocity is that flow.

    Returns (d_target, d_min, forward_free, best_dpsi, best_dtheta, uf, vf, wf)."""
    x, y, z, psi, th = state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4]
    d_min, free, bpsi, bth = sense(x, y, z, psi, th, buildings, p, elevations, azimuths, rays[i])
    d = write_main_obs(obs[i], x, y, z, psi, th, target[i], p, rays[i])
    uf, vf, wf = flow_at(data, fg, x, y, z, time[i])
    if with_flow:
        onboard = p[P_FLOW_OBS] != 0.0
        clip = p[P_FLOW_CLIP]
        n_hist = flow_hist.shape[1]
        if fresh:
            for k in range(n_hist):
                flow_hist[i, k, 0], flow_hist[i, k, 1], flow_hist[i, k, 2] = uf, vf, wf
        else:
            for k in range(n_hist - 1):
                for c in range(3):
                    flow_hist[i, k, c] = flow_hist[i, k + 1, c]
            if onboard:
                flow_hist[i, n_hist - 1, 0], flow_hist[i, n_hist - 1, 1], flow_hist[i, n_hist - 1, 2] = mx, my, mz
            else:
                flow_hist[i, n_hist - 1, 0], flow_hist[i, n_hist - 1, 1], flow_hist[i, n_hist - 1, 2] = uf, vf, wf
        for k in range(n_hist):
            for c in range(3):
                flow_hist[i, k, c] = min(max(flow_hist[i, k, c], -clip), clip)
        if not onboard:
            write_flow_patch(patch[i], x, y, z, psi, time[i], data, fg, p)
    return d, d_min, free, bpsi, bth, uf, vf, wf


@njit(**EXACT)
def _reset_row(i, state, target, time, d_target, data, fg, buildings, p, elevations, azimuths,
               rays, obs, flow_hist, patch, with_flow, flow_now):
    d, _, _, _, _, uf, vf, wf = observe_one(i, state, target, time, data, fg, buildings, p, elevations,
                                            azimuths, rays, obs, flow_hist, patch, with_flow, True, 0.0, 0.0, 0.0)
    d_target[i] = d
    flow_now[i, 0], flow_now[i, 1], flow_now[i, 2] = uf, vf, wf


@njit(parallel=True, nogil=True, **EXACT)
def reset_batch(rows, state, target, time, d_target, data, fg, buildings, p, elevations, azimuths,
                rays, obs, flow_hist, patch, with_flow, flow_now):
    """Write the first observation of the envs listed in ``rows`` (int64 (k,)) after their state was set
    (threads over rows)."""
    for r in prange(rows.shape[0]):
        _reset_row(rows[r], state, target, time, d_target, data, fg, buildings, p, elevations, azimuths,
                   rays, obs, flow_hist, patch, with_flow, flow_now)


@njit(nogil=True, **EXACT)
def reset_batch_serial(rows, state, target, time, d_target, data, fg, buildings, p, elevations, azimuths,
                       rays, obs, flow_hist, patch, with_flow, flow_now):
    """:func:`reset_batch` on the calling thread (the single env: no thread-pool launch)."""
    for r in range(rows.shape[0]):
        _reset_row(rows[r], state, target, time, d_target, data, fg, buildings, p, elevations, azimuths,
                   rays, obs, flow_hist, patch, with_flow, flow_now)


@njit(**EXACT)
def _step_row(i, active, action, state, ground_velocity, target, time, steps, d_target, data, fg, buildings, p,
              elevations, azimuths, rays, obs, flow_hist, patch, with_flow,
              reward, terms, outcome, energy, path, flow_now, ep_totals):
    if not active[i]:
        reward[i] = 0.0
        energy[i] = 0.0
        path[i] = 0.0
        for k in range(N_TERMS):
            terms[i, k] = 0.0
        return
    speed, dpsi, dth = action[i, 0], action[i, 1], action[i, 2]
    d_prev = d_target[i]
    x0, y0, z0, t0 = state[i, 0], state[i, 1], state[i, 2], time[i]
    code, t_end, e, length, air_x, air_y, air_z = integrate_step(state[i], target[i], time[i], speed, dpsi, dth,
                                                                data, fg, buildings, p)
    # Onboard wind over the step (U_inf): (x(t+τ) − x(t))/τ − (1/τ)∫V e(ψ, ϑ)dt, τ the time flown;
    # without a kept substep (τ = 0) the newest history entry is repeated.
    tau = t_end - t0
    last = flow_hist.shape[1] - 1
    if tau > 0.0:
        mx = (state[i, 0] - x0 - air_x) / tau
        my = (state[i, 1] - y0 - air_y) / tau
        mz = (state[i, 2] - z0 - air_z) / tau
    else:
        mx, my, mz = flow_hist[i, last, 0], flow_hist[i, last, 1], flow_hist[i, last, 2]
    time[i] = t_end
    steps[i] += 1
    d, d_min, free, bpsi, bth, uf, vf, wf = observe_one(
        i, state, target, time, data, fg, buildings, p, elevations, azimuths, rays, obs, flow_hist,
        patch, with_flow, False, mx, my, mz)
    ex, ey, ez = heading_vector(state[i, 3], state[i, 4])
    ground_velocity[i, 0] = speed * ex + uf
    ground_velocity[i, 1] = speed * ey + vf
    ground_velocity[i, 2] = speed * ez + wf
    g = ground_velocity[i]
    g_norm = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    if code == RUNNING and steps[i] >= int(p[P_MAX_STEPS]):
        code = TIMEOUT
    terms[i, T_TRANS] = p[P_SIGMA] * (d_prev - d)
    terms[i, T_OBS] = -p[P_XI] * math.exp(-p[P_BETA] * d_min)
    terms[i, T_FREE] = p[P_R_FREE] if free else 0.0
    terms[i, T_BEST] = 0.0 if free else -p[P_BEST_COEF] * (abs(bpsi) + abs(bth))
    terms[i, T_STEP] = -p[P_R_STEP]
    terms[i, T_PROX] = -p[P_PROX_COEF] * g_norm if d <= p[P_PROX_RADIUS] else 0.0
    terms[i, T_ENERGY] = -p[P_ENERGY_COEF] * math.sqrt((g[0] - uf) ** 2 + (g[1] - vf) ** 2 + (g[2] - wf) ** 2)
    terminal = 0.0
    if code == SUCCESS:
        terminal += p[P_TARGET_BONUS]
    elif code == CRASH:
        terminal += p[P_COLLISION]
    elif code == OUT_OF_BOUNDS:
        terminal += p[P_OOB]
    if code != RUNNING and abs(d - p[P_TARGET_RADIUS]) < p[P_NEAR_BAND]:
        terminal += p[P_NEAR_BONUS]
    terms[i, T_TERMINAL] = terminal
    total = 0.0
    for k in range(N_TERMS):
        total += terms[i, k]
    reward[i] = total
    outcome[i] = code
    energy[i] = e
    path[i] = length
    d_target[i] = d
    flow_now[i, 0], flow_now[i, 1], flow_now[i, 2] = uf, vf, wf
    ep_totals[i, 0] += total
    ep_totals[i, 1] += e
    ep_totals[i, 2] += length


@njit(parallel=True, nogil=True, **EXACT)
def step_batch(active, action, state, ground_velocity, target, time, steps, d_target, data, fg, buildings, p,
               elevations, azimuths, rays, obs, flow_hist, patch, with_flow,
               reward, terms, outcome, energy, path, flow_now, ep_totals):
    """One env step for the UAVs with ``active`` (N,) set (in place); the others get zero reward, terms,
    energy and path and keep their state and outcome. ``action`` (N, 3) must be finite and clipped.

    Arrays: state (N, 5) [x, y, z, ψ, ϑ]; ground_velocity (N, 3); target (N, 3); time (N,) flow time;
    steps (N,) int64; d_target (N,) distance before → after; rays (N, R); obs (N, 8 + R);
    flow_hist (N, L, 3); patch (N, C, P, P); outputs reward (N,), terms (N, 8), outcome (N,) int64,
    energy (N,), path (N,), flow_now (N, 3) = the flow at the UAV after the step; ep_totals (N, 3)
    accumulates (return, energy, path length) of the episode.
    """
    for i in prange(action.shape[0]):
        _step_row(i, active, action, state, ground_velocity, target, time, steps, d_target, data, fg,
                  buildings, p, elevations, azimuths, rays, obs, flow_hist, patch, with_flow,
                  reward, terms, outcome, energy, path, flow_now, ep_totals)


@njit(nogil=True, **EXACT)
def step_batch_serial(active, action, state, ground_velocity, target, time, steps, d_target, data, fg,
                      buildings, p, elevations, azimuths, rays, obs, flow_hist, patch, with_flow,
                      reward, terms, outcome, energy, path, flow_now, ep_totals):
    """:func:`step_batch` on the calling thread (the single env: no thread-pool launch)."""
    for i in range(action.shape[0]):
        _step_row(i, active, action, state, ground_velocity, target, time, steps, d_target, data, fg,
                  buildings, p, elevations, azimuths, rays, obs, flow_hist, patch, with_flow,
                  reward, terms, outcome, energy, path, flow_now, ep_totals)


@njit(parallel=True, nogil=True, **EXACT)
def patch_batch(rows, state, time, data, fg, p, patch):
    """Write the flow patch (:func:`write_flow_patch`) of the envs ``rows`` (int64 (k,)) at their current
    state and time: the numbers :func:`observe_one` writes, for the block pool's second step phase
    (the step kernel ran with a zero-size patch; see ``BatchCore.step``). Threads over rows."""
    for r in prange(rows.shape[0]):
        i = rows[r]
        write_flow_patch(patch[i], state[i, 0], state[i, 1], state[i, 2], state[i, 3], time[i], data, fg, p)


@njit(nogil=True, **EXACT)
def patch_batch_serial(rows, state, time, data, fg, p, patch):
    """:func:`patch_batch` on the calling thread (the single env)."""
    for r in range(rows.shape[0]):
        i = rows[r]
        write_flow_patch(patch[i], state[i, 0], state[i, 1], state[i, 2], state[i, 3], time[i], data, fg, p)


@njit(inline="always", **EXACT)
def _cos_range(a, b):
    """Least and greatest cos over the angle interval [a, b] (rad, a ≤ b)."""
    ca, cb = math.cos(a), math.cos(b)
    lo, hi = min(ca, cb), max(ca, cb)
    two_pi = 2.0 * math.pi
    if two_pi * math.floor(b / two_pi) >= a:  # a multiple of 2π inside: cos = 1
        hi = 1.0
    if two_pi * math.floor((b - math.pi) / two_pi) + math.pi >= a:  # an odd multiple of π: cos = -1
        lo = -1.0
    return lo, hi


@njit(inline="always", **EXACT)
def _product_range(a_lo, a_hi, b_lo, b_hi):
    """Least and greatest x·y for x in [a_lo, a_hi] and y in [b_lo, b_hi]."""
    c0, c1, c2, c3 = a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi
    return min(min(c0, c1), min(c2, c3)), max(max(c0, c1), max(c2, c3))


@njit(inline="always", **EXACT)
def _axis_travel(v_lo, v_hi, e_lo, e_hi, f_lo, f_hi, scale):
    """Displacement range [lo, hi] (h) along one axis over τ ∈ [0, Δt] (``scale`` = widened Δt): air
    speed in [v_lo, v_hi] times a heading component in [e_lo, e_hi], plus a flow in [f_lo, f_hi]."""
    d_lo, d_hi = _product_range(v_lo, v_hi, e_lo, e_hi)
    return scale * min(d_lo + f_lo, 0.0), scale * max(d_hi + f_hi, 0.0)


@njit(**EXACT)
def flight_boxes(state, actions, any_action, p, flow_bound, flow_now, use_flow_now, flow_margin, centre, half):
    """Per UAV, the box (``centre`` ± ``half``, (N, 3) h, written in place) that one step's flow queries
    stay in (see :func:`urbannav_cli.env.core.flight_box`). ``state`` (N, ≥5) [x, y, z, ψ, ϑ];
    ``actions`` (N, 3) (V, Δψ, Δϑ), read unless ``any_action`` (then every action of the action box);
    the flow along each axis within ±``flow_bound`` (3,) (U_inf), or with ``use_flow_now`` within
    ``flow_now`` (N, 3) ± ``flow_margin``. Every interval is widened by one RK4 substep."""
    widen = 1.0 + 1.0 / p[P_SUBSTEPS]
    scale = widen * p[P_DT]
    turn = p[P_TURN_MAX] * widen
    half_pi = 0.5 * math.pi
    for i in range(state.shape[0]):
        psi, theta = state[i, 3], state[i, 4]
        if any_action:
            v_lo, v_hi = -p[P_SPEED_MAX], p[P_SPEED_MAX]
            psi_lo, psi_hi, th_lo, th_hi = psi - turn, psi + turn, theta - turn, theta + turn
        else:
            v_lo = v_hi = actions[i, 0]
            psi_lo, psi_hi = psi + widen * min(actions[i, 1], 0.0), psi + widen * max(actions[i, 1], 0.0)
            th_lo, th_hi = theta + widen * min(actions[i, 2], 0.0), theta + widen * max(actions[i, 2], 0.0)
        cth_lo, cth_hi = _cos_range(th_lo, th_hi)
        cpsi_lo, cpsi_hi = _cos_range(psi_lo, psi_hi)
        sth_lo, sth_hi = _cos_range(th_lo - half_pi, th_hi - half_pi)
        spsi_lo, spsi_hi = _cos_range(psi_lo - half_pi, psi_hi - half_pi)
        ex_lo, ex_hi = _product_range(cth_lo, cth_hi, cpsi_lo, cpsi_hi)  # e = (cos ϑ cos ψ, sin ϑ, cos ϑ sin ψ)
        ez_lo, ez_hi = _product_range(cth_lo, cth_hi, spsi_lo, spsi_hi)
        for a in range(3):
            if use_flow_now:
                f_lo, f_hi = flow_now[i, a] - flow_margin, flow_now[i, a] + flow_margin
            else:
                f_lo, f_hi = -flow_bound[a], flow_bound[a]
            if a == 0:
                lo, hi = _axis_travel(v_lo, v_hi, ex_lo, ex_hi, f_lo, f_hi, scale)
            elif a == 1:
                lo, hi = _axis_travel(v_lo, v_hi, sth_lo, sth_hi, f_lo, f_hi, scale)
            else:
                lo, hi = _axis_travel(v_lo, v_hi, ez_lo, ez_hi, f_lo, f_hi, scale)
            centre[i, a] = state[i, a] + 0.5 * (lo + hi)
            half[i, a] = 0.5 * (hi - lo) + 1e-9


@njit(**EXACT)
def clip_actions(actions, low, high, out):
    """Clip ``actions`` (N, 3) into [low, high] (3,) into ``out``; returns the flat index of the first
    non-finite entry, or -1 when all are finite."""
    for i in range(actions.shape[0]):
        for j in range(actions.shape[1]):
            a = actions[i, j]
            if not math.isfinite(a):
                return i * actions.shape[1] + j
            out[i, j] = min(max(a, low[j]), high[j])
    return -1


@njit(**EXACT)
def main_obs_displaced(obs, state, target, offset, p, rays):
    """Rewrite the flat observation rows (N, D) as sensed from the position ``state[:, :3] + offset``
    (offset (N, 3), h: the position noise of :mod:`urbannav_cli.env.noise`); ``rays`` (N, n_rays) are
    copied in as given. Heading and pitch are the true ones."""
    for i in range(obs.shape[0]):
        write_main_obs(obs[i], state[i, 0] + offset[i, 0], state[i, 1] + offset[i, 1], state[i, 2] + offset[i, 2],
                       state[i, 3], state[i, 4], target[i], p, rays[i])
