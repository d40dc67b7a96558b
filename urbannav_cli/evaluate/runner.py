"""Run all evaluation pairs at once in the batched env and tabulate every episode.

``run_episodes(cfg, flow, pairs, controller)`` → ``(table, trajectories)``:

- ``table``: dict of (N,) arrays, one entry per column of :data:`COLUMNS` (pair id, outcome, steps,
  energy, path length, return, the sum of every reward term, ...).
- ``trajectories``: positions (k, max_steps + 1, 3) of the first ``n_trajectories`` episodes and the
  wind speed |u| (U_inf) the UAV met at each (k, max_steps + 1), NaN-padded, plus a streamwise-velocity
  slice for the report's pictures.

In a shared airspace (``cfg["env"]["airspace"]["n_uavs"]`` = N > 1, pairs in airspaces of N
consecutive rows) the table adds the ``conflict`` flag and ``conflicts`` (steps in conflict), and
what a UAV did near the others (:data:`AIRSPACE_COLUMNS`, :func:`near_others`): ``closest`` (h), its
smallest distance at a step's end to another UAV flown in that step (inf: never another);
``near_steps``, the steps ending within :data:`NEAR_SEPARATIONS` separations of another; and
``thrust_near``, its mean commanded V over those steps (U_inf; NaN: none). The trajectories add
``conflict`` (k, max_steps + 1) bool, the steps ending in conflict.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..common.vocabulary import AIRSPACE_OUTCOMES, AIRSPACE_RATE_COLUMNS, ENDED_OUTCOMES, OUTCOME_NAMES, RATE_COLUMNS
from ..env import kernels as K
from ..env.vector_env import UrbanFlowNavVec

COLUMNS = ("pair_id", "outcome", *RATE_COLUMNS, "steps", "energy", "path_length", "return", *K.TERM_NAMES,
           "d_target_final", "start_snapshot", "thrust", "action_change",
           "start_x", "start_y", "start_z", "target_x", "target_y", "target_z")
# The table of a shared airspace: the conflict flag after the other rates, the steps in conflict after it.
AIRSPACE_COLUMNS = ("pair_id", "outcome", *AIRSPACE_RATE_COLUMNS, "conflicts",
                    *COLUMNS[COLUMNS.index(RATE_COLUMNS[-1]) + 1:], "closest", "near_steps", "thrust_near")
NEAR_SEPARATIONS = 2.0  # "near" another UAV: within this many env.airspace.separation of it at a step's end
# thrust: mean commanded V over the episode's steps (U_inf); action_change: mean over its steps t >= 1 of
# the mean over (V, Δψ, Δϑ) of |a_t − a_{t−1}| / (its bound) (0: constant control; NaN for a 1-step episode)


def run_episodes(cfg: dict, flow, pairs: dict, controller, obs_mode: str = "flat", n_trajectories: int = 8,
                 on_step=None, sensor_noise=None, flow_input: str | None = None) -> tuple[dict, dict]:
    """Play one episode per pair (start, target, snapshot, heading arrays of ``pairs``) with
    ``controller``; ``on_step(n_running)`` after each env step (progress bars); ``sensor_noise``: an
    :class:`urbannav_cli.env.noise.SensorNoise` on the observations (None: exact). ``flow_input``: what
    a flow-aware policy's flow inputs hold (``agents.flow_gtrxl.flow_input`` of its checkpoint):
    the env builds the onboard history; zero/shuffle wrap the env (shuffle seeded by ``evaluate.seed``);
    None or ``simulated``: the env's simulated flow inputs (every controller without a policy)."""
    n = len(pairs["start"])
    n_uavs = int(cfg["env"]["airspace"]["n_uavs"])
    shared = n_uavs > 1
    near_radius = NEAR_SEPARATIONS * float(cfg["env"]["airspace"]["separation"])
    closest, near_steps, thrust_near = np.full(n, np.inf), np.zeros(n, np.int64), np.zeros(n)
    if flow_input in (None, "simulated"):
        venv = UrbanFlowNavVec(n, cfg=cfg, flow=flow, split="test", obs_mode=obs_mode, autoreset=False,
                               sensor_noise=sensor_noise)
    else:  # numpy only, but under the agents package (whose __init__ imports torch): imported when needed
        from ..agents.flow_input import apply_flow_input, env_flow_obs

        venv = UrbanFlowNavVec(n, cfg=cfg, flow=flow, split="test", obs_mode=obs_mode, autoreset=False,
                               flow_obs=env_flow_obs(flow_input), sensor_noise=sensor_noise)
        venv = apply_flow_input(venv, flow_input, int(cfg["evaluate"]["seed"]))
    bound = np.asarray(venv.single_action_space.high, np.float64)  # (V_max, Δψ_max, Δϑ_max)
    thrust_sum, change_sum, previous = np.zeros(n), np.zeros(n), None
    obs, _ = venv.reset(seed=0, options={k: pairs[k] for k in ("start", "target", "snapshot", "heading")})
    max_steps = int(cfg["env"]["max_steps"])
    k = min(int(n_trajectories), n)
    positions = np.full((k, max_steps + 1, 3), np.nan)
    positions[:, 0] = pairs["start"][:k]
    wind = np.full((k, max_steps + 1), np.nan)  # |u_flow| (U_inf) at each saved position
    wind[:, 0] = np.linalg.norm(venv.batch.flow_now[:k], axis=1)
    conflict = np.zeros((k, max_steps + 1), bool)  # the steps ending in conflict (a shared airspace)
    term_sums = np.zeros((n, K.N_TERMS))
    last = {"d_target": np.linalg.norm(pairs["target"] - pairs["start"], axis=1)}
    controller.start(venv)
    for step in range(max_steps):
        actions = controller.act(venv, obs, step)
        obs, _, _, _, info = venv.step(actions)
        active = info["active"]
        applied = np.clip(np.asarray(actions, np.float64), -bound, bound)
        thrust_sum[active] += applied[active, 0]
        if previous is not None:
            change_sum[active] += np.mean(np.abs(applied[active] - previous[active]) / bound, axis=1)
        previous = applied
        for t, name in enumerate(K.TERM_NAMES):
            term_sums[active, t] += info[name][active]
        last["d_target"] = np.where(active, info["d_target"], last["d_target"])
        rows = np.flatnonzero(active[:k])
        positions[rows, step + 1] = venv.batch.state[rows, :3]
        wind[rows, step + 1] = np.linalg.norm(venv.batch.flow_now[rows], axis=1)
        if shared:
            conflict[rows, step + 1] = info["conflict"][rows]
            nearest = near_others(venv.batch.state[:, :3], active, n_uavs)
            closest = np.minimum(closest, nearest)
            near = nearest < near_radius
            near_steps += near
            thrust_near[near] += applied[near, 0]
        running = int(venv.batch.active.sum())
        if on_step is not None:
            on_step(running)
        if running == 0:
            break
    totals = venv.batch.episode_totals()
    outcome = totals["outcome"]
    table = {
        "pair_id": np.arange(n), "outcome": np.array([OUTCOME_NAMES[c] for c in outcome]),
        **{o.word: (outcome == int(o)).astype(int) for o in ENDED_OUTCOMES + (AIRSPACE_OUTCOMES if shared else ())},
        "steps": totals["l"], "energy": totals["energy"], "path_length": totals["path_length"],
        "return": totals["r"], **{name: term_sums[:, t] for t, name in enumerate(K.TERM_NAMES)},
        "d_target_final": last["d_target"], "start_snapshot": np.asarray(pairs["snapshot"]),
        "thrust": thrust_sum / np.maximum(totals["l"], 1),
        "action_change": np.where(totals["l"] > 1, change_sum / np.maximum(totals["l"] - 1, 1), np.nan),
        **{f"{key}_{axis}": np.asarray(pairs[key], np.float64)[:, a] for key in ("start", "target")
           for a, axis in enumerate("xyz")},
    }
    trajectories = {"positions": positions, "wind_speed": wind, "start": pairs["start"][:k], "target": pairs["target"][:k],
                    "outcome": outcome[:k], "steps": totals["l"][:k], **streamwise_slice(flow, int(pairs["snapshot"][0]))}
    if shared:
        table["conflicts"] = totals["conflicts"]
        table["closest"], table["near_steps"] = closest, near_steps
        table["thrust_near"] = np.where(near_steps > 0, thrust_near / np.maximum(near_steps, 1), np.nan)
        trajectories["conflict"] = conflict
    return table, trajectories


