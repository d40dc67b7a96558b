"""Trained policies for evaluation: ``load_policy(checkpoint, cfg)`` → :class:`Policy`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..common.config import section_hash
from ..common.errors import fail
from .networks import make_agent
from .normalize import ObservationNormalizer, as_obs_dict
from .ppo import obs_to_tensors

ENV_SECTIONS = ("env", "reward", "domain", "snapshots")


def env_config_hash(cfg: dict) -> str:
    """Hash of the config sections a policy depends on (env, reward, domain, snapshots)."""
    return section_hash(cfg, *ENV_SECTIONS)


HEAD_KEYS = ("log_std_init", "critic", "feedforward_skip")  # agents.ppo keys that shape the network


def model_config(cfg: dict) -> dict:
    """The sub-config that fixes the network architecture (stored in checkpoints)."""
    ppo = cfg["agents"]["ppo"]
    heads = {k: ppo[k] for k in HEAD_KEYS if k in ppo}
    return {"agents": {"ppo": heads, **{k: cfg["agents"][k] for k in ("lstm", "gtrxl", "flow_gtrxl")}},
            "env": {k: cfg["env"][k] for k in ("flow_history", "flow_patch_channels")}}


def build_agent(checkpoint: dict) -> torch.nn.Module:
    return make_agent(checkpoint["variant"], checkpoint["obs_dim"], checkpoint["action_dim"], checkpoint["model_cfg"])


class Policy:
    """Deterministic (distribution-mean) policy over ``n`` parallel episodes.

    ``obs`` is a vector-env batch (flat array (n, 53) or dict of arrays); ``episode_start`` bool (n,)
    marks obs that begin an episode (the recurrent state is reset there). Actions are (n, 3) in env
    units: (V, Δψ, Δϑ), clipped to the action box.
    """

    def __init__(self, agent: torch.nn.Module, normalizer: ObservationNormalizer, action_scale: np.ndarray,
                 variant: str):
        self.agent, self.normalizer, self.variant = agent.eval(), normalizer, variant
        self.action_scale = np.asarray(action_scale, np.float32)
        self.obs_mode = agent.obs_mode

    def initial_state(self, n: int):
        return self.agent.initial_state(n)

    @torch.no_grad()
    def act(self, obs, state, episode_start) -> tuple[np.ndarray, tuple]:
        tensors = obs_to_tensors(self.normalizer(as_obs_dict(obs)))
        start = torch.as_tensor(np.asarray(episode_start, bool))
        out, state, _ = self.agent.step(tensors, state, start)
        return np.clip(out.mean.numpy(), -1.0, 1.0) * self.action_scale, state


def read_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint file; one-line error naming the file when it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        fail(f"{path}: checkpoint not found")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is bad input
        fail(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})")


def load_policy(checkpoint_path: str | Path, cfg: dict) -> Policy:
    """The trained policy in ``checkpoint_path``; refuses a checkpoint trained on another env config."""
    checkpoint = read_checkpoint(checkpoint_path)
    for key in ("variant", "agent", "env_hash", "normalizer", "model_cfg"):
        if key not in checkpoint:
            fail(f"{checkpoint_path}: not an urbannav training checkpoint (no {key!r})")
    expected = env_config_hash(cfg)
    if checkpoint["env_hash"] != expected:
        fail(f"{checkpoint_path}: trained with env/reward/domain/snapshots config hash {checkpoint['env_hash']}, "
             f"but this config has {expected}")
    agent = build_agent(checkpoint)
    agent.load_state_dict(checkpoint["agent"])
    normalizer = ObservationNormalizer(checkpoint["obs_dim"], True)
    normalizer.load_state_dict(checkpoint["normalizer"])
    return Policy(agent, normalizer, checkpoint["action_scale"], checkpoint["variant"])
