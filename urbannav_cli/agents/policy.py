"""Trained policies for evaluation: ``load_policy(checkpoint, cfg)`` → :class:`Policy`."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch

from ..blocks.index import INDEX_FILE, read_index_info
from ..common.config import section_hash
from ..common.errors import fail
from ..common.manifest import verify_inputs
from .checkpoint import load_checkpoint, migrate
from .networks import make_agent
from .normalize import ObservationNormalizer, as_obs_dict
from .ppo import obs_to_tensors

ENV_SECTIONS = ("env", "reward", "domain", "snapshots")


def flow_source_id(index_dir: str | Path | None) -> str | None:
    """What the env's wind is: None for the packaged analytic flow, else a sha256 over the index's
    block-file hashes, layout and time axis (the same for every split and every copy of one dataset)."""
    if index_dir is None:
        return None
    info = read_index_info(index_dir)  # any version, in the current shape; a one-line error if unreadable
    payload = {k: info[k] for k in ("block_files", "layout", "times")}
    try:
        payload["block_files"] = [f["sha256"] for f in payload["block_files"]]
    except (KeyError, TypeError) as exc:
        fail(f"{Path(index_dir) / INDEX_FILE}: unreadable flow index ({type(exc).__name__}: {exc})")
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def env_config_hash(cfg: dict, index_dir: str | Path | None = None) -> str:
    """Hash of what a policy depends on: the config sections env, reward, domain, snapshots, and the
    flow source (``index_dir``; None = the analytic flow, whose hash is the sections' alone)."""
    sections = section_hash(cfg, *ENV_SECTIONS)
    source = flow_source_id(index_dir)
    return sections if source is None else hashlib.sha256(f"{sections}:{source}".encode()).hexdigest()[:16]


HEAD_KEYS = ("log_std_init", "thrust_init", "critic", "feedforward_skip")  # agents.ppo keys that shape the network


def model_config(cfg: dict) -> dict:
    """The sub-config that fixes the network architecture (stored in checkpoints)."""
    ppo = cfg["agents"]["ppo"]
    heads = {k: ppo[k] for k in HEAD_KEYS if k in ppo}
    return {"agents": {"ppo": heads, **{k: cfg["agents"][k] for k in ("lstm", "gtrxl", "flow_gtrxl", "mlp")}},
            "env": {k: cfg["env"][k] for k in ("flow_history", "flow_patch_channels")}}


def build_agent(checkpoint: dict) -> torch.nn.Module:
    """The untrained network of a checkpoint in the current shape (:func:`read_checkpoint`, or
    :func:`.checkpoint.migrate` of what :func:`.checkpoint.load_checkpoint` read)."""
    return make_agent(checkpoint["arch"], checkpoint["obs_dim"], checkpoint["action_dim"], checkpoint["model_cfg"])


class Policy:
    """Deterministic (distribution-mean) policy over ``n`` parallel episodes.

    ``obs`` is a vector-env batch (flat array (n, 53) or dict of arrays); ``episode_start`` bool (n,)
    marks obs that begin an episode (the recurrent state is reset there). Actions are (n, 3) in env
    units: (V, Δψ, Δϑ), clipped to the action box.

    ``variant``: the registry name it was trained as; ``arch``: its network family; ``flow_input``:
    what its flow inputs held in training, which the evaluation env must reproduce
    (:func:`urbannav_cli.agents.flow_input.apply_flow_input`, ``flow_obs`` of the env).
    """

    def __init__(self, agent: torch.nn.Module, normalizer: ObservationNormalizer, action_scale: np.ndarray,
                 variant: str, arch: str | None = None, flow_input: str = "simulated"):
        self.agent, self.normalizer, self.variant = agent.eval(), normalizer, variant
        self.arch = variant if arch is None else arch
        self.flow_input = flow_input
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


def read_checkpoint(path: str | Path, cfg: dict | None = None) -> dict:
    """Load a checkpoint file without running code from it (:func:`.checkpoint.load_checkpoint`), in
    the current shape whichever release wrote it (:func:`.checkpoint.migrate`); one-line error naming
    the file when it is missing, unreadable, in the old pickled format or of a newer format, or (with
    ``cfg``) when it differs from the training stage's manifest record (size and sha256)."""
    path = Path(path)
    if not path.is_file():
        fail(f"{path}: checkpoint not found")
    if cfg is not None:
        verify_inputs(cfg, [path])
    return migrate(load_checkpoint(path))


def load_policy(checkpoint_path: str | Path, cfg: dict, index_dir: str | Path | None = None) -> Policy:
    """The trained policy in ``checkpoint_path``; refuses a checkpoint changed since training, or one
    trained on another env config or another flow source (``index_dir``; None = the analytic flow)."""
    checkpoint = read_checkpoint(checkpoint_path, cfg)
    if not isinstance(checkpoint, dict):
        fail(f"{checkpoint_path}: not an urbannav training checkpoint (a {type(checkpoint).__name__})")
    for key in ("variant", "agent", "env_hash", "normalizer", "model_cfg"):
        if key not in checkpoint:
            fail(f"{checkpoint_path}: not an urbannav training checkpoint (no {key!r})")
    expected = env_config_hash(cfg, index_dir)
    if checkpoint["env_hash"] != expected:
        source = f"the flow index {index_dir}" if index_dir is not None else "the analytic flow (no --index)"
        fail(f"{checkpoint_path}: trained with env/reward/domain/snapshots config hash {checkpoint['env_hash']} "
             f"(config and flow source), but this config on {source} has {expected}")
    try:
        agent = build_agent(checkpoint)
        agent.load_state_dict(checkpoint["agent"])
        normalizer = ObservationNormalizer(checkpoint["obs_dim"], True)
        normalizer.load_state_dict(checkpoint["normalizer"])
        action_scale = checkpoint["action_scale"]
        arch, feed = str(checkpoint["arch"]), str(checkpoint["flow_input"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # a well-formed file with a damaged model
        fail(f"{checkpoint_path}: checkpoint model does not load ({type(exc).__name__}: {str(exc)[:200]})")
    return Policy(agent, normalizer, action_scale, checkpoint["variant"], arch, feed)
