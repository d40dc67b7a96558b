"""UrbanFlowNavSB3 reports episodes the way SB3's Monitor/VecMonitor does, with no VecMonitor added:
``infos[i]["episode"] = {"r", "l", "t"}`` at each episode end, so PPO logs ``rollout/ep_rew_mean`` and
``evaluate_policy`` counts the episodes without warning that the env is not monitored."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from urbannav_cli.common.config import deep_merge, load_config

pytest.importorskip("stable_baselines3")


@pytest.fixture(scope="module")
def short(repo):
    return deep_merge(load_config(repo / "config" / "smoke.yaml"), {"env": {"max_steps": 6}})


def test_adapter_fills_monitor_episode_info_at_each_episode_end(short):
    from urbannav_cli.env.sb3 import UrbanFlowNavSB3

    n = 4
    venv = UrbanFlowNavSB3(n, short)
    venv.seed(3)
    venv.reset()
    rng = np.random.default_rng(0)
    returns, lengths = np.zeros(n, np.float32), np.zeros(n, int)
    ended = 0
    for _ in range(30):
        obs, rewards, dones, infos = venv.step(rng.uniform([0, -0.5, -0.5], [2, 0.5, 0.5], (n, 3)))
        returns += rewards
        lengths += 1
        for i in range(n):
            if dones[i]:
                episode = infos[i]["episode"]
                assert sorted(episode) == ["l", "r", "t"]
                assert episode["r"] == pytest.approx(returns[i]) and episode["l"] == lengths[i] <= 6
                assert episode["t"] >= 0
                returns[i], lengths[i] = 0, 0
                ended += 1
            else:
                assert "episode" not in infos[i]
    assert ended >= n


def test_evaluate_policy_sees_a_monitored_env_and_counts_its_episodes(short):
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from urbannav_cli.env.sb3 import UrbanFlowNavSB3

    venv = UrbanFlowNavSB3(2, short)
    assert venv.env_is_wrapped(Monitor) == [True, True]
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=16, seed=0, device="cpu")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3's "not wrapped with a Monitor wrapper" UserWarning
        rewards, lengths = evaluate_policy(model, venv, n_eval_episodes=4, return_episode_rewards=True)
    assert len(rewards) == 4 and all(1 <= n <= 6 for n in lengths)


@pytest.mark.slow
def test_ppo_logs_ep_rew_mean_through_the_bare_adapter(short):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import KVWriter, Logger

    from urbannav_cli.env.sb3 import UrbanFlowNavSB3

    class Keep(KVWriter):
        def __init__(self):
            self.dumps = []

        def write(self, key_values, key_excluded, step=0):
            self.dumps.append(dict(key_values))

    keep = Keep()
    model = PPO("MlpPolicy", UrbanFlowNavSB3(4, short), n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.set_logger(Logger(folder=None, output_formats=[keep]))
    model.learn(total_timesteps=4 * 32 * 3)
    assert len(model.ep_info_buffer) > 0
    means = [d["rollout/ep_rew_mean"] for d in keep.dumps if "rollout/ep_rew_mean" in d]
    assert means and all(np.isfinite(means)), keep.dumps
    assert all(1 <= d["rollout/ep_len_mean"] <= 6 for d in keep.dumps if "rollout/ep_len_mean" in d)
