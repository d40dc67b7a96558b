"""Training speed on a real dataset, env included, against a reference tree, in the same run.

Each variant is trained for ``--iterations`` PPO iterations twice, back to back: once by a reference
tree (``--reference``, a git commit checked out into a temporary worktree, which trains with its own
code and its own recipe, ``urbannav_cli/common/defaults.yaml``), once by this tree. Both run as a
pipeline train job does: a fresh interpreter with the CLI's process settings
(:func:`urbannav_cli.common.runtime.configure_process`), one torch thread and one numba thread,
seed 0, on the train split of ``--index``, with nothing from this tree's config but the list of
variants. The order alternates between rounds, so a drift of the machine reaches both. Prints each
run's SPS after its first ``--skip`` iterations (first calls and numba compiles excluded), the median
per tree and the ratio this / reference per variant, and writes the record
``results/benchmarks/bench_train/`` (``benchmarks/records.py``). Asserts nothing about time.

    .venv/bin/python benchmarks/bench_train.py --index data/default/index [--reference fdb6bcf]
        [--variants mlp,lstm,gtrxl,flow-gtrxl] [--iterations 8] [--skip 2] [--rounds 1] [--record PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from records import Headline, machine, write_record

ROOT = Path(__file__).resolve().parents[1]
ROLLOUT = 4096  # transitions per iteration in both recipes (64 envs x 64 steps)
REFERENCE = "fdb6bcf"  # main before the 4-epoch recipe: 10 epochs x 4 minibatches, InfoNCE dividing the logits

# The variants as `urbannav train` knows them in both trees (the default profile has no MLP).
VARIANTS = {"mlp": {"arch": "mlp", "label": "PPO+MLP"}, "lstm": {"arch": "lstm", "label": "PPO+LSTM"},
            "gtrxl": {"arch": "gtrxl", "label": "PPO+GTrXL"},
            "flow-gtrxl": {"arch": "flow-gtrxl", "label": "Flow-aware PPO+GTrXL"}}

CHILD = r"""
import csv, json, sys, time
from urbannav_cli.common.runtime import configure_process, set_torch_threads
configure_process()
from urbannav_cli.agents.train import train
from urbannav_cli.common.config import load_config
config, variant, index, out, steps, skip = sys.argv[1:7]
cfg = load_config(config)
set_torch_threads(1)
train(cfg, variant, 0, out, index_dir=index, total_timesteps=int(steps), show_progress=False)
rows = list(csv.DictReader(open(out + "/progress.csv")))
ppo = cfg["agents"]["ppo"]
first, last = rows[int(skip) - 1], rows[-1]
sps = (int(last["global_step"]) - int(first["global_step"])) / (float(last["wall_time"]) - float(first["wall_time"]))
print(json.dumps({"sps": sps, "iterations": len(rows), "wall_s": float(last["wall_time"]),
                  "recipe": f"{ppo['update_epochs']} epochs x {ppo['num_minibatches']} minibatches, "
                            f"{ppo['num_envs']} envs x {ppo['num_steps']} steps"}))
"""


def worktree(commit: str, where: Path) -> Path:
    """A detached checkout of ``commit`` at ``where`` (removed by :func:`drop_worktree`)."""
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--quiet", str(where), commit], check=True)
    return where


def drop_worktree(where: Path) -> None:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(where)], check=False)


def train_once(tree: Path, config: Path, variant: str, index: Path, steps: int, skip: int, out: Path) -> dict:
    """Train ``variant`` with the code of ``tree`` in a fresh interpreter; its measurement."""
    env = {**os.environ, "PYTHONPATH": str(tree), "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", CHILD, str(config), variant, str(index), str(out), str(steps),
                           str(skip)], cwd=tree, env=env, capture_output=True, text=True)
    if done.returncode:
        sys.exit(f"bench_train: {variant} in {tree} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--index", required=True, type=Path, help="flow index of the dataset (e.g. data/default/index)")
    ap.add_argument("--reference", default=REFERENCE, help="git commit of the reference tree")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--iterations", type=int, default=8, help="PPO iterations per run")
    ap.add_argument("--skip", type=int, default=2, help="iterations left out of the SPS (first calls, compiles)")
    ap.add_argument("--rounds", type=int, default=1, help="reference/this pairs per variant, order alternating")
    ap.add_argument("--record", default=None, help="record path (default: a new file in results/benchmarks/bench_train/)")
    args = ap.parse_args()
    variants = args.variants.split(",")
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        sys.exit(f"--variants: unknown {unknown[0]!r}; expected some of {', '.join(VARIANTS)}")
    if args.skip < 1 or args.iterations <= args.skip:
        sys.exit("--iterations must exceed --skip, and --skip be at least 1")
    started = machine()
    index = args.index.resolve()
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        config = tmp / "variants.yaml"  # the one setting both trees share: which variants exist
        config.write_text(json.dumps({"profile": "bench-train", "paths": {"data": str(index.parent),
                                                                             "results": str(tmp / "results")},
                                      "agents": {"variants": {v: VARIANTS[v] for v in variants}}}))
        trees = {"reference": worktree(args.reference, tmp / "reference"), "this": ROOT}
        try:
            for variant in variants:
                runs = {"reference": [], "this": []}
                for round_ in range(args.rounds):
                    order = ("reference", "this") if round_ % 2 == 0 else ("this", "reference")
                    for name in order:
                        run = train_once(trees[name], config, variant, index, args.iterations * ROLLOUT, args.skip,
                                         tmp / f"{name}_{variant}_{round_}")
                        runs[name].append(run)
                        print(f"  {variant:<11} {name:<9} {run['sps']:8.0f} SPS   ({run['recipe']})", flush=True)
                med = {name: statistics.median(r["sps"] for r in rs) for name, rs in runs.items()}
                results[variant] = {"runs": runs, "median_sps": med, "ratio": med["this"] / med["reference"]}
        finally:
            drop_worktree(trees["reference"])
    print(f"reference {args.reference}, this tree; {args.iterations} iterations, SPS after {args.skip}; "
          f"1 torch + 1 numba thread per run")
    for variant, r in results.items():
        print(f"  {variant:<11} reference {r['median_sps']['reference']:8.0f}   this {r['median_sps']['this']:8.0f} SPS"
              f"   ratio {r['ratio']:5.2f}x")
    headline = [Headline.compare(f"{variant} training SPS on {args.index}, env included, 1 torch + 1 numba thread: "
                                 f"this tree ({r['runs']['this'][0]['recipe']}) against {args.reference} "
                                 f"({r['runs']['reference'][0]['recipe']})", r["median_sps"]["this"], "SPS",
                                 f"commit {args.reference}, same run", r["median_sps"]["reference"])
                for variant, r in results.items()]
    path = write_record("bench_train", vars(args), results, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
