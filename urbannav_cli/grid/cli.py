"""``urbannav convert``: Nek5000 series → structured grid (HDF5 per snapshot, XDMF, plan). MPI-aware."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Optional, Tuple

import typer

from ..common.config import load_config
from ..common.errors import fail
from ..common.manifest import verify_inputs, write_record
from ..common.progress import make_progress, summary
from .convert import convert_case, idle_barrier, threads_per_rank, world


# World size a launcher gives each process it starts: Open MPI's mpiexec, PMI-1/PMI-2 launchers
# (MPICH's Hydra, `srun --mpi=pmi2`), and Slurm's srun for any job step (set even when srun's MPI
# plugin does not match the MPI that mpi4py was built against).
LAUNCHER_SIZE_ENV = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "SLURM_STEP_NUM_TASKS")


def launcher_world_size() -> tuple[int, str]:
    """(ranks the launcher started, the variable that says so); ``(1, "")`` outside a launcher."""
    asked = [(int(os.environ[k]), k) for k in LAUNCHER_SIZE_ENV if os.environ.get(k, "").strip().isdigit()]
    return max(asked) if asked else (1, "")


def check_world(comm) -> None:
    """Fail when the launcher started more ranks than ``comm`` holds: mpi4py did not join the
    launcher's world (e.g. built against another MPI), so every process would convert every
    snapshot on its own and race on the same files."""
    asked, var = launcher_world_size()
    if asked > comm.size:
        fail(f"MPI did not start: {var}={asked} but mpi4py sees a world of {comm.size} rank(s); build "
             "mpi4py against the launcher's MPI (README: 'MPI on a cluster')")


def command(
    config: Path = typer.Option(..., "--config", help="Profile YAML (config/*.yaml)."),
    case: Path = typer.Option(..., "--case", help="A .nek5000 series file or a directory of <case>0.f%05d files."),
    out: Path = typer.Option(..., "--out", help="Output grid directory (grid_%05d.h5, grid.xdmf, plan.npz)."),
    shape: Optional[Tuple[int, int, int]] = typer.Option(None, "--shape", help="NX NY NZ grid points (default grid.shape)."),
    bounds: Optional[Tuple[float, float, float, float, float, float]] = typer.Option(
        None, "--bounds", help="x0 x1 y0 y1 z0 z1 (default: domain box)."),
    allow_outside: bool = typer.Option(False, "--allow-outside", help="Mark grid points outside the mesh solid "
                                       "instead of failing."),
    plan: Optional[Path] = typer.Option(None, "--plan", help="Reuse this plan.npz when it matches mesh and grid."),
    pressure: bool = typer.Option(False, "--pressure", help="Also interpolate P into each file's `pressure` dataset."),
):
    """Interpolate every snapshot of a Nek5000 case onto a regular grid (run under mpiexec to split snapshots)."""
    cfg = load_config(config)
    shape = list(shape) if shape else list(cfg["grid"]["shape"])
    if len(shape) != 3 or min(shape) < 2:
        fail(f"--shape: need three sizes >= 2, got {shape}")
    if bounds:
        if len(bounds) != 6:
            fail(f"--bounds: need 6 values x0 x1 y0 y1 z0 z1, got {len(bounds)}")
        box = [(bounds[0], bounds[1]), (bounds[2], bounds[3]), (bounds[4], bounds[5])]
    else:
        box = [tuple(cfg["domain"][a]) for a in ("x", "y", "z")]
    if any(b[1] <= b[0] for b in box):
        fail(f"--bounds: each upper bound must exceed its lower bound, got {box}")
    comm = world()
    check_world(comm)
    if comm.rank == 0:  # the case files as the simulate record lists them (a user's own case has no record)
        verify_inputs(cfg, [case if case.is_dir() else case.parent])
    progress = make_progress() if comm.rank == 0 else None
    with progress if progress is not None else contextlib.nullcontext():
        result = convert_case(case, out, box, shape, allow_outside, plan, progress=progress, comm=comm,
                              pressure=pressure, threads=threads_per_rank(comm.size))
    if comm.rank != 0:
        idle_barrier(comm)  # asleep, not spinning in MPI_Finalize, while rank 0 writes the record
        return
    p = result.plan
    npts = p.element.size
    nsolid = int((p.element < 0).sum())
    # temporary: the grid is a Snakemake temp() output, removed once decompose has written the blocks
    params = {"grid": cfg["grid"], "temporary": bool(cfg["grid"]["temporary"]), "shape": shape, "bounds": box,
              "allow_outside": allow_outside,
              "lx1": p.lx1, "nelgt": p.nelgt, "n_solid": nsolid, "n_outside": p.n_outside, "ranks": result.ranks}
    write_record(cfg, "convert", params, inputs=result_inputs(case), outputs=[out], known=result.hashes)
    outside = f", {p.n_outside} outside the mesh (solid)" if p.n_outside else ""
    summary("convert", f"{result.nsnap} snapshots → {out} ({shape[0]}×{shape[1]}×{shape[2]} points, "
                       f"{nsolid}/{npts} solid{outside}; plan {'reused' if result.plan_reused else 'built'}; "
                       f"{p.nelgt} elements, {p.n_affine} affine, lx1 = {p.lx1}; {result.ranks} rank(s))")
    idle_barrier(comm)


def result_inputs(case: Path) -> list[Path]:
    from ..nek.reader import read_series

    series = read_series(case)
    files = series.files
    return ([case] if Path(case).is_file() else []) + files
