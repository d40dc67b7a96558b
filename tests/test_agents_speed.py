"""The transformer update's history attention equals the rollout's per-step windows."""

from __future__ import annotations

import pytest
import torch

from urbannav_cli.agents import memory as mem
from urbannav_cli.agents.networks import make_agent
from urbannav_cli.common.config import deep_merge, load_config


@pytest.fixture(scope="module")
def cfg():
    return load_config("config/smoke.yaml")


def inputs(agent, cfg, steps=20, envs=5, seed=0):
    """Observations, episode starts (some inside the rollout, one at step 0), a partly filled start
    window and the records, all random."""
    g = torch.Generator().manual_seed(seed)
    obs = {"main_obs": torch.randn(steps, envs, 53, generator=g)}
    if agent.obs_mode == "dict":
        env = cfg["env"]
        size = int(env["flow_patch_size"])
        obs["flow_obs"] = torch.randn(steps, envs, int(env["flow_history"]), 3, generator=g)
        obs["flow_patch"] = torch.randn(steps, envs, int(env["flow_patch_channels"]), size, size, generator=g)
    starts = torch.rand(steps, envs, generator=g) < 0.15
    starts[0, 0] = True
    core = agent.core
    memory = torch.randn(envs, core.memory_length, core.num_layers, core.dim, generator=g)
    age = torch.tensor([0, 1, core.memory_length, 3, core.memory_length - 1])[:envs]
    records = torch.randn(steps, envs, core.num_layers, core.dim, generator=g)
    return obs, starts, (memory, age), records


@pytest.mark.parametrize("layers,chunk", [(1, 64), (2, 64), (1, 7)])
@pytest.mark.parametrize("variant", ["gtrxl", "flow-gtrxl"])
def test_history_attention_matches_gathered_windows_with_gradients(cfg, variant, layers, chunk):
    """One attention product over the 20 steps, and chunks of 7 steps (20 = 7 + 7 + 6)."""
    # gate bias 0: the blocks start away from the identity, so the attention shows in the outputs
    run_cfg = deep_merge(cfg, {"agents": {"gtrxl": {"num_transformer_units": layers, "init_gru_gate_bias": 0.0}}})
    torch.manual_seed(1)
    agent = make_agent(variant, 53, 3, run_cfg)
    agent.core.history_chunk = chunk
    with torch.no_grad():  # a non-zero relative bias, so a wrong slot would show
        for block in agent.core.blocks:
            block.memory_bias.normal_()
    args = inputs(agent, run_cfg)
    grads = []
    outs = []
    for forward in (agent.forward_sequence, agent.forward_sequence_gathered):
        agent.zero_grad()
        out = forward(*args)
        loss = out.mean.square().sum() + out.value.sum()
        if out.flow_pred is not None:
            loss = loss + out.flow_pred.sum()
        loss.backward()
        outs.append(out)
        grads.append({n: p.grad.clone() for n, p in agent.named_parameters() if p.grad is not None})
    new, ref = outs
    torch.testing.assert_close(new.mean, ref.mean, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(new.value, ref.value, atol=1e-5, rtol=1e-5)
    if ref.flow_pred is not None:
        torch.testing.assert_close(new.flow_pred, ref.flow_pred, atol=1e-5, rtol=1e-5)
    assert grads[0].keys() == grads[1].keys() and "core.blocks.0.memory_bias" in grads[0]
    for name in grads[1]:
        torch.testing.assert_close(grads[0][name], grads[1][name], atol=1e-4, rtol=1e-4, msg=name)
    # sensitive: the memory matters (a changed start window changes the steps that still see it)
    other = (torch.randn_like(args[2][0]), args[2][1])  # (a constant shift would vanish in the LayerNorm)
    changed = agent.forward_sequence(args[0], args[1], other, args[3])
    assert (changed.mean - new.mean).abs().max() > 1e-4


def test_history_bias_is_each_step_window_slot_bias_and_mask():
    torch.manual_seed(0)
    heads, memory_length, steps, envs = 2, 4, 7, 3
    memory_bias = torch.randn(heads, memory_length)
    ages = torch.randint(0, memory_length + 1, (steps, envs))
    bias = mem.history_bias(memory_bias, ages)  # (B, H, T, M+T)
    assert bias.shape == (envs, heads, steps, memory_length + steps)
    window = mem.window_mask(ages, memory_length)  # (T, B, M)
    for b in range(envs):
        for t in range(steps):
            for n in range(memory_length + steps):
                j = n - t
                if 0 <= j < memory_length and window[t, b, j]:
                    torch.testing.assert_close(bias[b, :, t, n], memory_bias[:, j], atol=0, rtol=0)
                else:
                    assert torch.isneginf(bias[b, :, t, n]).all()
