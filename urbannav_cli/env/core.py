"""The batched state of N UAVs and the calls into the numba kernels, shared by both env classes.

:class:`UrbanFlowNav` is a :class:`BatchCore` with N = 1, :class:`UrbanFlowNavVec` one with N UAVs:
both run the same kernels on the same arrays, so their trajectories agree to the last bit.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import numpy as np
from gymnasium import spaces

from ..common.errors import fail
from ..common.runtime import prefer_threading_layer
from ..flow.source import AHEAD_FACTOR, FlowSource, Neighbourhood, Request, kernel_geometry
from . import airspace as A
from . import kernels as K
from .episodes import sample_episode
from .params import EnvSpec

OBS_MODES = ("flat", "dict")
FLOW_OBS_MODES = ("simulated", "onboard")  # what the dict observation's flow_obs/flow_patch hold
# The info key of an ended episode's totals. Not "episode": gymnasium's RecordEpisodeStatistics
# (single and vector) writes that key itself and refuses an env that already does.
EPISODE_KEY = "episode_totals"
# Per-step info keys (each (N,) or (N, 3) in the batched env; scalars or (3,) in the single env).
STEP_KEYS = K.TERM_NAMES + ("outcome", "energy", "path_length", "flow_next", "d_target")
# The episode's own info keys (snapshot (N,) int64, start (N, 3), target (N, 3), heading (N, 2): what the
# episode was started with), constant through an episode.
EPISODE_INFO_KEYS = ("snapshot", "start", "target", "heading")
# Every info key of a reset and of a step (same keys at both, as TorchRL's info reader needs); at a
# reset the step values are 0 (reward terms, energy, path_length; outcome 0, running).
INFO_KEYS = STEP_KEYS + EPISODE_INFO_KEYS
# The episode state of a BatchCore (get_state/set_state); everything else is built from the config
# and the flow, or is per-call scratch.
STATE_FIELDS = ("state", "ground_velocity", "target", "time", "steps", "d_target", "rays", "obs", "flow_hist",
                "patch", "active", "reward", "terms", "outcome", "energy", "path", "flow_now", "snapshot",
                "ep_totals", "start", "heading")
# Fields a state saved before they existed lacks: restored as NaN (they feed the info only, never the
# dynamics) until the env's next reset of that row.
LATER_STATE_FIELDS = ("start", "heading")


FLOW_MARGIN = 0.5  # U_inf: how far the flow met over a step may stray from the flow at its start (predicted box)


def flight_box(state: np.ndarray, actions: np.ndarray | None, spec: EnvSpec, flow_bound: np.ndarray,
               flow_now: np.ndarray | None = None):
    """Where (h) the flow queries of one step can lie: centre (N, 3) and half-extent (N, 3) per axis.

    The UAV moves by ∫ (V e(ψ, ϑ) + u) dt over Δt, e = (cos ϑ cos ψ, sin ϑ, cos ϑ sin ψ), with the yaw
    and pitch moving from (ψ, ϑ) by the action's (Δψ, Δϑ). Per axis, V e lies in V × the range of that
    component of e over the angles passed, and u within ±``flow_bound`` (the largest |u|, |v|, |w| read
    so far, U_inf), or, given ``flow_now`` (N, 3) (the flow at each UAV now, U_inf), within ``flow_now``
    ± :data:`FLOW_MARGIN` (a prediction: the rms change of the flow a UAV meets over one Δt is about
    0.16 U_inf on the default flow, so a step that leaves it is rare, and the env then reruns the step
    on the bounded box). So after τ the displacement lies in τ × [lo, hi] of the two summed, and over
    τ ∈ [0, Δt] in [min(0, Δt lo), max(0, Δt hi)]. ``actions`` (N, 3) (V, Δψ, Δϑ) gives the step's own
    range; None, any action of the action box (the next step, for prefetching). Everything is widened
    by one RK4 substep, where the last stage of a substep queries. Neither box decides a number the env
    returns: a query outside it misses and the step reruns on a wider one."""
    n = len(state)
    centre, half = np.empty((n, 3)), np.empty((n, 3))
    no_rows = np.zeros((0, 3))
    K.flight_boxes(np.ascontiguousarray(state, np.float64),
                   no_rows if actions is None else np.ascontiguousarray(actions, np.float64), actions is None,
                   spec.params, np.ascontiguousarray(flow_bound, np.float64),
                   no_rows if flow_now is None else np.ascontiguousarray(flow_now, np.float64), flow_now is not None,
                   FLOW_MARGIN, centre, half)
    return centre, half


def episode_info(totals: dict, done: np.ndarray) -> dict:
    """Batched ``info[EPISODE_KEY]`` in gymnasium's nested-info layout: each total (N,) with 0 where
    ``done`` is False, and its ``_key`` mask (as SyncVectorEnv batches the single env's dict)."""
    out = {}
    for key, value in totals.items():
        out[key] = np.where(done, value, np.zeros((), value.dtype))
        out["_" + key] = done.copy()
    return out


def generator_from_state(state: dict) -> np.random.Generator:
    """A numpy Generator with the bit-generator state ``state`` (``rng.bit_generator.state``)."""
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64"):
        fail(f"env state: not a numpy bit-generator state: {str(state)[:80]}")
    bit_generator = getattr(np.random, name)()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def action_space(spec: EnvSpec) -> spaces.Box:
    """Box (V, Δψ, Δϑ): V ∈ [-V_max, V_max], Δψ, Δϑ ∈ [-turn_max, turn_max]."""
    high = np.array([spec.speed_max, spec.turn_max, spec.turn_max], np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


def observation_space(spec: EnvSpec, obs_mode: str) -> spaces.Space:
    """The flat Box (8 + n_rays,) or the Dict(main_obs, flow_obs (L, 3), flow_patch (C, P, P))."""
    if obs_mode not in OBS_MODES:
        fail(f"obs_mode: expected one of {OBS_MODES}, got {obs_mode!r}")
    low = -np.ones(spec.obs_dim, np.float32)
    low[4] = 0.0
    low[K.N_PROPRIO:] = 0.0
    low[K.N_PROPRIO + spec.n_rays:] = A.neighbour_low(spec)
    main = spaces.Box(low, np.ones(spec.obs_dim, np.float32), dtype=np.float32)
    if obs_mode == "flat":
        return main
    clip = float(spec.params[K.P_FLOW_CLIP])
    return spaces.Dict({
        "main_obs": main,
        "flow_obs": spaces.Box(-clip, clip, (spec.flow_history, 3), np.float32),
        "flow_patch": spaces.Box(-clip, clip, (spec.patch_channels, spec.patch_size, spec.patch_size), np.float32),
    })


KERNEL_FIELDS = ("_step_kernel", "_reset_kernel", "_patch_kernel")  # a BatchCore's numba kernels (of env.kernels)


class BatchCore:
    """State, observation and per-step output arrays of N UAVs in one flow (see kernels.py for shapes).

    ``parallel``: numba threads over the UAVs (``numba.set_num_threads`` bounds them), on the
    ``workqueue`` layer unless the process chose a layer first; else one thread.
    ``flow_obs``: ``simulated`` or ``onboard`` (see :class:`~urbannav_cli.env.UrbanFlowNavVec`); it
    sets the ``P_FLOW_OBS`` slot of this core's copy of the params.

    The flow is any :class:`~urbannav_cli.flow.source.FlowSource`: every kernel call goes through its
    ``run_resident`` with the neighbourhood its queries can reach (``_flight``, ``_around``), and a done
    step or reset tells it what comes next (:meth:`prefetch_next`); the source decides what that costs.
    """

    def __init__(self, n: int, spec: EnvSpec, flow: FlowSource, obs_mode: str, parallel: bool = False,
                 flow_obs: str = "simulated"):
        if flow_obs not in FLOW_OBS_MODES:
            fail(f"flow_obs: expected one of {', '.join(FLOW_OBS_MODES)}, got {flow_obs!r}")
        if flow_obs == "onboard":
            params = spec.params.copy()
            params[K.P_FLOW_OBS] = 1.0
            spec = dataclasses.replace(spec, params=params)
        self.flow_obs = flow_obs
        if parallel:
            prefer_threading_layer()
        self.n = int(n)
        self.parallel = parallel
        self._step_kernel = K.step_batch if parallel else K.step_batch_serial
        self._reset_kernel = K.reset_batch if parallel else K.reset_batch_serial
        self.spec = spec
        self.flow = flow
        self.obs_mode = obs_mode
        self.with_flow = obs_mode == "dict"
        self._patch_kernel = K.patch_batch if parallel else K.patch_batch_serial
        # A source of bounded residency (the block pool) gets the flow patch in a second phase of each
        # step, around where the UAVs ended it (`step`), so no one residency set spans both the flight
        # and the patch around its end.
        self._patch_later = flow.bounded_residency and self.with_flow and flow_obs == "simulated"
        self.data = flow.kernel_source  # constant: never part of the episode state (STATE_FIELDS)
        # the flow patch is a horizontal (x-z) slice turned with the heading: its half-diagonal along x
        # and z, nothing along y (per-axis reach, h; a cube of the diagonal overfilled the pool at 250³);
        # none when no patch is sampled apart (flat observations, onboard flow history, one-phase steps)
        half = 0.5 * (spec.patch_size - 1) * float(spec.params[K.P_PATCH_SPACING]) * np.sqrt(2.0)
        self._patch_reach = np.array([half, 0.0, half]) if self._patch_later else np.zeros(3)
        flow.check_capacity(int(n), self._still_air_reach(), float(spec.params[K.P_DT]), f"{int(n)} UAVs")
        if self._patch_later:
            flow.check_capacity(int(n), self._patch_reach, 0.0, f"the flow patches of {int(n)} UAVs")
        self.flow_geom = kernel_geometry(flow)  # fg of flow/block_kernels.py
        self.snapshot_range = (int(flow.first_snapshot), int(flow.first_snapshot) + int(flow.n_times))
        n, s = self.n, spec
        self.state = np.zeros((n, 5))  # x, y, z, ψ, ϑ
        self.ground_velocity = np.zeros((n, 3))
        self.target = np.zeros((n, 3))
        self.time = np.zeros(n)
        self.steps = np.zeros(n, np.int64)
        self.d_target = np.zeros(n)
        self.rays = np.zeros((n, s.n_rays))
        self.obs = np.zeros((n, s.obs_dim), np.float32)
        hist = (n, s.flow_history, 3) if self.with_flow else (n, 1, 3)
        patch = (n, s.patch_channels, s.patch_size, s.patch_size) if self.with_flow else (n, 1, 1, 1)
        self.flow_hist = np.zeros(hist, np.float32)
        self.patch = np.zeros(patch, np.float32)
        # what the step kernel writes the patch into: nothing (size 0) when `_write_patches` fills it after
        self._step_patch = np.zeros((n, s.patch_channels, 0, 0), np.float32) if self._patch_later else self.patch
        self.active = np.zeros(n, np.bool_)
        self.reward = np.zeros(n)
        self.terms = np.zeros((n, K.N_TERMS))
        self.outcome = np.zeros(n, np.int64)
        self.energy = np.zeros(n)
        self.path = np.zeros(n)
        self.flow_now = np.zeros((n, 3))
        self.snapshot = np.zeros(n, np.int64)
        self.start = np.zeros((n, 3))  # the episode's start and (yaw, pitch) as drawn or given (before the
        self.heading = np.zeros((n, 2))  # yaw wrap and pitch clip): the info's start and heading
        # per-episode totals
        self.ep_totals = np.zeros((n, 3))  # return, energy, path length of the running episode
        self._actions = np.zeros((n, 3))
        self._act_low = np.array([-s.speed_max, -s.turn_max, -s.turn_max])
        self._act_high = -self._act_low
        # the shared airspace (env/airspace.py) with n_uavs > 1, else None: its arrays and info keys
        self.airspace = spec.airspace if spec.airspace.shared else None
        self.state_fields: tuple[str, ...] = STATE_FIELDS
        self.info_keys: tuple[str, ...] = INFO_KEYS
        if self.airspace is not None:
            A.attach(self)
            self.state_fields, self.info_keys = STATE_FIELDS + A.STATE_FIELDS, INFO_KEYS + A.INFO_KEYS

    # ---- checkpoint state -----------------------------------------------------------------------
    def get_state(self) -> dict:
        """Copies of the :data:`STATE_FIELDS` arrays, and the airspace's (the episode state; never the flow)."""
        return {name: getattr(self, name).copy() for name in self.state_fields}

    def set_state(self, state: dict) -> None:
        """Copy :meth:`get_state`'s arrays back in place; a missing field or another shape or dtype is refused
        (a missing :data:`LATER_STATE_FIELDS` field, from a state saved before it existed, is NaN)."""
        state = dict(state)
        for name in LATER_STATE_FIELDS:
            if name not in state:
                state[name] = np.full_like(getattr(self, name), np.nan)
        for name in self.state_fields:
            if name not in state:
                fail(f"env state: missing array {name!r}")
            current, value = getattr(self, name), np.asarray(state[name])
            if value.shape != current.shape or value.dtype != current.dtype:
                fail(f"env state: {name} is {value.dtype}{list(value.shape)}, this env needs "
                     f"{current.dtype}{list(current.shape)}")
        for name in self.state_fields:
            getattr(self, name)[...] = state[name]

    # ---- episodes -------------------------------------------------------------------------------
    def draw_episode(self, rng: np.random.Generator, options: dict | None, row: int | None) -> dict:
        """Sample an episode from ``rng`` and override it with the fixed values in ``options``
        (``row`` selects the per-env entry of batched options; None: unbatched)."""
        episode = sample_episode(rng, self.spec, self.snapshot_range)
        for key in ("start", "target", "snapshot", "heading"):
            if options and options.get(key) is not None:
                value = np.asarray(options[key])
                episode[key] = value[row] if row is not None else value
        return self._checked(episode)

    def _checked(self, ep: dict) -> dict:
        out: dict = {}  # arrays, and the snapshot (int)
        for key, shape in (("start", (3,)), ("target", (3,)), ("heading", (2,))):
            value = np.asarray(ep[key], np.float64)
            if value.shape != shape or not np.all(np.isfinite(value)):
                fail(f"reset options {key}: expected {shape} finite values, got {ep[key]!r}")
            out[key] = value
        for key in ("start", "target"):
            p = out[key]
            if np.any(p < self.spec.lower) or np.any(p > self.spec.upper):
                fail(f"reset options {key}: {p.tolist()} is outside the domain")
            if K.in_solid(p[0], p[1], p[2], self.spec.buildings):
                fail(f"reset options {key}: {p.tolist()} is inside a building or the ground")
        snap = ep["snapshot"]
        if not float(snap).is_integer() or not self.snapshot_range[0] <= int(snap) < self.snapshot_range[1]:
            lo, hi = self.snapshot_range
            fail(f"reset options snapshot: {snap!r} is not a snapshot of this split [{lo}, {hi})")
        out["snapshot"] = int(snap)
        return out

    def start_episodes(self, rows: np.ndarray, episodes: list[dict]) -> None:
        """Put the UAVs ``rows`` at their episode's start and write their first observation."""
        rows = np.asarray(rows, np.int64)
        for i, ep in zip(rows, episodes):
            yaw = K.wrap_angle(float(ep["heading"][0]))
            pitch = float(np.clip(ep["heading"][1], -self.spec.pitch_max, self.spec.pitch_max))
            self.state[i] = (*ep["start"], yaw, pitch)
            self.target[i] = ep["target"]
            self.snapshot[i] = ep["snapshot"]
            self.start[i] = ep["start"]
            self.heading[i] = ep["heading"]
            self.time[i] = self.flow.t0 + (ep["snapshot"] - self.snapshot_range[0]) * self.flow.dt
        self.steps[rows] = 0
        self.active[rows] = True
        self.ep_totals[rows] = 0.0
        self.outcome[rows] = K.RUNNING
        # the start's neighbourhood (the reset does not move the UAV); the kernel rewrites every output
        # of ``rows``, so a rerun needs no restore
        reset = partial(self._reset_kernel, rows, self.state, self.target, self.time, self.d_target, self.data,
                        self.flow_geom, self.spec.buildings, self.spec.params, self.spec.elevations,
                        self.spec.azimuths, self.rays, self.obs, self.flow_hist, self.patch, self.with_flow,
                        self.flow_now)
        self.flow.run_resident(reset, partial(self._around, rows), count_retries=False)
        self.ground_velocity[rows] = self.flow_now[rows]  # at rest relative to the air: u_g = u_flow
        A.after_reset(self, rows)

    # ---- stepping -------------------------------------------------------------------------------
    def checked_actions(self, actions) -> np.ndarray:
        """(N, 3) float64 actions, clipped to the action box; NaN/Inf → UrbannavError naming the env."""
        a = np.asarray(actions)
        if a.size != 3 * self.n:
            fail(f"action: expected {self.n} x 3 values (V, dpsi, dtheta), got shape {a.shape}")
        a = a.reshape(self.n, 3)
        bad = K.clip_actions(a, self._act_low, self._act_high, self._actions)
        if bad >= 0:
            row, col = divmod(bad, 3)
            fail(f"action: non-finite value {float(a[row, col])} in component {col} "
                 f"(V, dpsi, dtheta) of env {row}")
        return self._actions

    def step(self, actions) -> None:
        """Advance all active UAVs one Δt; results land in reward/terms/outcome/energy/path/flow_now.

        On a source of bounded residency (the block pool) with a simulated flow patch the step has two
        phases with the same numbers as one: the kernel flies the UAVs and writes everything but the
        patch, on the blocks within their travel; then the patches are sampled on the blocks around
        where the UAVs are now."""
        a = self.checked_actions(actions)
        before = A.before_step(self)
        fly = partial(self._step_kernel, self.active, a, self.state, self.ground_velocity, self.target, self.time,
                      self.steps, self.d_target, self.data, self.flow_geom, self.spec.buildings, self.spec.params,
                      self.spec.elevations, self.spec.azimuths, self.rays, self.obs, self.flow_hist,
                      self._step_patch, self.with_flow, self.reward, self.terms, self.outcome, self.energy,
                      self.path, self.flow_now, self.ep_totals)
        self.flow.run_resident(fly, partial(self._flight, a, {}))
        if self._patch_later:
            self._write_patches()
        A.after_step(self, before)

    # ---- pickling -------------------------------------------------------------------------------
    def __getstate__(self) -> dict:
        """Everything but what the flow and the kernel module give again: ``data`` (the flow's arrays as
        the kernels read them; the flow pickles itself by reference, flow/dense.py) and the numba kernels
        (by name: a pickled dispatcher would be compiled afresh, uncached, where it is unpickled)."""
        state = self.__dict__.copy()
        del state["data"]
        for name in KERNEL_FIELDS:
            state[name] = state[name].__name__
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        for name in KERNEL_FIELDS:
            setattr(self, name, getattr(K, state[name]))
        self.data = self.flow.kernel_source

    # ---- the flow source's neighbourhoods ----------------------------------------------------------
    def _still_air_reach(self) -> np.ndarray:
        """How far (h, per axis x, y, z) from a UAV its flight over one step can reach before any flow
        was read: V_max Δt plus one RK4 substep, the widest :func:`flight_box` with a zero flow bound
        (what the flow source's capacity check at start sizes one time level by)."""
        p = self.spec.params
        return np.full(3, self.spec.speed_max * float(p[K.P_DT]) * (1.0 + 1.0 / float(p[K.P_SUBSTEPS])))

    def _flight(self, actions: np.ndarray, saved: dict, attempt: int, bound: np.ndarray) -> Neighbourhood:
        """The neighbourhood of the active UAVs' flight over this step under ``actions`` (:func:`flight_box`):
        first the box the flow now at each UAV predicts, then, after the state was restored from ``saved``
        (filled at try 0 with the pre-step :data:`STATE_FIELDS`), the box of the flow ``bound`` (U_inf),
        doubled per further retry."""
        if attempt == 0:
            saved.update((name, getattr(self, name).copy()) for name in STATE_FIELDS)
        else:
            for name in STATE_FIELDS:
                getattr(self, name)[...] = saved[name]
        centre, half = flight_box(self.state, actions, self.spec, bound, self.flow_now if attempt == 0 else None)
        return (np.flatnonzero(self.active), centre, self.time, half * 2 ** max(attempt - 1, 0),
                float(self.spec.params[K.P_DT]))

    def _around(self, rows: np.ndarray, attempt: int, bound: np.ndarray) -> Neighbourhood:
        """The neighbourhood of ``rows`` where they are now, at their time: the flow patch's reach,
        doubled per retry (a reset and the step's patch phase, neither of which moves a UAV)."""
        return rows, self.state, self.time, self._patch_reach * 2 ** attempt, 0.0

    def prefetch_next(self) -> None:
        """Tell the flow source what the next step of the active UAVs reads (:meth:`_ahead`), so that a
        block pool reads it while the policy's forward pass runs. The envs call this when a step or reset
        is done (after the resets of that step). Residency only: the next step reads what it needs in
        any case, with the same numbers."""
        self.flow.prefetch(self._ahead)

    def _ahead(self, bound: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[Request]]:
        """The next step's neighbourhoods: the flight from where each active UAV now is under any action
        in the flow it meets now (:func:`flight_box`, ``bound`` the flow bound, U_inf) and, with a flow
        patch sampled apart, the patch around where it would end at its present ground velocity."""
        dt = float(self.spec.params[K.P_DT])
        centre, half = flight_box(self.state, None, self.spec, bound, self.flow_now)
        requests: list[Request] = [(centre, 0.0, half, dt)]
        if self._patch_later:
            requests.append((self.state[:, :3] + dt * self.ground_velocity, dt, AHEAD_FACTOR * self._patch_reach, 0.0))
        return np.flatnonzero(self.active), self.time, requests

    def _write_patches(self) -> None:
        """The step's second phase: the flow patches of the active UAVs at their new state and time, on
        the neighbourhood of the patch's reach (:meth:`_around`). The kernel rewrites every patch of
        ``rows``: a rerun needs no restore."""
        rows = np.flatnonzero(self.active)
        patches = partial(self._patch_kernel, rows, self.state, self.time, self.data, self.flow_geom,
                          self.spec.params, self.patch)
        self.flow.run_resident(patches, partial(self._around, rows))

    def flow_stats(self) -> dict:
        """The flow source's residency counters (the block pool's :meth:`BlockFlow.stats`; empty for a DenseFlow)."""
        return self.flow.stats()

    def observation(self, rows=slice(None)):
        """A copy of the observation of ``rows``: (k, D) float32, or the dict of arrays."""
        if not self.with_flow:
            return self.obs[rows].copy()
        return {"main_obs": self.obs[rows].copy(), "flow_obs": self.flow_hist[rows].copy(),
                "flow_patch": self.patch[rows].copy()}

    def step_info(self) -> dict:
        """Per-env arrays of this step (:data:`INFO_KEYS`): every reward term, outcome, energy, path_length,
        flow_next, d_target, and the running episode's snapshot, start, target and heading."""
        info: dict[str, np.ndarray] = {name: self.terms[:, k].copy() for k, name in enumerate(K.TERM_NAMES)}  # the STEP_KEYS
        info.update(outcome=self.outcome.copy(), energy=self.energy.copy(), path_length=self.path.copy(),
                    flow_next=self.flow_now.copy(), d_target=self.d_target.copy())
        info.update(self.episode_values())
        A.step_info(self, info)
        return info

    def reset_info(self) -> dict:
        """Per-env arrays of a reset, the same :data:`INFO_KEYS` as :meth:`step_info`: the reward terms,
        energy and path_length 0, outcome 0 (running), flow_next and d_target at the start, and the episode's
        snapshot, start, target and heading."""
        info = self.step_info()
        for name in K.TERM_NAMES + ("outcome", "energy", "path_length"):
            info[name][...] = 0
        return info

    def episode_values(self) -> dict:
        """The running episodes' :data:`EPISODE_INFO_KEYS` (copies): snapshot, start, target, heading."""
        return {"snapshot": self.snapshot.copy(), "start": self.start.copy(), "target": self.target.copy(),
                "heading": self.heading.copy()}

    def episode_totals(self) -> dict:
        """Per-env totals of the current episode: r (return), l (length), outcome, energy, path_length."""
        totals = {"r": self.ep_totals[:, 0].copy(), "l": self.steps.copy(), "outcome": self.outcome.copy(),
                  "energy": self.ep_totals[:, 1].copy(), "path_length": self.ep_totals[:, 2].copy()}
        A.episode_totals(self, totals)
        return totals
