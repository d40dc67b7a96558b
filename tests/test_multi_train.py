"""Shared-policy PPO over shared airspaces (docs/multi.md, "Training"): a UAV that waits, idle, for its
airspace to restart makes no transitions (losses, advantage normalisation, statistics, episode
lengths), and GAE never bootstraps across its idle steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from urbannav_cli.agents.networks import make_agent
from urbannav_cli.agents.ppo import PPO, PPOConfig, masked_mean, normalized_advantages
from urbannav_cli.common.config import deep_merge, load_config
from urbannav_cli.env import UrbanFlowNavVec, make_flow

N_UAVS, ROWS, STEPS = 2, 4, 48


class Recorder:
    """The vector env, keeping every step's ``active`` mask and the episode lengths it reports."""

    def __init__(self, venv):
        self.venv, self.active, self.lengths = venv, [], []

    def __getattr__(self, name):
        return getattr(self.venv, name)

    def step(self, actions):
        out = self.venv.step(actions)
        info = out[-1]
        self.active.append(np.array(info["active"]))
        if "_episode_totals" in info:
            done = info["_episode_totals"]
            self.lengths += [int(n) for n in np.asarray(info["episode_totals"]["l"])[done]]
        return out


@pytest.fixture(scope="module")
def collected():
    """One rollout of an untrained MLP policy over two airspaces of two UAVs (analytic flow)."""
    cfg = deep_merge(load_config(overrides={"env": {"airspace": {"n_uavs": N_UAVS}, "max_steps": 40}}),
                     {"agents": {"ppo": {"num_envs": ROWS, "num_steps": STEPS, "num_minibatches": 2}}})
    venv = Recorder(UrbanFlowNavVec(ROWS, cfg=cfg, flow=make_flow(cfg), autoreset=True))
    torch.manual_seed(0)
    obs_dim = int(venv.single_observation_space.shape[0])
    agent = make_agent("mlp", obs_dim, 3, cfg)
    ppo = PPO(agent, venv, PPOConfig.from_config(cfg), 0, venv.single_action_space.high, 2)
    rollout, episodes = ppo.collect()
    return ppo, venv, rollout, episodes


def test_the_rollout_marks_exactly_the_rows_the_env_flew(collected):
    _, venv, rollout, _ = collected
    active = np.stack(venv.active)
    assert (~active).any(), "no UAV idled in the rollout: the test would check nothing"
    np.testing.assert_array_equal(rollout.valid.numpy(), active)


def test_idle_steps_are_no_episode_steps(collected):
    _, venv, _, episodes = collected
    assert episodes and [e["length"] for e in episodes] == venv.lengths


def test_an_idle_step_starts_an_episode_and_gae_does_not_cross_it(collected):
    ppo, _, rollout, _ = collected
    valid, starts = rollout.valid, rollout.episode_starts
    assert starts[~valid].all()  # the recurrent state is held at an episode start while idle
    # the last flown step before an idle one is terminal: its advantage is r - V, nothing after it
    t, i = np.nonzero((valid[:-1] & ~valid[1:]).numpy())
    assert len(t)
    np.testing.assert_allclose(rollout.advantages[t, i].numpy(),
                               (rollout.rewards[t, i] - rollout.values[t, i]).numpy(), rtol=1e-6, atol=1e-6)


def test_the_loss_ignores_what_idle_steps_hold(collected):
    """Changing the advantages, returns and actions stored at idle steps changes no loss term."""
    ppo, _, rollout, _ = collected
    index = torch.arange(ROWS)
    before = ppo.minibatch_loss(rollout, index, 0.01)[1]
    idle = ~rollout.valid
    changed = type(rollout)(**{**rollout.__dict__})
    changed.advantages = torch.where(idle, torch.full_like(rollout.advantages, 1e3), rollout.advantages)
    changed.returns = torch.where(idle, torch.full_like(rollout.returns, -1e3), rollout.returns)
    changed.actions = torch.where(idle[..., None], torch.full_like(rollout.actions, 5.0), rollout.actions)
    after = ppo.minibatch_loss(changed, index, 0.01)[1]
    for key in ("pg_loss", "v_loss", "entropy", "approx_kl", "clipfrac"):
        assert after[key] == pytest.approx(before[key], rel=1e-5, abs=1e-7), key


def test_masked_statistics_use_the_chosen_entries_only():
    x = torch.tensor([[1.0, 2.0], [3.0, 100.0]])
    mask = torch.tensor([[True, True], [True, False]])
    assert masked_mean(x, mask).item() == pytest.approx(2.0)
    assert masked_mean(x, None).item() == pytest.approx(26.5)
    normed = normalized_advantages(x, mask)
    chosen = normed[mask]
    assert chosen.mean().item() == pytest.approx(0.0, abs=1e-6) and chosen.std().item() == pytest.approx(1.0, rel=1e-4)
    assert normed[1, 1].item() == 100.0
