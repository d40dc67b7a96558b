"""TorchRL on the registered env: ``GymEnv("urbannav/UrbanFlowNav-v0")``, its specs checked, a random
rollout, and a ``Collector`` (torchrl >= 0.15; ``SyncDataCollector`` before) gathering frames as a TorchRL training loop would;
then TorchRL's two batched paths, specs checked and a rollout across episode ends each:
``GymEnv(ENV_ID, num_envs=N)`` (an AsyncVectorEnv of single envs) and ``GymWrapper`` over the native
vector env from ``gym.make_vec`` (SAME_STEP autoreset; TorchRL refuses gymnasium's default NEXT_STEP).

    python examples/torchrl_gymenv.py [--config config/smoke.yaml] [--frames 256] [--num-envs 4] [--max-steps K]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, GymWrapper, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

# Registers urbannav/UrbanFlowNav-v0 with gymnasium: here and in GymEnv(num_envs=N)'s spawned workers,
# which re-import this script. Where a worker imports no such script (a notebook, python -c), name the
# id module-qualified, "urbannav_cli.env:urbannav/UrbanFlowNav-v0", and gymnasium imports the package.
from urbannav_cli.env import ENV_ID
from urbannav_cli.common.config import deep_merge, load_config

EPISODE_INFO = ("snapshot", "start", "target", "heading")  # in every reset's and step's info


def batched_rollout(name: str, env, steps: int) -> None:
    """check_env_specs, then a random rollout of ``steps`` steps across episode ends (TorchRL resets the
    ended envs), with the episode's info keys in every step."""
    check_env_specs(env)
    env.set_seed(0)
    rollout = env.rollout(max_steps=steps, break_when_any_done=False)
    missing = [key for key in EPISODE_INFO if ("next", key) not in rollout.keys(True)]
    if missing:
        raise SystemExit(f"torchrl batched {name}: no {missing} in the rollout")
    n, t = rollout.batch_size
    print(f"torchrl batched {name}: {n} envs x {t} steps, {int(rollout['next', 'done'].sum())} episodes ended, "
          f"info {' '.join(EPISODE_INFO)}")
    env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="profile YAML (default: the packaged defaults)")
    ap.add_argument("--frames", type=int, default=256)
    ap.add_argument("--num-envs", type=int, default=4, help="envs of the batched paths (0: skip them)")
    ap.add_argument("--max-steps", type=int, default=None, help="episode length limit (default: the config's)")
    args = ap.parse_args()

    cfg = load_config(args.config)
    if args.max_steps is not None:
        cfg = deep_merge(cfg, {"env": {"max_steps": args.max_steps}})
    env = TransformedEnv(GymEnv(ENV_ID, cfg=cfg), StepCounter())
    check_env_specs(env)
    env.set_seed(0)
    rollout = env.rollout(max_steps=int(cfg["env"]["max_steps"]) + 5)  # random actions until the episode ends
    print(f"torchrl rollout: {rollout.batch_size[0]} steps, done {bool(rollout['next', 'done'][-1])}, "
          f"return {float(rollout['next', 'reward'].sum()):.2f}")

    collector = Collector(env, policy=None, frames_per_batch=args.frames // 2, total_frames=args.frames)
    frames = episodes = 0
    for batch in collector:
        frames += batch.numel()
        episodes += int(batch["next", "done"].sum())
    collector.shutdown()
    print(f"torchrl collector: {frames} frames, {episodes} episodes ended")

    if args.num_envs > 0:
        steps = 2 * int(cfg["env"]["max_steps"]) + 4  # every env ends at least one episode
        batched_rollout("GymEnv", GymEnv(ENV_ID, num_envs=args.num_envs, cfg=cfg), steps)
        native = gym.make_vec(ENV_ID, args.num_envs, vectorization_mode="vector_entry_point", cfg=cfg,
                              autoreset="same_step")
        batched_rollout("GymWrapper", GymWrapper(native), steps)


if __name__ == "__main__":
    main()
