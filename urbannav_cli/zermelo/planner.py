"""Zermelo's optimal navigation: B-spline controls, SLSQP on the compiled cost of :mod:`.rollout`.

Public API::

    problem = ZermeloProblem.from_config(cfg)
    model = frozen_model(snapshot_grid, flow.origin, flow.spacing)      # or unsteady_model(flow, t_start)
    result = problem.solve(model, state0, target)                       # one plan, multi-start
    result = problem.solve(model, ..., warm=problem.shift(result.params, t))   # receding horizon
    actions = problem.actions(result.params)                            # (max_steps, 3) env actions
    results = plan_many(problem, models, states, targets, threads=2)
    results = plan_many(problem, models, states, targets, obstacles=boxes)  # + boxes[i] (k_i, 3, 2) for row i

``state0`` is (x, y, z, ψ, ϑ) in h and rad; ``target`` (3,) in h; ``snapshot_grid`` one frozen
snapshot (nx, ny, nz, 3) float32 of a :class:`~urbannav_cli.flow.dense.DenseFlow`. The gradient of
J is exact (forward mode through the compiled rollout, :func:`.rollout.rollout`), so SLSQP's
convergence test is meaningful; every result says whether it converged and whether it is feasible
in its own model (replayed open loop there, it reaches the target without hitting anything).
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize

from . import rollout as ro
from .blas import single_threaded_blas


@dataclass
class PlanResult:
    params: np.ndarray  # (3 n_cp + 1,) normalised decision vector (see rollout module docstring)
    cost: float  # J in the planning model
    iterations: int  # SLSQP iterations of the kept solution
    converged: bool  # SLSQP reported success (KKT conditions within ftol) for the kept solution
    seconds: float  # wall time of this solve (all starts)
    feasible: bool = False  # replayed open loop in its own model it reaches the target, hitting nothing
    start: int = -1  # which start the kept solution came from (index into START_NAMES; -1: none)
    starts_run: int = 0  # starts optimised


START_NAMES = ("warm", "straight", "over", "left", "right", "under")  # see ZermeloProblem.guesses


class Model(NamedTuple):
    """The flow a plan is made in: ``data`` (nt, nx, ny, nz, 3) float32, snapshot m at flow time
    ``t0 + m * dts``, the plan starting at flow time ``t_start`` (h/U_inf). nt == 1: one frozen
    snapshot (t0, dts, t_start unused); nt > 1: the time-varying flow, cubic in time as the env."""

    data: np.ndarray
    origin: np.ndarray
    spacing: np.ndarray
    t_start: float = 0.0
    t0: float = 0.0
    dts: float = 1.0


def frozen_model(grid: np.ndarray, origin, spacing) -> Model:
    """Model of one frozen snapshot ``grid`` (nx, ny, nz, 3)."""
    return Model(np.ascontiguousarray(grid, np.float32)[None], np.ascontiguousarray(origin, np.float64),
                 np.ascontiguousarray(spacing, np.float64))


def unsteady_model(flow, t_start: float) -> Model:
    """Model of the time-varying ``flow`` (a DenseFlow) from flow time ``t_start`` (clairvoyant)."""
    return Model(np.ascontiguousarray(flow.data, np.float32), np.ascontiguousarray(flow.origin, np.float64),
                 np.ascontiguousarray(flow.spacing, np.float64), float(t_start), float(flow.t0), float(flow.dt))


@dataclass
class ZermeloProblem:
    """Constants of the optimal-control problem, shared by every pair (built from the config)."""

    knots: np.ndarray  # (n_cp + 4,)
    weights: np.ndarray  # (N_WEIGHTS,) see rollout.W_*
    buildings: np.ndarray  # (n_b, 3, 2)
    lower: np.ndarray  # (3,) domain corner
    upper: np.ndarray  # (3,)
    max_steps: int
    max_iterations: int
    warm_iterations: int
    ftol: float
    n_starts: int  # cold starts optimised per plan (best initial cost first)
    fallback_starts: int  # cold starts tried in all when none of the first n_starts ends feasible
    target_radius: float

    @classmethod
    def from_config(cls, cfg: dict) -> "ZermeloProblem":
        z, env, dom = cfg["zermelo"], cfg["env"], cfg["domain"]
        n_cp = int(z["n_control_points"])
        weights = np.zeros(ro.N_WEIGHTS)
        weights[[ro.W_YAW, ro.W_PITCH, ro.W_THRUST]] = z["control_weights"]
        weights[ro.W_ALPHA] = z["obstacle_alpha"]
        weights[ro.W_BETA] = z["obstacle_beta"]
        weights[ro.W_KAPPA] = z["kappa"]
        weights[ro.W_COLLISION] = z["collision_weight"]
        weights[ro.W_MARGIN] = z["collision_margin"]
        weights[ro.W_DT] = env["dt"]
        weights[ro.W_SUBSTEPS] = z["substeps"]
        weights[ro.W_T_MAX] = env["max_steps"] * env["dt"]
        weights[ro.W_TURN_MAX] = env["turn_max"]
        weights[ro.W_PITCH_MAX] = env["pitch_max"]
        weights[ro.W_SPEED_MAX] = env["speed_max"]
        weights[ro.W_TIME] = 1.0
        return cls(
            knots=ro.clamped_knots(n_cp),
            weights=weights,
            buildings=np.asarray(dom["buildings"], np.float64).reshape(-1, 3, 2),
            lower=np.array([dom["x"][0], dom["y"][0], dom["z"][0]], np.float64),
            upper=np.array([dom["x"][1], dom["y"][1], dom["z"][1]], np.float64),
            max_steps=int(env["max_steps"]),
            max_iterations=int(z["max_iterations"]),
            warm_iterations=int(z["warm_iterations"]),
            ftol=float(z["ftol"]),
            n_starts=int(z["starts"]),
            fallback_starts=int(z["fallback_starts"]),
            target_radius=float(env["target_radius"]),
        )

    def with_obstacles(self, boxes: np.ndarray) -> "ZermeloProblem":
        """This problem with the axis-aligned boxes ``boxes`` (k, 3, 2) in h ([[x0, x1], [y0, y1], [z0, z1]]
        each) added after the buildings: the cost, its penalty and the feasibility replay treat them as
        buildings. ``self`` itself when ``boxes`` is empty (k = 0)."""
        boxes = np.asarray(boxes, np.float64).reshape(-1, 3, 2)
        if not len(boxes):
            return self
        return dataclasses.replace(self, buildings=np.ascontiguousarray(np.concatenate([self.buildings, boxes])))

    # ---- decision vector ---------------------------------------------------------------------
    @property
    def n_cp(self) -> int:
        return self.knots.shape[0] - 4

    @property
    def n_params(self) -> int:
        return 3 * self.n_cp + 1

    @property
    def t_max(self) -> float:
        return float(self.weights[ro.W_T_MAX])

    @property
    def dt(self) -> float:
        return float(self.weights[ro.W_DT])

    def bounds(self) -> list[tuple[float, float]]:
        """Control points in [-1, 1] (control bounds), T_f / T_max in [one step, 1]."""
        return [(-1.0, 1.0)] * (3 * self.n_cp) + [(self.dt / self.t_max, 1.0)]

    def basis_matrix(self, s: np.ndarray) -> np.ndarray:
        """B-spline basis values (len(s), n_cp) at normalised times ``s``."""
        eye = np.eye(self.n_cp)
        return np.array([[ro.bspline_value(eye[j], self.knots, float(si)) for j in range(self.n_cp)] for si in s])

    def guesses(self, state0: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The cold starts (len(START_NAMES) - 1, n_params), in the order of ``START_NAMES[1:]``:
        the straight line to the target, over B1 (climbing, levelling off later), around it on
        either side (a yaw offset taken back later), and under (a dive, for targets below).
        All at full thrust, T_f from the straight-line distance at full thrust."""
        n = self.n_cp
        delta = target - state0[:3]
        distance = float(np.linalg.norm(delta))
        psi_goal = np.arctan2(delta[2], delta[0])
        theta_goal0 = np.arctan2(delta[1], np.hypot(delta[0], delta[2]))
        turn_max = float(self.weights[ro.W_TURN_MAX])
        out = []
        for yaw_off, climb in ((0.0, 0.0), (0.0, 0.6), (0.7, 0.0), (-0.7, 0.0), (0.0, -0.25)):
            p = np.zeros(self.n_params)
            dpsi = np.angle(np.exp(1j * (psi_goal + yaw_off - state0[3])))
            dtheta = theta_goal0 + climb - state0[4]
            # a B-spline whose first two control points hold the turn spreads it over ~2 steps
            steps_turn = max(1, int(np.ceil(max(abs(dpsi), abs(dtheta)) / turn_max)))
            p[0:2] = np.clip(dpsi / (steps_turn * turn_max), -1, 1)
            p[n:n + 2] = np.clip(dtheta / (steps_turn * turn_max), -1, 1)
            p[3:5] = np.clip(-yaw_off / turn_max, -1, 1) * 0.5  # turn back / level off later
            p[n + 3:n + 5] = np.clip(-climb / turn_max, -1, 1) * 0.5
            p[2 * n:3 * n] = 1.0
            detour = 1.0 + 0.5 * (abs(yaw_off) + abs(climb))
            t_final = detour * distance / self.weights[ro.W_SPEED_MAX]
            p[3 * n] = np.clip(t_final / self.t_max, self.dt / self.t_max, 1.0)
            out.append(p)
        return np.array(out)

    # ---- the model -----------------------------------------------------------------------------
    def cost(self, params, model: Model, state0, target) -> float:
        """J of plan ``params`` in ``model`` from ``state0`` (5,) to ``target`` (3,)."""
        return self.cost_and_gradient(params, model, state0, target, None)[0]

    def cost_and_gradient(self, params, model: Model, state0, target, grad: np.ndarray | None):
        """(J, grad): the exact gradient (forward mode, :func:`rollout.rollout`) into ``grad`` when given."""
        path = np.empty((self.max_steps + 1, 3))
        want = grad is not None
        g = grad if want else np.empty(self.n_params)
        j = ro.rollout(np.ascontiguousarray(params, np.float64), self.knots, np.ascontiguousarray(state0, np.float64),
                       np.ascontiguousarray(target, np.float64), model.data, model.t_start, model.t0, model.dts,
                       model.origin, model.spacing, self.buildings, self.lower, self.upper, self.weights, want, g, path)
        return float(j), g

    def replay(self, params, model: Model, state0, target) -> tuple[int, int]:
        """(outcome code, steps) of ``params`` replayed open loop in ``model`` with the env's events
        (:func:`rollout.replay_outcome`); outcome 1 (success) is "feasible in this model"."""
        out, steps = ro.replay_outcome(np.ascontiguousarray(params, np.float64), self.knots,
                                       np.ascontiguousarray(state0, np.float64), np.ascontiguousarray(target, np.float64),
                                       model.data, model.t_start, model.t0, model.dts, model.origin, model.spacing,
                                       self.buildings, self.lower, self.upper, self.weights, self.target_radius,
                                       self.max_steps)
        return int(out), int(steps)

    def feasible(self, params, model: Model, state0, target) -> bool:
        return self.replay(params, model, state0, target)[0] == 1

    # ---- solving -------------------------------------------------------------------------------
    def _slsqp(self, x0, model, state0, target, max_iter):
        """SLSQP from ``x0``: (params, J, iterations, converged, J(x0)).

        SLSQP's first step takes the identity for the Hessian, so it is ‖∇J‖ long; from a start
        deep in the collision penalty (J ~ 1e4..1e5, ‖∇J‖ ~ 1e5) it leaves the box, the line search
        finds nothing, and SLSQP reports "success" at the start without one new evaluation (93 of
        500 cold starts on the analytic flow). So SLSQP minimises J / max(1, J(x0)), with ftol
        scaled alike: the stopping test, |ΔJ| < ftol in units of J, is unchanged. A "success" with
        no evaluation past the start is still not counted as converged."""
        grad = np.empty(self.n_params)
        j0 = self.cost(x0, model, state0, target)
        scale = 1.0 / max(1.0, j0) if np.isfinite(j0) else 1.0
        evaluations = 0

        def fun(p):
            nonlocal evaluations
            evaluations += 1
            j, _ = self.cost_and_gradient(p, model, state0, target, grad)
            return j * scale, grad * scale

        res = minimize(fun, x0, jac=True, method="SLSQP", bounds=self.bounds(),
                       options={"maxiter": max_iter, "ftol": self.ftol * scale})
        lo, hi = np.array(self.bounds()).T
        params = np.clip(res.x, lo, hi)
        j = self.cost(params, model, state0, target)
        converged = bool(res.success) and (evaluations > 1 or int(res.nit) <= 1)
        return params, j, int(res.nit), converged, j0

    def solve(self, model: Model, state0: np.ndarray, target: np.ndarray, warm: np.ndarray | None = None,
              n_starts: int | None = None, max_iterations: int | None = None,
              fallback_starts: int | None = None) -> PlanResult:
        """Multi-start SLSQP with exact gradients; keeps the best feasible solution.

        Starts: ``warm`` (if given) first, then the cold :meth:`guesses` in order of their initial
        cost, ``n_starts`` of them (default ``self.n_starts``; a warm start only adds cold starts when
        the warm one does not end feasible). Without a warm start, when none of those ends feasible
        the further cold starts are tried in the same order, up to ``fallback_starts`` cold starts in
        all (default ``self.fallback_starts``), stopping at the first feasible one. Each runs up to
        ``max_iterations`` (default: the warm or cold budget). The kept solution is the lowest-cost
        feasible one (see :meth:`feasible`), else the lowest-cost one; a start never makes the
        result worse than its initial guess.
        """
        tic = time.perf_counter()
        state0 = np.ascontiguousarray(state0, np.float64)
        target = np.ascontiguousarray(target, np.float64)
        cold = self.guesses(state0, target)
        cold_cost = np.array([self.cost(g, model, state0, target) for g in cold])
        order = [(1 + int(i), cold[i]) for i in np.argsort(cold_cost, kind="stable")]
        budget = self.n_starts if n_starts is None else int(n_starts)
        fallback = self.fallback_starts if fallback_starts is None else int(fallback_starts)
        if warm is not None:
            runs = [(0, np.asarray(warm, np.float64))] + order[:budget]
            budget += 1
        else:
            runs = order[:max(budget, fallback)]
        best = None  # (feasible, cost, params, iterations, converged, start)
        n_run = 0
        for k, (which, x0) in enumerate(runs):
            if warm is not None and k == 1 and best[0]:
                break  # the warm start ended feasible: no cold starts
            if k >= budget and best[0]:
                break  # fallback starts only while no start has ended feasible
            iters = max_iterations or (self.warm_iterations if which == 0 else self.max_iterations)
            params, j, nit, ok, j0 = self._slsqp(x0, model, state0, target, iters)
            n_run += 1
            if not np.isfinite(j) or j0 < j:  # SLSQP can end worse than it began on a nonsmooth cost
                params, j, ok = np.array(x0), j0, False
            cand = (self.feasible(params, model, state0, target), j, params, nit, ok, which)
            if best is None or (cand[0], -cand[1]) > (best[0], -best[1]):
                best = cand
        feasible, j, params, nit, ok, which = best
        return PlanResult(params, float(j), nit, ok, time.perf_counter() - tic, bool(feasible), which, n_run)

    # ---- using a plan --------------------------------------------------------------------------
    def actions(self, params: np.ndarray, n_steps: int | None = None) -> np.ndarray:
        """Env actions (n_steps, 3) = (V, Δψ, Δϑ) of plan ``params`` (default: max_steps)."""
        out = np.empty((n_steps or self.max_steps, 3))
        ro.plan_controls(np.asarray(params, np.float64), self.knots, self.weights, out.shape[0], out)
        return out

    def planned_steps(self, params: np.ndarray) -> int:
        """Env steps the plan ``params`` covers, ceil(T_f / dt): after them its replay holds the final
        thrust with no turn (:func:`rollout.plan_controls`, whose count this is)."""
        return int(ro.plan_controls(np.asarray(params, np.float64), self.knots, self.weights, 0, np.empty((0, 3))))

    def planned_path(self, params, model: Model, state0, target) -> np.ndarray:
        """Positions (n_planned + 1, 3) the plan predicts in ``model``."""
        path = np.full((self.max_steps + 1, 3), np.nan)
        ro.rollout(np.asarray(params, np.float64), self.knots, np.asarray(state0, np.float64),
                   np.asarray(target, np.float64), model.data, model.t_start, model.t0, model.dts, model.origin,
                   model.spacing, self.buildings, self.lower, self.upper, self.weights, False,
                   np.empty(self.n_params), path)
        return path[~np.isnan(path[:, 0])]

    def shift(self, params: np.ndarray, elapsed: float, n_samples: int = 32) -> np.ndarray:
        """Warm start after ``elapsed`` time: the rest of the plan, refitted on a fresh spline.

        The remaining final time is T_f − elapsed (at least two steps); the control points are the
        least-squares fit of the old controls sampled on the remaining interval.
        """
        n = self.n_cp
        t_final = params[3 * n] * self.t_max
        remaining = max(t_final - elapsed, 2.0 * self.dt)
        u = np.linspace(0.0, 1.0, n_samples)
        s_old = np.clip((elapsed + u * remaining) / t_final, 0.0, 1.0)
        old = self.basis_matrix(s_old) @ params[:3 * n].reshape(3, n).T  # (n_samples, 3)
        new_cps, *_ = np.linalg.lstsq(self.basis_matrix(u), old, rcond=None)  # (n, 3)
        out = np.empty(self.n_params)
        out[:3 * n] = np.clip(new_cps.T.reshape(-1), -1.0, 1.0)
        out[3 * n] = np.clip(remaining / self.t_max, self.dt / self.t_max, 1.0)
        return out


