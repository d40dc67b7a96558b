"""stable-baselines3 PPO on the batched env: N UAVs in one numba call per step, through the package's
SB3 VecEnv adapter. The adapter fills ``terminal_observation`` and ``TimeLimit.truncated`` (SB3
bootstraps episodes cut by the time limit) and reports each ended episode as SB3's ``Monitor`` does
(``info["episode"]``), so PPO logs ``rollout/ep_rew_mean`` and ``evaluate_policy`` needs no
``VecMonitor``.

    python examples/sb3_ppo.py [--config config/smoke.yaml] [--num-envs 16] [--total-timesteps 20000]
"""

from __future__ import annotations

import argparse

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecNormalize

from urbannav_cli.common.config import load_config
from urbannav_cli.env.sb3 import UrbanFlowNavSB3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="profile YAML (default: the packaged defaults)")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--total-timesteps", type=int, default=20_000)
    ap.add_argument("--eval-episodes", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    cfg = load_config(args.config)
    venv = VecNormalize(UrbanFlowNavSB3(args.num_envs, cfg), gamma=0.99)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=256, n_epochs=4, seed=args.seed, device="cpu", verbose=0)
    model.learn(total_timesteps=args.total_timesteps)

    returns = [ep["r"] for ep in model.ep_info_buffer]
    print(f"sb3 PPO: {model.num_timesteps} steps on {args.num_envs} batched envs, {len(returns)} recent episodes, "
          f"mean return {np.mean(returns) if returns else float('nan'):.2f}")

    venv.training = False  # freeze the observation statistics; info["episode"] holds the raw returns
    rewards, lengths = evaluate_policy(model, venv, n_eval_episodes=args.eval_episodes, return_episode_rewards=True)
    print(f"sb3 evaluate_policy: {len(rewards)} episodes, mean return {np.mean(rewards):.2f}, "
          f"mean length {np.mean(lengths):.1f}")


if __name__ == "__main__":
    main()
