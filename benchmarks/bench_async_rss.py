"""Memory of ``gymnasium.vector.AsyncVectorEnv`` over UrbanFlowNav: flows pickled by value against by reference.

The workers' env functions hold one flow opened in the parent, ``functools.partial(UrbanFlowNav, cfg,
flow=flow)``, and the ``spawn`` start method (``--context``; ``forkserver`` is Python 3.14's default on
Linux, ``spawn`` macOS's) pickles them to every worker. Two cases, alternating in the same run:

- ``by value`` (before): the flow without its recipe (``flow._replace()``), so its arrays travel in every
  pickle and every worker holds a private copy, as every flow did before flows pickled by reference;
- ``by reference`` (after): the flow as ``make_flow`` gives it, which pickles as its parameters or its
  index: the first worker computes the analytic flow again, or assembles the dataset split from its
  blocks, into a cache file that every worker maps read-only (``urbannav_cli/flow/dense_cache.py``).

For each it prints the pickle size of the env function, and after a reset and ``--steps`` steps the
resident and proportional set sizes (Rss, Pss, from ``/proc/<pid>/smaps_rollup``) of the parent and
the sum over the workers. ``--touch`` has every worker read its whole flow first (the pages a long run
reaches), so a mapping's Rss is at its largest. A block-pool flow (``flow.dense_max_mb`` too small, or
``--blocks``) has no by-value case: it cannot be pickled by value (open files, a thread pool). Writes
the record ``results/benchmarks/bench_async_rss/`` (``benchmarks/records.py``), its headline the parent +
workers Pss by reference against by value. Asserts nothing.

    .venv/bin/python benchmarks/bench_async_rss.py [--workers 8] [--config C] [--index DIR [--blocks]]
        [--context spawn] [--steps 20] [--touch] [--record PATH]
"""

from __future__ import annotations

import argparse
import functools
import os
import pickle

import gymnasium as gym
import numpy as np

from records import Headline, machine, write_record

MB = 2 ** 20


class Touch(gym.Wrapper):
    """An env whose ``touch()`` reads every value of its flow (dense flows only)."""

    def touch(self) -> float:
        flow = self.env.unwrapped.flow
        return float(np.asarray(flow.data).sum()) if hasattr(flow.data, "nbytes") else 0.0


def touched_env(cfg, flow):
    from urbannav_cli.env import UrbanFlowNav

    return Touch(UrbanFlowNav(cfg, flow=flow))


def smaps(pid: int) -> dict:
    """Rss and Pss of process ``pid`` in MB (``/proc/<pid>/smaps_rollup``)."""
    out = {}
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for line in f:
            key, _, rest = line.partition(":")
            if key in ("Rss", "Pss", "Private_Clean", "Private_Dirty"):
                out[key] = int(rest.split()[0]) / 1024
    return {"rss": out["Rss"], "pss": out["Pss"], "private": out["Private_Clean"] + out["Private_Dirty"]}


def measure(cfg, flow, args) -> dict:
    """Pickle size of the env function and memory of an AsyncVectorEnv of ``args.workers`` over ``flow``."""
    env_fn = functools.partial(touched_env, cfg, flow)
    size = len(pickle.dumps(env_fn))
    venv = gym.vector.AsyncVectorEnv([env_fn] * args.workers, context=args.context)
    try:
        venv.reset(seed=0)
        for _ in range(args.steps):
            venv.step(venv.action_space.sample())
        if args.touch:
            venv.call("touch")
        workers = [smaps(p.pid) for p in venv.processes]
        parent = smaps(os.getpid())
    finally:
        venv.close()
    total = {k: sum(w[k] for w in workers) for k in ("rss", "pss", "private")}
    return {"pickle_bytes": size, "parent": parent, "workers": total, "per_worker": workers}


def main() -> None:
    from urbannav_cli.common.config import load_config
    from urbannav_cli.env import make_flow

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=8)
    ap.add_argument("--config", default=None, help="profile YAML (default: the packaged defaults)")
    ap.add_argument("--index", default=None, help="dataset index (default: the analytic flow)")
    ap.add_argument("--blocks", action="store_true", help="with --index: the block pool (flow.dense_max_mb = 0)")
    ap.add_argument("--context", default="spawn", help="multiprocessing start method of the workers")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--touch", action="store_true", help="every worker reads its whole flow before measuring")
    ap.add_argument("--rounds", type=int, default=1, help="alternating by-value / by-reference pairs")
    ap.add_argument("--record", default=None, help="record path (default: a new file in results/benchmarks/bench_async_rss/)")
    args = ap.parse_args()
    started = machine()
    cfg = load_config(args.config)
    if args.blocks:
        cfg = {**cfg, "flow": {**cfg["flow"], "dense_max_mb": 0}}
    flow = make_flow(cfg, args.index, "train")
    dense = hasattr(flow.data, "nbytes")
    what = f"dataset {args.index}" if args.index else "analytic flow"
    print(f"{started['model']}, {started['cpus']} CPUs, load average {started['loadavg'][0]:.2f}; {what}: "
          f"{type(flow).__name__}{f' {flow.data.nbytes / MB:.0f} MB' if dense else ''}; {args.workers} workers "
          f"({args.context}), {args.steps} steps{', whole flow read' if args.touch else ''}")
    cases = {"by reference": flow}
    if dense:
        cases = {"by value": flow._replace(), **cases}  # _replace: the same arrays, no recipe
    results: dict[str, list] = {}
    for _ in range(args.rounds):
        for name, case_flow in cases.items():
            r = measure(cfg, case_flow, args)
            results.setdefault(name, []).append(r)
            p, w = r["parent"], r["workers"]
            print(f"{name:12s}: env function pickle {r['pickle_bytes'] / MB:9.3f} MB; parent Rss {p['rss']:7.0f} "
                  f"Pss {p['pss']:7.0f} MB; {args.workers} workers Rss {w['rss']:7.0f} Pss {w['pss']:7.0f} "
                  f"private {w['private']:7.0f} MB; parent + workers Pss {p['pss'] + w['pss']:7.0f} MB", flush=True)
    least = {k: min(r["parent"]["pss"] + r["workers"]["pss"] for r in runs) for k, runs in results.items()}
    if "by value" in results:
        before, after = least["by value"], least["by reference"]
        print(f"parent + workers Pss, least of {args.rounds}: by value {before:.0f} MB, by reference {after:.0f} MB "
              f"({before / after:.2f}x less)")
    summary = {"flow": type(flow).__name__, "flow_mb": flow.data.nbytes / MB if dense else None,
               "least_total_pss_mb": least}
    if "by value" in least:
        summary["pss_ratio_by_value_by_reference"] = least["by value"] / least["by reference"]
    headline = [Headline.compare(
        f"parent + {args.workers} AsyncVectorEnv workers Pss, flows pickled by reference ({what}, {args.context}, "
        f"{args.steps} steps{', whole flow read' if args.touch else ''}; least of {args.rounds})",
        least["by reference"], "MiB",
        "flows pickled by value, same run" if "by value" in least else "none: a block-pool flow has no by-value case",
        least.get("by value"), higher_is_better=False)]
    path = write_record("bench_async_rss", vars(args), {"runs": results, **summary}, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
