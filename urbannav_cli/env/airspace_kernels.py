"""numba kernels of the shared airspace (``env.airspace.n_uavs`` > 1; docs/multi.md): what one UAV's
kernels (:mod:`urbannav_cli.env.kernels`) cannot know, because it depends on the other UAVs.

The env rows are grouped in airspaces of ``n`` consecutive rows (row i is UAV ``i % n`` of airspace
``i // n``). After :func:`~urbannav_cli.env.kernels.step_batch` has flown every UAV one step,
:func:`after_step` (and after a reset :func:`after_reset`), for each UAV still flying in the step:

- **conflict**: in conflict with another flying UAV of its airspace when their closest approach over
  the step, both moving uniformly in time along the straight line from their step-start to their
  step-end position, is below the separation s (so two UAVs cannot pass through each other within one
  step unseen). ``r_conflict`` = ``conflict_penalty`` for every step in conflict; with ``end_mode`` a
  UAV still running (or timing out in this step) ends with outcome CONFLICT, one that reached its
  target, crashed or left the domain in the same step keeps that outcome;
- **rays**: recast with every other flying UAV of its airspace a sphere of radius s at its position
  after the step; the sensor terms r_obs, r_free, r_best, the reward and the episode return are
  recomputed from them;
- **neighbours**: the k nearest other flying UAVs (by distance now; ties by row), each as
  :data:`~urbannav_cli.env.params.NEIGHBOUR_FEATURES` values after the rays: present (1, or 0 for an
  empty slot, all seven 0), relative position (other − own) / ray_max, relative ground velocity
  (other − own) / (2 V_max), each clipped to [-1, 1], world frame.

Every row writes only its own outputs and reads the others' positions, so the result is the same at
any thread count. Lengths in h, velocities in U_inf.
"""

from __future__ import annotations

import math

from numba import njit, prange

from ..common.jit import EXACT
from ..common.vocabulary import Outcome
from . import kernels as K

CONFLICT = int(Outcome.CONFLICT)
NEIGHBOUR_FEATURES = 7  # as env.params.NEIGHBOUR_FEATURES (a plain int here: numba freezes it)
# reward-term columns of the sensors, recomputed with the other UAVs in view (kernels.TERM_NAMES order)
T_OBS, T_FREE, T_BEST = K.T_OBS, K.T_FREE, K.T_BEST


@njit(inline="always", **EXACT)
def ray_sphere(px, py, pz, dx, dy, dz, cx, cy, cz, r):
    """Distance (h) along the unit direction d from p to the sphere of centre c and radius r; 0 inside
    it, 1e30 when the ray misses it or it lies behind."""
    ox, oy, oz = px - cx, py - cy, pz - cz
    c = ox * ox + oy * oy + oz * oz - r * r
    if c <= 0.0:
        return 0.0
    b = ox * dx + oy * dy + oz * dz
    if b >= 0.0:
        return 1e30
    disc = b * b - c
    if disc < 0.0:
        return 1e30
    return -b - math.sqrt(disc)


@njit(inline="always", **EXACT)
def _nearest_sphere(i, lo, hi, active, state, dx, dy, dz, radius, dist):
    """``dist`` shortened to the first sphere of the flying UAVs ``lo`` .. ``hi`` − 1 other than i."""
    px, py, pz = state[i, 0], state[i, 1], state[i, 2]
    for j in range(lo, hi):
        if j != i and active[j]:
            dist = min(dist, ray_sphere(px, py, pz, dx, dy, dz, state[j, 0], state[j, 1], state[j, 2], radius))
    return dist


