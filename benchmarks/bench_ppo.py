"""Training speed and learning of our PPO core against sb3-contrib's RecurrentPPO, same run.

Both train on the same env (UrbanFlowNavVec on the packaged analytic flow, train split; pass
``--standin`` for the tiny stand-in env of ``urbannav_cli.agents.standin``) with the same LSTM size,
rollout size, epochs, minibatches and learning rate from ``config/config.yaml``, in the same run
and the same process, with the CLI's process settings (:func:`urbannav_cli.common.runtime.configure_process`:
numba's workqueue layer, the AVX2 math paths) for both. Prints SPS (env included)
for each of our variants, RecurrentPPO's SPS, the speed ratio, and the success rate over the last
200 episodes after the same budget, and writes the record ``results/benchmarks/bench_ppo/``
(``benchmarks/records.py``). Asserts nothing about time.

    .venv/bin/python benchmarks/bench_ppo.py [--steps 200000] [--standin] [--record PATH]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from records import Headline, machine, write_record

from urbannav_cli.common.runtime import configure_process, set_torch_threads

configure_process()  # before torch: the CLI's settings (AVX2 math paths, workqueue), as `urbannav train` runs

from urbannav_cli.agents.standin import StandInNavVec  # noqa: E402
from urbannav_cli.agents.train import make_env, train  # noqa: E402
from urbannav_cli.common.config import load_config  # noqa: E402
from urbannav_cli.common.vocabulary import Outcome  # noqa: E402


def success_recorder(successes: list[int]):
    """An SB3 callback appending 1/0 (success or not) for every episode that ends."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Outcomes(BaseCallback):
        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if done:
                    successes.append(int(info["outcome"] == Outcome.SUCCESS))
            return True

    return Outcomes()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=200000)
    parser.add_argument("--standin", action="store_true")
    parser.add_argument("--record", default=None, help="record path (default: a new file in results/benchmarks/bench_ppo/)")
    args = parser.parse_args()
    started = machine()
    cfg = load_config("config/config.yaml")
    ppo = cfg["agents"]["ppo"]
    hidden = int(cfg["agents"]["lstm"]["hidden_size"])
    n_envs, n_steps = int(ppo["num_envs"]), int(ppo["num_steps"])
    set_torch_threads(int(cfg["agents"]["torch_threads"]))  # as the CLI does for `urbannav train`

    def make(variant, num_envs):
        if not args.standin:
            return make_env(cfg, variant, None, num_envs)
        return StandInNavVec(num_envs, obs_mode="dict" if variant == "flow-gtrxl" else "flat", max_steps=60)

    ours = {}
    for variant in ("lstm", "gtrxl", "flow-gtrxl"):
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            result = train(cfg, variant, 0, f"{tmp}/run", total_timesteps=args.steps,
                           env_factory=lambda c, v, n: make(v, n), show_progress=False)
            ours[variant] = (result["global_step"] / (time.perf_counter() - start), result["final_success"])

    from sb3_contrib import RecurrentPPO

    from stable_baselines3.common.vec_env import VecNormalize

    from urbannav_cli.env.sb3 import UrbanFlowNavSB3

    adapter = UrbanFlowNavSB3(make("lstm", n_envs))  # fills terminal_observation / TimeLimit.truncated
    successes: list[int] = []
    vec = VecNormalize(adapter, norm_obs=bool(ppo["norm_obs"]), norm_reward=bool(ppo["norm_reward"]),
                       gamma=float(ppo["gamma"]))
    model = RecurrentPPO("MlpLstmPolicy", vec, n_steps=n_steps, batch_size=n_envs * n_steps // int(ppo["num_minibatches"]),
                         n_epochs=int(ppo["update_epochs"]), learning_rate=float(ppo["learning_rate"]),
                         gamma=float(ppo["gamma"]), gae_lambda=float(ppo["gae_lambda"]), clip_range=float(ppo["clip_coef"]),
                         ent_coef=float(ppo["ent_coef"]), vf_coef=float(ppo["vf_coef"]),
                         max_grad_norm=float(ppo["max_grad_norm"]),
                         policy_kwargs={"lstm_hidden_size": hidden, "net_arch": [64]}, seed=0, verbose=0, device="cpu")
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps, callback=success_recorder(successes))
    sb3_sps = args.steps / (time.perf_counter() - start)
    sb3_success = float(np.mean(successes[-200:])) if successes else float("nan")

    env_name = "stand-in env" if args.standin else "UrbanFlowNavVec (analytic flow, train split)"
    print(f"env: {env_name}; {args.steps} steps; {n_envs} envs x {n_steps} steps; LSTM {hidden}; "
          f"{ppo['update_epochs']} epochs x {ppo['num_minibatches']} minibatches")
    for variant, (sps, success) in ours.items():
        print(f"  ours {variant:<11} {sps:8.0f} SPS   success(last 200) {success:.3f}")
    print(f"  sb3 RecurrentPPO {sb3_sps:8.0f} SPS   success(last 200) {sb3_success:.3f}")
    for variant in ours:
        print(f"  speed ratio ours-{variant} / RecurrentPPO: {ours[variant][0] / sb3_sps:.2f}x")
    results = {"env": env_name, "recipe": {k: ppo[k] for k in ("num_envs", "num_steps", "update_epochs", "num_minibatches")},
               "ours": {v: {"sps": sps, "success_last200": success} for v, (sps, success) in ours.items()},
               "recurrent_ppo": {"sps": sb3_sps, "success_last200": sb3_success},
               "ratio": {v: sps / sb3_sps for v, (sps, _) in ours.items()}}
    headline = [Headline.compare(f"our {variant} training SPS against sb3-contrib RecurrentPPO (same env, sizes, "
                                 f"epochs, minibatches and learning rate; {env_name})", sps, "SPS",
                                 "RecurrentPPO, same run", sb3_sps) for variant, (sps, _) in ours.items()]
    print(f"record: {write_record('bench_ppo', vars(args), results, started, args.record, headline)}")


if __name__ == "__main__":
    main()
