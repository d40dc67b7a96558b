"""``urbannav simulate``: the embedded default flow (LBM LES) written as a Nek5000 case."""

from __future__ import annotations

from pathlib import Path

import typer

from ..common.config import load_config
from ..common.errors import UrbannavError, fail
from ..common.manifest import write_record
from ..common.progress import summary
from .run import simulate_case
from .solver import lattice_spec


def command(
    config: Path = typer.Option(..., "--config", help="profile YAML (config/*.yaml)"),
    out: Path = typer.Option(..., "--out", help="case folder to write (urban.nek5000 + urban0.f*)"),
    resume: bool = typer.Option(False, "--resume", help="continue from the restart file of an interrupted run"),
) -> None:
    """Simulate the two-building urban flow (D3Q19 regularised LBM + Smagorinsky) and write a Nek5000 case."""
    cfg = load_config(config)
    try:
        lattice_spec(cfg)
    except UrbannavError as exc:
        fail(f"{config}: {exc}")
    result = simulate_case(cfg, out, resume=resume)
    write_record(cfg, "simulate", result.params, inputs=[], outputs=[out])
    nx, ny, nz = result.params["lattice_shape"]
    summary("simulate", f"{result.snapshots} snapshots, lattice {nx}×{ny}×{nz}, {result.steps} steps, "
            f"solver {result.solver_seconds:.1f} s ({result.mlups:.0f} MLUPS), writing "
            f"{result.write_seconds:.1f} s → {out}")
