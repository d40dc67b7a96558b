"""``urbannav train``: train one PPO variant with one seed (train split only)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..common.config import load_config
from ..common.lock import output_lock
from ..common.manifest import write_record
from ..common.runtime import set_torch_threads
from .train import staging_dir, train
from .variants import resolve_variant


def command(
    config: Path = typer.Option(..., "--config", help="profile YAML (config/*.yaml)"),
    variant: str = typer.Option(..., "--variant", help="a name of agents.variants (default: lstm, gtrxl, flow-gtrxl)"),
    seed: int = typer.Option(0, "--seed", help="training seed"),
    out: Path = typer.Option(..., "--out", help="run directory (checkpoint.pt, checkpoints/, progress.csv, episodes.csv)"),
    index: Optional[Path] = typer.Option(None, "--index", help="flow index directory; omitted → packaged analytic flow"),
    resume: bool = typer.Option(False, "--resume", help="continue the finished run in --out from its last "
                                "checkpoint (an interrupted run, kept in .<name>.partial beside --out, continues without it)"),
    total_timesteps: Optional[int] = typer.Option(None, "--total-timesteps", help="override agents.ppo.total_timesteps"),
) -> None:
    """Train one variant of agents.variants (PPO+LSTM, PPO+GTrXL, the flow-aware PPO+GTrXL, an MLP or
    an ablation of the profile) on the train split. The run is built in .<name>.partial beside --out and
    renamed to --out when it has finished; run the same command again after a kill and it resumes there."""
    cfg = load_config(config)
    arch, agents = resolve_variant(cfg, variant)  # an unknown name fails here, before anything is written
    set_torch_threads(int(agents["torch_threads"]))  # a process-wide setting: the CLI's, not train()'s
    with output_lock(out):  # one writer per run directory: a second `train --out` here is refused
        result = train(cfg, variant, seed, out, index_dir=index, resume=resume, total_timesteps=total_timesteps,
                       staging=staging_dir(out))
    write_record(cfg, f"train-{variant}-s{seed}",
                 params={"variant": variant, "arch": arch, "seed": seed, "total_timesteps": total_timesteps,
                         "agents": agents,
                         "global_step": result.get("global_step")},
                 inputs=[index] if index else [],
                 outputs=[out / "checkpoint.pt", out / "progress.csv", out / "episodes.csv"])
