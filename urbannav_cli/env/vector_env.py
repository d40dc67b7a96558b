"""``UrbanFlowNavVec``: N UAVs stepped in one numba call (a native gymnasium VectorEnv)."""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..common.config import load_config
from ..common.errors import fail
from . import airspace as A
from . import airspace_kernels as AK
from . import kernels as K
from .core import EPISODE_KEY, BatchCore, action_space, episode_info, generator_from_state, observation_space
from .episodes import make_flow
from .params import env_spec
from .render import RENDER_FPS, Frames


_MODE_NAMES = {"same_step": AutoresetMode.SAME_STEP, "next_step": AutoresetMode.NEXT_STEP,
               "disabled": AutoresetMode.DISABLED}


def autoreset_mode(autoreset) -> AutoresetMode:
    """``True`` → SAME_STEP, ``False`` → DISABLED, else an :class:`AutoresetMode` or its name
    (``"next_step"``, ``"NextStep"``, …)."""
    if autoreset is True or autoreset is False:
        return AutoresetMode.SAME_STEP if autoreset else AutoresetMode.DISABLED
    if isinstance(autoreset, AutoresetMode):
        return autoreset
    name = str(autoreset)
    for mode in AutoresetMode:
        if name == mode.value:
            return mode
    if name.lower() in _MODE_NAMES:
        return _MODE_NAMES[name.lower()]
    fail(f"autoreset: expected True, False or one of {sorted(_MODE_NAMES)}, got {autoreset!r}")


