"""Run the urban LBM and write the Nek5000 case, with restarts and an atomic final rename.

Work happens in a sibling folder ``.<case>.partial/`` that holds the field files written so far and
``restart.npz`` (populations, step, snapshots written, a hash of the simulate/domain/snapshots
config). ``--resume`` continues from it; otherwise it is discarded. When the run finishes the
restart file is removed and the folder is renamed onto the case folder. A blow-up deletes it.
"""

from __future__ import annotations

import os
import shutil
import time as wallclock
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.progress import TextColumn

from ..common.config import section_hash
from ..common.errors import fail
from ..common.lock import output_lock
from ..common.progress import make_progress
from .case import element_sampler, write_case, write_snapshot
from .inflow import make_inflow
from .solver import BlowUpError, LBMRun, lattice_spec

RESTART_NAME = "restart.npz"
SPINUP_CHECK_STEPS = 50   # blow-up check interval during spin-up (lattice steps)


@dataclass
class RunSummary:
    steps: int
    cells: int
    solver_seconds: float
    write_seconds: float
    snapshots: int
    resumed_from_step: int
    params: dict

    @property
    def mlups(self) -> float:
        return self.steps * self.cells / max(self.solver_seconds, 1e-12) / 1e6


class _StopRequested(Exception):
    """Internal: ``stop_after_steps`` reached (simulates an interrupted run in tests)."""


def partial_dir(case_dir: Path) -> Path:
    return case_dir.parent / f".{case_dir.name}.partial"


def run_parameters(cfg: dict) -> dict:
    """The resolved parameters recorded in the manifest (derived values included)."""
    spec = lattice_spec(cfg)
    return {"simulate": cfg["simulate"], "domain": cfg["domain"],
            "snapshots": {"count": cfg["snapshots"]["count"], "dt": cfg["snapshots"]["dt"]},
            "lattice_shape": list(spec.shape), "u_lattice_effective": spec.u_lattice,
            "steps_per_snapshot": spec.steps_per_snapshot, "tau0": spec.tau0,
            "dt_step": spec.dt_step}


def _save_restart(work: Path, run: LBMRun, written: int, key: str) -> None:
    tmp = work / f".{RESTART_NAME}.tmp.npz"
    np.savez(tmp, f=run.f, step=run.step_count, written=written, key=key)
    os.replace(tmp, work / RESTART_NAME)


def _load_restart(work: Path, run: LBMRun, key: str) -> int:
    path = work / RESTART_NAME
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                fail(f"{path}: restart was written with a different simulate/domain/snapshots config; "
                     f"run without --resume to start over")
            if data["f"].shape != run.f.shape:
                fail(f"{path}: populations have shape {data['f'].shape}, expected {run.f.shape}")
            run.f[:] = data["f"]
            run.step_count = int(data["step"])
            return int(data["written"])
    except (OSError, KeyError, ValueError) as exc:
        fail(f"{path}: unreadable restart file ({exc})")


def simulate_case(cfg: dict, case_dir, *, resume: bool = False, show_progress: bool = True,
                  stop_after_steps: int | None = None) -> RunSummary | None:
    """Simulate ``cfg`` and write the case into ``case_dir`` (appears only when complete).

    ``stop_after_steps`` (tests) stops after that many lattice steps with the partial folder kept,
    as an interrupted run would, and returns ``None``. The run holds ``case_dir``'s write lock
    (common/lock.py): a second simulate into the same case (and its partial folder) is refused.
    """
    with output_lock(case_dir):
        return _simulate_locked(cfg, Path(case_dir), resume, show_progress, stop_after_steps)


def _simulate_locked(cfg: dict, case_dir: Path, resume: bool, show_progress: bool,
                     stop_after_steps: int | None) -> RunSummary | None:
    """:func:`simulate_case` under the output lock."""
    sim, snaps = cfg["simulate"], cfg["snapshots"]
    count = int(snaps["count"])
    spec = lattice_spec(cfg)
    params = run_parameters(cfg)
    key = section_hash(cfg, "simulate", "domain", "snapshots")
    run = LBMRun(spec, make_inflow(cfg, spec))
    sampler = element_sampler(spec, int(sim["element_cells"]), int(sim["lx1"]))
    spinup_steps = int(round(float(sim["spinup"]) / spec.dt_step))
    total_steps = spinup_steps + (count - 1) * spec.steps_per_snapshot
    restart_every = int(sim["restart_every"])

    work = partial_dir(case_dir)
    written = 0
    if resume and (work / RESTART_NAME).exists():
        written = _load_restart(work, run, key)
    else:
        if work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True)
    resumed_from = run.step_count
    last_restart = run.step_count
    solver_s = write_s = 0.0
    progress = make_progress(TextColumn("t={task.fields[t]:.2f} h/U∞"), TextColumn("{task.fields[mlups]:.0f} MLUPS"))
    if not show_progress:
        progress.disable = True
    try:
        with progress:
            task = progress.add_task("simulate", total=total_steps, completed=run.step_count, t=run.t, mlups=0.0)
            while written < count:
                target = spinup_steps + written * spec.steps_per_snapshot
                while run.step_count < target:
                    chunk = min(target - run.step_count, SPINUP_CHECK_STEPS)
                    if stop_after_steps is not None:
                        chunk = min(chunk, resumed_from + stop_after_steps - run.step_count)
                        if chunk <= 0:
                            raise _StopRequested
                    t0 = wallclock.perf_counter()
                    run.advance(chunk)
                    run.update_macroscopic()
                    run.check()
                    solver_s += wallclock.perf_counter() - t0
                    if run.step_count - last_restart >= restart_every:
                        _save_restart(work, run, written, key)
                        last_restart = run.step_count
                    progress.update(task, completed=run.step_count, t=run.t,
                                    mlups=(run.step_count - resumed_from) * spec.ncell / max(solver_s, 1e-9) / 1e6)
                t0 = wallclock.perf_counter()
                run.update_macroscopic()
                run.check()
                velocity, pressure = sampler.sample(run.u, run.rho, spec.u_lattice)
                write_snapshot(work, written + 1, sampler, velocity, pressure, time=run.t, istep=run.step_count)
                written += 1
                write_s += wallclock.perf_counter() - t0
    except BlowUpError as exc:
        shutil.rmtree(work, ignore_errors=True)
        fail(f"{case_dir}: {exc}")
    except _StopRequested:
        _save_restart(work, run, written, key)
        return None
    write_case(work, count)
    (work / RESTART_NAME).unlink(missing_ok=True)
    if case_dir.exists():
        shutil.rmtree(case_dir)
    os.replace(work, case_dir)
    return RunSummary(steps=run.step_count - resumed_from, cells=spec.ncell, solver_seconds=solver_s,
                      write_seconds=write_s, snapshots=count, resumed_from_step=resumed_from, params=params)
