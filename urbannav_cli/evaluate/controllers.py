"""Controllers that :func:`urbannav_cli.evaluate.runner.run_episodes` drives, one per method.

A controller has ``start(venv)`` (called once after the reset) and
``act(venv, obs, step) -> actions (N, 3)`` in env units (V, Δψ, Δϑ). All are deterministic.

- :class:`PolicyController`: a trained agent (distribution mean).
- :class:`StraightController`: point at the target at full thrust, ignoring flow and buildings.
- :class:`OpenLoopController`: replay a fixed action table (the Zermelo plans).
- :class:`RecedingHorizonController`: re-plan Zermelo every k steps on the current snapshot (in a
  shared airspace optionally around the other UAVs' present positions, :func:`neighbour_boxes`).
"""

from __future__ import annotations

import math

import numpy as np

from ..env import kernels as K
from ..zermelo.blas import single_threaded_blas
from ..zermelo.planner import ZermeloProblem, frozen_model, plan_many
from ..zermelo.plans import snapshot_grid


def uav_state(venv) -> tuple[np.ndarray, np.ndarray]:
    """(state (N, 5) = x, y, z, ψ, ϑ; flow time (N,)) of the vector env's UAVs (copies)."""
    core = venv.batch  # the batched state arrays of UrbanFlowNavVec (public, read-only use)
    return core.state.copy(), core.time.copy()


def current_snapshot(flow, time: np.ndarray) -> np.ndarray:
    """Global index of the snapshot nearest to flow time ``time`` (N,), within the flow's split."""
    i = np.rint((np.asarray(time) - flow.t0) / flow.dt).astype(np.int64)
    return int(flow.first_snapshot) + np.clip(i, 0, flow.n_times - 1)


def neighbour_boxes(position: np.ndarray, flying: np.ndarray, rows: np.ndarray, n_uavs: int,
                    separation: float) -> tuple[list[np.ndarray], int]:
    """The obstacles each UAV of ``rows`` re-plans around in a shared airspace (docs/multi.md).

    ``position`` (M, 3) in h: every row's present position; ``flying`` (M,) bool: the rows still
    flying; rows ``a n_uavs`` … ``a n_uavs + n_uavs − 1`` are airspace a. For row i, one
    axis-aligned cube (3, 2) ``[[x − s, x + s], [y − s, y + s], [z − s, z + s]]`` (s =
    ``separation`` in h) per other flying UAV of its airspace, centred at that UAV's position: it
    holds the sphere of radius s of a conflict. A cube that holds row i's own position (closed:
    Chebyshev distance ≤ s, which the planner's replay would count as a crash at the start) is left
    out of that row's plan. Returns (one array (k_i, 3, 2) per row of ``rows``, the cubes left out)."""
    position = np.asarray(position, np.float64)
    out, left_out = [], 0
    for i in rows:
        first = int(i) - int(i) % n_uavs
        others = [j for j in range(first, first + n_uavs) if j != i and flying[j]]
        centres = position[others].reshape(-1, 3)
        inside = np.abs(centres - position[i]).max(axis=1) <= separation
        left_out += int(inside.sum())
        kept = centres[~inside]
        out.append(np.stack([kept - separation, kept + separation], axis=-1))
    return out, left_out


class PolicyController:
    def __init__(self, policy):
        self.policy = policy
        self.state = None

    def start(self, venv) -> None:
        self.state = self.policy.initial_state(venv.num_envs)

    def act(self, venv, obs, step: int) -> np.ndarray:
        episode_start = np.full(venv.num_envs, step == 0)
        actions, self.state = self.policy.act(obs, self.state, episode_start)
        return actions


class StraightController:
    """Full thrust; turn (at most turn_max per step) to face the target, from the observation's
    relative yaw (slot 2, ×π) and relative pitch (slot 3, ×π)."""

    def __init__(self, speed_max: float, turn_max: float):
        self.speed_max, self.turn_max = float(speed_max), float(turn_max)

    def start(self, venv) -> None:
        pass

    def act(self, venv, obs, step: int) -> np.ndarray:
        main = obs["main_obs"] if isinstance(obs, dict) else obs
        actions = np.empty((main.shape[0], 3))
        actions[:, 0] = self.speed_max
        actions[:, 1] = np.clip(main[:, 2] * math.pi, -self.turn_max, self.turn_max)
        actions[:, 2] = np.clip(main[:, 3] * math.pi, -self.turn_max, self.turn_max)
        return actions


