"""CPU cost of one PPO minibatch (forward + backward of the loss) of each variant, at the default
config's sizes, against the reference implementation measured in the same run.

The transformer agents' update attends from all steps of a rollout to the memory history at once
(``GTrXLBlock.forward_history``); the reference is the previous path, kept as
``forward_sequence_gathered``: every step's window gathered (``memory.rollout_windows``, T·B
windows of M keys/values) and the per-step attention run on them (``GTrXLBlock.forward``, what
the rollout runs). Both compute the same outputs (checked here
to 1e-5, and in tests/test_agents_speed.py). Times are CPU seconds of this process
(``time.process_time``, 1 torch thread), which a machine loaded by other jobs disturbs less than
wall time; the ratio is reference / new.

It also counts each minibatch's floating-point work (``torch.utils.flop_counter``: matrix
products and convolutions, forward and backward; element-wise work is not counted; the fused LSTM
layer, which the counter does not see, is added by hand) and prints the
rate reached against single-thread sgemm measured in the same run, on a product of the update's
own shape (a minibatch through a GRU's gates) and on a large square product (the machine's
practical peak). From these it prints
the update's time per rollout (``update_epochs x num_minibatches`` minibatches) and the SPS that
the update alone allows, today and at the sgemm peak: an upper bound for any implementation of the
same network and recipe on one core. Writes the record ``results/benchmarks/bench_update/``
(``benchmarks/records.py``), its headline per variant the minibatch's CPU time against the gathered-windows
reference (the transformer agents) or its GFLOP/s against the sgemm peak (the others). Asserts nothing
about time.

    .venv/bin/python benchmarks/bench_update.py [--repeats 10] [--variants mlp,lstm,gtrxl,flow-gtrxl]
        [--minibatch-envs 16] [--config config/paper.yaml] [--record PATH]
"""

from __future__ import annotations

import argparse
import time

from records import Headline, machine, write_record

from urbannav_cli.common.runtime import configure_process

configure_process()  # before torch: the CLI's AVX2 math paths, so this measures what `urbannav train` runs

import torch  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from urbannav_cli.agents.networks import AgentOutput, LSTMAgent, lstm_segments, make_agent  # noqa: E402
from urbannav_cli.common.config import load_config  # noqa: E402


def rollout_like_inputs(agent, cfg: dict, steps: int, envs: int, seed: int = 0):
    """Random observations, episode starts (~2 % of steps), a half-full start window and records."""
    g = torch.Generator().manual_seed(seed)
    obs_dim = agent.heads.critic_encoder[0].in_features if agent.heads.separate_critic else 53
    obs = {"main_obs": torch.randn(steps, envs, obs_dim, generator=g)}
    if agent.obs_mode == "dict":
        env = cfg["env"]
        size, channels = int(env["flow_patch_size"]), int(env["flow_patch_channels"])
        obs["flow_obs"] = torch.randn(steps, envs, int(env["flow_history"]), 3, generator=g)
        obs["flow_patch"] = torch.randn(steps, envs, channels, size, size, generator=g)
    starts = torch.rand(steps, envs, generator=g) < 0.02
    state = agent.initial_state(envs) if not hasattr(agent, "core") else None
    records = None
    if hasattr(agent, "core"):
        core = agent.core
        memory = torch.randn(envs, core.memory_length, core.num_layers, core.dim, generator=g)
        age = torch.randint(0, core.memory_length + 1, (envs,), generator=g)
        state = (memory, age)
        records = torch.randn(steps, envs, core.num_layers, core.dim, generator=g)
    return obs, starts, state, records


def loss_of(out: AgentOutput, agent, obs) -> torch.Tensor:
    loss = out.mean.square().mean() + out.value.square().mean()
    if out.flow_pred is not None:
        loss = loss + agent.auxiliary_loss(out.flow_pred, obs["main_obs"][..., :3])
    return loss


def cpu_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    start = time.process_time()
    for _ in range(repeats):
        fn()
    return (time.process_time() - start) / repeats


def minibatch_flops(fn) -> int:
    """Floating-point operations of one call of ``fn`` (matrix products and convolutions)."""
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return counter.get_total_flops()


def lstm_layer_flops(agent: LSTMAgent, episode_starts: torch.Tensor) -> int:
    """Floating-point operations of the fused ``nn.LSTM`` call of one minibatch, forward and backward,
    which ``FlopCounterMode`` does not count (oneDNN's RNN op): per padded segment step (segments x
    the longest, :func:`~urbannav_cli.agents.networks.lstm_segments`) the four gates' products with
    the input and the hidden state, 2 * 4H * (E + H); the backward about twice the forward."""
    _, _, _, count, longest = lstm_segments(episode_starts)
    hidden, inputs = agent.lstm.hidden_size, agent.lstm.input_size
    return 3 * 2 * count * longest * 4 * hidden * (inputs + hidden)


