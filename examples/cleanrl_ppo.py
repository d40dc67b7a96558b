"""CleanRL's PPO for continuous actions on ``urbannav/UrbanFlowNav-v0``, ported to gymnasium 1.x.

Adapted from CleanRL's ``cleanrl/ppo_continuous_action.py`` (https://github.com/vwxyzjn/cleanrl, MIT
License, Copyright (c) 2019 CleanRL developers; the notice is reproduced at the end of this file). The
structure is CleanRL's (the ``Args`` dataclass, ``make_env``, ``Agent``, the rollout / GAE / update
loop, the same hyperparameters and logged scalars); only these lines differ:

1. gymnasium 1.x: ``TransformObservation(env, func, observation_space)``: the observation space is a
   required argument now (CleanRL's ``TransformObservation(env, func)`` raises a TypeError).
2. gymnasium 1.x: vector envs no longer report ``infos["final_info"]``; ``RecordEpisodeStatistics``'
   figures are in ``infos["episode"]`` as arrays over the envs, valid where ``infos["_episode"]``
   (CleanRL's loop logs no episode at all).
3. gymnasium 1.x autoreset is NEXT_STEP: the step after an episode's end resets that env, ignores its
   action and returns reward 0. Those reset steps are not transitions and are left out of the loss.
4. This env: episodes cut by the time limit (``env.max_steps``) are bootstrapped with γ V(last
   observation) (``--no-bootstrap-truncation``: CleanRL's behaviour, treat them as terminal).
5. This env: ``--batched`` (the default) steps all UAVs in one numba call: ``gym.make_vec(...,
   vectorization_mode="vector_entry_point")`` with CleanRL's wrapper stack taken from
   ``gym.wrappers.vector``; ``--no-batched`` is CleanRL's ``SyncVectorEnv`` over ``make_env``, the only
   one that can ``--capture-video`` (the batched env does not render; RecordVideo needs moviepy).
   ``--config`` is the profile YAML handed to a ``urbannav/`` env (other ids, e.g. ``--env-id Pendulum-v1
   --no-batched``, get none); ``num_envs``/``num_steps`` default to 16 × 128 (CleanRL: 1 × 2048, the same
   batch).
6. Packages: tyro is not among this project's dependencies, so ``cli`` builds the same command line
   (``--kebab-case`` flags, ``--flag/--no-flag`` booleans, the field docstrings as help) with argparse;
   without tensorboard the scalars go to ``runs/<run>/scalars.csv``; CleanRL's wandb tracking and
   Hugging Face upload and evaluation (``cleanrl_utils``) are left out.

    python examples/cleanrl_ppo.py --config config/smoke.yaml --total-timesteps 20000
"""

import argparse
import ast
import csv
import dataclasses
import inspect
import os
import random
import time
import typing
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.optim as optim
from torch.distributions.normal import Normal

