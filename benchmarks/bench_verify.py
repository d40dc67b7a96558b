"""Cost of checking block files against the index (size + sha256, once per file on first open).

    .venv/bin/python benchmarks/bench_verify.py [--index data/default/index] [--split train] [--repeat 3]
        [--record PATH]

Loads a split into memory with ``FlowField.dense()`` (what ``make_flow`` does for train/evaluate)
three ways, alternating in the same run (page cache warm for all): no check; the first check of
each file (its remembered pass removed, so every file is hashed); and a later process's check (the
remembered passes only stat the files). Prints each as a ratio of the unchecked load, plus
``FlowField.open`` (the index's own files, always hashed). Writes the record
``results/benchmarks/bench_verify/`` (``benchmarks/records.py``), its headline the two checked loads
against the unchecked one.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from records import Headline, machine, write_record

from urbannav_cli.common.manifest import VerifiedFiles
from urbannav_cli.flow import FlowField

REPO = Path(__file__).resolve().parents[1]


def load(index: Path, split: str, verify: str) -> float:
    """Seconds to open and load ``split``; ``verify``: "off", "cold" (hash every file) or "warm"."""
    tic = time.perf_counter()
    ff = FlowField.open(index, split)
    if verify == "off":
        ff.reader.expected.clear()
    elif verify == "cold":
        ff.reader._verified.entries.clear()
    ff.dense()
    ff.close()
    return time.perf_counter() - tic


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--index", type=Path, default=REPO / "data" / "default" / "index")
    ap.add_argument("--split", default="train")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--record", default=None, help="record path (default: a new file in results/benchmarks/bench_verify/)")
    args = ap.parse_args()
    started = machine()
    ff = FlowField.open(args.index, args.split)
    first, stop = ff.snapshot_range
    nbytes = sum(ff.index.block_files[i]["size"] for i in range(first, stop))
    tic = time.perf_counter()
    for _ in range(20):
        FlowField.open(args.index, args.split).close()
    t_open = (time.perf_counter() - tic) / 20
    load(args.index, args.split, "cold")  # warm the page cache and numba
    times: dict[str, list[float]] = {"off": [], "cold": [], "warm": []}
    for _ in range(args.repeat):
        for mode in times:
            times[mode].append(load(args.index, args.split, mode))
    best = {m: min(v) for m, v in times.items()}
    print(f"split {args.split}: {stop - first} block files, {nbytes / 1e6:.0f} MB "
          f"(remembered passes in {VerifiedFiles(ff.index.blocks_dir).path})")
    print(f"FlowField.open (index files checked): {t_open * 1e3:.1f} ms")
    print(f"dense() without block check: {best['off']:.2f} s")
    results = {"block_files": stop - first, "bytes": int(nbytes), "open_s": t_open, "times_s": times, "best_s": best}
    headline = []
    checks = {"cold": "the first block check, every file hashed", "warm": "the block check of a later run, files only stat-ed"}
    for mode, label in (("cold", "first check (every file hashed)"), ("warm", "later runs (files only stat'ed)")):
        extra = best[mode] - best["off"]
        print(f"  {label}: {best[mode]:.2f} s, +{extra:.2f} s = {best[mode] / best['off']:.2f}x the unchecked load")
        results[f"{mode}_extra_s"] = extra
        results[f"{mode}_ratio"] = best[mode] / best["off"]
        headline.append(Headline.compare(
            f"split load with {checks[mode]} (FlowField.dense() of {args.index} {args.split}, "
            f"{stop - first} files, {nbytes / 1e6:.0f} MB, page cache warm; best of {args.repeat})", best[mode], "s",
            "the same load without the check, same run", best["off"], higher_is_better=False))
    path = write_record("bench_verify", vars(args), results, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