class OpenLoopController:
    """Replays ``actions`` (N, max_steps, 3): env i takes row ``actions[i, step]``."""

    def __init__(self, actions: np.ndarray):
        self.actions = np.asarray(actions, np.float64)

    def start(self, venv) -> None:
        pass

    def act(self, venv, obs, step: int) -> np.ndarray:
        return self.actions[:, min(step, self.actions.shape[1] - 1)]


class RecedingHorizonController:
    """Zermelo in closed loop: every ``replan_every`` steps each running UAV re-plans from its
    current state on the current (frozen) snapshot, warm-started from its previous plan shifted by
    the time flown since (:meth:`ZermeloProblem.shift`), with one cold start added when the warm
    one ends infeasible in that snapshot; between re-plans it replays the plan.

    ``avoid`` = (n_uavs, separation): the env rows are airspaces of ``n_uavs`` consecutive UAVs, and
    each re-plan also keeps out of the cubes of half-width ``separation`` (h) at the present positions
    of the other flying UAVs of its airspace (:func:`neighbour_boxes`; ``cubes_left_out`` counts the
    cubes left out because the UAV was inside them). None: the buildings only."""

    def __init__(self, problem: ZermeloProblem, flow, initial_params: np.ndarray, replan_every: int,
                 threads: int = 2, on_replan=None, avoid: tuple[int, float] | None = None):
        self.problem, self.flow = problem, flow
        self.avoid = avoid
        self.cubes_left_out = 0
        self.params = np.array(initial_params, np.float64)
        self.replan_every = max(1, int(replan_every))
        self.threads = threads
        self.on_replan = on_replan  # called with the number of plans solved in a re-plan round
        self.plan_step = np.zeros(len(self.params), np.int64)  # step at which the current plan began
        self.actions = np.zeros((len(self.params), problem.max_steps, 3))
        self.n_replans = 0
        self.replan_seconds = 0.0

    def start(self, venv) -> None:
        for i in range(len(self.params)):
            self.actions[i] = self.problem.actions(self.params[i])

    def _replan(self, venv, rows: np.ndarray, step: int) -> None:
        state, time = uav_state(venv)
        snaps = current_snapshot(self.flow, time[rows])
        models = {int(s): frozen_model(snapshot_grid(self.flow, s), self.flow.origin, self.flow.spacing)
                  for s in np.unique(snaps)}
        elapsed = (step - self.plan_step[rows]) * self.problem.dt
        warm = np.array([self.problem.shift(self.params[i], e) for i, e in zip(rows, elapsed)])
        obstacles = None
        if self.avoid is not None:
            flying = venv.batch.active & (venv.batch.outcome == K.RUNNING)
            obstacles, left_out = neighbour_boxes(state[:, :3], flying, rows, *self.avoid)
            self.cubes_left_out += left_out
        # warm start first; only when it ends infeasible, one cold start; every start gets the warm budget
        with single_threaded_blas():
            results = plan_many(self.problem, [models[int(s)] for s in snaps], state[rows], venv.batch.target[rows],
                                warm=warm, threads=self.threads, n_starts=1,
                                max_iterations=self.problem.warm_iterations, obstacles=obstacles)
        for i, res in zip(rows, results):
            self.params[i] = res.params
            self.actions[i] = self.problem.actions(res.params)
            self.plan_step[i] = step
            self.replan_seconds += res.seconds
        self.n_replans += len(rows)
        if self.on_replan is not None:
            self.on_replan(len(rows))

    def act(self, venv, obs, step: int) -> np.ndarray:
        if step % self.replan_every == 0:
            rows = np.flatnonzero(venv.batch.active & (venv.batch.outcome == K.RUNNING))
            if rows.size:
                self._replan(venv, rows, step)
        offset = np.clip(step - self.plan_step, 0, self.actions.shape[1] - 1)
        return self.actions[np.arange(len(offset)), offset]
