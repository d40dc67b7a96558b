"""The block pool's cold start: the env's first steps when the block files are not in the page cache.

Each pass evicts the split's block files from the page cache (``POSIX_FADV_DONTNEED``; no root
needed), builds the batched env on the block pool, and times ``reset`` and the first ``--steps``
steps of ``--envs`` UAVs flying random positive thrust. Passes alternate between the reads with the
kernel read-ahead hints (``blocks.store.READ_AHEAD_HINTS``: every run of blocks a batch is about to
read is announced with ``POSIX_FADV_WILLNEED`` first) and the same reads without them, and the script
prints each pass and the ratio of the medians. The bytes read are the same either way (the counts
are printed). The first pass is shown and left out (caches below the guest's page cache). Asserts
nothing about time; the disk's speed varies from run to run on shared storage, so read the passes,
not only the ratio. Writes the record ``results/benchmarks/bench_cold_pool/`` (``benchmarks/records.py``),
its headline the median cold reset and steps with the hints against without them.

    .venv/bin/python benchmarks/bench_cold_pool.py --index data/paper-local/index --config config/paper-local.yaml
        [--envs 64] [--steps 64] [--pairs 2] [--record PATH]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

from records import Headline, machine, write_record

from urbannav_cli.agents.train import make_env
from urbannav_cli.blocks import store
from urbannav_cli.common.config import load_config
from urbannav_cli.flow.blockflow import BlockFlow


def evict(blocks_dir: Path) -> int:
    """Drop the block files of ``blocks_dir`` from the page cache; returns how many."""
    files = sorted(blocks_dir.glob("blocks_*.h5"))
    for path in files:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)
    return len(files)


def cold_pass(cfg: dict, index: Path, envs: int, steps: int, hints: bool) -> dict:
    """One pass from a cold page cache: seconds of reset and of the steps, and the blocks read."""
    store.READ_AHEAD_HINTS = hints
    blocks_dir = index.parent / "blocks"
    evict(blocks_dir)
    env = make_env(cfg, "lstm", index, envs)
    if not isinstance(env.flow, BlockFlow):
        raise SystemExit(f"{index}: the split fits flow.dense_max_mb, so the env is not on the block pool")
    tic = time.perf_counter()
    env.reset(seed=0)
    reset_s = time.perf_counter() - tic
    rng = np.random.default_rng(0)
    scale = np.array([cfg["env"]["speed_max"], cfg["env"]["turn_max"], cfg["env"]["turn_max"]])
    tic = time.perf_counter()
    for _ in range(steps):
        action = rng.uniform(-1, 1, (envs, 3)) * scale
        action[:, 0] = np.abs(action[:, 0])
        env.step(action)
    steps_s = time.perf_counter() - tic
    counts = env.flow.counts
    loads = counts["stall_loads"] + counts["prefetch_loads"]
    megabytes = loads * env.flow.block_bytes / 2 ** 20
    env.flow.close()
    return {"reset": reset_s, "steps": steps_s, "loads": int(loads), "mb": float(megabytes)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--index", type=Path, default=Path("data/paper-local/index"))
    parser.add_argument("--config", type=Path, default=Path("config/paper-local.yaml"))
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=64)
    parser.add_argument("--pairs", type=int, default=2, help="passes with and without the hints, alternating")
    parser.add_argument("--record", default=None,
                        help="record path (default: a new file in results/benchmarks/bench_cold_pool/)")
    args = parser.parse_args()
    if not hasattr(os, "posix_fadvise"):
        raise SystemExit("posix_fadvise is not available on this platform: the hints are off here")
    started = machine()
    cfg = load_config(args.config)
    # The first pass of a run is slow with or without the hints (75.7 s of reset against ~11 s for the
    # later ones here): below the guest's page cache, the virtual disk has caches of its own that the
    # eviction cannot reach. It is shown and left out, so that every compared pass starts alike.
    r = cold_pass(cfg, args.index, args.envs, args.steps, True)
    first = r
    print(f"  first pass (left out): reset {r['reset']:.1f} s, {args.steps} steps {r['steps']:.1f} s", flush=True)
    results: dict[bool, list[dict]] = {True: [], False: []}
    for _ in range(args.pairs):
        for hints in (False, True):
            r = cold_pass(cfg, args.index, args.envs, args.steps, hints)
            results[hints].append(r)
            print(f"  {'with' if hints else 'without'} hints: reset {r['reset']:.1f} s, {args.steps} steps "
                  f"{r['steps']:.1f} s, {r['loads']} blocks read ({r['mb']:.0f} MB)", flush=True)
    medians, headline = {}, []
    for part in ("reset", "steps"):
        without = statistics.median(r[part] for r in results[False])
        with_hints = statistics.median(r[part] for r in results[True])
        print(f"cold {part}: median {with_hints:.1f} s with the hints, {without:.1f} s without: "
              f"{without / with_hints:.2f}x")
        medians[part] = {"with_hints": with_hints, "without_hints": without, "ratio_without_with": without / with_hints}
        headline.append(Headline.compare(
            f"cold {'reset' if part == 'reset' else f'{args.steps} steps'} of {args.envs} UAVs on the block pool with the "
            f"read-ahead hints ({args.index}, page cache evicted; median of {args.pairs})", with_hints, "s",
            "the same reads without the hints, same run", without, higher_is_better=False))
    out = {"first_pass": first, "with_hints": results[True], "without_hints": results[False], "median": medians}
    path = write_record("bench_cold_pool", vars(args), out, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
