"""The one PPO core shared by the three variants (CleanRL-style, recurrent, sequence minibatches).

One iteration = a rollout of ``num_steps`` steps in ``num_envs`` envs, GAE, then
``update_epochs`` passes over ``num_minibatches`` minibatches of *whole env sequences*: each
minibatch carries its envs' recurrent state at rollout start and, for the transformers, the
memory entries the rollout wrote, so the update recomputes the rollout's log-probs and values.

Idle rows (a shared airspace, ``env.airspace.n_uavs`` > 1, docs/multi.md): a UAV whose episode ended
waits, idle, until its airspace restarts. The env says which rows the next step flies
(``info["flying"]``); a row that is not flown in a step is no transition: it is left out of the
observation and reward statistics, the losses, the advantage normalisation and the episode lengths,
its recurrent state is held at the episode start, and GAE never bootstraps across it (its steps start
an episode each). Without idle rows (one UAV an airspace) none of this runs and the arithmetic is the
one of the plain core, bit for bit.

Losses: clipped surrogate, (optionally clipped) value loss, entropy bonus, plus the agent's
auxiliary loss when it has one (flow-aware variant: λ·InfoNCE). Gradient-norm clipping, linear
learning-rate and entropy-coefficient schedules, advantage normalisation, optional observation
normalisation and reward scaling.

Every hyperparameter is a field of the frozen :class:`PPOConfig` (built from the validated
``agents.ppo`` section of the config; the defaults and their comments live in
``urbannav_cli/common/defaults.yaml``), and the core reads nothing else.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..common.errors import fail
from .normalize import ObservationNormalizer, RewardScaler, as_obs_dict


@dataclass(frozen=True)
class PPOConfig:
    """The PPO hyperparameters (``agents.ppo``), one typed, immutable place (cf. CleanRL's ``Args``).

    Build it with :meth:`from_config` from a validated config; the values themselves come from
    ``urbannav_cli/common/defaults.yaml`` and the profile, never from defaults in this class (a
    field without a key in the config is an error). Steps count env transitions of one env.
    """

    # -- rollout -------------------------------------------------------------------------------
    num_envs: int
    """Parallel envs of the vector env (N)."""
    num_steps: int
    """Steps per env per rollout (T); one iteration collects ``num_envs * num_steps`` transitions."""
    total_timesteps: int
    """Training budget in transitions summed over all envs (``--total-timesteps`` overrides it)."""
    # -- optimiser -----------------------------------------------------------------------------
    learning_rate: float
    """Adam step size (eps = 1e-5)."""
    anneal_lr: bool
    """Decay the learning rate linearly to 0 over the iterations."""
    num_minibatches: int
    """Minibatches per epoch; each holds ``num_envs / num_minibatches`` whole env sequences
    (``num_envs`` must be a multiple of it)."""
    update_epochs: int
    """Passes over the rollout per iteration."""
    max_grad_norm: float
    """Global gradient-norm clip (L2 over all parameters)."""
    # -- returns -------------------------------------------------------------------------------
    gamma: float
    """Discount factor per env step (Δt = ``env.dt``)."""
    gae_lambda: float
    """λ of generalised advantage estimation."""
    bootstrap_truncation: bool
    """A time-limit end (truncation) adds ``gamma * V(final obs)`` to its last reward."""
    # -- losses --------------------------------------------------------------------------------
    clip_coef: float
    """ε of the clipped surrogate (ratio kept in [1 - ε, 1 + ε]); also the value clip range."""
    clip_vloss: bool
    """Clip the value update to ±``clip_coef`` around the rollout's values."""
    ent_coef: float
    """Entropy-bonus coefficient at the first iteration."""
    ent_coef_final: float
    """Entropy-bonus coefficient at the end; linear schedule from ``ent_coef``."""
    vf_coef: float
    """Weight of the value loss (0.5 (V - R)^2)."""
    norm_adv: bool
    """Normalise advantages to zero mean, unit std per minibatch."""
    # -- normalisation -------------------------------------------------------------------------
    norm_obs: bool
    """Running mean/std normalisation of the main observation."""
    norm_reward: bool
    """Divide rewards by the running std of the discounted return."""
    # -- network heads (read by :func:`urbannav_cli.agents.networks.make_agent`) ----------------
    log_std_init: float
    """Initial log std of the Gaussian policy, in normalised action units ([-1, 1] per axis)."""
    thrust_init: float
    """Initial mean thrust, V/V_max: the bias of the mean head's thrust output (0: CleanRL's init)."""
    critic: str
    """``"separate"``: the value has its own MLP of the observation + detached memory features;
    ``"shared"``: the value head reads the actor's features."""
    feedforward_skip: bool
    """Heads read [memory output, observation encoding]; false: the memory output only."""
    # -- bookkeeping ---------------------------------------------------------------------------
    checkpoint_every: int
    """Iterations between resumable checkpoints."""

    @classmethod
    def from_dict(cls, ppo: Mapping, source: str = "agents.ppo") -> "PPOConfig":
        """From an ``agents.ppo`` mapping; one-line error naming a missing or unknown key."""
        names = {f.name: f.type for f in dataclasses.fields(cls)}
        missing = sorted(set(names) - set(ppo))
        unknown = sorted(set(ppo) - set(names))
        if missing:
            fail(f"{source}.{missing[0]}: missing")
        if unknown:
            fail(f"{source}.{unknown[0]}: unknown key")
        cast = {"int": int, "float": float, "bool": bool, "str": str}
        return cls(**{name: cast[kind](ppo[name]) for name, kind in names.items()})

    @classmethod
    def from_config(cls, cfg: dict) -> "PPOConfig":
        """From a full config validated by :func:`urbannav_cli.common.config.load_config`."""
        return cls.from_dict(cfg["agents"]["ppo"])

@dataclass
class Rollout:
    """One iteration's data; leading axes (T, N)."""

    obs: dict[str, torch.Tensor]
    episode_starts: torch.Tensor  # bool: obs[t] is the first of an episode
    actions: torch.Tensor  # (T, N, A) normalised units, unclipped sample
    logprobs: torch.Tensor
    values: torch.Tensor
    rewards: torch.Tensor  # scaled
    records: torch.Tensor | None  # (T, N, L, D) transformer memory entries
    flow_targets: torch.Tensor | None  # (T, N, 3)
    start_state: tuple
    advantages: torch.Tensor | None = None
    returns: torch.Tensor | None = None
    valid: torch.Tensor | None = None  # (T, N) bool: the row was flown at step t; None: every row was


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``x`` over the entries where ``mask`` (same shape, bool) holds; ``x.mean()`` when
    ``mask`` is None; 0 when it holds nowhere."""
    if mask is None:
        return x.mean()
    return (x * mask).sum() / mask.sum().clamp(min=1)


def normalized_advantages(advantages: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Advantages shifted and scaled to zero mean and unit std (unbiased) over the entries where
    ``mask`` holds (every entry when None); the others are left as they are (they enter no loss)."""
    if mask is None:
        return (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    chosen = advantages[mask]
    if chosen.numel() < 2:
        return advantages
    return torch.where(mask, (advantages - chosen.mean()) / (chosen.std() + 1e-8), advantages)


def compute_gae(rewards: torch.Tensor, values: torch.Tensor, episode_starts: torch.Tensor, next_value: torch.Tensor,
                next_start: torch.Tensor, gamma: float, gae_lambda: float) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(γ, λ). Step ``t`` is terminal iff obs ``t+1`` starts an episode. Returns (advantages, returns), (T, N)."""
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(steps)):
        if t == steps - 1:
            nonterminal, following = (~next_start).float(), next_value
        else:
            nonterminal, following = (~episode_starts[t + 1]).float(), values[t + 1]
        delta = rewards[t] + gamma * following * nonterminal - values[t]
        last = delta + gamma * gae_lambda * nonterminal * last
        advantages[t] = last
    return advantages, advantages + values


LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def gaussian_logprob(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Diagonal Gaussian log-density of ``actions`` (..., A), summed over the action axis → (...)."""
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z * z - log_std - LOG_SQRT_2PI).sum(-1)


def gaussian_logprob_entropy(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor):
    """Log-prob (as :func:`gaussian_logprob`) and entropy (state independent, broadcast to (...))."""
    entropy = (0.5 + LOG_SQRT_2PI + log_std).sum().expand(mean.shape[:-1])
    return gaussian_logprob(mean, log_std, actions), entropy


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    var = np.var(target)
    return float("nan") if var == 0 else float(1.0 - np.var(target - pred) / var)


def obs_to_tensors(obs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)) for k, v in obs.items()}


