"""``UrbanFlowNavSB3``: the batched env as a stable-baselines3 ``VecEnv`` (one numba call per step).

    from stable_baselines3 import PPO
    from urbannav_cli.env.sb3 import UrbanFlowNavSB3
    venv = UrbanFlowNavSB3(16, cfg)            # or UrbanFlowNavSB3(an existing SAME_STEP vector env)
    PPO("MlpPolicy", venv).learn(10_000)

SB3's contract (what its ``DummyVecEnv`` does): ``step_wait`` returns ``(obs, rewards (N,) float32,
dones (N,) bool, infos)``, ``infos`` a list of N dicts; where an episode ended, ``obs`` already holds
the next episode's first observation and ``infos[i]`` holds ``terminal_observation`` (the ended
episode's last observation, which SB3 uses to bootstrap a truncated episode) and
``TimeLimit.truncated`` (truncated and not terminated). Without those two SB3 silently treats every
time-limit end as a true terminal. ``infos[i]`` also carries the env's per-step values (outcome,
reward terms, energy, …) and, at an episode's end, ``episode_totals``.

The adapter is its own monitor: at an episode's end ``infos[i]["episode"]`` holds ``{"r", "l", "t"}``
exactly as SB3's ``Monitor``/``VecMonitor`` write it (the sum of the rewards returned since the env's
reset, the step count, seconds since the adapter was made), and ``env_is_wrapped(Monitor)`` is True. So
PPO logs ``rollout/ep_rew_mean`` and ``evaluate_policy`` counts episodes without its "not wrapped with a
``Monitor``" warning, with no ``VecMonitor`` added (adding one warns that it overwrites these figures
with its own, which are the same unless a wrapper in between changes the rewards).

Needs stable-baselines3 (a test extra), imported only when this module is.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ..common.errors import fail
from .vector_env import UrbanFlowNavVec


def _row(obs, i: int | np.integer):
    """Env ``i``'s entry of a batched observation (array or dict of arrays), as its own copy."""
    if isinstance(obs, dict):
        return {k: np.array(v[i]) for k, v in obs.items()}
    return np.array(obs[i])


def per_env_infos(info: dict, n: int) -> list[dict[str, Any]]:
    """gymnasium's batched info (arrays with ``_key`` masks, nested dicts) → SB3's list of N dicts.
    Only entries whose mask is set are copied; ``final_obs``/``final_info`` are left out."""
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, value in info.items():
        if key.startswith("_") or key in ("final_obs", "final_info"):
            continue
        mask = np.asarray(info.get("_" + key, np.ones(n, np.bool_)), np.bool_)
        if isinstance(value, dict):
            subs = per_env_infos(value, n)
            for i in np.flatnonzero(mask):
                out[i][key] = subs[i]
            continue
        value = np.asarray(value)
        if value.ndim == 0 or value.shape[0] != n:
            continue
        rows = value.tolist()
        for i in np.flatnonzero(mask):
            out[i][key] = rows[i]
    return out


class UrbanFlowNavSB3(VecEnv):
    """A stable-baselines3 ``VecEnv`` over :class:`UrbanFlowNavVec` (or any SAME_STEP gymnasium vector env
    that reports ``info["final_obs"]``, e.g. the tests' stand-in).

    ``UrbanFlowNavSB3(num_envs, cfg=None, **kwargs)`` builds ``UrbanFlowNavVec(num_envs, cfg, autoreset=True,
    **kwargs)``; ``UrbanFlowNavSB3(venv)`` wraps an existing one. ``seed(s)`` (SB3 calls it from the
    model's ``seed``) makes the next ``reset()`` give env i the seed s + i; ``set_options`` per-env
    reset options (``start``, ``target``, ``snapshot``, ``heading``: every env must give the same keys).
    """

    def __init__(self, venv: int | VectorEnv, cfg: dict | None = None, **kwargs):
        if not isinstance(venv, VectorEnv):
            venv = UrbanFlowNavVec(venv, cfg, autoreset=True, **kwargs)
        elif cfg is not None or kwargs:
            fail("UrbanFlowNavSB3: cfg and env arguments go with a num_envs, not with an existing env")
        if venv.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            fail(f"UrbanFlowNavSB3: needs an env in SAME_STEP autoreset mode, got "
                 f"{venv.metadata.get('autoreset_mode')}")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._t_start = time.time()  # Monitor's episode clock
        self._returns = np.zeros(self.num_envs, np.float32)
        self._lengths = np.zeros(self.num_envs, np.int32)

    # ---- the VecEnv interface -------------------------------------------------------------------
    def reset(self):
        seeds = [s for s in self._seeds if s is not None] or None
        if seeds is not None and len(seeds) < len(self._seeds):
            fail("UrbanFlowNavSB3.reset: seed either every env or none")
        options = None
        if any(self._options):
            keys = set(self._options[0])
            if any(set(o) != keys for o in self._options):
                fail("UrbanFlowNavSB3.reset: every env's options must have the same keys")
            options = {k: np.stack([np.asarray(o[k]) for o in self._options]) for k in keys}
        # one seed per env: gymnasium's vector envs take a list, though VectorEnv.reset annotates an int
        obs, info = self.venv.reset(seed=seeds, options=options)  # type: ignore[arg-type]
        self._returns[:], self._lengths[:] = 0, 0
        self.reset_infos = per_env_infos(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        terminated, truncated = np.asarray(terminated, np.bool_), np.asarray(truncated, np.bool_)
        dones = terminated | truncated
        rewards = np.asarray(rewards, np.float32)
        infos = per_env_infos(info, self.num_envs)
        self._returns += rewards
        self._lengths += 1
        ended = np.flatnonzero(dones)
        if ended.size:
            if "final_obs" not in info:
                fail(f"{type(self.venv).__name__}: an episode ended without info['final_obs']")
            t = round(time.time() - self._t_start, 6)
            for i in ended:
                infos[i]["terminal_observation"] = _row(info["final_obs"], i)
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i]["episode"] = {"r": self._returns[i], "l": self._lengths[i], "t": t}  # as VecMonitor
            self._returns[ended], self._lengths[ended] = 0, 0
        return obs, rewards, dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        fail(f"UrbanFlowNavSB3.set_attr({attr_name!r}): the batched env has no per-env attributes to set")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        fail(f"UrbanFlowNavSB3.env_method({method_name!r}): the batched env has no per-env methods")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """True for SB3's ``Monitor`` only: every env reports ``info["episode"]`` as a Monitor-wrapped one."""
        return [wrapper_class is Monitor for _ in self._get_indices(indices)]

    def get_images(self):
        return [None for _ in range(self.num_envs)]
