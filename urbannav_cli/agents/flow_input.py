"""What the flow-aware agent's flow inputs hold (``agents.flow_gtrxl.flow_input``, docs/agents.md).

- ``simulated``: the env's ``flow_obs`` (the simulated flow at the UAV over the last L steps) and
  ``flow_patch`` (the simulated flow around it), unchanged;
- ``onboard``: built by the env itself (``UrbanFlowNavVec(..., flow_obs="onboard")``, see
  :mod:`urbannav_cli.env.kernels`): the flow history is the UAV's ground velocity minus its
  commanded air velocity over each step, and the patch is zeros;
- ``zero`` and ``shuffle``: applied here, by :class:`FlowInputWrapper` between the env and the
  agent: ``zero`` replaces ``flow_obs`` and ``flow_patch`` with zeros; ``shuffle`` gives each UAV
  the flow inputs (history and patch together) of another UAV of the batch, a fresh random cyclic
  permutation (no UAV keeps its own) every step, drawn from a generator seeded by the run's seed.

Why zero/shuffle sit at the agent input and not in the env: they are ablations of what the agent
is fed, not of what a UAV can sense, and they need the whole batch (shuffle). As a wrapper around
the vector env they reach every consumer of observations the same way (the rollout, the bootstrap
of ``info["final_obs"]``, which gets the same permutation as the step's observation, and the
evaluation), the PPO core and the networks stay untouched, and the shuffle generator's state
travels with the env state in the checkpoints (exact resume). The auxiliary InfoNCE target
(``info["flow_next"]``) is the simulated flow at the UAV itself in every mode.
"""

from __future__ import annotations

import numpy as np

from ..common.errors import fail

FLOW_KEYS = ("flow_obs", "flow_patch")
WRAPPED_INPUTS = ("zero", "shuffle")


def cyclic_permutation(rng: np.random.Generator, n: int) -> np.ndarray:
    """A uniformly random n-cycle as an index array ``p`` (n,): UAV ``i`` receives the inputs of
    UAV ``p[i] != i`` (for n >= 2)."""
    order = rng.permutation(n)
    perm = np.empty(n, np.int64)
    perm[order] = np.roll(order, -1)
    return perm


class FlowInputWrapper:
    """A vector env whose dict observations' flow inputs are zeroed or shuffled between its UAVs.

    Delegates everything else to the wrapped env (spaces, ``batch``, ``num_envs``, ...). ``seed``
    seeds the shuffle generator; :meth:`get_state` / :meth:`set_state` include its state.
    """

    def __init__(self, env, mode: str, seed: int):
        if mode not in WRAPPED_INPUTS:
            fail(f"agents.flow_gtrxl.flow_input: the wrapper handles {', '.join(WRAPPED_INPUTS)}, got {mode!r}")
        if getattr(env, "obs_mode", "dict") != "dict":
            fail(f"agents.flow_gtrxl.flow_input: {mode} needs the dict observation (arch flow-gtrxl)")
        if mode == "shuffle" and env.num_envs < 2:
            fail(f"agents.flow_gtrxl.flow_input: shuffle needs at least 2 UAVs in the batch, got {env.num_envs}")
        self.env, self.mode = env, mode
        self.rng = np.random.default_rng([int(seed), 0x5F10])  # its own stream, independent of the env's
        self.last_permutation: np.ndarray | None = None

    def __getattr__(self, name):
        return getattr(self.env, name)

    def _transform(self, obs: dict, perm: np.ndarray | None) -> dict:
        out = dict(obs)
        for key in FLOW_KEYS:
            out[key] = np.zeros_like(obs[key]) if self.mode == "zero" else obs[key][perm]
        return out

    def _permutation(self) -> np.ndarray | None:
        if self.mode != "shuffle":
            return None
        self.last_permutation = cyclic_permutation(self.rng, self.env.num_envs)
        return self.last_permutation

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._transform(obs, self._permutation()), info

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        perm = self._permutation()
        if "final_obs" in info:
            info = dict(info, final_obs=self._transform(info["final_obs"], perm))
        return self._transform(obs, perm), reward, terminated, truncated, info

    def get_state(self) -> dict:
        return {"env": self.env.get_state(), "flow_input_rng": self.rng.bit_generator.state}

    def set_state(self, state: dict) -> None:
        if "flow_input_rng" not in state:
            fail("env state: no flow_input_rng (saved without the flow-input wrapper)")
        self.env.set_state(state["env"])
        self.rng.bit_generator.state = state["flow_input_rng"]


def apply_flow_input(venv, mode: str, seed: int):
    """``venv`` as the agent should see it for ``flow_input`` ``mode`` (wrapped for zero/shuffle)."""
    return FlowInputWrapper(venv, mode, seed) if mode in WRAPPED_INPUTS else venv


def env_flow_obs(mode: str) -> str:
    """The env's own ``flow_obs`` mode for ``flow_input`` ``mode``: ``onboard`` or ``simulated``."""
    return "onboard" if mode == "onboard" else "simulated"
