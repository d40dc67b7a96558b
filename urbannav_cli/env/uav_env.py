"""``UrbanFlowNav``: one UAV navigating the 3D urban flow (gymnasium.Env)."""

from __future__ import annotations

import numpy as np
import gymnasium as gym

from ..common.config import load_config
from ..common.errors import fail
from . import kernels as K
from .core import EPISODE_KEY, BatchCore, action_space, generator_from_state, observation_space
from .episodes import make_flow
from .params import env_spec
from .render import RENDER_FPS


def _row0(values: dict) -> dict:
    """Row 0 of a BatchCore's batched info arrays as the single env's info: a (1,) array as a Python
    number (float, or int for outcome and snapshot), a (1, k) array as a (k,) array."""
    return {key: value[0].item() if value.ndim == 1 else value[0].copy() for key, value in values.items()}


class UrbanFlowNav(gym.Env):
    """UAV navigation through the turbulent wake of two buildings (Tonti & Vinuesa 2025).

    ## Description
    A point-mass UAV with yaw ψ and pitch ϑ flies from a start before building B1 to a target after
    B2 in a time-resolved wind field u_flow(x, t). Ground velocity ``u_g = V e(ψ, ϑ) + u_flow``,
    ``e = (cos ϑ cos ψ, sin ϑ, cos ϑ sin ψ)`` (y vertical: yaw turns about the vertical axis, ψ = 0
    flies downstream, ϑ > 0 climbs), ``ψ̇ = Δψ/Δt``, ``ϑ̇ = Δϑ/Δt``. One step lasts Δt = ``env.dt`` and is
    integrated with ``env.substeps`` RK4 substeps; the flow is sampled (tricubic in space, cubic in
    time) at every RK4 stage. Success, collision (a building or the ground) and leaving the domain
    are checked after every substep; a substep that would enter a wall or leave the domain is
    discarded, so the UAV stops at its last free position and never passes through a wall.
    Pitch is clipped to ±``env.pitch_max`` (default π/2); yaw is wrapped to [-π, π). Units: h, U_inf, h/U_inf, rad.

    ## Action Space
    ``Box(3,)`` float32; out-of-range values are clipped, NaN/Inf raise ``UrbannavError``.

    | Num | Action | Min | Max |
    |-----|--------|-----|-----|
    | 0 | thrust V (airspeed, h/(h/U_inf)) | -V_max | V_max |
    | 1 | yaw change Δψ over the step (rad) | -π/4 | π/4 |
    | 2 | pitch change Δϑ over the step (rad) | -π/4 | π/4 |

    ## Observation Space
    ``obs_mode="flat"``: ``Box(8 + n_elev·n_azim,)`` float32 (default 53):

    | Num | Observation | Min | Max |
    |-----|-------------|-----|-----|
    | 0 | yaw ψ / π | -1 | 1 |
    | 1 | pitch ϑ / ϑ_max (``env.pitch_max``) | -1 | 1 |
    | 2 | target yaw relative to ψ, wrapped, / π | -1 | 1 |
    | 3 | target pitch (elevation of the target direction) minus ϑ, / π | -1 | 1 |
    | 4 | d_target / domain diagonal | 0 | 1 |
    | 5-7 | x, y, z mapped linearly from the domain box to [-1, 1] | -1 | 1 |
    | 8 + i·n_azim + j | ray (elevation θ_i, azimuth φ_j) distance / ray_max | 0 | 1 |

    Rays: θ_i evenly spaced over [-π/2, π/2] (i = n_elev // 2 is level), φ_j = (j - (n_azim-1)/2)·2π/n_azim
    (full circle, j = n_azim // 2 is forward), both relative to the heading: ray direction
    ``e(ψ + φ_j, ϑ + θ_i)``. A ray stops at a building, the ground or the domain wall; 1 = nothing
    within ``env.ray_max_distance``.

    ``obs_mode="dict"``: ``Dict(main_obs, flow_obs, flow_patch)``:
    ``main_obs`` the flat vector; ``flow_obs`` (L, 3) the flow (u, v, w) at the UAV at the last L
    step ends, oldest first (at reset all rows hold the start's flow); ``flow_patch`` (C, P, P) the flow
    on a horizontal P×P slice through the UAV, aligned with the heading: ``patch[c, a, b]`` is
    component c at ``x + (a - (P-1)/2)·s·f + (b - (P-1)/2)·s·l``, f = (cos ψ, 0, sin ψ),
    l = (-sin ψ, 0, cos ψ) (the UAV's right),
    s = ``env.flow_patch_spacing``. Flow values are world-frame, in U_inf, clipped to ±``env.flow_obs_clip``.

    ## Rewards
    Per step, the terms of :data:`urbannav_cli.env.kernels.REWARD_TERMS` (constants in the config's
    ``reward`` section; each term is in ``info`` by name; the reward is their sum); the paper's 0.2, 1
    and 0.2 (prox_coef, prox_radius, energy_coef) are the defaults:

{reward_terms}

    Shared airspace (``env.airspace``, docs/multi.md; :class:`~urbannav_cli.env.UrbanFlowNavVec` and
    :class:`~urbannav_cli.env.multi.UrbanAirspace` only, this class flies ``n_uavs`` = 1):
    ``r_conflict`` = ``env.airspace.conflict_penalty`` in a step in which the UAV came within
    ``env.airspace.separation`` (h) of another UAV of its airspace (closest approach over the step);
    ``env.airspace.on_conflict`` ``end`` also ends the episode (outcome 5, conflict), ``penalty`` flies
    on. The rays then also stop at spheres of radius ``separation`` around the other UAVs (so r_obs,
    r_free and r_best see them), and ``env.airspace.neighbours`` = k appends 7 values per nearest
    neighbour (present, relative position / ray_max, relative ground velocity / 2 V_max) to the
    observation.

    ## Starting State
    Start uniform in ``env.start_box`` (before B1), target uniform in ``env.target_box`` (after B2),
    both at least 0.05 h clear of the buildings; yaw uniform in [-π, π), pitch uniform in
    ±``env.start_pitch_max``; start snapshot uniform over the split's snapshots; the UAV starts at rest
    relative to the air. All draws come from ``self.np_random`` in that order (``sample_pairs(cfg, 1, s)``
    is what ``reset(seed=s)`` draws). ``reset(options=...)`` fixes any of ``start`` (3,), ``target`` (3,),
    ``snapshot`` (global index in the split) and ``heading`` (yaw, pitch).

    Split rule: the flow holds only its split's snapshots; time past the split's last snapshot
    clamps (the flow is frozen at that snapshot), so an episode never reads the other split.

    ## Episode End
    Terminated: success (‖x − x_target‖ ≤ R_target), crash (inside a building or y ≤ 0), out of
    bounds. Truncated: ``env.max_steps`` steps (100 by default). ``info["outcome"]``: an
    :class:`~urbannav_cli.common.vocabulary.Outcome` code, 0 running, 1 success, 2 crash, 3 out_of_bounds,
    4 timeout (5 conflict: only in a shared airspace). At the end ``info["episode_totals"]`` holds r (return), l (length),
    outcome, energy (∫‖u_g − u_flow‖dt) and path_length of the episode (``info["episode"]`` is left to
    gymnasium's ``RecordEpisodeStatistics`` wrapper, which refuses an env that writes it).

    Per-step ``info``: r_trans … r_terminal, outcome, energy (this step's ∫‖u_g − u_flow‖dt),
    path_length (this step's increment), flow_next (3,) the flow at the UAV after the step (the
    flow-aware agent's auxiliary target), d_target, and the episode's snapshot (int, global index),
    start (3,), target (3,) and heading (2,) (yaw, pitch as drawn or given to ``reset``, before the yaw
    wrap and pitch clip). ``reset``'s info has the same keys (the step values 0, outcome 0 = running;
    flow_next and d_target at the start): TorchRL's batched ``GymEnv`` takes the keys of the first info
    and needs each of them at every step.

    ## Arguments
    ``UrbanFlowNav(cfg=None, flow=None, split="train", obs_mode="flat", render_mode=None, index_dir=None)``:
    ``cfg`` a loaded config (None: packaged defaults); ``flow`` a DenseFlow or a BlockFlow (None:
    ``make_flow(cfg, index_dir, split)``, the analytic flow without ``index_dir``); ``split`` "train" | "test";
    ``obs_mode`` "flat" | "dict"; ``render_mode`` None | "rgb_array".

    ``get_state()`` / ``set_state(state)``: the episode state (UAV arrays, ``np_random``, trajectory) as
    plain data, never the flow.

    ## Version History
    v0: first version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, cfg: dict | None = None, flow=None, split: str = "train", obs_mode: str = "flat",
                 render_mode: str | None = None, index_dir=None):
        self.cfg = load_config() if cfg is None else cfg
        self.nav_spec = env_spec(self.cfg)
        if self.nav_spec.airspace.shared:
            fail(f"env.airspace.n_uavs: UrbanFlowNav flies one UAV, the config has {self.nav_spec.airspace.n_uavs}; "
                 "use urbannav_cli.env.multi.UrbanAirspace or UrbanFlowNavVec")
        self.flow = make_flow(self.cfg, index_dir, split) if flow is None else flow
        self.split = split
        self.obs_mode = obs_mode
        self.action_space = action_space(self.nav_spec)
        self.observation_space = observation_space(self.nav_spec, obs_mode)
        if render_mode not in (None, "rgb_array"):
            fail(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._core = BatchCore(1, self.nav_spec, self.flow, obs_mode)
        self._trajectory: list[np.ndarray] = []

    def _obs(self):
        obs = self._core.observation()
        return obs[0] if not isinstance(obs, dict) else {k: v[0] for k, v in obs.items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        core = self._core
        episode = core.draw_episode(self.np_random, options, None)
        core.start_episodes(np.zeros(1, np.int64), [episode])
        self._trajectory = [core.state[0, :3].copy()]
        info = _row0(core.reset_info())
        core.prefetch_next()
        return self._obs(), info

    def step(self, action):
        core = self._core
        if not core.active[0]:
            fail("step: the episode has ended; call reset() first")
        core.step(action)
        self._trajectory.append(core.state[0, :3].copy())
        code = int(core.outcome[0])
        terminated = code in (K.SUCCESS, K.CRASH, K.OUT_OF_BOUNDS)
        truncated = code == K.TIMEOUT
        info = _row0(core.step_info())
        if terminated or truncated:
            core.active[0] = False
            info[EPISODE_KEY] = {k: v[0].item() for k, v in core.episode_totals().items()}
        core.prefetch_next()
        return self._obs(), float(core.reward[0]), terminated, truncated, info

    def get_state(self) -> dict:
        """The episode state as plain data (``state_dict`` convention); never the flow or the config."""
        return {"core": self._core.get_state(), "np_random": self.np_random.bit_generator.state,
                "trajectory": [p.copy() for p in self._trajectory]}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s output."""
        for key in ("core", "np_random", "trajectory"):
            if key not in state:
                fail(f"env state: missing key {key!r}")
        self._core.set_state(state["core"])
        self._np_random = generator_from_state(state["np_random"])
        self._trajectory = [np.array(p, np.float64) for p in state["trajectory"]]

    @property
    def uav_state(self) -> np.ndarray:
        """The paper's state [x, y, z, u_g, v_g, w_g, ψ, ϑ] (8,)."""
        c = self._core
        return np.concatenate([c.state[0, :3], c.ground_velocity[0], c.state[0, 3:5]])

    @property
    def trajectory(self) -> np.ndarray:
        """Positions at every step end so far, (steps + 1, 3)."""
        return np.array(self._trajectory)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_rgb

        return render_rgb(self.nav_spec, self.flow, self.trajectory, self._core.target[0],
                          float(self._core.time[0]))


if UrbanFlowNav.__doc__:  # None under python -OO
    UrbanFlowNav.__doc__ = UrbanFlowNav.__doc__.replace("{reward_terms}", K.reward_doc())