def plan_many(problem: ZermeloProblem, models: list[Model], states: np.ndarray, targets: np.ndarray,
              warm: np.ndarray | None = None, threads: int = 2, on_done=None, obstacles: list | None = None,
              **solve_options) -> list[PlanResult]:
    """Solve one plan per row of ``states`` (m, 5) / ``targets`` (m, 3) in ``models[i]``, over
    ``threads`` threads (the compiled rollout releases the GIL). ``warm`` (m, n_params) optional;
    ``obstacles`` optional, m arrays (k_i, 3, 2) of boxes in h that row i plans around besides the
    buildings (:meth:`ZermeloProblem.with_obstacles`; k_i = 0: none); ``on_done()`` is called after
    each plan (progress bars). BLAS runs single-threaded meanwhile (:mod:`.blas`); call
    :meth:`ZermeloProblem.solve` directly inside ``single_threaded_blas()``. Each plan is
    independent of the others, so the result does not depend on ``threads``."""

    def one(i):
        own = problem if obstacles is None else problem.with_obstacles(obstacles[i])
        res = own.solve(models[i], states[i], targets[i], None if warm is None else warm[i], **solve_options)
        if on_done is not None:
            on_done()
        return res

    with single_threaded_blas():
        if threads <= 1 or len(states) <= 1:
            return [one(i) for i in range(len(states))]
        with ThreadPoolExecutor(max_workers=threads) as pool:
            return list(pool.map(one, range(len(states))))
