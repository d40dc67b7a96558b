"""``urbannav evaluate``: every method on the same fixed start–goal pairs of the test split."""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from ..common.atomic import atomic_file
from ..common.config import load_config
from ..common.errors import fail
from ..common.manifest import write_record
from ..common.progress import make_progress, summary
from .protocol import BASELINE_METHODS, check_method, evaluate_method
from .runner import trajectories_path, write_table


def stage_name(method: str, out: Path) -> str:
    """Manifest stage ``evaluate-<method>[-s<seed>]``; the seed comes from an ``<name>_s<seed>.csv`` output."""
    match = re.search(r"_s(\d+)$", out.stem)
    return f"evaluate-{method}" + (f"-s{match.group(1)}" if match else "")


def command(
    config: Path = typer.Option(..., "--config", help="Profile YAML (config/*.yaml)."),
    method: str = typer.Option(..., "--method", help="A name of the config's agents.variants (default: lstm, gtrxl, "
                                                     "flow-gtrxl) or one of: " + ", ".join(BASELINE_METHODS) + "."),
    out: Path = typer.Option(..., "--out", help="Per-episode table (CSV); trajectories go beside it."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="checkpoint.pt of a training variant."),
    plans: Optional[Path] = typer.Option(None, "--plans", help="Zermelo plans directory (zermelo, zermelo-mpc)."),
    index: Optional[Path] = typer.Option(None, "--index", help="Flow index directory (default: the analytic flow)."),
    split: str = typer.Option("test", "--split", help="Snapshot split; only 'test' is allowed."),
) -> None:
    """Run the cfg.evaluate.n_pairs fixed pairs (seed cfg.evaluate.seed, test split) and write one row
    per episode: outcome, steps, energy, path length, return and every reward term."""
    cfg = load_config(config)
    if split == "train":
        fail(f"--split train: evaluation on the training snapshots {cfg['snapshots']['train']} is refused; "
             "evaluate on the test split")
    if split != "test":
        fail(f"--split {split!r}: expected 'test'")
    check_method(cfg, method)
    tic = time.perf_counter()
    n_pairs = int(cfg["evaluate"]["n_pairs"])
    with make_progress() as progress:
        task = progress.add_task(f"evaluate {method}", total=n_pairs)

        def on_step(running: int) -> None:
            progress.update(task, completed=n_pairs - running)

        table, trajectories, extra = evaluate_method(cfg, method, checkpoint=checkpoint, plans_dir=plans,
                                                     index_dir=index, on_step=on_step)
    with atomic_file(out) as tmp:
        write_table(tmp, table)
        npz = trajectories_path(out)
        with atomic_file(npz) as tmp_npz:
            with open(tmp_npz, "wb") as f:
                np.savez(f, method=method, **trajectories)
    inputs = [p for p in (config, checkpoint, plans, index) if p is not None]
    wall = time.perf_counter() - tic
    write_record(cfg, stage_name(method, out),
                 params={"method": method, "n_pairs": n_pairs, "seed": int(cfg["evaluate"]["seed"]), "split": split,
                         "evaluate": cfg["evaluate"], **extra},
                 inputs=inputs, outputs=[out, trajectories_path(out)])
    n = len(table["pair_id"])
    summary("evaluate", f"{method}: {n} episodes, success {100 * table['success'].mean():.1f}%, "
                        f"crash {100 * table['crash'].mean():.1f}%, out-of-bounds "
                        f"{100 * table['out_of_bounds'].mean():.1f}%, timeout {100 * table['timeout'].mean():.1f}%, "
                        f"{wall:.1f} s → {out}")
