"""Outside clients of UrbanFlowNav: stable-baselines3 PPO and sb3-contrib RecurrentPPO train on it."""

from __future__ import annotations

import numpy as np
import pytest

from urbannav_cli.common.config import load_config
from urbannav_cli.env import UrbanFlowNav

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

pytestmark = pytest.mark.slow  # SB3 training runs (fast tier: -m "not slow")


@pytest.fixture(autouse=True)
def _one_torch_thread():
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def cfg(repo):
    return load_config(repo / "config" / "smoke.yaml")


def _rollout_stats(model, env, episodes=3):
    outcomes = []
    obs, _ = env.reset(seed=123)
    while len(outcomes) < episodes:
        action, _ = model.predict(obs, deterministic=False)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            outcomes.append(info["episode_totals"]["outcome"])
            obs, _ = env.reset()
    return outcomes


@pytest.mark.parametrize("obs_mode, policy", [("flat", "MlpPolicy"), ("dict", "MultiInputPolicy")])
def test_sb3_ppo_trains(cfg, obs_mode, policy):
    from stable_baselines3 import PPO

    env = UrbanFlowNav(cfg, obs_mode=obs_mode)
    model = PPO(policy, env, n_steps=256, batch_size=128, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=512 if obs_mode == "dict" else 2048)
    assert model.num_timesteps >= 512
    outcomes = _rollout_stats(model, UrbanFlowNav(cfg, obs_mode=obs_mode))
    assert all(code in (1, 2, 3, 4) for code in outcomes)
    assert np.isfinite(model.logger.name_to_value.get("train/loss", 0.0))


def test_sb3_contrib_recurrent_ppo_trains(cfg):
    from sb3_contrib import RecurrentPPO

    env = UrbanFlowNav(cfg)
    model = RecurrentPPO("MlpLstmPolicy", env, n_steps=512, batch_size=256, n_epochs=1, seed=0,
                         policy_kwargs={"lstm_hidden_size": 16}, device="cpu", verbose=0)
    model.learn(total_timesteps=2048)
    assert model.num_timesteps >= 2048
    assert np.isfinite(model.logger.name_to_value.get("train/loss", 0.0))


# ---------------------------------------------------------------- the package's SB3 VecEnv adapter
def assert_obs_equal(a, b):
    if isinstance(b, dict):
        assert sorted(a) == sorted(b)
        for key in b:
            np.testing.assert_array_equal(a[key], b[key])
    else:
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("obs_mode", ["flat", "dict"])
def test_sb3_adapter_reports_terminal_observation_and_time_limit_like_single_envs(cfg, obs_mode):
    """UrbanFlowNavSB3 over N envs == N single UrbanFlowNav envs: rewards, dones, next observations,
    ``terminal_observation`` (the ended episode's last obs) and ``TimeLimit.truncated`` (time limit only)."""
    from urbannav_cli.common.config import deep_merge
    from urbannav_cli.env import make_flow
    from urbannav_cli.env.sb3 import UrbanFlowNavSB3

    short = deep_merge(cfg, {"env": {"max_steps": 6}})
    flow = make_flow(short)
    n = 4
    venv = UrbanFlowNavSB3(n, short, flow=flow, obs_mode=obs_mode)
    venv.seed(21)
    obs = venv.reset()
    singles = [UrbanFlowNav(short, flow=flow, obs_mode=obs_mode) for _ in range(n)]
    refs = [env.reset(seed=21 + i)[0] for i, env in enumerate(singles)]
    for i, ref in enumerate(refs):
        assert_obs_equal({k: v[i] for k, v in obs.items()} if obs_mode == "dict" else obs[i], ref)
    rng = np.random.default_rng(2)
    seen = {"terminated": 0, "truncated": 0}
    for _ in range(40):
        actions = rng.uniform([0.0, -0.5, -0.5], [2.0, 0.5, 0.5], (n, 3)).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        assert rewards.dtype == np.float32 and dones.dtype == np.bool_
        for i, env in enumerate(singles):
            o, r, term, trunc, info = env.step(actions[i])
            assert rewards[i] == np.float32(r) and dones[i] == (term or trunc)
            assert infos[i]["outcome"] == info["outcome"]
            if term or trunc:
                assert_obs_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] == (trunc and not term)
                assert infos[i]["episode_totals"] == info["episode_totals"]
                seen["truncated" if trunc else "terminated"] += 1
                o, _ = env.reset()
            else:
                assert "terminal_observation" not in infos[i] and "TimeLimit.truncated" not in infos[i]
            assert_obs_equal({k: v[i] for k, v in obs.items()} if obs_mode == "dict" else obs[i], o)
    assert seen["truncated"] >= 4  # the time limit was hit (and so checked) several times