def resolve_device(name: str) -> torch.device:
    """``agents.device`` → the torch device of the PPO update: ``cpu``, ``cuda``, or ``auto`` (cuda
    when torch sees a GPU, else cpu). ``cuda`` without a usable GPU is a one-line error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        fail(f"agents.device: cuda, but torch {torch.__version__} sees no CUDA GPU; use cpu or auto")
    if name not in ("cpu", "cuda"):
        fail(f"agents.device: expected auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def to_device(value, device: torch.device):
    """Tensors (also inside dicts/tuples/lists, None kept) moved to ``device``."""
    if isinstance(value, torch.Tensor):
        return value.to(device, non_blocking=True)
    if isinstance(value, Rollout):
        return dataclasses.replace(value, **{f.name: to_device(getattr(value, f.name), device)
                                             for f in dataclasses.fields(value)})
    if isinstance(value, dict):
        return {k: to_device(v, device) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return type(value)(to_device(v, device) for v in value)
    return value


class PPO:
    """Trainer state: agent, optimiser, normalisers, RNGs and the live env state between iterations."""

    def __init__(self, agent: nn.Module, venv, config: PPOConfig | Mapping, seed: int, action_scale: np.ndarray,
                 total_iterations: int, device: str | torch.device = "cpu"):
        """``config``: a :class:`PPOConfig` (or an ``agents.ppo`` mapping, converted to one);
        ``venv.num_envs`` (which may differ from ``config.num_envs`` in tests) must be a multiple
        of ``config.num_minibatches``. ``device`` (``agents.device``, or a torch device): where the
        update runs. ``agent`` stays on the CPU and acts in the rollouts; on another device the
        update trains ``self.learner``, a copy there, whose weights are copied back after each update."""
        cfg = config if isinstance(config, PPOConfig) else PPOConfig.from_dict(config)
        self.agent, self.venv, self.cfg = agent, venv, cfg
        self.device = device if isinstance(device, torch.device) else resolve_device(device)
        self.learner = agent if self.device.type == "cpu" else copy.deepcopy(agent).to(self.device)
        self.num_envs, self.num_steps = venv.num_envs, cfg.num_steps
        if self.num_envs % cfg.num_minibatches:
            fail(f"agents.ppo.num_minibatches: {cfg.num_minibatches} does not divide the {self.num_envs} envs")
        self.total_iterations = total_iterations
        self.optimizer = torch.optim.Adam(self.learner.parameters(), lr=cfg.learning_rate, eps=1e-5)
        self.action_scale = np.asarray(action_scale, np.float32)
        obs, _ = venv.reset(seed=seed)
        obs = as_obs_dict(obs)
        self.normalizer = ObservationNormalizer(obs["main_obs"].shape[-1], cfg.norm_obs)
        self.reward_scaler = RewardScaler(self.num_envs, cfg.gamma, cfg.norm_reward)
        self.generator = torch.Generator().manual_seed(seed)
        self.np_random = np.random.default_rng(seed)
        self.next_obs = obs
        self.next_start = torch.ones(self.num_envs, dtype=torch.bool)
        self.next_flying: np.ndarray | None = None  # (N,) bool: the rows the next step flies; None: every row
        self.state = agent.initial_state(self.num_envs)
        self.episode_return = np.zeros(self.num_envs)
        self.episode_length = np.zeros(self.num_envs, np.int64)
        self.iteration = 0
        self.global_step = 0

    # -- schedules -------------------------------------------------------------------------------
    def progress_fraction(self) -> float:
        """Fraction of training remaining at the current iteration (1 → 0)."""
        return 1.0 - self.iteration / max(self.total_iterations, 1)

    def entropy_coef(self) -> float:
        start, end = self.cfg.ent_coef, self.cfg.ent_coef_final
        return end + (start - end) * self.progress_fraction()

    # -- acting ----------------------------------------------------------------------------------
    def env_action(self, action: torch.Tensor) -> np.ndarray:
        """Normalised action (N, A) → env units, clipped to the action box."""
        return np.clip(action.numpy(), -1.0, 1.0) * self.action_scale

    @torch.no_grad()
    def collect(self) -> tuple[Rollout, list[dict]]:
        """Run ``num_steps`` steps in every env; returns the rollout and the finished episodes.

        Observations are normalised straight into preallocated (T, N, ...) buffers that the
        network reads without a copy. Rows the env does not fly in a step (idle rows of a shared
        airspace, see the module docstring) are marked in ``rollout.valid``. Unless
        ``bootstrap_truncation`` is false, a truncated episode (time limit) is bootstrapped: its last
        reward gets ``γ V(final_obs)``, the value of the obs the env reported before the autoreset
        (``info["final_obs"]``), computed with the episode's own recurrent state.
        """
        agent, steps, n = self.agent, self.num_steps, self.num_envs
        gamma = self.cfg.gamma
        start_state = self.state
        obs_buffers = {k: np.empty((steps, *v.shape), np.float32) for k, v in self.next_obs.items()}
        starts = torch.empty((steps, n), dtype=torch.bool)
        rewards = np.empty((steps, n), np.float32)
        noise = torch.randn((steps, n, self.action_scale.shape[0]), generator=self.generator)
        actions, logprobs, values = torch.empty_like(noise), torch.empty((steps, n)), torch.empty((steps, n))
        records, targets = [], []
        episodes = []
        valid = None if self.next_flying is None else torch.ones((steps, n), dtype=torch.bool)
        log_std = agent.heads.log_std
        std = log_std.exp()
        for t in range(steps):
            flying = self.next_flying
            if flying is not None and valid is not None:
                valid[t] = torch.from_numpy(flying)
            normalized = self.normalizer(self.next_obs, update=True, rows=flying)
            obs = {}
            for k, buffer in obs_buffers.items():
                buffer[t] = normalized[k]
                obs[k] = torch.from_numpy(buffer[t])
            out, self.state, record = agent.step(obs, self.state, self.next_start)
            action = out.mean + std * noise[t]
            actions[t], values[t], starts[t] = action, out.value, self.next_start
            logprobs[t] = gaussian_logprob(out.mean, log_std, action)
            next_obs, reward, terminated, truncated, info = self.venv.step(self.env_action(action))
            reward = np.asarray(reward, np.float64)
            done = np.logical_or(terminated, truncated)
            rewards[t] = self.reward_scaler(reward, done, rows=flying)
            if self.cfg.bootstrap_truncation and np.any(truncated) and "final_obs" in info:
                rows = np.flatnonzero(truncated)
                rewards[t, rows] += gamma * self._final_values(info["final_obs"], rows)
            if record is not None:
                records.append(record)
            if out.flow_pred is not None:
                targets.append(torch.as_tensor(np.asarray(info["flow_next"], np.float32)))
            self.global_step += n
            episodes.extend(self._track_episodes(reward, done, info, flying))
            self.next_obs = as_obs_dict(next_obs)
            if "flying" in info:  # a shared airspace: some rows may idle in the next step
                if valid is None:
                    valid = torch.ones((steps, n), dtype=torch.bool)
                flown = np.ones(n, bool) if flying is None else flying
                self.next_flying = np.array(info["flying"], bool)
                # an idle row, and a row its airspace restarted, start an episode at their next obs
                done = np.logical_or(done, ~(flown & self.next_flying))
            self.next_start = torch.from_numpy(np.array(done, bool))
        rollout = Rollout(
            obs={k: torch.from_numpy(v) for k, v in obs_buffers.items()}, episode_starts=starts, actions=actions,
            logprobs=logprobs, values=values, rewards=torch.from_numpy(rewards),
            records=torch.stack(records) if records else None,
            flow_targets=torch.stack(targets) if targets else None, start_state=start_state, valid=valid)
        next_obs = obs_to_tensors(self.normalizer(self.next_obs))
        next_value = agent.step(next_obs, self.state, self.next_start)[0].value
        rollout.advantages, rollout.returns = compute_gae(
            rollout.rewards, rollout.values, rollout.episode_starts, next_value, self.next_start,
            gamma, self.cfg.gae_lambda)
        return rollout, episodes

    def _final_values(self, final_obs, rows: np.ndarray) -> np.ndarray:
        """V of the pre-reset observations of the envs ``rows`` (k,), in scaled-reward units."""
        final = as_obs_dict(final_obs)
        obs = obs_to_tensors(self.normalizer({k: np.asarray(v)[rows] for k, v in final.items()}))
        index = torch.from_numpy(rows)
        state = self.agent.select_state(self.state, index)
        out = self.agent.step(obs, state, torch.zeros(len(rows), dtype=torch.bool))[0]
        return out.value.numpy()

    def _track_episodes(self, reward: np.ndarray, done: np.ndarray, info: dict,
                        flying: np.ndarray | None = None) -> list[dict]:
        """The episodes that ended in this step (``flying``: the rows flown, None: every row; an idle
        row's step is no episode step)."""
        self.episode_return += reward
        self.episode_length += 1 if flying is None else flying
        finished = []
        if done.any():
            outcome = np.asarray(info.get("outcome", np.zeros(self.num_envs)), np.int64)
            for i in np.flatnonzero(done):
                finished.append({"global_step": self.global_step, "return": float(self.episode_return[i]),
                                 "length": int(self.episode_length[i]), "outcome": int(outcome[i])})
            self.episode_return[done] = 0.0
            self.episode_length[done] = 0
        return finished

    # -- learning --------------------------------------------------------------------------------
    def minibatch_loss(self, rollout: Rollout, env_index: torch.Tensor, ent_coef: float) -> tuple[torch.Tensor, dict]:
        """PPO loss on the whole sequences of envs ``env_index`` (``rollout`` and ``env_index`` on the
        update's device); returns (loss, scalar stats)."""
        cfg, agent = self.cfg, self.learner
        obs = {k: v[:, env_index] for k, v in rollout.obs.items()}
        records = None if rollout.records is None else rollout.records[:, env_index]
        out = agent.forward_sequence(obs, rollout.episode_starts[:, env_index],
                                     agent.select_state(rollout.start_state, env_index), records)
        logprob, entropy = gaussian_logprob_entropy(out.mean, agent.heads.log_std, rollout.actions[:, env_index])
        log_ratio = logprob - rollout.logprobs[:, env_index]
        ratio = log_ratio.exp()
        advantages = rollout.advantages[:, env_index]
        mask = None if rollout.valid is None else rollout.valid[:, env_index]  # the transitions (idle rows out)
        if cfg.norm_adv:
            advantages = normalized_advantages(advantages, mask)
        clip = cfg.clip_coef
        pg_loss = masked_mean(torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - clip, 1 + clip)), mask)
        returns, old_values = rollout.returns[:, env_index], rollout.values[:, env_index]
        if cfg.clip_vloss:
            clipped = old_values + (out.value - old_values).clamp(-clip, clip)
            v_loss = 0.5 * masked_mean(torch.max((out.value - returns) ** 2, (clipped - returns) ** 2), mask)
        else:
            v_loss = 0.5 * masked_mean((out.value - returns) ** 2, mask)
        entropy_loss = masked_mean(entropy, mask)
        loss = pg_loss - ent_coef * entropy_loss + cfg.vf_coef * v_loss
        aux_loss = torch.zeros((), device=loss.device)
        if out.flow_pred is not None:
            predicted, target = out.flow_pred, rollout.flow_targets[:, env_index]
            if mask is not None:
                predicted, target = predicted[mask], target[mask]
            aux_loss = agent.auxiliary_loss(predicted, target)
            loss = loss + agent.aux_coef * aux_loss
        with torch.no_grad():
            stats = {"pg_loss": pg_loss.item(), "v_loss": v_loss.item(), "entropy": entropy_loss.item(),
                     "aux_loss": aux_loss.item(), "approx_kl": masked_mean((ratio - 1) - log_ratio, mask).item(),
                     "clipfrac": masked_mean(((ratio - 1.0).abs() > clip).float(), mask).item()}
        return loss, stats

    def update(self, rollout: Rollout) -> dict:
        """``update_epochs`` × ``num_minibatches`` gradient steps; returns mean stats of the last epoch."""
        cfg = self.cfg
        lr = cfg.learning_rate * (self.progress_fraction() if cfg.anneal_lr else 1.0)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        ent_coef = self.entropy_coef()
        minibatches = cfg.num_minibatches  # divides num_envs (checked in __init__): equal whole-env chunks
        data = rollout if self.learner is self.agent else to_device(rollout, self.device)
        all_stats = []
        for _ in range(cfg.update_epochs):
            order = torch.from_numpy(self.np_random.permutation(self.num_envs)).to(self.device)
            all_stats = []
            for env_index in order.chunk(minibatches):
                loss, stats = self.minibatch_loss(data, env_index, ent_coef)
                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.learner.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                all_stats.append(stats)
        if self.learner is not self.agent:
            self.agent.load_state_dict(self.learner.state_dict())  # the rollouts act with the CPU copy
        result = {k: float(np.mean([s[k] for s in all_stats])) for k in all_stats[0]}
        values, returns = rollout.values.numpy(), rollout.returns.numpy()
        if rollout.valid is not None:  # the transitions only
            values, returns = values[rollout.valid.numpy()], returns[rollout.valid.numpy()]
        result["explained_variance"] = explained_variance(values.ravel(), returns.ravel())
        result["learning_rate"], result["ent_coef"] = lr, ent_coef
        return result

    def iterate(self) -> tuple[dict, list[dict]]:
        """One rollout + update. Returns (loss stats, finished episodes)."""
        self.agent.eval()
        rollout, episodes = self.collect()
        self.learner.train()
        stats = self.update(rollout)
        self.iteration += 1
        return stats, episodes

    # -- checkpointing ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed for an exact resume (the env's own state is saved by the caller)."""
        return {"agent": self.agent.state_dict(), "optimizer": self.optimizer.state_dict(),
                "normalizer": self.normalizer.state_dict(), "reward_scaler": self.reward_scaler.state_dict(),
                "generator": self.generator.get_state(), "np_random": self.np_random.bit_generator.state,
                "next_obs": self.next_obs, "next_start": self.next_start, "state": self.state,
                "episode_return": self.episode_return, "episode_length": self.episode_length,
                "iteration": self.iteration, "global_step": self.global_step,
                **({} if self.next_flying is None else {"next_flying": self.next_flying.copy()})}

    def load_state_dict(self, state: dict) -> None:
        self.agent.load_state_dict(state["agent"])
        if self.learner is not self.agent:
            self.learner.load_state_dict(state["agent"])
        self.optimizer.load_state_dict(state["optimizer"])  # moves its moments onto the learner's device
        self.normalizer.load_state_dict(state["normalizer"])
        self.reward_scaler.load_state_dict(state["reward_scaler"])
        self.generator.set_state(state["generator"])
        self.np_random.bit_generator.state = state["np_random"]
        self.next_obs, self.next_start, self.state = state["next_obs"], state["next_start"], state["state"]
        self.episode_return, self.episode_length = state["episode_return"].copy(), state["episode_length"].copy()
        self.iteration, self.global_step = int(state["iteration"]), int(state["global_step"])
        flying = state.get("next_flying")
        self.next_flying = None if flying is None else np.array(flying, bool)
