"""``urbannav evaluate``: every method on the same fixed start–goal pairs of the test split."""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from ..common.atomic import atomic_file
from ..common.config import FLOW_ENV_SECTIONS, load_config, section_hash
from ..common.errors import fail
from ..common.lock import output_lock
from ..common.manifest import write_record
from ..common.progress import make_progress, summary
from .protocol import (BASELINE_METHODS, agent_methods, check_method, evaluate_method, is_regime_condition,
                       with_condition)
from .runner import trajectories_path, write_table


def stage_name(method: str, out: Path, condition: str = "nominal", realisation: str | None = None) -> str:
    """Manifest stage ``evaluate-[<condition>-]<method>[-s<seed>]``; the seed comes from an
    ``<name>_s<seed>.csv`` output; the condition is a zero-shot condition's name, or for another flow
    realisation (``realisation``: the name of its dataset directory) ``realisation-<name>``."""
    match = re.search(r"_s(\d+)$", out.stem)
    tag = "" if condition == "nominal" else f"{condition}-"
    if realisation:
        tag += f"realisation-{realisation}-"
    return f"evaluate-{tag}{method}" + (f"-s{match.group(1)}" if match else "")


def flown_realisation(cfg: dict, index: Optional[Path], trained_index: Optional[Path]) -> str | None:
    """The name of the dataset directory flown when it is another flow than the method came from, else
    None: ``--index`` differs from ``--trained-index`` (an agent), or, without ``--trained-index`` (a
    baseline, whose plans are made on the profile's data), ``--index`` lies outside the profile's
    dataset ``paths.data``. Its record then gets a stage name of its own (:func:`stage_name`) and
    never overwrites the nominal evaluation's."""
    if index is None:
        return None
    index = Path(index).resolve()
    home = Path(trained_index).resolve() if trained_index is not None else None
    if home is None:
        data = Path(cfg["paths"]["data"]).resolve()
        return None if data == index or data in index.parents else index.parent.name
    return None if home == index else index.parent.name


def command(
    config: Path = typer.Option(..., "--config", help="Profile YAML (config/*.yaml)."),
    method: str = typer.Option(..., "--method", help="A variant of agents.variants, or one of: "
                                                     + ", ".join(BASELINE_METHODS) + "."),
    out: Path = typer.Option(..., "--out", help="Per-episode table (CSV); trajectories go beside it."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="checkpoint.pt of a training variant."),
    plans: Optional[Path] = typer.Option(None, "--plans", help="Zermelo plans directory (zermelo, zermelo-mpc)."),
    index: Optional[Path] = typer.Option(None, "--index", help="Flow index directory (default: the analytic flow)."),
    split: str = typer.Option("test", "--split", help="Snapshot split; only 'test' is allowed."),
    condition: str = typer.Option("nominal", "--condition",
                                  help="Zero-shot condition: nominal or a name in evaluate.conditions."),
    trained_index: Optional[Path] = typer.Option(None, "--trained-index",
                                                 help="Flow index the checkpoint was trained on, when --index is "
                                                      "another flow realisation (default: --index)."),
) -> None:
    """Run the cfg.evaluate.n_pairs fixed pairs (seed cfg.evaluate.seed, test split) and write one row
    per episode: outcome, steps, energy, path length, return and every reward term."""
    trained_cfg = load_config(config)
    cfg = with_condition(trained_cfg, condition)
    if split == "train":
        fail(f"--split train: evaluation on the training snapshots {cfg['snapshots']['train']} is refused; "
             "evaluate on the test split")
    if split != "test":
        fail(f"--split {split!r}: expected 'test'")
    check_method(cfg, method)
    if is_regime_condition(trained_cfg, condition) and method not in agent_methods(cfg):
        fail(f"--method {method}: --condition {condition} flies another regime, where only trained agents are "
             "flown zero-shot (a baseline is evaluated in the regime's own profile)")
    with output_lock(out):  # a second evaluate writing the same table is refused (common/lock.py)
        _run(cfg, method, out, checkpoint, plans, index, split, condition, trained_index, trained_cfg)


def _run(cfg: dict, method: str, out: Path, checkpoint: Optional[Path], plans: Optional[Path],
         index: Optional[Path], split: str, condition: str, trained_index: Optional[Path],
         trained_cfg: dict) -> None:
    """Evaluate, write the table + trajectories and the record, under ``out``'s write lock."""
    tic = time.perf_counter()
    n_pairs = int(cfg["evaluate"]["n_pairs"])
    with make_progress() as progress:
        task = progress.add_task(f"evaluate {method}", total=n_pairs)

        def on_step(running: int) -> None:
            progress.update(task, completed=n_pairs - running)

        table, trajectories, extra = evaluate_method(cfg, method, checkpoint=checkpoint, plans_dir=plans,
                                                     index_dir=index, on_step=on_step, trained_index=trained_index,
                                                     trained_cfg=trained_cfg)
    with atomic_file(out) as tmp:
        write_table(tmp, table)
        npz = trajectories_path(out)
        with atomic_file(npz) as tmp_npz:
            with open(tmp_npz, "wb") as f:
                np.savez(f, method=method, **trajectories)
    # the config enters as the hash of what it read (params "settings"), not as a file: a merged
    # config under logs/ is never committed, and a fresh clone would find every record stale
    inputs = [p for p in (checkpoint, plans, index, trained_index) if p is not None]
    wall = time.perf_counter() - tic
    write_record(cfg, stage_name(method, out, condition, flown_realisation(cfg, index, trained_index)),
                 params={"method": method, "n_pairs": n_pairs, "seed": int(cfg["evaluate"]["seed"]), "split": split,
                         "evaluate": cfg["evaluate"], "condition": condition,
                         "settings": section_hash(cfg, *FLOW_ENV_SECTIONS, "zermelo", "evaluate"), **extra},
                 inputs=inputs, outputs=[out, trajectories_path(out)])
    n = len(table["pair_id"])
    summary("evaluate", f"{method}: {n} episodes, success {100 * table['success'].mean():.1f}%, "
                        f"crash {100 * table['crash'].mean():.1f}%, out-of-bounds "
                        f"{100 * table['out_of_bounds'].mean():.1f}%, timeout {100 * table['timeout'].mean():.1f}%, "
                        f"{wall:.1f} s → {out}")