import urbannav_cli.env  # noqa: F401 - registers urbannav/UrbanFlowNav-v0
from urbannav_cli.common.config import load_config


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=False`"""
    cuda: bool = True
    """if toggled, cuda will be enabled by default"""
    capture_video: bool = False
    """whether to capture videos of the agent performances (check out `videos` folder; needs --no-batched)"""
    save_model: bool = False
    """whether to save model into the `runs/{run_name}` folder"""

    # Environment specific arguments
    config: str | None = None
    """the profile YAML for a urbannav env (default: the packaged defaults)"""
    batched: bool = True
    """step all envs in one numba call (gym.make_vec); --no-batched: SyncVectorEnv over make_env, as CleanRL"""
    bootstrap_truncation: bool = True
    """bootstrap episodes cut by the time limit with gamma * V(last observation)"""

    # Algorithm specific arguments
    env_id: str = "urbannav/UrbanFlowNav-v0"
    """the id of the environment"""
    total_timesteps: int = 1000000
    """total timesteps of the experiments"""
    learning_rate: float = 3e-4
    """the learning rate of the optimizer"""
    num_envs: int = 16
    """the number of parallel game environments"""
    num_steps: int = 128
    """the number of steps to run in each environment per policy rollout"""
    anneal_lr: bool = True
    """Toggle learning rate annealing for policy and value networks"""
    gamma: float = 0.99
    """the discount factor gamma"""
    gae_lambda: float = 0.95
    """the lambda for the general advantage estimation"""
    num_minibatches: int = 32
    """the number of mini-batches"""
    update_epochs: int = 10
    """the K epochs to update the policy"""
    norm_adv: bool = True
    """Toggles advantages normalization"""
    clip_coef: float = 0.2
    """the surrogate clipping coefficient"""
    clip_vloss: bool = True
    """Toggles whether or not to use a clipped loss for the value function, as per the paper."""
    ent_coef: float = 0.0
    """coefficient of the entropy"""
    vf_coef: float = 0.5
    """coefficient of the value function"""
    max_grad_norm: float = 0.5
    """the maximum norm for the gradient clipping"""
    target_kl: float | None = None
    """the target KL divergence threshold"""

    # to be filled in runtime
    batch_size: int = 0
    """the batch size (computed in runtime)"""
    minibatch_size: int = 0
    """the mini-batch size (computed in runtime)"""
    num_iterations: int = 0
    """the number of iterations (computed in runtime)"""


def cli(cls):
    """``tyro.cli(cls)`` for a flat dataclass, with argparse: ``--kebab-case`` flags, ``--flag/--no-flag``
    for booleans, each field's docstring as its help."""
    body = ast.parse(inspect.getsource(cls)).body[0].body
    helps = {a.target.id: b.value.value for a, b in zip(body, body[1:])
             if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr)}
    hints = typing.get_type_hints(cls)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for field in dataclasses.fields(cls):
        kind = next(t for t in typing.get_args(hints[field.name]) or [hints[field.name]] if t is not type(None))
        flag, help_ = "--" + field.name.replace("_", "-"), helps.get(field.name, "")
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=field.default, help=help_)
        else:
            parser.add_argument(flag, type=kind, default=field.default, help=f"{help_} (default: {field.default})")
    return cls(**vars(parser.parse_args()))


class ScalarCSV:
    """``SummaryWriter``'s ``add_scalar``/``add_text``/``close`` into ``<log_dir>/scalars.csv`` (no tensorboard)."""

    def __init__(self, log_dir):
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        self.file = open(Path(log_dir) / "scalars.csv", "w", newline="")
        self.rows = csv.writer(self.file)
        self.rows.writerow(["tag", "value", "step"])

    def add_scalar(self, tag, value, step):
        self.rows.writerow([tag, float(value), step])

    def add_text(self, tag, text):
        pass

    def close(self):
        self.file.close()


try:
    from torch.utils.tensorboard import SummaryWriter
except ImportError:  # tensorboard is not installed
    SummaryWriter = ScalarCSV


def wrap(env, wrappers, gamma):
    """CleanRL's wrapper stack; ``wrappers`` is ``gym.wrappers`` (one env) or ``gym.wrappers.vector``
    (the batched env): the same wrappers under the same names."""
    env = wrappers.FlattenObservation(env)  # deal with dm_control's Dict observation space
    env = wrappers.RecordEpisodeStatistics(env)
    env = wrappers.ClipAction(env)
    env = wrappers.NormalizeObservation(env)
    env = wrappers.TransformObservation(env, lambda obs: np.clip(obs, -10, 10), env.observation_space)  # gymnasium 1.x
    env = wrappers.NormalizeReward(env, gamma=gamma)
    env = wrappers.TransformReward(env, lambda reward: np.clip(reward, -10, 10))
    return env


def make_env(env_id, idx, capture_video, run_name, gamma, env_kwargs):
    def thunk():
        if capture_video and idx == 0:
            env = gym.make(env_id, render_mode="rgb_array", **env_kwargs)
            env = gym.wrappers.RecordVideo(env, f"videos/{run_name}")
        else:
            env = gym.make(env_id, **env_kwargs)
        return wrap(env, gym.wrappers, gamma)

    return thunk


def layer_init(layer, std=np.sqrt(2), bias_const=0.0):
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, envs):
        super().__init__()
        self.critic = nn.Sequential(
            layer_init(nn.Linear(np.array(envs.single_observation_space.shape).prod(), 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 1), std=1.0),
        )
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(np.array(envs.single_observation_space.shape).prod(), 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, np.prod(envs.single_action_space.shape)), std=0.01),
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, np.prod(envs.single_action_space.shape)))

    def get_value(self, x):
        return self.critic(x)

    def get_action_and_value(self, x, action=None):
        action_mean = self.actor_mean(x)
        action_logstd = self.actor_logstd.expand_as(action_mean)
        action_std = torch.exp(action_logstd)
        probs = Normal(action_mean, action_std)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


if __name__ == "__main__":
    args = cli(Args)
    if args.batched and args.capture_video:
        raise SystemExit("--capture-video needs --no-batched: the batched env does not render")
    args.batch_size = int(args.num_envs * args.num_steps)
    args.minibatch_size = int(args.batch_size // args.num_minibatches)
    args.num_iterations = args.total_timesteps // args.batch_size
    run_name = f"{args.env_id.replace('/', '_')}__{args.exp_name}__{args.seed}__{int(time.time())}"
    writer = SummaryWriter(f"runs/{run_name}")
    writer.add_text(
        "hyperparameters",
        "|param|value|\n|-|-|\n%s" % ("\n".join([f"|{key}|{value}|" for key, value in vars(args).items()])),
    )

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic

    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    # env setup
    env_kwargs = {"cfg": load_config(args.config)} if args.env_id.startswith("urbannav/") else {}
    if args.batched:  # one numba call steps all envs; the vector wrappers accept its NEXT_STEP autoreset
        envs = gym.make_vec(args.env_id, args.num_envs, vectorization_mode="vector_entry_point", **env_kwargs)
        envs = wrap(envs, gym.wrappers.vector, args.gamma)
    else:
        envs = gym.vector.SyncVectorEnv(
            [make_env(args.env_id, i, args.capture_video, run_name, args.gamma, env_kwargs) for i in range(args.num_envs)]
        )
    assert isinstance(envs.single_action_space, gym.spaces.Box), "only continuous action space is supported"

    agent = Agent(envs).to(device)
    optimizer = optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    # ALGO Logic: Storage setup
    obs = torch.zeros((args.num_steps, args.num_envs) + envs.single_observation_space.shape).to(device)
    actions = torch.zeros((args.num_steps, args.num_envs) + envs.single_action_space.shape).to(device)
    logprobs = torch.zeros((args.num_steps, args.num_envs)).to(device)
    rewards = torch.zeros((args.num_steps, args.num_envs)).to(device)
    dones = torch.zeros((args.num_steps, args.num_envs)).to(device)
    values = torch.zeros((args.num_steps, args.num_envs)).to(device)
    valid = torch.zeros((args.num_steps, args.num_envs)).to(device)  # gymnasium 1.x: 0 on the reset steps

    # TRY NOT TO MODIFY: start the game
    global_step = 0
    start_time = time.time()
    next_obs, _ = envs.reset(seed=args.seed)
    next_obs = torch.Tensor(next_obs).to(device)
    next_done = torch.zeros(args.num_envs).to(device)

    for iteration in range(1, args.num_iterations + 1):
        # Annealing the rate if instructed to do so.
        if args.anneal_lr:
            frac = 1.0 - (iteration - 1.0) / args.num_iterations
            lrnow = frac * args.learning_rate
            optimizer.param_groups[0]["lr"] = lrnow

        for step in range(0, args.num_steps):
            global_step += args.num_envs
            obs[step] = next_obs
            dones[step] = next_done
            valid[step] = 1.0 - next_done  # gymnasium 1.x NEXT_STEP: an env that just ended resets in this step

            # ALGO LOGIC: action logic
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
                values[step] = value.flatten()
            actions[step] = action
            logprobs[step] = logprob

            # TRY NOT TO MODIFY: execute the game and log data.
            next_obs, reward, terminations, truncations, infos = envs.step(action.cpu().numpy())
            next_done = np.logical_or(terminations, truncations)
            rewards[step] = torch.tensor(reward).to(device).view(-1)
            next_obs, next_done = torch.Tensor(next_obs).to(device), torch.Tensor(next_done).to(device)
            time_limit = torch.as_tensor(truncations & ~terminations, device=device)
            if args.bootstrap_truncation and time_limit.any():  # NEXT_STEP: next_obs is the episode's last one
                with torch.no_grad():
                    rewards[step, time_limit] += args.gamma * agent.get_value(next_obs[time_limit]).flatten()

            if "episode" in infos:  # gymnasium 1.x: arrays over the envs, valid where infos["_episode"]
                for i in np.flatnonzero(infos["_episode"]):
                    print(f"global_step={global_step}, episodic_return={infos['episode']['r'][i]}")
                    writer.add_scalar("charts/episodic_return", infos["episode"]["r"][i], global_step)
                    writer.add_scalar("charts/episodic_length", infos["episode"]["l"][i], global_step)

        # bootstrap value if not done
        with torch.no_grad():
            next_value = agent.get_value(next_obs).reshape(1, -1)
            advantages = torch.zeros_like(rewards).to(device)
            lastgaelam = 0
            for t in reversed(range(args.num_steps)):
                if t == args.num_steps - 1:
                    nextnonterminal = 1.0 - next_done
                    nextvalues = next_value
                else:
                    nextnonterminal = 1.0 - dones[t + 1]
                    nextvalues = values[t + 1]
                delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
                advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
            returns = advantages + values

        # flatten the batch
        b_obs = obs.reshape((-1,) + envs.single_observation_space.shape)
        b_logprobs = logprobs.reshape(-1)
        b_actions = actions.reshape((-1,) + envs.single_action_space.shape)
        b_advantages = advantages.reshape(-1)
        b_returns = returns.reshape(-1)
        b_values = values.reshape(-1)

        # Optimizing the policy and value network
        b_inds = np.flatnonzero(valid.reshape(-1).cpu().numpy())  # gymnasium 1.x: without the reset steps
        clipfracs = []
        for epoch in range(args.update_epochs):  # noqa: B007 - CleanRL's loop, as it is
            np.random.shuffle(b_inds)
            for mb_inds in np.array_split(b_inds, args.num_minibatches):  # ~minibatch_size each
                _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb_inds], b_actions[mb_inds])
                logratio = newlogprob - b_logprobs[mb_inds]
                ratio = logratio.exp()

                with torch.no_grad():
                    # calculate approx_kl http://joschu.net/blog/kl-approx.html
                    old_approx_kl = (-logratio).mean()
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs += [((ratio - 1.0).abs() > args.clip_coef).float().mean().item()]

                mb_advantages = b_advantages[mb_inds]
                if args.norm_adv:
                    mb_advantages = (mb_advantages - mb_advantages.mean()) / (mb_advantages.std() + 1e-8)

                # Policy loss
                pg_loss1 = -mb_advantages * ratio
                pg_loss2 = -mb_advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
                pg_loss = torch.max(pg_loss1, pg_loss2).mean()

                # Value loss
                newvalue = newvalue.view(-1)
                if args.clip_vloss:
                    v_loss_unclipped = (newvalue - b_returns[mb_inds]) ** 2
                    v_clipped = b_values[mb_inds] + torch.clamp(
                        newvalue - b_values[mb_inds],
                        -args.clip_coef,
                        args.clip_coef,
                    )
                    v_loss_clipped = (v_clipped - b_returns[mb_inds]) ** 2
                    v_loss_max = torch.max(v_loss_unclipped, v_loss_clipped)
                    v_loss = 0.5 * v_loss_max.mean()
                else:
                    v_loss = 0.5 * ((newvalue - b_returns[mb_inds]) ** 2).mean()

                entropy_loss = entropy.mean()
                loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef

                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()

            if args.target_kl is not None and approx_kl > args.target_kl:
                break

        y_pred, y_true = b_values[b_inds].cpu().numpy(), b_returns[b_inds].cpu().numpy()
        var_y = np.var(y_true)
        explained_var = np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y

        # TRY NOT TO MODIFY: record rewards for plotting purposes
        writer.add_scalar("charts/learning_rate", optimizer.param_groups[0]["lr"], global_step)
        writer.add_scalar("losses/value_loss", v_loss.item(), global_step)
        writer.add_scalar("losses/policy_loss", pg_loss.item(), global_step)
        writer.add_scalar("losses/entropy", entropy_loss.item(), global_step)
        writer.add_scalar("losses/old_approx_kl", old_approx_kl.item(), global_step)
        writer.add_scalar("losses/approx_kl", approx_kl.item(), global_step)
        writer.add_scalar("losses/clipfrac", np.mean(clipfracs), global_step)
        writer.add_scalar("losses/explained_variance", explained_var, global_step)
        print("SPS:", int(global_step / (time.time() - start_time)))
        writer.add_scalar("charts/SPS", int(global_step / (time.time() - start_time)), global_step)

    if args.save_model:
        model_path = f"runs/{run_name}/{args.exp_name}.cleanrl_model"
        torch.save(agent.state_dict(), model_path)
        print(f"model saved to {model_path}")

    envs.close()
    writer.close()

# CleanRL's license (the script this file is adapted from):
#
# MIT License
#
# Copyright (c) 2019 CleanRL developers
#
# Permission is hereby granted, free of charge, to any person obtaining a copy
# of this software and associated documentation files (the "Software"), to deal
# in the Software without restriction, including without limitation the rights
# to use, copy, modify, merge, publish, distribute, sublicense, and/or sell
# copies of the Software, and to permit persons to whom the Software is
# furnished to do so, subject to the following conditions:
#
# The above copyright notice and this permission notice shall be included in all
# copies or substantial portions of the Software.
#
# THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR
# IMPLIED, INCLUDING BUT NOT LIMITED TO THE WARRANTIES OF MERCHANTABILITY,
# FITNESS FOR A PARTICULAR PURPOSE AND NONINFRINGEMENT. IN NO EVENT SHALL THE
# AUTHORS OR COPYRIGHT HOLDERS BE LIABLE FOR ANY CLAIM, DAMAGES OR OTHER
# LIABILITY, WHETHER IN AN ACTION OF CONTRACT, TORT OR OTHERWISE, ARISING FROM,
# OUT OF OR IN CONNECTION WITH THE SOFTWARE OR THE USE OR OTHER DEALINGS IN THE
# SOFTWARE.
