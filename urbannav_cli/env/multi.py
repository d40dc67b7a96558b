"""``UrbanAirspace``: one shared airspace (``env.airspace``, docs/multi.md) as a PettingZoo ``ParallelEnv``.

Agents ``uav_0`` .. ``uav_{N-1}``, N = ``env.airspace.n_uavs``; each agent's observation and action
spaces are those of :class:`~urbannav_cli.env.UrbanFlowNav` (with the neighbour observation when
``env.airspace.neighbours`` > 0). An agent whose episode ends (success, crash, out of bounds,
conflict, timeout) leaves ``agents``; the episode is over when ``agents`` is empty, and ``reset``
starts the next one. It runs an :class:`~urbannav_cli.env.UrbanFlowNavVec` of N rows without
autoreset, so its numbers are those of the vector form: airspace ``a`` of an ``UrbanFlowNavVec`` of
A · N rows reset with seed s flies as an ``UrbanAirspace`` reset with seed ``s + a N`` (UAV i's
episode is drawn from seed ``s + i``). The vector form is what training uses (``urbannav train``: one
shared policy over every UAV of every airspace).

Needs the ``multi`` extra (``pip install '.[multi]'``, PettingZoo).
"""

from __future__ import annotations

import numpy as np
from pettingzoo import ParallelEnv

from ..common.config import load_config
from ..common.errors import fail
from .core import EPISODE_KEY
from .params import env_spec
from .vector_env import UrbanFlowNavVec


class UrbanAirspace(ParallelEnv):
    """N UAVs in one airspace of the urban flow (module docstring).

    ``UrbanAirspace(cfg=None, flow=None, split="train", obs_mode="flat", index_dir=None,
    flow_obs="simulated")``: the arguments of :class:`~urbannav_cli.env.UrbanFlowNavVec`; ``cfg``
    sets N (``env.airspace.n_uavs``, 1 allowed).

    ``reset(seed=s, options=...)``: UAV i's episode from seed s + i; options as
    ``UrbanFlowNavVec.reset``'s (``start`` (N, 3), ``target`` (N, 3), ``snapshot`` (N,), ``heading``
    (N, 2), one row per UAV). ``step(actions)``: an action (3,) (V, Δψ, Δϑ) for every agent in
    ``agents``; returns per-agent observations, rewards (float), terminated and truncated (bool) and
    infos (the env's per-step info of that UAV: every reward term, r_conflict, conflict, outcome, ...,
    and ``episode_totals`` at its end) of the agents that flew the step.
    """

    metadata = {"name": "urbannav_airspace_v0", "render_modes": []}

    def __init__(self, cfg: dict | None = None, flow=None, split: str = "train", obs_mode: str = "flat",
                 index_dir=None, flow_obs: str = "simulated"):
        cfg = load_config() if cfg is None else cfg
        n = env_spec(cfg).airspace.n_uavs
        self.vec = UrbanFlowNavVec(n, cfg, flow=flow, split=split, obs_mode=obs_mode, autoreset=False,
                                   index_dir=index_dir, parallel=False, flow_obs=flow_obs)
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.render_mode = None
        self._observation_spaces = {a: self.vec.single_observation_space for a in self.possible_agents}
        self._action_spaces = {a: self.vec.single_action_space for a in self.possible_agents}
        self._actions = np.zeros((n, 3))

    def observation_space(self, agent):
        return self._observation_spaces[agent]

    def action_space(self, agent):
        return self._action_spaces[agent]

    def _row(self, batch, i: int):
        return {k: v[i] for k, v in batch.items()} if isinstance(batch, dict) else batch[i]

    def _info(self, info: dict, i: int) -> dict:
        out = {k: v[i] for k, v in info.items() if not k.startswith("_") and k != EPISODE_KEY}
        if EPISODE_KEY in info and info["_" + EPISODE_KEY][i]:
            out[EPISODE_KEY] = {k: v[i].item() for k, v in info[EPISODE_KEY].items() if not k.startswith("_")}
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self.vec.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return ({a: self._row(obs, i) for i, a in enumerate(self.agents)},
                {a: self._info(info, i) for i, a in enumerate(self.agents)})

    def step(self, actions: dict):
        live = self.agents
        self._actions[...] = 0.0  # the idle UAVs' rows: not flown
        for agent in live:
            if agent not in actions:
                fail(f"step: no action for {agent} (every agent in agents needs one)")
            self._actions[self.possible_agents.index(agent)] = np.asarray(actions[agent], np.float64).reshape(3)
        obs, reward, terminated, truncated, info = self.vec.step(self._actions)
        rows = [self.possible_agents.index(a) for a in live]
        out = ({a: self._row(obs, i) for a, i in zip(live, rows)}, {a: float(reward[i]) for a, i in zip(live, rows)},
               {a: bool(terminated[i]) for a, i in zip(live, rows)}, {a: bool(truncated[i]) for a, i in zip(live, rows)},
               {a: self._info(info, i) for a, i in zip(live, rows)})
        self.agents = [a for a, i in zip(live, rows) if not (terminated[i] or truncated[i])]
        return out

    def close(self) -> None:
        self.vec.close()
