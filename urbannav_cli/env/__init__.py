"""UrbanFlowNav: the gymnasium environment of UAV navigation in the 3D urban flow (single and batched).

Importing this package registers ``urbannav/UrbanFlowNav-v0`` with gymnasium::

    import gymnasium as gym, urbannav_cli.env
    env = gym.make("urbannav/UrbanFlowNav-v0")            # analytic flow, packaged defaults
    venv = UrbanFlowNavVec(64, cfg, flow=make_flow(cfg))   # 64 UAVs, one numba call per step (SAME_STEP)
    venv = gym.make_vec("urbannav/UrbanFlowNav-v0", num_envs=64,
                        vectorization_mode="vector_entry_point")  # the same, in gymnasium's NEXT_STEP mode

Clients: ``urbannav_cli.env.sb3.UrbanFlowNavSB3`` (a stable-baselines3 VecEnv); the gymnasium vector
wrappers (``NormalizeObservation``, ``RecordEpisodeStatistics``) on the NEXT_STEP env; TorchRL's ``GymEnv``
on the registered id. Runnable examples: ``examples/`` in the repository.
"""

from __future__ import annotations

import gymnasium as gym

from ..common.vocabulary import OUTCOME_NAMES
from .core import EPISODE_KEY
from .episodes import analytic_flow, make_flow, sample_pairs
from .kernels import TERM_NAMES
from .params import EnvSpec, env_spec
from .uav_env import UrbanFlowNav
from .vector_env import UrbanFlowNavVec

ENV_ID = "urbannav/UrbanFlowNav-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="urbannav_cli.env.uav_env:UrbanFlowNav",
                 vector_entry_point="urbannav_cli.env.vector_env:make_vec",
                 max_episode_steps=None, disable_env_checker=False)

__all__ = ["ENV_ID", "EPISODE_KEY", "OUTCOME_NAMES", "TERM_NAMES", "EnvSpec", "UrbanFlowNav", "UrbanFlowNavVec",
           "analytic_flow", "env_spec", "make_flow", "sample_pairs"]