class UrbanFlowNavVec(VectorEnv):
    """N independent :class:`~urbannav_cli.env.UrbanFlowNav` UAVs in one flow, stepped by one numba call.

    Env i behaves exactly like ``UrbanFlowNav`` reset with seed ``seed + i`` (same actions → same
    trajectories, rewards and autoreset episodes).

    ``autoreset`` picks gymnasium's autoreset mode (``metadata["autoreset_mode"]``):

    - ``True`` (default when constructed directly) or ``"same_step"``: **SAME_STEP**, what SB3
      (:mod:`urbannav_cli.env.sb3`) and the project's PPO expect. The step that ends an episode returns
      its reward and terminated/truncated flags, the returned observation is already the new episode's
      first one, and the ended episode's last observation is in ``info["final_obs"]`` (a batched array,
      or dict of arrays, valid where ``info["_final_obs"]``). ``info["final_info"]`` (mask
      ``_final_info``) and the top-level info keys both hold the ending step's per-env values, the
      ended episode's ``snapshot``/``start``/``target``/``heading`` included (unlike SyncVectorEnv,
      which puts the reset info at the top level); the new episode's appear from its first step on
      (and in :attr:`batch` at once). TorchRL's ``GymWrapper`` accepts this mode.
    - ``"next_step"``: **NEXT_STEP**, gymnasium's default and what ``gym.make_vec(ENV_ID, N,
      vectorization_mode="vector_entry_point")`` returns. The step that ends an episode returns its last
      observation; the next ``step`` ignores that env's action, resets it and returns the new episode's
      first observation with reward 0, not terminated or truncated, and that env's reset info (the step
      values 0, the new episode's ``snapshot``, ``start``, ``target``, ``heading``). Bit for bit what
      ``gym.vector.SyncVectorEnv`` over N ``UrbanFlowNav`` gives, info included. TorchRL's
      ``GymWrapper`` refuses this mode (its ``GymEnv(ENV_ID, num_envs=N)`` runs an AsyncVectorEnv of
      single envs instead).
    - ``False`` or ``"disabled"``: **DISABLED**, an ended env stays idle (reward 0, not terminated again)
      until ``reset(options={"reset_mask": mask})``; ``info["active"]`` says which envs were stepped
      (at a reset: which envs are in an episode). TorchRL's ``GymWrapper`` accepts this mode.

    Gymnasium 1.4's vector wrappers (docs/env.md, autoreset table, has the measured wrapper × mode
    grid): ``NormalizeObservation`` accepts only NEXT_STEP (it refuses SAME_STEP and DISABLED); every
    observation wrapper refuses SAME_STEP (they would transform the returned observation but never
    ``info["final_obs"]``); ``RecordEpisodeStatistics``, ``NormalizeReward`` and the action and reward
    wrappers accept all three modes; ``RecordVideo`` accepts all three with ``render_mode="rgb_array"``
    (in SAME_STEP its videos lack each episode's last frame).

    ``info["episode_totals"]`` (mask ``_episode_totals``) at the step that ends episodes: r (return),
    l (length), outcome, energy, path_length of the ended episodes (0 elsewhere), each with its
    ``_key`` mask. (``info["episode"]`` is left to gymnasium's ``RecordEpisodeStatistics``.)

    Info keys, the same at every reset and step (TorchRL's info readers take the first info's keys and
    need each of them at every step), each with a ``_key`` mask (the envs stepped or reset):
    every reward term (:data:`~urbannav_cli.env.kernels.TERM_NAMES`), outcome, energy, path_length
    and d_target (N,), flow_next (N, 3); the episode's snapshot (N,) int64, start (N, 3), target (N, 3)
    and heading (N, 2) (yaw, pitch as drawn or given to ``reset``, before the yaw wrap and pitch clip),
    constant through an episode. At a reset the step values are 0 (outcome 0, running), flow_next and
    d_target those at the start; 0 with the mask False for the envs not reset.

    ``parallel=True`` steps the UAVs on numba's threads (bounded by ``numba.set_num_threads``), on the
    package's layer (``workqueue``) unless the process chose one before (:func:`urbannav_cli.common.runtime.
    prefer_threading_layer`); ``False`` on the calling thread (better when the cores are already
    busy, e.g. torch training).

    ``reset(seed=s, options=...)``: ``seed`` an int (env i gets s + i) or a list of N ints; options
    ``start`` (N, 3), ``target`` (N, 3), ``snapshot`` (N,), ``heading`` (N, 2) fix the episodes
    (evaluation, Zermelo replay), ``reset_mask`` (N,) bool resets only those envs.

    ``render_mode="rgb_array"``: :meth:`render` returns N frames, one per env (as SyncVectorEnv), for
    ``gymnasium.wrappers.vector.RecordVideo``; it keeps each env's trajectory for its picture.

    ``sensor_noise``: an :class:`urbannav_cli.env.noise.SensorNoise` (None: exact observations) applied
    to every returned observation (reset, step, ``final_obs``); reseeded at every seeded ``reset``.
    The true state, rewards and outcomes are unchanged.

    ``flow_obs`` (dict observations): what ``flow_obs`` (L, 3) and ``flow_patch`` hold.

    - ``"simulated"`` (default): the simulated flow u_flow(x, t) at the UAV after each of the last L
      steps, and the flow on the patch around it (U_inf, clipped to ±``env.flow_obs_clip``).
    - ``"onboard"``: what a real UAV can measure. The newest history entry after step k is its
      ground velocity minus its commanded air velocity, averaged over the step::

          ŵ_k = (x_k − x_{k−1}) / τ_k − (1/τ_k) ∫ V_k e(ψ(t), ϑ(t)) dt      [U_inf]

      x the position (h), τ_k the time flown in the step (h/U_inf; Δt, or less when the episode
      ends inside it), V_k the commanded speed, e the heading unit vector; the integral uses the
      same RK4 stages as the position, so ŵ_k is the path mean of u_flow over the step (exactly the
      wind in a uniform wind) and never the flow ahead of or around the UAV. At a reset the history
      is filled with the flow at the start point (the UAV starts at rest relative to the air:
      u_g = u_flow, air velocity 0). ``flow_patch`` is zeros (no onboard sensor sees the flow
      around the UAV). ``info["flow_next"]`` (the auxiliary target) is the simulated flow in both.

    ``get_state()`` / ``set_state(state)``: the episode state (positions, clocks, running totals, the
    per-env RNGs, pending NEXT_STEP resets) as plain arrays and dicts, never the flow (checkpoints).

    Shared airspace (``env.airspace.n_uavs`` = n > 1, docs/multi.md): ``num_envs`` is a multiple of n,
    rows ``a·n`` .. ``a·n + n − 1`` are airspace a, whose UAVs start together on one snapshot (starts
    at least ``env.airspace.separation`` h apart), see each other in their rays (spheres of that
    radius) and, with ``env.airspace.neighbours`` = k, the k nearest in their observation. A step in
    which two UAVs come within the separation charges each ``r_conflict`` =
    ``env.airspace.conflict_penalty``; with ``on_conflict: end`` both episodes end (outcome 5,
    conflict, terminated), with ``penalty`` they fly on. A UAV whose episode ended idles (reward 0, not
    terminated or truncated again, ``info["active"]`` False) until every UAV of its airspace has ended;
    the autoreset (and a ``reset_mask``) then restarts the whole airspace. Extra info keys:
    ``r_conflict`` (N,), ``conflict`` (N,) bool, ``active`` (N,) bool (the rows this step flew), ``flying``
    (N,) bool (the rows in an episode after the step, restarted airspaces included: those the next step
    flies; what the PPO core masks idle rows by); ``episode_totals`` adds
    ``conflicts`` (steps in conflict). With n = 1 (the default) none of this applies.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, num_envs: int, cfg: dict | None = None, flow=None, split: str = "train",
                 obs_mode: str = "flat", autoreset: bool | str | AutoresetMode = True, index_dir=None,
                 parallel: bool = True, sensor_noise=None, flow_obs: str = "simulated",
                 render_mode: str | None = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or int(num_envs) < 1:
            fail(f"num_envs: expected a positive integer, got {num_envs!r}")
        if render_mode not in (None, "rgb_array"):
            fail(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.autoreset_mode = autoreset_mode(autoreset)
        self.cfg = load_config() if cfg is None else cfg
        self.nav_spec = env_spec(self.cfg)
        self.flow = make_flow(self.cfg, index_dir, split) if flow is None else flow
        self.split = split
        self.num_envs = int(num_envs)
        self.obs_mode = obs_mode
        self.autoreset = self.autoreset_mode != AutoresetMode.DISABLED
        self.metadata = dict(self.metadata, autoreset_mode=self.autoreset_mode)
        self.single_action_space = action_space(self.nav_spec)
        self.single_observation_space = observation_space(self.nav_spec, obs_mode)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = render_mode
        self._core = BatchCore(self.num_envs, self.nav_spec, self.flow, obs_mode, parallel=parallel, flow_obs=flow_obs)
        # rgb_array: each env's positions at its step ends since its episode began, (N, max_steps + 1, 3)
        self._path = np.zeros((self.num_envs, self.nav_spec.max_steps + 1, 3)) if render_mode else None
        self._path_len = np.zeros(self.num_envs, np.int64)
        self.flow_obs = flow_obs
        self._rngs: list[np.random.Generator] | None = None
        self._all = np.ones(self.num_envs, np.bool_)
        self._pending = np.zeros(self.num_envs, np.bool_)  # NEXT_STEP: ended, reset on the next step
        self.sensor_noise = sensor_noise  # env.noise.SensorNoise or None (exact observations)

    def _observation(self):
        """The observation of every env, with the sensor noise when there is one."""
        obs = self._core.observation()
        return obs if self.sensor_noise is None else self.sensor_noise.apply(self._core, obs)

    def _seed(self, seed) -> None:
        if seed is None:
            if self._rngs is None:
                self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
            return
        seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, (int, np.integer)) else list(seed)
        if len(seeds) != self.num_envs:
            fail(f"reset seed: expected {self.num_envs} seeds, got {len(seeds)}")
        self._rngs = [seeding.np_random(int(s))[0] for s in seeds]

    def _start(self, rows: np.ndarray, options: dict | None) -> dict:
        """Start new episodes in ``rows``; returns their reset info (arrays (N, ...), 0 and mask False
        outside ``rows``)."""
        core = self._core
        rngs = self._rngs
        assert rngs is not None  # reset seeds them first (_seed)
        if core.airspace is None:
            episodes = [core.draw_episode(rngs[i], options, i) for i in rows]
        else:
            episodes = A.draw_episodes(core, rngs, rows, options)
        core.start_episodes(rows, episodes)
        self._pending[rows] = False
        if self._path is not None:
            self._path[rows, 0] = core.state[rows, :3]
            self._path_len[rows] = 1
        mask = np.zeros(self.num_envs, np.bool_)
        mask[rows] = True
        info = core.reset_info()
        for key in core.info_keys:
            info[key][~mask] = 0  # 0 outside ``rows``, as SyncVectorEnv batches infos
            info["_" + key] = mask.copy()
        return info

    def reset(self, *, seed=None, options: dict | None = None):
        self._seed(seed)
        if seed is not None and self.sensor_noise is not None:
            self.sensor_noise.reseed()
        options = dict(options or {})
        for key in ("start", "target", "snapshot", "heading"):
            if options.get(key) is not None and len(np.asarray(options[key])) != self.num_envs:
                fail(f"reset options {key}: expected {self.num_envs} rows, got {len(np.asarray(options[key]))}")
        mask = options.pop("reset_mask", None)
        mask = self._all if mask is None else np.asarray(mask, np.bool_).reshape(self.num_envs)
        if self._core.airspace is not None:
            A.check_whole(self._core.airspace.n_uavs, mask, "reset options reset_mask")
        info = self._start(np.flatnonzero(mask), options)
        if self.autoreset_mode == AutoresetMode.DISABLED or self._core.airspace is not None:
            info["active"] = self._core.active.copy()  # as at every step (there: the envs stepped)
        self._core.prefetch_next()
        return self._observation(), info

    def step(self, actions):
        core, mode = self._core, self.autoreset_mode
        resetting = np.flatnonzero(self._pending) if mode == AutoresetMode.NEXT_STEP else None
        stepped = core.active.copy()
        core.step(actions)
        code = core.outcome
        terminated = stepped & ((code == K.SUCCESS) | (code == K.CRASH) | (code == K.OUT_OF_BOUNDS)
                                | (code == AK.CONFLICT))
        truncated = stepped & (code == K.TIMEOUT)
        done = terminated | truncated
        rewards = core.reward.copy()
        if self._path is not None:
            self._record_positions(np.flatnonzero(stepped))
        info = core.step_info()
        for key in core.info_keys:
            info["_" + key] = stepped.copy()
        ended = np.flatnonzero(done)
        if ended.size:
            info[EPISODE_KEY], info["_" + EPISODE_KEY] = episode_info(core.episode_totals(), done), done.copy()
            if mode == AutoresetMode.SAME_STEP:
                info["final_obs"], info["_final_obs"] = self._observation(), done.copy()
                info["final_info"] = {k: info[k].copy() for k in core.info_keys}
                info["_final_info"] = done.copy()
            core.active[ended] = False
            restart = A.finished(core, ended)  # ended, or the rows of the airspaces now all ended
            if mode == AutoresetMode.SAME_STEP and restart.size:
                self._start(restart, None)
            elif mode == AutoresetMode.NEXT_STEP:
                self._pending[restart] = True
        if resetting is not None and resetting.size:
            reset_info = self._start(resetting, None)
            for key in core.info_keys:  # not stepped: the new episode's reset info (as SyncVectorEnv)
                info[key][resetting] = reset_info[key][resetting]
                info["_" + key][resetting] = True
        if mode == AutoresetMode.DISABLED or core.airspace is not None:
            info["active"] = stepped
        if core.airspace is not None:
            info["flying"] = core.active.copy()  # in an episode after the step: the rows the next step flies
        core.prefetch_next()  # the next step's blocks, read while the caller's policy runs
        return self._observation(), rewards, terminated, truncated, info

    # ---- rendering --------------------------------------------------------------------------------
    def _record_positions(self, rows: np.ndarray) -> None:
        """Append the UAVs ``rows``' positions after a step to their rendered trajectories."""
        path = self._path
        assert path is not None  # render_mode set
        at = np.minimum(self._path_len[rows], path.shape[1] - 1)
        path[rows, at] = self._core.state[rows, :3]
        self._path_len[rows] = at + 1

    def render(self):
        """``render_mode="rgb_array"``: a sequence of N frames, frame i the (H, W, 3) uint8 picture
        ``UrbanFlowNav.render`` draws of env i (buildings, its trajectory since its episode began, target,
        the u slice just behind the UAV), as gymnasium's vector envs return (``SyncVectorEnv``: a tuple of
        N frames). ``gymnasium.wrappers.vector.RecordVideo`` tiles the N frames into one video frame (the
        rows × columns nearest its ``video_aspect_ratio``), or with ``record_first_only=True`` keeps
        env 0's. The sequence (:class:`~urbannav_cli.env.render.Frames`) draws a frame only when it is
        read, from the state at this call: ``record_first_only`` then draws one frame a step, not N
        (each takes 0.3-0.7 s on a CPU renderer). None when ``render_mode`` is None."""
        if self.render_mode != "rgb_array":
            return None
        core, path = self._core, self._path
        assert path is not None  # render_mode set
        return Frames([(self.nav_spec, self.flow, path[i, :self._path_len[i]].copy(), core.target[i].copy(),
                        float(core.time[i])) for i in range(self.num_envs)])

    # ---- checkpoint state -------------------------------------------------------------------------
    def get_state(self) -> dict:
        """The episode state as plain data (``state_dict`` convention): the batch arrays, the per-env
        RNG states and the pending NEXT_STEP resets. Never the flow, the config or the spaces."""
        return {"num_envs": self.num_envs, "autoreset_mode": self.autoreset_mode.value,
                "core": self._core.get_state(), "pending": self._pending.copy(),
                "rngs": None if self._rngs is None else [rng.bit_generator.state for rng in self._rngs]}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s output; a state of another batch size or autoreset mode is refused."""
        for key in ("num_envs", "autoreset_mode", "core", "pending", "rngs"):
            if key not in state:
                fail(f"env state: missing key {key!r}")
        if state["num_envs"] != self.num_envs or state["autoreset_mode"] != self.autoreset_mode.value:
            fail(f"env state: saved for {state['num_envs']} envs in autoreset mode {state['autoreset_mode']}, "
                 f"this env has {self.num_envs} in {self.autoreset_mode.value}")
        self._core.set_state(state["core"])
        self._pending[...] = np.asarray(state["pending"], np.bool_).reshape(self.num_envs)
        if self._path is not None:  # the state holds no trajectories: each starts anew where its UAV is
            self._path[:, 0] = self._core.state[:, :3]
            self._path_len[:] = 1
        rngs = state["rngs"]
        if rngs is not None and len(rngs) != self.num_envs:
            fail(f"env state: rngs holds {len(rngs)} generators, expected {self.num_envs}")
        self._rngs = None if rngs is None else [generator_from_state(s) for s in rngs]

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

    def flow_stats(self) -> dict:
        """The block pool's counters when the flow is a BlockFlow (``flow_hit_rate``, stall and prefetch
        loads, pool and resident MB); empty for a DenseFlow."""
        return self._core.flow_stats()

    def close_extras(self, **kwargs):
        pass


def make_vec(num_envs: int = 1, autoreset: bool | str | AutoresetMode = AutoresetMode.NEXT_STEP, **kwargs):
    """``gym.make_vec(ENV_ID, num_envs, vectorization_mode="vector_entry_point", **kwargs)``: an
    :class:`UrbanFlowNavVec` in gymnasium's default NEXT_STEP autoreset mode unless ``autoreset`` says otherwise."""
    return UrbanFlowNavVec(num_envs, autoreset=autoreset, **kwargs)
