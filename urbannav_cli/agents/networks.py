"""The actor-critics: PPO+LSTM, PPO+GTrXL, the flow-aware PPO+GTrXL and a memoryless MLP.

Every agent speaks the same interface to the PPO core (:mod:`.ppo`):

- ``initial_state(n)`` → recurrent state for ``n`` episodes (tuple of tensors);
- ``step(obs, state, episode_start)`` → ``(AgentOutput, new_state, record)`` for one step of ``N``
  parallel envs (``obs``: dict of ``(N, ...)`` tensors). ``record`` is what the update needs to
  rebuild the memory (``None`` for the LSTM);
- ``forward_sequence(obs, episode_starts, start_state, records)`` → ``AgentOutput`` of shape
  ``(T, B, ...)`` for ``B`` whole env sequences of a rollout, given their state at step 0;
- ``select_state(state, env_index)``: the state of a subset of envs.

Actions are Gaussian in normalised units; the env action is ``clip(a, -1, 1) * action_scale``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..common.vocabulary import ARCHS, Arch
from . import memory as mem


@dataclass
class AgentOutput:
    """Policy mean ``(..., A)`` (normalised units), value ``(...)``, flow prediction ``(..., 3)`` or None."""

    mean: torch.Tensor
    value: torch.Tensor
    flow_pred: torch.Tensor | None = None


def layer_init(layer: nn.Linear, gain: float = math.sqrt(2.0), bias: float = 0.0) -> nn.Linear:
    """Orthogonal weights, constant bias (CleanRL's init)."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.constant_(layer.bias, bias)
    return layer


THRUST_AXIS = 0  # the action is (V, Δψ, Δϑ) (env.core.action_space)


class ActorCriticHeads(nn.Module):
    """Linear policy-mean head, value head and a state-independent log std.

    ``separate_critic``: the value reads its own tanh MLP of the current main observation
    concatenated with the *detached* memory features, so value-loss gradients never reach the
    encoder and memory the policy uses (the shared trunk otherwise fights over one set of features).
    """

    def __init__(self, dim: int, action_dim: int, obs_dim: int, log_std_init: float = -0.5,
                 separate_critic: bool = False, critic_dim: int = 64, thrust_init: float = 0.0):
        super().__init__()
        self.actor = layer_init(nn.Linear(dim, action_dim), gain=0.01)
        with torch.no_grad():
            self.actor.bias[THRUST_AXIS] = float(thrust_init)  # the initial mean V/V_max (no RNG drawn)
        self.separate_critic = bool(separate_critic)
        if self.separate_critic:
            self.critic_encoder = mlp_encoder(obs_dim, critic_dim)
            self.critic = layer_init(nn.Linear(critic_dim + dim, 1), gain=1.0)
        else:
            self.critic = layer_init(nn.Linear(dim, 1), gain=1.0)
        self.log_std = nn.Parameter(torch.full((action_dim,), float(log_std_init)))

    def forward(self, features: torch.Tensor, main_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``features`` (..., dim), ``main_obs`` (..., obs_dim) → mean (..., A), value (...)."""
        if self.separate_critic:
            critic_in = torch.cat([self.critic_encoder(main_obs), features.detach()], dim=-1)
        else:
            critic_in = features
        return self.actor(features), self.critic(critic_in).squeeze(-1)


SKIP_DIM = 64  # width of the transformer agents' feed-forward path (= the LSTM agent's encoder)


def mlp_encoder(in_dim: int, dim: int) -> nn.Sequential:
    """The observation encoder shared by all variants: two tanh layers, ``(…, in_dim) → (…, dim)``."""
    return nn.Sequential(layer_init(nn.Linear(in_dim, dim)), nn.Tanh(), layer_init(nn.Linear(dim, dim)), nn.Tanh())


# ---------------------------------------------------------------------------------------------
# PPO + LSTM
# ---------------------------------------------------------------------------------------------


def lstm_segments(episode_starts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int, int]:
    """Cut ``B`` rollout sequences ``(T, B)`` at episode starts into independent segments.

    Returns ``segment`` (T, B) id of each step's segment, ``position`` (T, B) its index inside the
    segment, ``first_of_rollout`` (S,) whether a segment begins at step 0 without an episode start
    (so it continues the stored hidden state), the segment count ``S`` and the longest length.
    """
    steps, envs = episode_starts.shape
    device = episode_starts.device
    boundary = episode_starts.clone()
    boundary[0] = True
    flat = boundary.T.reshape(-1)  # env-major (B*T,)
    segment_flat = torch.cumsum(flat.long(), 0) - 1
    count = int(segment_flat[-1]) + 1
    step_index = torch.arange(steps, device=device).repeat(envs)
    seg_begin = torch.zeros(count, dtype=torch.long, device=device)
    seg_begin[segment_flat[flat]] = step_index[flat]
    position_flat = step_index - seg_begin[segment_flat]
    segment = segment_flat.view(envs, steps).T
    position = position_flat.view(envs, steps).T
    continues = torch.zeros(count, dtype=torch.bool, device=device)
    env_of_first = segment[0]
    continues[env_of_first] = ~episode_starts[0]
    return segment, position, continues, count, int(position.max()) + 1


class LSTMAgent(nn.Module):
    """PPO+LSTM on the flat observation; hidden state reset at every episode start.

    ``skip``: the heads read ``[LSTM output, encoder output]`` (a feed-forward path around the
    recurrence, as GTrXL's gated residual stream gives the transformer agents); without it they read
    the LSTM output only."""

    obs_mode = "flat"

    def __init__(self, obs_dim: int, action_dim: int, hidden_size: int = 64, encoder_dim: int = 64,
                 heads: dict | None = None, skip: bool = True):
        super().__init__()
        self.encoder = mlp_encoder(obs_dim, encoder_dim)
        self.skip = bool(skip)
        self.lstm = nn.LSTM(encoder_dim, hidden_size)
        for name, param in self.lstm.named_parameters():
            if "bias" in name:
                nn.init.constant_(param, 0.0)
            else:
                nn.init.orthogonal_(param, 1.0)
        self.heads = ActorCriticHeads(hidden_size + (encoder_dim if self.skip else 0), action_dim, obs_dim,
                                      **(heads or {}))
        self.hidden_size = hidden_size

    def _features(self, lstm_out: torch.Tensor, encoded: torch.Tensor) -> torch.Tensor:
        return torch.cat([lstm_out, encoded], dim=-1) if self.skip else lstm_out

    def initial_state(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(h, c)``, each (1, n, H)."""
        zeros = torch.zeros(1, n, self.hidden_size)
        return zeros, zeros.clone()

    @staticmethod
    def select_state(state, env_index):
        return tuple(s[:, env_index] for s in state)

    def step(self, obs: dict, state, episode_start: torch.Tensor):
        keep = (~episode_start).float().view(1, -1, 1)
        h, c = state[0] * keep, state[1] * keep
        x = self.encoder(obs["main_obs"]).unsqueeze(0)
        out, (h, c) = self.lstm(x, (h, c))
        mean, value = self.heads(self._features(out[0], x[0]), obs["main_obs"])
        return AgentOutput(mean, value), (h, c), None

    def forward_sequence(self, obs: dict, episode_starts: torch.Tensor, start_state, records=None) -> AgentOutput:
        """One padded ``nn.LSTM`` call over all episode segments of the ``(T, B)`` sequences."""
        steps, envs = episode_starts.shape
        x = self.encoder(obs["main_obs"])  # (T, B, E)
        segment, position, continues, count, longest = lstm_segments(episode_starts)
        padded = x.new_zeros(longest, count, x.shape[-1])
        padded[position, segment] = x
        h0 = x.new_zeros(1, count, self.hidden_size)
        c0 = x.new_zeros(1, count, self.hidden_size)
        first = segment[0]  # (B,) segment of each env's step 0
        keep = continues[first].float().view(1, -1, 1)
        h0[:, first] = start_state[0] * keep
        c0[:, first] = start_state[1] * keep
        out, _ = self.lstm(padded, (h0, c0))
        features = out[position, segment]  # (T, B, H)
        mean, value = self.heads(self._features(features, x), obs["main_obs"])
        return AgentOutput(mean, value)


# ---------------------------------------------------------------------------------------------
# GTrXL (Parisotto et al. 2019): pre-LayerNorm, GRU gating, causal attention over episodic memory
# ---------------------------------------------------------------------------------------------


class GRUGate(nn.Module):
    """GTrXL's GRU-type gate ``g(x, y)``; ``bias`` > 0 starts the block near the identity."""

    def __init__(self, dim: int, bias: float):
        super().__init__()
        self.w = nn.Linear(dim, 3 * dim, bias=False)
        self.u_rz = nn.Linear(dim, 2 * dim, bias=False)
        self.u_h = nn.Linear(dim, dim, bias=False)
        self.gate_bias = nn.Parameter(torch.full((dim,), float(bias)))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        wr, wz, wh = self.w(y).chunk(3, dim=-1)
        ur, uz = self.u_rz(x).chunk(2, dim=-1)
        r = torch.sigmoid(wr + ur)
        z = torch.sigmoid(wz + uz - self.gate_bias)
        h = torch.tanh(wh + self.u_h(r * x))
        return (1.0 - z) * x + z * h


class GTrXLBlock(nn.Module):
    """One block: ``x ← g(x, relu(MHA(LN x, LN [memory; x])))``, ``x ← g(x, relu(FF(LN x)))``.

    Positions of the memory slots enter as a learnable relative bias per head and slot (slot ``j``
    = ``M - j`` steps back) on the attention logits, so a memory entry's keys and values do not
    depend on its slot: :meth:`memory_kv` projects each entry once.
    """

    def __init__(self, dim: int, num_heads: int, gate_bias: float, memory_length: int, ff_mult: int = 2):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"attention_dim {dim} is not divisible by attention_num_heads {num_heads}")
        self.num_heads = num_heads
        self.norm_attn = nn.LayerNorm(dim)
        self.query = nn.Linear(dim, dim)
        self.key_value = nn.Linear(dim, 2 * dim)
        self.memory_bias = nn.Parameter(torch.zeros(num_heads, memory_length))
        self.out = nn.Linear(dim, dim)
        self.gate_attn = GRUGate(dim, gate_bias)
        self.norm_ff = nn.LayerNorm(dim)
        self.ff = nn.Sequential(nn.Linear(dim, ff_mult * dim), nn.ReLU(), nn.Linear(ff_mult * dim, dim))
        self.gate_ff = GRUGate(dim, gate_bias)

    def memory_kv(self, entries: torch.Tensor) -> torch.Tensor:
        """Keys and values ``(..., 2D)`` of memory entries ``(..., D)``."""
        return self.key_value(self.norm_attn(entries))

    def forward(self, x: torch.Tensor, memory_kv: torch.Tensor, memory_mask: torch.Tensor,
                query_index: list[int] | None = None) -> torch.Tensor:
        """``x`` (B, S, D) this step's tokens, ``memory_kv`` (B, M, 2D) from :meth:`memory_kv`, mask
        (B, M) of the valid slots. Returns the updated tokens ``query_index`` (all when None), (B, S_q, D)."""
        batch, tokens, dim = x.shape
        heads = self.num_heads
        context = self.norm_attn(x)
        if query_index is not None:
            x, context_q = x[:, query_index], context[:, query_index]
        else:
            context_q = context
        q = self.query(context_q).view(batch, -1, heads, dim // heads).transpose(1, 2)
        kv = torch.cat([memory_kv, self.key_value(context)], dim=1)  # (B, M+S, 2D)
        k, v = kv.view(batch, -1, 2, heads, dim // heads).permute(2, 0, 3, 1, 4)
        memory_bias = self.memory_bias.unsqueeze(0).masked_fill(~memory_mask.unsqueeze(1), float("-inf"))
        bias = torch.cat([memory_bias, memory_bias.new_zeros(batch, heads, tokens)], dim=2)  # (B, H, M+S)
        attn = F.scaled_dot_product_attention(q, k, v, attn_mask=bias.unsqueeze(2))
        y = self.out(attn.transpose(1, 2).reshape(batch, -1, dim))
        return self._gates(x, y)

    def _gates(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The two gated sub-layers after the attention output ``y`` (same shape as ``x``)."""
        x = self.gate_attn(x, F.relu(y))
        return self.gate_ff(x, F.relu(self.ff(self.norm_ff(x))))

    def forward_history(self, x: torch.Tensor, history_kv: torch.Tensor, ages: torch.Tensor,
                        query_index: list[int] | None = None, chunk: int = 64) -> torch.Tensor:
        """The update's :meth:`forward` for ``T`` consecutive steps at once, without gathering windows.

        ``x`` (T, B, S, D) the tokens of every step, ``history_kv`` (B, M+T, 2D) the keys/values of
        ``[window before step 0; entries of steps 0..T-1]``, ``ages`` (T, B). Step ``t`` attends to
        history entries ``t .. t+M-1`` (its window; the valid slots by age, each with its slot's
        relative bias, :func:`memory.history_bias`) and to its own ``S`` tokens: the attention
        :meth:`forward` computes on that step's window, as one (C·S_q × (M+C)) product per env, head
        and chunk of ``C = chunk`` steps instead of T·B tiny ones (chunks bound the entries scored
        outside the windows, (M+C)/M, for long rollouts). Returns the updated tokens
        ``query_index`` (all when None), (T, B, S_q, D).
        """
        steps, batch, tokens, dim = x.shape
        heads = self.num_heads
        head_dim = dim // heads
        context = self.norm_attn(x)
        if query_index is not None:
            x, context_q = x[:, :, query_index], context[:, :, query_index]
        else:
            context_q = context
        queries = x.shape[2]
        q = self.query(context_q).view(steps, batch, queries, heads, head_dim).permute(1, 3, 0, 2, 4)
        q = q * head_dim ** -0.5  # (B, H, T, S_q, hd)
        k_own, v_own = self.key_value(context).view(steps, batch, tokens, 2, heads, head_dim).permute(3, 1, 4, 0, 2, 5)
        k_hist, v_hist = history_kv.view(batch, -1, 2, heads, head_dim).permute(2, 0, 3, 1, 4)  # (B, H, M+T, hd)
        memory_length = self.memory_bias.shape[1]
        parts = []
        for first in range(0, steps, chunk):  # steps first..last-1 see history entries first..last-1+M
            last = min(first + chunk, steps)
            parts.append(self._history_attention(q[:, :, first:last], k_own[:, :, first:last], v_own[:, :, first:last],
                                                 k_hist[:, :, first:last + memory_length],
                                                 v_hist[:, :, first:last + memory_length], ages[first:last]))
        attn = parts[0] if len(parts) == 1 else torch.cat(parts, dim=2)  # (B, H, T, S_q, hd)
        y = self.out(attn.permute(2, 0, 3, 1, 4).reshape(steps, batch, queries, dim))
        return self._gates(x, y)

    def _history_attention(self, q, k_own, v_own, k_hist, v_hist, ages) -> torch.Tensor:
        """Attention of ``q`` (B, H, C, S_q, hd, scaled) for ``C`` consecutive steps on their own
        tokens ``k_own``/``v_own`` (B, H, C, S, hd) and the history ``k_hist``/``v_hist``
        (B, H, M+C, hd) that begins with the first step's window; ``ages`` (C, B) → (B, H, C, S_q, hd)."""
        batch, heads, steps, queries, head_dim = q.shape
        n_hist = k_hist.shape[2]
        scores_hist = torch.matmul(q.reshape(batch, heads, steps * queries, head_dim), k_hist.transpose(-1, -2))
        scores_hist = scores_hist.view(batch, heads, steps, queries, n_hist)
        bias = mem.history_bias(self.memory_bias, ages).unsqueeze(3)  # (B, H, C, 1, M+C)
        weights = torch.softmax(torch.cat([scores_hist + bias, torch.matmul(q, k_own.transpose(-1, -2))], dim=-1), -1)
        attn = torch.matmul(weights[..., :n_hist].reshape(batch, heads, steps * queries, n_hist), v_hist)
        return attn.view(batch, heads, steps, queries, head_dim) + torch.matmul(weights[..., n_hist:], v_own)


HISTORY_CHUNK = 64  # steps per attention product in the update (the default rollout, 64 steps, is one chunk)


class GatedTransformerMemory(nn.Module):
    """A stack of GTrXL blocks over this step's ``S`` tokens and an episodic memory of ``M`` steps.

    The memory of layer ``l`` holds layer ``l``'s input for the last token (the observation
    token) of each previous step. Positions: a learnable encoding per token of the step and a
    learnable relative bias per memory slot (:class:`GTrXLBlock`). The last layer only updates the
    tokens the heads read (``read_tokens``): the others cannot reach any output.
    """

    def __init__(self, dim: int, num_layers: int, num_heads: int, memory_length: int, tokens_per_step: int,
                 gate_bias: float, read_tokens: list[int]):
        super().__init__()
        self.blocks = nn.ModuleList(GTrXLBlock(dim, num_heads, gate_bias, memory_length) for _ in range(num_layers))
        self.token_position = nn.Parameter(0.02 * torch.randn(tokens_per_step, dim))
        self.memory_length, self.num_layers, self.dim = memory_length, num_layers, dim
        self.history_chunk = HISTORY_CHUNK
        self.read_tokens = [t % tokens_per_step for t in read_tokens]

    def window_kv(self, memory: torch.Tensor) -> list[torch.Tensor]:
        """Per layer, the keys/values (B, M, 2D) of a live window ``memory`` (B, M, L, D) (rollout)."""
        return [block.memory_kv(memory[:, :, layer]) for layer, block in enumerate(self.blocks)]

    def history_kv(self, start_memory: torch.Tensor, records: torch.Tensor) -> list[torch.Tensor]:
        """Per layer, the keys/values (B, M+T, 2D) of the rollout's memory history (update): the
        window at step 0, ``start_memory`` (B, M, L, D), then the entries ``records`` (T, B, L, D)
        the rollout wrote (:func:`memory.history`); each entry is projected once."""
        history = mem.history(start_memory, records)  # (B, M+T, L, D)
        return [block.memory_kv(history[:, :, layer]) for layer, block in enumerate(self.blocks)]

    def forward_history(self, tokens: torch.Tensor, history_kv: list[torch.Tensor], ages: torch.Tensor) -> torch.Tensor:
        """The update's :meth:`forward` over whole rollouts: ``tokens`` (T, B, S, D), per-layer
        ``history_kv`` (B, M+T, 2D) from :meth:`history_kv`, ``ages`` (T, B) → (T, B, len(read_tokens), D)."""
        x = tokens + self.token_position
        last = self.num_layers - 1
        for layer, block in enumerate(self.blocks):
            x = block.forward_history(x, history_kv[layer], ages, self.read_tokens if layer == last else None,
                                      self.history_chunk)
        return x

    def forward(self, tokens: torch.Tensor, memory_kv: list[torch.Tensor], age: torch.Tensor):
        """``tokens`` (B, S, D), per-layer ``memory_kv`` (B, M, 2D), ``age`` (B,) →
        (out (B, len(read_tokens), D), entry (B, L, D))."""
        mask = mem.window_mask(age, self.memory_length)
        x = tokens + self.token_position
        entry = []
        last = self.num_layers - 1
        for layer, block in enumerate(self.blocks):
            entry.append(x[:, -1])
            x = block(x, memory_kv[layer], mask, self.read_tokens if layer == last else None)
        return x, torch.stack(entry, dim=1)


class TransformerAgentBase(nn.Module):
    """Memory bookkeeping shared by both GTrXL agents; subclasses define ``tokens`` and ``read_out``
    (which receives the ``read_tokens`` outputs in order and the main observation).

    ``skip``: the policy/value features are ``[LayerNorm(transformer output), MLP(main obs)]``,
    the MLP a 2-layer tanh encoder of width :data:`SKIP_DIM` of its own: a feed-forward path around
    the memory as wide as the LSTM agent's (same option)."""

    def _features(self, out_token: torch.Tensor, main_obs: torch.Tensor) -> torch.Tensor:
        out_token = self.out_norm(out_token)
        return torch.cat([out_token, self.skip_encoder(main_obs)], dim=-1) if self.skip else out_token

    def _init_core(self, cfg: dict, tokens_per_step: int, read_tokens: list[int], obs_dim: int, action_dim: int,
                   heads: dict | None, skip: bool):
        """The transformer stack, its final LayerNorm, the feed-forward path and the heads."""
        dim = int(cfg["attention_dim"])
        self.core = GatedTransformerMemory(
            dim=dim, num_layers=int(cfg["num_transformer_units"]),
            num_heads=int(cfg["attention_num_heads"]), memory_length=int(cfg["attention_memory_inference"]),
            tokens_per_step=tokens_per_step, gate_bias=float(cfg["init_gru_gate_bias"]), read_tokens=read_tokens)
        self.out_norm = nn.LayerNorm(dim)  # final LayerNorm of the pre-LN stack
        self.skip = bool(skip)
        self.skip_encoder = mlp_encoder(obs_dim, SKIP_DIM) if self.skip else None
        self.heads = ActorCriticHeads(dim + (SKIP_DIM if self.skip else 0), action_dim, obs_dim, **(heads or {}))

    def initial_state(self, n: int):
        """``(memory (n, M, L, D), age (n,))``: an empty window."""
        core = self.core
        return torch.zeros(n, core.memory_length, core.num_layers, core.dim), torch.zeros(n, dtype=torch.long)

    @staticmethod
    def select_state(state, env_index):
        return state[0][env_index], state[1][env_index]

    def step(self, obs: dict, state, episode_start: torch.Tensor):
        memory, age = state
        age = mem.advance_age(age, episode_start, self.core.memory_length)
        out, entry = self.core(self.tokens(obs), self.core.window_kv(memory), age)
        return self.read_out(out, obs["main_obs"]), (mem.push_memory(memory, entry), age), entry

    def forward_sequence(self, obs: dict, episode_starts: torch.Tensor, start_state, records: torch.Tensor):
        """``records`` (T, B, L, D): the entries the rollout wrote; windows rebuilt by :mod:`.memory`."""
        steps, envs = episode_starts.shape
        history_kv = self.core.history_kv(start_state[0], records)
        ages = mem.episode_ages(start_state[1], episode_starts, self.core.memory_length)
        flat = {k: v.reshape(steps * envs, *v.shape[2:]) for k, v in obs.items()}
        tokens = self.tokens(flat)
        out = self.core.forward_history(tokens.view(steps, envs, *tokens.shape[1:]), history_kv, ages)
        return self._unflatten(self.read_out(out.reshape(steps * envs, *out.shape[2:]), flat["main_obs"]), steps, envs)


    def forward_sequence_gathered(self, obs: dict, episode_starts: torch.Tensor, start_state,
                                  records: torch.Tensor) -> AgentOutput:
        """:meth:`forward_sequence` the slow way, the reference its tests and ``benchmarks/bench_update.py``
        compare with: every step's window gathered (:func:`memory.rollout_windows`, T·B windows of
        M keys/values), then the rollout's per-step core (:meth:`GatedTransformerMemory.forward`)."""
        core = self.core
        steps, envs = episode_starts.shape
        memory_kv = []
        for layer, block in enumerate(core.blocks):
            windows = mem.rollout_windows(block.memory_kv(start_state[0][:, :, layer]),
                                          block.memory_kv(records[:, :, layer]))  # (T, B, M, 2D)
            memory_kv.append(windows.reshape(steps * envs, *windows.shape[2:]))
        ages = mem.episode_ages(start_state[1], episode_starts, core.memory_length)
        flat = {k: v.reshape(steps * envs, *v.shape[2:]) for k, v in obs.items()}
        out, _ = core(self.tokens(flat), memory_kv, ages.reshape(-1))
        return self._unflatten(self.read_out(out, flat["main_obs"]), steps, envs)

    @staticmethod
    def _unflatten(result: AgentOutput, steps: int, envs: int) -> AgentOutput:
        """(T·B, ...) outputs → (T, B, ...)."""
        return AgentOutput(*(None if t is None else t.reshape(steps, envs, *t.shape[1:])
                             for t in (result.mean, result.value, result.flow_pred)))


class GTrXLAgent(TransformerAgentBase):
    """PPO+GTrXL on the flat observation: one token per step."""

    obs_mode = "flat"

    def __init__(self, obs_dim: int, action_dim: int, cfg: dict, heads: dict | None = None, skip: bool = True):
        super().__init__()
        self.encoder = mlp_encoder(obs_dim, int(cfg["attention_dim"]))
        self._init_core(cfg, 1, [-1], obs_dim, action_dim, heads, skip)

    def tokens(self, obs: dict) -> torch.Tensor:
        return self.encoder(obs["main_obs"]).unsqueeze(1)

    def read_out(self, out: torch.Tensor, main_obs: torch.Tensor) -> AgentOutput:
        return AgentOutput(*self.heads(self._features(out[:, -1], main_obs), main_obs))


# ---------------------------------------------------------------------------------------------
# Flow-aware GTrXL
# ---------------------------------------------------------------------------------------------


class FlowHistoryEncoder(nn.Module):
    """(B, L, 3) flow history → (B, L, D): Conv1D k=3 and k=5, linear fuse, GRU, LayerNorm."""

    def __init__(self, dim: int, flow_dim: int = 3):
        super().__init__()
        half = dim // 2
        self.conv3 = nn.Conv1d(flow_dim, half, kernel_size=3, padding=1)
        self.conv5 = nn.Conv1d(flow_dim, dim - half, kernel_size=5, padding=2)
        self.fuse = nn.Linear(dim, dim)
        self.gru = nn.GRU(dim, dim, batch_first=True)
        self.norm = nn.LayerNorm(dim)

    def forward(self, flow: torch.Tensor) -> torch.Tensor:
        x = flow.transpose(1, 2)  # (B, 3, L)
        x = torch.cat([F.relu(self.conv3(x)), F.relu(self.conv5(x))], dim=1).transpose(1, 2)
        x, _ = self.gru(F.relu(self.fuse(x)))
        return self.norm(x)


class FlowPatchEncoder(nn.Module):
    """(B, C, P, P) local flow patch → (B, D): two 3×3 convolutions, global average pool, linear."""

    def __init__(self, channels: int, dim: int, hidden: int = 16):
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(channels, hidden, 3, padding=1), nn.ReLU(),
                                  nn.Conv2d(hidden, hidden, 3, padding=1), nn.ReLU(), nn.AdaptiveAvgPool2d(1))
        self.proj = nn.Linear(hidden, dim)

    def forward(self, patch: torch.Tensor) -> torch.Tensor:
        return self.proj(self.conv(patch).flatten(1))


def info_nce(pred_embedding: torch.Tensor, true_embedding: torch.Tensor, temperature: float) -> torch.Tensor:
    """InfoNCE over a batch of L2-normalised embeddings ``(B, h)``; row ``i``'s negatives are the
    other rows' targets (other times and places). With ``B == 1`` (no negatives): ``-sim₊``."""
    # 1/τ scales the (B, h) factor, not the (B, B) product: one pass over B·h values instead of B²,
    # forward and backward (at B = 1024 the division of the logits cost a third of the loss).
    logits = (pred_embedding * (1.0 / temperature)) @ true_embedding.T  # (B, B): sim_+ on the diagonal
    if logits.shape[0] == 1:
        return -logits[0, 0]
    return F.cross_entropy(logits, torch.arange(logits.shape[0], device=logits.device))


class ContrastiveFlowLoss(nn.Module):
    """Projection φ (Linear-ReLU-Linear-LayerNorm), L2 normalisation, then :func:`info_nce`."""

    def __init__(self, flow_dim: int, projection_dim: int, temperature: float):
        super().__init__()
        self.projection = nn.Sequential(nn.Linear(flow_dim, projection_dim), nn.ReLU(),
                                        nn.Linear(projection_dim, projection_dim), nn.LayerNorm(projection_dim))
        self.temperature = temperature

    def embed(self, flow: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.projection(flow), dim=-1)

    def forward(self, predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``predicted``, ``target`` (B, 3) flow vectors (U∞) → scalar loss."""
        return info_nce(self.embed(predicted), self.embed(target), self.temperature)


class FlowGTrXLAgent(TransformerAgentBase):
    """Flow-aware PPO+GTrXL: tokens [flow_1..flow_L, patch, obs]; policy/value read the obs token,
    the flow-prediction head reads the last flow token and is trained with λ·InfoNCE."""

    obs_mode = "dict"

    def __init__(self, obs_dim: int, action_dim: int, cfg: dict, flow_history: int, patch_channels: int,
                 flow_cfg: dict, heads: dict | None = None, skip: bool = True):
        super().__init__()
        dim = int(cfg["attention_dim"])
        self.flow_history = flow_history
        self.obs_encoder = mlp_encoder(obs_dim, dim)
        self.flow_encoder = FlowHistoryEncoder(dim)
        self.patch_encoder = FlowPatchEncoder(patch_channels, dim)
        # read: the last flow token (flow head) and the observation token (policy, value)
        self._init_core(cfg, flow_history + 2, [flow_history - 1, -1], obs_dim, action_dim, heads, skip)
        self.flow_head = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, 3))
        self.contrastive = ContrastiveFlowLoss(3, int(flow_cfg["projection_dim"]), float(flow_cfg["temperature"]))
        self.aux_coef = float(flow_cfg["aux_coef"])

    def tokens(self, obs: dict) -> torch.Tensor:
        flow = self.flow_encoder(obs["flow_obs"])  # (B, L, D)
        patch = self.patch_encoder(obs["flow_patch"]).unsqueeze(1)
        main = self.obs_encoder(obs["main_obs"]).unsqueeze(1)
        return torch.cat([flow, patch, main], dim=1)

    def read_out(self, out: torch.Tensor, main_obs: torch.Tensor) -> AgentOutput:
        mean, value = self.heads(self._features(out[:, 1], main_obs), main_obs)
        return AgentOutput(mean, value, self.flow_head(out[:, 0]))

    def auxiliary_loss(self, predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return self.contrastive(predicted.reshape(-1, 3), target.reshape(-1, 3))


# ---------------------------------------------------------------------------------------------
# Memoryless MLP (is memory needed?)
# ---------------------------------------------------------------------------------------------


class MLPAgent(nn.Module):
    """PPO with a memoryless policy on the flat observation (CleanRL's continuous-action PPO):
    the shared 2-layer tanh encoder of width ``encoder_dim`` (:func:`mlp_encoder`, as the LSTM's),
    then the same :class:`ActorCriticHeads`. No recurrence: the state is an empty tuple and the
    update is one batched forward over the (T, B) rollout."""

    obs_mode = "flat"

    def __init__(self, obs_dim: int, action_dim: int, encoder_dim: int = 64, heads: dict | None = None):
        super().__init__()
        self.encoder = mlp_encoder(obs_dim, encoder_dim)
        self.heads = ActorCriticHeads(encoder_dim, action_dim, obs_dim, **(heads or {}))

    def initial_state(self, n: int) -> tuple:
        return ()

    @staticmethod
    def select_state(state, env_index):
        return ()

    def _out(self, main_obs: torch.Tensor) -> AgentOutput:
        return AgentOutput(*self.heads(self.encoder(main_obs), main_obs))

    def step(self, obs: dict, state, episode_start: torch.Tensor):
        return self._out(obs["main_obs"]), (), None

    def forward_sequence(self, obs: dict, episode_starts: torch.Tensor, start_state, records=None) -> AgentOutput:
        return self._out(obs["main_obs"])


VARIANTS = ARCHS  # the older name of ARCHS (common/vocabulary.py; a variant of the registry names one of these)


def make_agent(variant: str, obs_dim: int, action_dim: int, cfg: dict) -> nn.Module:
    """Build the agent of network family ``variant`` (one of :data:`ARCHS`; a registry entry's
    ``arch``) from the full config (``agents.*`` and ``env.*`` sections), or a checkpoint's
    ``model_cfg`` in the current shape (:func:`urbannav_cli.agents.checkpoint.migrate`)."""
    agents = cfg["agents"]
    ppo = agents["ppo"]
    heads = {"log_std_init": float(ppo["log_std_init"]), "separate_critic": ppo["critic"] == "separate",
             "thrust_init": float(ppo["thrust_init"])}
    skip = bool(ppo["feedforward_skip"])
    if variant == Arch.LSTM:
        return LSTMAgent(obs_dim, action_dim, int(agents["lstm"]["hidden_size"]), int(agents["lstm"]["encoder_dim"]),
                         heads, skip)
    if variant == Arch.GTRXL:
        return GTrXLAgent(obs_dim, action_dim, agents["gtrxl"], heads, skip)
    if variant == Arch.MLP:
        return MLPAgent(obs_dim, action_dim, int(agents["mlp"]["encoder_dim"]), heads)
    if variant == Arch.FLOW_GTRXL:
        env = cfg["env"]
        return FlowGTrXLAgent(obs_dim, action_dim, agents["gtrxl"], int(env["flow_history"]),
                              int(env["flow_patch_channels"]), agents["flow_gtrxl"], heads, skip)
    raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
