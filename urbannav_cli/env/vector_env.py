"""``UrbanFlowNavVec``: N UAVs stepped in one numba call (a native gymnasium VectorEnv)."""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..common.config import load_config
from ..common.errors import fail
from . import kernels as K
from .core import BatchCore, action_space, observation_space
from .episodes import make_flow
from .params import env_spec


class UrbanFlowNavVec(VectorEnv):
    """N independent :class:`~urbannav_cli.env.UrbanFlowNav` UAVs in one flow, stepped by one numba call.

    Env i behaves exactly like ``UrbanFlowNav`` reset with seed ``seed + i`` (same actions → same
    trajectories, rewards and autoreset episodes).

    Autoreset: ``autoreset=True`` uses gymnasium's **SAME_STEP** mode (``metadata["autoreset_mode"]``):
    the step that ends an episode returns its reward and terminated/truncated flags, the returned
    observation is already the new episode's first one, and the ended episode's last observation is
    in ``info["final_obs"]`` (a batched array, or dict of arrays, valid where ``info["_final_obs"]``).
    ``info["final_info"]`` (mask ``_final_info``) and the top-level info keys both hold the ending
    step's per-env values (unlike SyncVectorEnv, which puts the reset info at the top level).
    ``info["episode"]`` (mask ``_episode``): r, l, outcome, energy, path_length of the ended episodes.
    ``autoreset=False`` (mode DISABLED): an ended env stays idle (reward 0, not terminated again)
    until ``reset(options={"reset_mask": mask})``; ``info["active"]`` says which envs were stepped.

    Per-step info keys, arrays (N,) (flow_next (N, 3)): r_trans, r_obs, r_free, r_best, r_step,
    r_prox, r_energy, r_terminal, outcome, energy, path_length, flow_next, d_target, each with a
    ``_key`` mask.

    ``parallel=True`` steps the UAVs on numba's threads (bounded by ``numba.set_num_threads``);
    ``False`` on the calling thread (better when the cores are already busy, e.g. torch training).

    ``reset(seed=s, options=...)``: ``seed`` an int (env i gets s + i) or a list of N ints; options
    ``start`` (N, 3), ``target`` (N, 3), ``snapshot`` (N,), ``heading`` (N, 2) fix the episodes
    (evaluation, Zermelo replay), ``reset_mask`` (N,) bool resets only those envs.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int, cfg: dict | None = None, flow=None, split: str = "train",
                 obs_mode: str = "flat", autoreset: bool = True, index_dir=None, parallel: bool = True):
        if int(num_envs) < 1:
            fail(f"num_envs: expected a positive integer, got {num_envs!r}")
        self.cfg = load_config() if cfg is None else cfg
        self.nav_spec = env_spec(self.cfg)
        self.flow = make_flow(self.cfg, index_dir, split) if flow is None else flow
        self.split = split
        self.num_envs = int(num_envs)
        self.obs_mode = obs_mode
        self.autoreset = bool(autoreset)
        self.metadata = dict(self.metadata,
                             autoreset_mode=AutoresetMode.SAME_STEP if autoreset else AutoresetMode.DISABLED)
        self.single_action_space = action_space(self.nav_spec)
        self.single_observation_space = observation_space(self.nav_spec, obs_mode)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = None
        self._core = BatchCore(self.num_envs, self.nav_spec, self.flow, obs_mode, parallel=parallel)
        self._rngs: list[np.random.Generator] | None = None
        self._all = np.ones(self.num_envs, np.bool_)

    def _seed(self, seed) -> None:
        if seed is None:
            if self._rngs is None:
                self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
            return
        seeds = [seed + i for i in range(self.num_envs)] if np.isscalar(seed) else list(seed)
        if len(seeds) != self.num_envs:
            fail(f"reset seed: expected {self.num_envs} seeds, got {len(seeds)}")
        self._rngs = [seeding.np_random(int(s))[0] for s in seeds]

    def _start(self, rows: np.ndarray, options: dict | None) -> None:
        episodes = [self._core.draw_episode(self._rngs[i], options, i) for i in rows]
        self._core.start_episodes(rows, episodes)

    def reset(self, *, seed=None, options: dict | None = None):
        self._seed(seed)
        options = dict(options or {})
        for key in ("start", "target", "snapshot", "heading"):
            if options.get(key) is not None and len(np.asarray(options[key])) != self.num_envs:
                fail(f"reset options {key}: expected {self.num_envs} rows, got {len(np.asarray(options[key]))}")
        mask = options.pop("reset_mask", None)
        mask = self._all if mask is None else np.asarray(mask, np.bool_).reshape(self.num_envs)
        self._start(np.flatnonzero(mask), options)
        core = self._core
        info = {"d_target": core.d_target.copy(), "flow_next": core.flow_now.copy(),
                "snapshot": core.snapshot.copy()}
        return core.observation(), info

    def step(self, actions):
        core = self._core
        stepped = core.active.copy()
        core.step(actions)
        code = core.outcome
        terminated = stepped & ((code == K.SUCCESS) | (code == K.CRASH) | (code == K.OUT_OF_BOUNDS))
        truncated = stepped & (code == K.TIMEOUT)
        rewards = core.reward.copy()
        info = core.step_info()
        ended = np.flatnonzero(terminated | truncated)
        if ended.size:
            totals = core.episode_totals()
            info["episode"] = totals
            info["_episode"] = terminated | truncated
            info["final_obs"] = core.observation()
            info["_final_obs"] = terminated | truncated
            info["final_info"] = {k: v.copy() for k, v in info.items() if not k.startswith(("_", "episode", "final"))}
            info["_final_info"] = terminated | truncated
            core.active[ended] = False
            if self.autoreset:
                self._start(ended, None)
        for key in K.TERM_NAMES + ("outcome", "energy", "path_length", "flow_next", "d_target"):
            info["_" + key] = stepped
        if not self.autoreset:
            info["active"] = stepped
        return core.observation(), rewards, terminated, truncated, info

    @property
    def batch(self):
        """The batched arrays (read-only use): ``state`` (N, 5) [x, y, z, ψ, ϑ], ``ground_velocity`` (N, 3),
        ``target`` (N, 3), ``time`` (N,) flow time, ``steps`` (N,), ``active`` (N,) bool, ``outcome`` (N,),
        ``snapshot`` (N,) start snapshot; ``episode_totals()`` the running episodes' totals."""
        return self._core

    @property
    def uav_states(self) -> np.ndarray:
        """The paper's state [x, y, z, u_g, v_g, w_g, ψ, ϑ] of every UAV, (N, 8)."""
        c = self._core
        return np.concatenate([c.state[:, :3], c.ground_velocity, c.state[:, 3:5]], axis=1)

    def close_extras(self, **kwargs):
        pass
