"""Episodic memory windows for the GTrXL agents, shared by the rollout and the PPO update.

The memory of a transformer layer is the layer's *input* at the previous ``M`` steps of the same
episode (Transformer-XL style, no gradient through it). Both the rollout and the update obtain the
window for step ``t`` from the same history array ``[memory at rollout start (M), entries of steps
0..t-1]`` with the same mask, so the update recomputes what the rollout computed (to float
rounding). The update projects every history entry once (keys/values) and attends from all steps
of a rollout to the whole history at once, with :func:`history_bias` masking each step to its own
window, instead of gathering every step's window (:func:`rollout_windows`, the reference its test
compares with); the rollout projects its live window.

``age`` counts the previous steps of the current episode that are visible (capped at ``M``); window
slot ``j`` (0 = oldest, ``M-1`` = the step just before) is valid iff ``j >= M - age``.
"""

from __future__ import annotations

import torch


def advance_age(age: torch.Tensor, episode_start: torch.Tensor, memory_length: int) -> torch.Tensor:
    """Visible memory length for this step: 0 at an episode start, else ``min(age + 1, M)``.

    ``age`` is the previous step's value (int64 ``(N,)``), ``episode_start`` bool ``(N,)``.
    """
    return torch.where(episode_start, torch.zeros_like(age), torch.clamp(age + 1, max=memory_length))


def episode_ages(prev_age: torch.Tensor, episode_starts: torch.Tensor, memory_length: int) -> torch.Tensor:
    """Ages for a whole rollout: ``prev_age`` (N,) before step 0, ``episode_starts`` (T, N) → (T, N).

    Vectorised: age = steps since the last episode start in the rollout (or ``prev_age + t + 1``
    when there was none), capped at ``M`` — the closed form of iterating :func:`advance_age`.
    """
    steps = episode_starts.shape[0]
    t = torch.arange(steps, device=episode_starts.device).unsqueeze(1).expand_as(episode_starts)
    last_start = torch.where(episode_starts, t, torch.full_like(t, -1)).cummax(dim=0).values  # (T, N)
    since_start = t - last_start
    carried = prev_age.unsqueeze(0) + t + 1
    return torch.clamp(torch.where(last_start >= 0, since_start, carried), max=memory_length)


def window_mask(age: torch.Tensor, memory_length: int) -> torch.Tensor:
    """Bool mask ``(..., M)`` of the valid window slots for ages of any shape ``(...)``."""
    slots = torch.arange(memory_length, device=age.device)
    return slots >= (memory_length - age.unsqueeze(-1))


def push_memory(memory: torch.Tensor, entry: torch.Tensor) -> torch.Tensor:
    """Roll the window ``(N, M, L, D)`` one step and append ``entry`` ``(N, L, D)`` as the newest slot."""
    return torch.cat([memory[:, 1:], entry.unsqueeze(1)], dim=1)


def history(start_memory: torch.Tensor, entries: torch.Tensor) -> torch.Tensor:
    """The memory history of a rollout, ``[start_memory; entries]`` along time: (B, M+T, ...).

    ``start_memory`` (B, M, ...) is the window before step 0 and ``entries`` (T, B, ...) the
    memory entries written at steps 0..T-1. Step ``t``'s window is ``history[:, t:t+M]`` (what
    :func:`push_memory` produced in the rollout; :func:`rollout_windows` gathers them all).
    """
    return torch.cat([start_memory, entries.transpose(0, 1)], dim=1)


def history_bias(memory_bias: torch.Tensor, ages: torch.Tensor) -> torch.Tensor:
    """Attention bias of every step on the whole history: (B, H, T, M+T) from the per-slot relative
    bias ``memory_bias`` (H, M) and ``ages`` (T, B).

    Entry ``n`` of the history is slot ``j = n - t`` of step ``t``'s window: it gets
    ``memory_bias[:, j]`` where the slot is valid (``0 <= j < M`` and ``j >= M - age``, as
    :func:`window_mask`) and ``-inf`` elsewhere.
    """
    heads, memory_length = memory_bias.shape
    steps = ages.shape[0]
    device = ages.device
    slot = torch.arange(memory_length + steps, device=device) - torch.arange(steps, device=device).unsqueeze(1)
    valid = (slot >= memory_length - ages.T.unsqueeze(-1)) & (slot < memory_length)  # (B, T, M+T)
    bias = memory_bias[:, slot.clamp(0, memory_length - 1)]  # (H, T, M+T)
    return bias.unsqueeze(0).masked_fill(~valid.unsqueeze(1), float("-inf"))


def rollout_windows(start_memory: torch.Tensor, entries: torch.Tensor) -> torch.Tensor:
    """Rebuild every step's window for the update.

    ``start_memory`` (B, M, ...) is the window before step 0 and ``entries`` (T, B, ...) the
    memory entries written at steps 0..T-1. Returns (T, B, M, ...): the window step ``t`` saw,
    i.e. the ``M`` history slots just before it (identical to what :func:`push_memory` produced).
    """
    memory_length = start_memory.shape[1]
    steps = entries.shape[0]
    full = history(start_memory, entries)  # (B, M+T, ...)
    device = entries.device
    index = torch.arange(steps, device=device).unsqueeze(1) + torch.arange(memory_length, device=device)  # (T, M)
    return full[:, index].transpose(0, 1)  # (T, B, M, ...)