def sgemm_rate(m: int, k: int, n: int, seconds: float = 0.5) -> float:
    """Single-thread float32 ``(m, k) @ (k, n)`` rate, GFLOP/s of CPU time, over ``seconds``."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    for _ in range(3):
        a @ b
    start, calls = time.process_time(), 0
    while time.process_time() - start < seconds:
        a @ b
        calls += 1
    return 2 * m * k * n * calls / (time.process_time() - start) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--minibatch-envs", type=int, default=0, help="envs per minibatch (0: the config's)")
    parser.add_argument("--config", default="config/config.yaml", help="profile whose sizes are measured")
    parser.add_argument("--variants", default="mlp,lstm,gtrxl,flow-gtrxl")
    parser.add_argument("--record", default=None, help="record path (default: a new file in results/benchmarks/bench_update/)")
    args = parser.parse_args()
    started = machine()
    torch.set_num_threads(1)
    cfg = load_config(args.config)
    ppo = cfg["agents"]["ppo"]
    steps = int(ppo["num_steps"])
    envs = args.minibatch_envs or int(ppo["num_envs"]) // int(ppo["num_minibatches"])
    memory = cfg["agents"]["gtrxl"]["attention_memory_inference"]
    per_rollout = int(ppo["update_epochs"]) * int(ppo["num_minibatches"])
    rollout_steps = int(ppo["num_envs"]) * steps
    peak = sgemm_rate(1024, 1024, 1024)
    width = int(cfg["agents"]["gtrxl"]["attention_dim"])  # a minibatch's rows through a width -> 3 x width layer
    shaped = sgemm_rate(steps * envs, width, 3 * width)
    print(f"single-thread sgemm, same run: {peak:.1f} GFLOP/s (1024 x 1024 x 1024), "
          f"{shaped:.1f} GFLOP/s ({steps * envs} x {width} x {3 * width}: "
          f"a minibatch through a GRU's gates at the transformer width)")
    results: dict = {"sgemm_gflop_s": {"1024x1024x1024": peak, f"{steps * envs}x{width}x{3 * width}": shaped},
                     "minibatch_envs": envs, "minibatch_steps": steps, "memory": int(memory),
                     "minibatches_per_rollout": per_rollout, "rollout_steps": rollout_steps, "variants": {}}
    headline = []
    sizes = f"{args.config}: minibatch {envs} envs x {steps} steps, 1 torch thread, CPU time"
    print(f"{args.config}: minibatch {envs} envs x {steps} steps, memory {memory}; "
          f"1 torch thread; CPU ms per forward+backward "
          f"(mean of {args.repeats})")
    for variant in args.variants.split(","):
        torch.manual_seed(0)
        agent = make_agent(variant, 53, 3, cfg)
        obs, starts, state, records = rollout_like_inputs(agent, cfg, steps, envs)

        def step(forward):
            agent.zero_grad()
            loss_of(forward(agent, obs, starts, state, records), agent, obs).backward()

        new = cpu_seconds(lambda: step(lambda a, *x: a.forward_sequence(*x)), args.repeats)
        flops = minibatch_flops(lambda: step(lambda a, *x: a.forward_sequence(*x)))
        lstm = 0
        if isinstance(agent, LSTMAgent):
            lstm = lstm_layer_flops(agent, starts)
            flops += lstm
            print(f"  {variant:<11} (of which {lstm / 1e9:.3f} GFLOP the fused LSTM layer on the padded episode "
                  f"segments, counted by hand: the counter does not see that op)")
        print(f"  {variant:<11} {flops / 1e9:6.3f} GFLOP per minibatch, {flops / new / 1e9:5.1f} GFLOP/s; "
              f"update {per_rollout} minibatches = {per_rollout * new:5.2f} s per {rollout_steps}-step rollout "
              f"(update-only bound {rollout_steps / (per_rollout * new):6.0f} SPS), "
              f"at the sgemm peak {per_rollout * flops / peak / 1e9:5.2f} s "
              f"({rollout_steps * peak * 1e9 / (per_rollout * flops):6.0f} SPS)")
        r = results["variants"][variant] = {
            "ms": 1e3 * new, "gflop": flops / 1e9, "lstm_gflop": lstm / 1e9, "gflop_s": flops / new / 1e9,
            "update_s_per_rollout": per_rollout * new, "update_only_sps": rollout_steps / (per_rollout * new),
            "update_s_at_peak": per_rollout * flops / peak / 1e9,
            "sps_at_peak": rollout_steps * peak * 1e9 / (per_rollout * flops)}
        if not hasattr(agent, "core"):
            print(f"  {variant:<11} {1e3 * new:8.2f} ms   (no memory windows: no reference)")
            headline.append(Headline.compare(
                f"{variant} PPO minibatch forward+backward, GFLOP/s against single-thread sgemm ({sizes})",
                r["gflop_s"], "GFLOP/s", "sgemm 1024 x 1024 x 1024, same run", peak))
            continue
        with torch.no_grad():
            a = agent.forward_sequence(obs, starts, state, records)
            b = agent.forward_sequence_gathered(obs, starts, state, records)
            diff = max(float((x - y).abs().max()) for x, y in zip((a.mean, a.value), (b.mean, b.value)))
        ref = cpu_seconds(lambda: step(lambda a, *x: a.forward_sequence_gathered(*x)), args.repeats)
        print(f"  {variant:<11} {1e3 * new:8.2f} ms   reference (gathered windows) {1e3 * ref:8.2f} ms   "
              f"ratio {ref / new:5.2f}x   max |difference| {diff:.1e}")
        r.update({"reference_ms": 1e3 * ref, "ratio": ref / new, "max_difference": diff})
        headline.append(Headline.compare(
            f"{variant} PPO minibatch forward+backward, attention over the history at once ({sizes}, memory {memory})",
            1e3 * new, "ms", "gathered per-step windows (forward_sequence_gathered), same run", 1e3 * ref,
            higher_is_better=False))
    path = write_record("bench_update", vars(args), results, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