@njit(inline="always", **EXACT)
def sense_among(i, lo, hi, active, state, buildings, p, elevations, azimuths, radius, rays_out):
    """:func:`urbannav_cli.env.kernels.sense` of UAV i with the other flying UAVs of rows lo .. hi − 1 as
    spheres of ``radius``: the same fan, distances and choice of the best direction."""
    px, py, pz, psi, theta = state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4]
    ray_max = p[K.P_RAY_MAX]
    d_min = ray_max
    na = azimuths.shape[0]
    choice = (False, 1e30, -1.0, 0.0, 0.0)  # any_free, best_cost, best_len, best_dpsi, best_dth, as sense starts
    for r in range(rays_out.shape[0]):  # elevation-major
        el, az = elevations[r // na], azimuths[r % na]
        ex, ey, ez = K.heading_vector(psi + az, theta + el)
        dist = _nearest_sphere(i, lo, hi, active, state, ex, ey, ez, radius,
                               K.ray_distance(px, py, pz, ex, ey, ez, buildings, p))
        rays_out[r] = dist / ray_max
        d_min = min(d_min, dist)
        choice = K.pick_direction(dist, ray_max, az, el, choice[0], choice[1], choice[2], choice[3], choice[4])
    best_dpsi, best_dth = choice[3], choice[4]
    ex, ey, ez = K.heading_vector(psi, theta)
    forward = _nearest_sphere(i, lo, hi, active, state, ex, ey, ez, radius,
                              K.ray_distance(px, py, pz, ex, ey, ez, buildings, p))
    return d_min, forward >= ray_max, best_dpsi, best_dth


@njit(inline="always", **EXACT)
def _closest_approach(i, j, pos0, state):
    """Least distance (h) between UAVs i and j over the step, both moving uniformly in time from their
    step-start positions ``pos0`` to their positions now."""
    r0x, r0y, r0z = pos0[j, 0] - pos0[i, 0], pos0[j, 1] - pos0[i, 1], pos0[j, 2] - pos0[i, 2]
    dx = state[j, 0] - state[i, 0] - r0x
    dy = state[j, 1] - state[i, 1] - r0y
    dz = state[j, 2] - state[i, 2] - r0z
    dd = dx * dx + dy * dy + dz * dz
    tau = 0.0 if dd == 0.0 else min(max(-(r0x * dx + r0y * dy + r0z * dz) / dd, 0.0), 1.0)
    cx, cy, cz = r0x + tau * dx, r0y + tau * dy, r0z + tau * dz
    return math.sqrt(cx * cx + cy * cy + cz * cz)


@njit(inline="always", **EXACT)
def write_neighbours(i, lo, hi, active, state, ground_velocity, p, k, obs_row, first):
    """The k nearest other flying UAVs of rows lo .. hi − 1 into ``obs_row[first:first + 7 k]``."""
    ray_max = p[K.P_RAY_MAX]
    v_scale = 2.0 * p[K.P_SPEED_MAX]
    last_d = -1.0
    last_j = -1
    for m in range(k):
        # the next nearest after (last_d, last_j) in (distance, row) order: O(k n), n small
        best_d = 1e300
        best_j = -1
        for j in range(lo, hi):
            if j == i or not active[j]:
                continue
            rx, ry, rz = state[j, 0] - state[i, 0], state[j, 1] - state[i, 1], state[j, 2] - state[i, 2]
            d = math.sqrt(rx * rx + ry * ry + rz * rz)
            after_last = d > last_d or (d == last_d and j > last_j)
            if after_last and (d < best_d or (d == best_d and j < best_j)):
                best_d, best_j = d, j
        at = first + NEIGHBOUR_FEATURES * m
        if best_j < 0:
            for f in range(NEIGHBOUR_FEATURES):
                obs_row[at + f] = 0.0
            continue
        obs_row[at] = 1.0
        for c in range(3):
            rel = (state[best_j, c] - state[i, c]) / ray_max
            obs_row[at + 1 + c] = min(max(rel, -1.0), 1.0)
            vel = (ground_velocity[best_j, c] - ground_velocity[i, c]) / v_scale
            obs_row[at + 4 + c] = min(max(vel, -1.0), 1.0)
        last_d, last_j = best_d, best_j


@njit(inline="always", **EXACT)
def _others_in_reach(i, lo, hi, active, state, reach):
    """Whether a flying UAV of rows lo .. hi − 1 other than i has its centre within ``reach`` (h) of i."""
    for j in range(lo, hi):
        if j != i and active[j]:
            rx, ry, rz = state[j, 0] - state[i, 0], state[j, 1] - state[i, 1], state[j, 2] - state[i, 2]
            if math.sqrt(rx * rx + ry * ry + rz * rz) <= reach:
                return True
    return False


@njit(inline="always", **EXACT)
def _observe_row(i, n, active, state, ground_velocity, buildings, p, elevations, azimuths, radius, k, rays, obs):
    """Rays with the other UAVs in view and the neighbour features of row i. Returns (sensed, and
    sense's summary): when no other flying UAV's centre is within ray_max + radius, no ray can meet
    its sphere before ray_max, so the fan the step (or reset) kernel cast is already the answer, bit
    for bit: its rays and observation stay, and ``sensed`` is False (the summary is then unset)."""
    lo = (i // n) * n
    hi = lo + n
    n_rays = rays.shape[1]
    if k > 0:
        write_neighbours(i, lo, hi, active, state, ground_velocity, p, k, obs[i], K.N_PROPRIO + n_rays)
    if not _others_in_reach(i, lo, hi, active, state, p[K.P_RAY_MAX] + radius):
        return False, 0.0, False, 0.0, 0.0
    d_min, free, bpsi, bth = sense_among(i, lo, hi, active, state, buildings, p, elevations, azimuths, radius,
                                         rays[i])
    for r in range(n_rays):
        obs[i, K.N_PROPRIO + r] = rays[i, r]
    return True, d_min, free, bpsi, bth


@njit(**EXACT)
def _step_row(i, n, active, pos0, state, ground_velocity, buildings, p, elevations, azimuths, separation, k,
              end_mode, penalty, rays, obs, terms, reward, outcome, ep_return0, ep_totals, conflict, r_conflict,
              conflicts):
    if not active[i]:
        conflict[i] = False
        r_conflict[i] = 0.0
        return
    lo = (i // n) * n
    hit = False
    for j in range(lo, lo + n):
        if j != i and active[j] and _closest_approach(i, j, pos0, state) < separation:
            hit = True
    sensed, d_min, free, bpsi, bth = _observe_row(i, n, active, state, ground_velocity, buildings, p, elevations,
                                                  azimuths, separation, k, rays, obs)
    if sensed:  # else the step kernel's sensor terms stand: its fan saw what this one would
        terms[i, T_OBS] = -p[K.P_XI] * math.exp(-p[K.P_BETA] * d_min)
        terms[i, T_FREE] = p[K.P_R_FREE] if free else 0.0
        terms[i, T_BEST] = 0.0 if free else -p[K.P_BEST_COEF] * (abs(bpsi) + abs(bth))
    conflict[i] = hit
    r_conflict[i] = penalty if hit else 0.0
    if hit:
        conflicts[i] += 1
        if end_mode and (outcome[i] == K.RUNNING or outcome[i] == K.TIMEOUT):
            outcome[i] = CONFLICT
    total = 0.0
    for c in range(terms.shape[1]):
        total += terms[i, c]
    total += r_conflict[i]
    reward[i] = total
    ep_totals[i, 0] = ep_return0[i] + total


@njit(parallel=True, nogil=True, **EXACT)
def after_step(n, active, pos0, state, ground_velocity, buildings, p, elevations, azimuths, separation, k,
               end_mode, penalty, rays, obs, terms, reward, outcome, ep_return0, ep_totals, conflict, r_conflict,
               conflicts):
    """The airspace part of one step (module docstring), in place, for the rows flown in it (``active``
    (N,) as it was at the step's start). ``n`` UAVs per airspace; ``pos0`` (N, 3) the positions at
    the step's start; state (N, 5), ground_velocity (N, 3), rays (N, R), obs (N, D) float32, terms
    (N, 8), reward (N,), outcome (N,) int64 as the step kernel left them; ``ep_return0`` (N,) the
    episode returns before the step (``ep_totals[:, 0]`` is rewritten from it); outputs conflict (N,)
    bool, r_conflict (N,), conflicts (N,) int64 (steps in conflict so far). Threads over rows."""
    for i in prange(state.shape[0]):
        _step_row(i, n, active, pos0, state, ground_velocity, buildings, p, elevations, azimuths, separation, k,
                  end_mode, penalty, rays, obs, terms, reward, outcome, ep_return0, ep_totals, conflict, r_conflict,
                  conflicts)


@njit(nogil=True, **EXACT)
def after_step_serial(n, active, pos0, state, ground_velocity, buildings, p, elevations, azimuths, separation, k,
                      end_mode, penalty, rays, obs, terms, reward, outcome, ep_return0, ep_totals, conflict,
                      r_conflict, conflicts):
    """:func:`after_step` on the calling thread."""
    for i in range(state.shape[0]):
        _step_row(i, n, active, pos0, state, ground_velocity, buildings, p, elevations, azimuths, separation, k,
                  end_mode, penalty, rays, obs, terms, reward, outcome, ep_return0, ep_totals, conflict, r_conflict,
                  conflicts)


@njit(nogil=True, **EXACT)
def after_reset(rows, n, active, state, ground_velocity, buildings, p, elevations, azimuths, separation, k, rays,
                obs, conflict, r_conflict, conflicts):
    """The first observation of the rows ``rows`` (int64, whole airspaces, just reset by
    :func:`~urbannav_cli.env.kernels.reset_batch`) with the other UAVs in view; their conflict
    outputs and counts 0."""
    for r in range(rows.shape[0]):
        i = rows[r]
        _observe_row(i, n, active, state, ground_velocity, buildings, p, elevations, azimuths, separation, k,
                     rays, obs)
        conflict[i] = False
        r_conflict[i] = 0.0
        conflicts[i] = 0
