"""``urbannav evaluate-airspace``: one method on the fixed N-UAV sets of ``evaluate.airspace`` (docs/multi.md)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from ..common.atomic import atomic_file
from ..common.config import FLOW_ENV_SECTIONS, load_config, section_hash
from ..common.lock import output_lock
from ..common.manifest import write_record
from ..common.progress import summary
from .airspace import BASELINES, TABLE_COLUMNS, check_airspace_method, evaluate_airspace
from .cli import stage_name
from .runner import trajectories_path, write_table


def command(
    config: Path = typer.Option(..., "--config", help="Profile YAML (config/multi.yaml)."),
    method: str = typer.Option(..., "--method", help="A variant of agents.variants, or one of: "
                                                     + ", ".join(BASELINES) + "."),
    out: Path = typer.Option(..., "--out", help="Per-UAV-episode table (CSV); trajectories go beside it."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="checkpoint.pt of a training variant."),
    alone: bool = typer.Option(False, "--alone", help="The checkpoint was trained alone (one UAV an airspace, no "
                                                      "neighbours, the profile's env otherwise): flown zero-shot."),
    plans: Optional[Path] = typer.Option(None, "--plans", help="Plans of `urbannav zermelo --airspace` "
                                                                   "(zermelo, zermelo-mpc)."),
    index: Optional[Path] = typer.Option(None, "--index", help="Flow index directory (default: the analytic flow)."),
    trained_index: Optional[Path] = typer.Option(None, "--trained-index",
                                                 help="Flow index the checkpoint was trained on (default: --index)."),
) -> None:
    """Fly the evaluate.airspace sets (n_airspaces airspaces of N UAVs for each N of n_uavs_list, test split)
    and write one row per UAV-episode: N, airspace, UAV, outcome (conflict included), steps, return, ..."""
    cfg = load_config(config)
    check_airspace_method(cfg, method, alone)
    with output_lock(out):
        tic = time.perf_counter()
        table, trajectories, extra = evaluate_airspace(cfg, method, checkpoint=checkpoint, plans_dir=plans,
                                                       index_dir=index, trained_index=trained_index, alone=alone)
        with atomic_file(out) as tmp:
            write_table(tmp, table, TABLE_COLUMNS)
            with atomic_file(trajectories_path(out)) as tmp_npz:
                with open(tmp_npz, "wb") as f:
                    np.savez(f, method=method, **trajectories)
        inputs = [p for p in (checkpoint, plans, index, trained_index) if p is not None]
        write_record(cfg, stage_name(method, out, "airspace-alone" if alone else "airspace"),
                     params={"method": method, "seed": int(cfg["evaluate"]["seed"]), "split": "test",
                             "settings": section_hash(cfg, *FLOW_ENV_SECTIONS, "zermelo", "evaluate"), **extra},
                     inputs=inputs, outputs=[out, trajectories_path(out)])
    parts = []
    for n in extra["n_uavs_list"]:
        rows = table["n_uavs"] == n
        if rows.any():
            parts.append(f"N={n}: success {100 * table['success'][rows].mean():.1f}%, "
                         f"conflict {100 * table['conflict'][rows].mean():.1f}%")
    summary("evaluate-airspace", f"{method}{' (trained alone)' if alone else ''}: {'; '.join(parts)}, "
                                 f"{time.perf_counter() - tic:.1f} s → {out}")