def near_others(positions: np.ndarray, flown: np.ndarray, n_uavs: int) -> np.ndarray:
    """(M,) distance (h) from each UAV flown in the step to the nearest other UAV of its airspace flown
    in it, at the step's end; inf for a UAV not flown or with no other flown. ``positions`` (M, 3) in
    h, ``flown`` (M,) bool, rows in airspaces of ``n_uavs`` consecutive rows (M = A · n_uavs)."""
    pos = np.asarray(positions, np.float64).reshape(-1, n_uavs, 3)
    mask = np.asarray(flown, bool).reshape(-1, n_uavs)
    d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)  # (A, N, N)
    pair = mask[:, :, None] & mask[:, None, :] & ~np.eye(n_uavs, dtype=bool)[None]
    return np.where(pair, d, np.inf).min(axis=2).reshape(-1)


def streamwise_slice(flow, snapshot: int) -> dict:
    """u (nx, ny) on the grid plane nearest z = 0 of ``snapshot`` (for the trajectory pictures)."""
    i = int(np.clip(snapshot - flow.first_snapshot, 0, flow.n_times - 1))
    k = int(np.clip(np.rint(-flow.origin[2] / flow.spacing[2]), 0, flow.data.shape[3] - 1))
    return {"slice_u": np.asarray(flow.data[i, :, :, k, 0], np.float32), "slice_z": flow.origin[2] + k * flow.spacing[2],
            "grid_origin": np.asarray(flow.origin, np.float64), "grid_spacing": np.asarray(flow.spacing, np.float64),
            "slice_snapshot": snapshot}


def write_table(path: Path, table: dict, columns: tuple[str, ...] = COLUMNS) -> None:
    """CSV with a header of ``columns`` (:data:`COLUMNS`, the episodes of UAVs alone), one row per
    episode (floats with 6 significant digits)."""
    n = len(table["pair_id"])
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for i in range(n):
            row = []
            for col in columns:
                v = table[col][i]
                row.append(f"{v:.6g}" if isinstance(v, (float, np.floating)) else v)
            writer.writerow(row)


def trajectories_path(table_path: Path) -> Path:
    """``eval/lstm_s0.csv`` → ``eval/lstm_s0_trajectories.npz``."""
    return table_path.with_name(table_path.stem + "_trajectories.npz")