def test_sb3_ppo_trains_through_the_adapter_and_bootstraps_truncated_episodes(cfg):
    """SB3 PPO learns through UrbanFlowNavSB3; at every time-limit end SB3 adds γ V(terminal_observation)
    to the stored reward (which it skips when the adapter drops the truncation fields), and at a true
    terminal it does not."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from urbannav_cli.common.config import deep_merge
    from urbannav_cli.env.sb3 import UrbanFlowNavSB3

    class Record(BaseCallback):
        def _on_rollout_start(self):
            self.raw, self.truncated, self.terminated = [], [], []

        def _on_step(self):
            infos, dones = self.locals["infos"], self.locals["dones"]
            self.raw.append(np.array(self.locals["rewards"], np.float32))
            self.truncated.append(np.array([bool(d and i.get("TimeLimit.truncated")) for d, i in zip(dones, infos)]))
            self.terminated.append(np.array([bool(d and not i.get("TimeLimit.truncated")) for d, i in zip(dones, infos)]))
            return True

        def _on_rollout_end(self):
            buf = self.model.rollout_buffer
            stored, raw = buf.rewards[: len(self.raw)], np.stack(self.raw)
            trunc, term = np.stack(self.truncated), np.stack(self.terminated)
            self.checked = getattr(self, "checked", 0) + int(trunc.sum())
            assert np.all(stored[~trunc] == raw[~trunc])
            assert np.all(stored[trunc] != raw[trunc])  # + γ V(terminal obs), V ≠ 0 for a random net
            assert not np.any(term & trunc)

    short = deep_merge(cfg, {"env": {"max_steps": 8}})
    venv = UrbanFlowNavSB3(4, short)  # its own Monitor: ep_info_buffer fills without VecMonitor
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, seed=0, device="cpu", verbose=0)
    record = Record()
    model.learn(total_timesteps=4 * 32 * 3, callback=record)
    assert model.num_timesteps >= 4 * 32 * 3
    assert record.checked >= 8
    assert len(model.ep_info_buffer) > 0 and np.isfinite(model.logger.name_to_value["train/loss"])


# ---------------------------------------------------------------- TorchRL's batched paths
EPISODE_INFO = {"snapshot": (), "start": (3,), "target": (3,), "heading": (2,)}


def assert_episode_info_follows_the_episodes(rollout, n, steps, skip_done_steps=False):
    """Each ("next", key) of the episode info (snapshot, start, target, heading) has its shape at every
    step and stays constant through an episode: it only changes at a step after an episode ended.
    ``skip_done_steps``: leave out the steps that end episodes (TorchRL's GymEnv(num_envs) writes zeros
    there: its VecGymEnvTransform puts its "final" buffer, empty without a SAME_STEP ``final_obs``,
    over the next observation and info of gymnasium 1.x's NEXT_STEP AsyncVectorEnv)."""
    done = rollout["next", "done"].reshape(n, steps).numpy()
    for key, shape in EPISODE_INFO.items():
        values = rollout["next", key].numpy()
        assert values.shape == (n, steps, *shape), key
        same = np.all((values[:, 1:] == values[:, :-1]).reshape(n, steps - 1, -1), axis=-1)
        exempt = done[:, :-1] | (done[:, 1:] if skip_done_steps else False)
        assert np.all(same | exempt), f"{key} changed inside an episode"
    assert np.all(rollout["next", "start"].numpy()[~done] != 0)  # real starts, not a reader's zero fill
    assert done.any()


def test_torchrl_gymenv_batched_checks_specs_and_rolls_out(cfg):
    """``GymEnv(ID, num_envs=4)`` (TorchRL's AsyncVectorEnv of single envs, in spawned workers) passes
    ``check_env_specs`` and rolls out across episode ends. The id is module-qualified, so the workers
    import the package that registers it (a spawned worker of pytest imports no test module); from a
    script importing ``urbannav_cli.env`` the plain id works too
    (:func:`test_torchrl_example_runs_the_batched_paths`)."""
    pytest.importorskip("torchrl")
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    from urbannav_cli.common.config import deep_merge
    from urbannav_cli.env import ENV_ID

    env = GymEnv(f"urbannav_cli.env:{ENV_ID}", num_envs=4, cfg=deep_merge(cfg, {"env": {"max_steps": 6}}))
    try:
        check_env_specs(env)
        env.set_seed(0)
        rollout = env.rollout(max_steps=16, break_when_any_done=False)
        assert tuple(rollout.batch_size) == (4, 16)
        assert_episode_info_follows_the_episodes(rollout, 4, 16, skip_done_steps=True)
    finally:
        env.close()


@pytest.mark.parametrize("autoreset", ["same_step", "disabled"])
def test_torchrl_gymwrapper_on_make_vec_checks_specs_and_rolls_out(cfg, autoreset):
    """``GymWrapper(gym.make_vec(ENV_ID, ...))`` over the native vector env in both autoreset modes TorchRL
    accepts (it refuses NEXT_STEP) passes ``check_env_specs`` and rolls out across episode ends with the
    info keys. (On a DISABLED env TorchRL reads no info unless given a reader.)"""
    pytest.importorskip("torchrl")
    import gymnasium as gym
    from torchrl.envs import GymWrapper, default_info_dict_reader
    from torchrl.envs.utils import check_env_specs

    from urbannav_cli.common.config import deep_merge
    from urbannav_cli.env import ENV_ID

    venv = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point",
                        cfg=deep_merge(cfg, {"env": {"max_steps": 6}}), autoreset=autoreset)
    env = GymWrapper(venv)
    if autoreset == "disabled":
        env.set_info_dict_reader(default_info_dict_reader())
    check_env_specs(env)
    env.set_seed(0)
    rollout = env.rollout(max_steps=16, break_when_any_done=False)
    assert tuple(rollout.batch_size) == (4, 16)
    assert_episode_info_follows_the_episodes(rollout, 4, 16)
    env.close()


def test_torchrl_example_runs_the_batched_paths(repo):
    """examples/torchrl_gymenv.py as a user runs it: ``GymEnv("urbannav/UrbanFlowNav-v0", num_envs=4)``
    (the plain id: the spawned workers re-import the script, which registers it) and ``GymWrapper`` over
    ``gym.make_vec`` (SAME_STEP) pass ``check_env_specs`` and roll out with the episode info."""
    pytest.importorskip("torchrl")
    import re
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "examples/torchrl_gymenv.py", "--config", "config/smoke.yaml",
                          "--frames", "64", "--num-envs", "4", "--max-steps", "6"], cwd=repo, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    for path in ("GymEnv", "GymWrapper"):
        match = re.search(rf"torchrl batched {path}: 4 envs x (\d+) steps, (\d+) episodes ended, "
                          rf"info snapshot start target heading", out.stdout)
        assert match and int(match[2]) >= 4, out.stdout
