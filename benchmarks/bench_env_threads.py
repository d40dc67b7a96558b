"""numba's threading layers for the parallel env, compared in the same run: ``workqueue`` against ``omp``.

numba fixes its threading layer at the first parallel launch, so every measurement runs in a fresh
child process; the two layers alternate (``--rounds`` pairs), so a shared machine's drift reaches both:

- ``workqueue`` / ``omp``: ``NUMBA_THREADING_LAYER`` set to that layer;
- ``library``: ``import urbannav_cli.env`` in a plain interpreter, no variable set: the layer the library
  chooses (:data:`urbannav_cli.common.runtime.THREADING_LAYER`), what a user's script or notebook gets;
- ``cli``: the process-wide settings of the ``urbannav`` CLI (``runtime.configure_process()``).

Each child flies ``UrbanFlowNavVec(--envs)`` (``parallel=True``) on the analytic flow, or with
``--index DIR`` on that dataset's train split through ``make_flow`` (as ``gym.make_vec(...,
index_dir=DIR)`` does), and keeps the best of 3 passes of ``--steps`` steps. ``--policy`` adds what a
rollout does between steps: a torch MLP forward on the observations (``--torch-threads``, default 1 as
``agents.torch_threads``). Prints UAV-steps/s of every child, the median of each layer, the ratio
omp / workqueue of each round and of the medians, and which layer ``library`` and ``cli`` got; writes
the record ``results/benchmarks/bench_env_threads/`` (``benchmarks/records.py``), its headline the median
of the library's layer against the other one. Asserts nothing about time.

    .venv/bin/python benchmarks/bench_env_threads.py [--envs 64] [--steps 100] [--rounds 3]
        [--config config/smoke.yaml] [--index DIR] [--policy] [--record PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

from records import Headline, machine, write_record

LAYERS = ("workqueue", "omp")

CHILD = r"""
import json, sys, time
import numpy as np
mode, config, index, n, steps, policy, torch_threads = sys.argv[1:8]
n, steps, torch_threads = int(n), int(steps), int(torch_threads)
if mode == "cli":
    from urbannav_cli.common.runtime import configure_process
    configure_process()
from urbannav_cli.common.config import load_config
from urbannav_cli.env import UrbanFlowNavVec, make_flow
cfg = load_config(config if config != "-" else None)
flow = make_flow(cfg, None if index == "-" else index, "train")
venv = UrbanFlowNavVec(n, cfg, flow=flow)
forward = None
if policy == "1":
    import torch
    torch.set_num_threads(torch_threads)
    net = torch.nn.Sequential(torch.nn.Linear(venv.single_observation_space.shape[0], 64), torch.nn.Tanh(),
                              torch.nn.Linear(64, 64), torch.nn.Tanh(), torch.nn.Linear(64, 6))
    def forward(obs):
        with torch.no_grad():
            return net(torch.as_tensor(obs)).numpy()
rng = np.random.default_rng(0)
actions = rng.uniform(venv.single_action_space.low, venv.single_action_space.high, (steps, n, 3)).astype(np.float32)
actions[..., 0] = np.abs(actions[..., 0])
obs, _ = venv.reset(seed=0)
venv.step(actions[0])  # compile / warm up
best = 0.0
for _ in range(3):
    t = time.perf_counter()
    for a in actions:
        if forward is not None:
            forward(obs)
        obs = venv.step(a)[0]
    best = max(best, steps * n / (time.perf_counter() - t))
import numba
print(json.dumps({"sps": best, "layer": numba.threading_layer(), "threads": numba.get_num_threads()}))
"""


def measure(mode: str, args) -> dict:
    """One child process's best UAV-steps/s, the layer it ran on and its numba thread count."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_THREADING_LAYER")}
    if mode in LAYERS:
        env["NUMBA_THREADING_LAYER"] = mode
    argv = [mode, args.config, args.index or "-", str(args.envs), str(args.steps), str(int(args.policy)),
            str(args.torch_threads)]
    out = subprocess.run([sys.executable, "-c", CHILD, *argv], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(mode: str, args, results: dict) -> dict | None:
    """:func:`measure` ``mode``, printed and appended to ``results[mode]``; None when the child failed."""
    try:
        r = measure(mode, args)
    except subprocess.CalledProcessError as exc:  # e.g. no OpenMP runtime on this machine
        print(f"{mode:9s}: failed ({exc.stderr.strip().splitlines()[-1] if exc.stderr else exc})")
        return None
    results.setdefault(mode, []).append(r)
    print(f"{mode:9s}: {r['sps']:9.0f} UAV-steps/s  (layer {r['layer']}, {r['threads']} numba threads)", flush=True)
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=3, help="alternating workqueue / omp pairs, a process each")
    ap.add_argument("--config", default="-", help="profile YAML (default: the packaged defaults)")
    ap.add_argument("--index", default=None, help="dataset index (default: the analytic flow)")
    ap.add_argument("--policy", action="store_true", help="a torch MLP forward between steps, as a rollout")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--record", default=None,
                    help="record path (default: a new file in results/benchmarks/bench_env_threads/)")
    args = ap.parse_args()
    started = machine()
    print(f"{started['model']}, {started['cpus']} CPUs, load average {started['loadavg'][0]:.2f}; "
          f"{args.envs} UAVs, {'dataset ' + args.index if args.index else 'analytic flow'}"
          f"{', torch policy between steps' if args.policy else ''}")
    results: dict[str, list] = {}
    rounds = []  # omp / workqueue of each round whose two runs both succeeded
    for _ in range(args.rounds):
        pair = [run(mode, args, results) for mode in LAYERS]
        if all(pair):
            rounds.append(pair[1]["sps"] / pair[0]["sps"])
    for mode in ("library", "cli"):
        run(mode, args, results)
    summary = {}
    if all(results.get(layer) for layer in LAYERS):
        medians = {layer: statistics.median(r["sps"] for r in results[layer]) for layer in LAYERS}
        summary = {"median": medians, "ratio_omp_workqueue_rounds": rounds,
                   "ratio_omp_workqueue_medians": medians["omp"] / medians["workqueue"],
                   "faster": max(medians, key=medians.get)}
        print(f"median: workqueue {medians['workqueue']:.0f}, omp {medians['omp']:.0f} UAV-steps/s; "
              f"omp / workqueue {summary['ratio_omp_workqueue_medians']:.2f} (rounds: "
              f"{', '.join(f'{r:.2f}' for r in rounds)}); faster by the median: {summary['faster']}")
    for mode in ("library", "cli"):
        if results.get(mode):
            summary[f"{mode}_layer"] = results[mode][0]["layer"]
            print(f"{mode} runs on {results[mode][0]['layer']}")
    headline = []
    if "median" in summary:
        chosen = summary.get("library_layer") if summary.get("library_layer") in LAYERS else "workqueue"
        other = next(layer for layer in LAYERS if layer != chosen)
        headline.append(Headline.compare(
            f"UrbanFlowNavVec env steps/s on numba's {chosen} layer (the one the library chose; {args.envs} UAVs, "
            f"{'dataset ' + args.index if args.index else 'analytic flow'}"
            f"{', torch policy between steps' if args.policy else ''}; median of {args.rounds} processes)",
            summary["median"][chosen], "UAV-steps/s", f"numba's {other} layer, same run", summary["median"][other]))
    path = write_record("bench_env_threads", vars(args), {"runs": results, **summary}, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
