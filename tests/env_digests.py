"""sha256 digests of fixed-seed rollouts of the env (obs, rewards, flags and every info array), recorded
in ``env_digests.json`` before the shared-airspace mode existed: with ``env.airspace.n_uavs = 1`` the
env must still give these bits (``test_airspace.py``). Run as a script to print the digests of the
current code: ``python tests/env_digests.py`` (from the repository root, package importable)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

DIGESTS_PATH = Path(__file__).resolve().parent / "env_digests.json"
STEPS = 100
NUM_ENVS = 6


def _feed(h, value) -> None:
    """Hash ``value`` (arrays, scalars, nested dicts in sorted key order) into ``h``."""
    if isinstance(value, dict):
        for key in sorted(value):
            h.update(key.encode())
            _feed(h, value[key])
        return
    arr = np.asarray(value)
    h.update(str(arr.dtype).encode() + str(arr.shape).encode())
    h.update(np.ascontiguousarray(arr).tobytes())


def _actions(rng: np.random.Generator, space, n: int | None) -> np.ndarray:
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    shape = (n, 3) if n else (3,)
    return (rng.uniform(-1.2, 1.2, shape) * high).clip(1.3 * low, 1.3 * high).astype(np.float32)


def _rollout(env, reset_seed: int, action_seed: int, actions_of, restart: bool) -> str:
    """Digest of a reset with ``reset_seed`` and :data:`STEPS` steps of ``actions_of(rng)``; with
    ``restart`` (a single env) an unseeded reset after every episode end."""
    h = hashlib.sha256()
    obs, info = env.reset(seed=reset_seed)
    _feed(h, {"obs": obs, "info": info})
    rng = np.random.default_rng(action_seed)
    for _ in range(STEPS):
        obs, reward, term, trunc, info = env.step(actions_of(rng))
        _feed(h, {"obs": obs, "reward": reward, "term": term, "trunc": trunc, "info": info})
        if restart and (term or trunc):
            obs, info = env.reset()
            _feed(h, {"obs": obs, "info": info})
    return h.hexdigest()


def vec_digest(cfg: dict, obs_mode: str, autoreset: str, flow=None) -> str:
    """Digest of :data:`STEPS` steps of ``UrbanFlowNavVec(NUM_ENVS)`` reset with seed 7, actions from
    ``default_rng(11)`` (some outside the box: clipped)."""
    from urbannav_cli.env import UrbanFlowNavVec

    env = UrbanFlowNavVec(NUM_ENVS, cfg, flow=flow, obs_mode=obs_mode, autoreset=autoreset, parallel=False)
    return _rollout(env, 7, 11, lambda rng: _actions(rng, env.single_action_space, NUM_ENVS), False)


def single_digest(cfg: dict, obs_mode: str, flow=None) -> str:
    """Digest of :data:`STEPS` steps of ``UrbanFlowNav`` reset with seed 5 (reset again, unseeded, at
    every episode end), actions from ``default_rng(13)``."""
    from urbannav_cli.env import UrbanFlowNav

    env = UrbanFlowNav(cfg, flow=flow, obs_mode=obs_mode)
    return _rollout(env, 5, 13, lambda rng: _actions(rng, env.action_space, None), True)


CASES = {  # name -> (kind, obs_mode, autoreset)
    "vec_flat_same_step": ("vec", "flat", "same_step"),
    "vec_dict_next_step": ("vec", "dict", "next_step"),
    "single_flat": ("single", "flat", None),
    "single_dict": ("single", "dict", None),
}


def digests(cfg: dict) -> dict[str, str]:
    """Every :data:`CASES` digest on ``cfg``'s analytic flow."""
    out = {}
    for name, (kind, obs_mode, autoreset) in CASES.items():
        out[name] = vec_digest(cfg, obs_mode, autoreset) if kind == "vec" else single_digest(cfg, obs_mode)
    return out


if __name__ == "__main__":
    from urbannav_cli.common.config import load_config

    print(json.dumps(digests(load_config()), indent=1, sort_keys=True))
