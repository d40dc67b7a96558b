"""The ``convert`` stage: a Nek5000 series → one HDF5 grid file per snapshot + XDMF + plan.

Runs serially or under ``mpiexec -n N`` (snapshots split in contiguous ranges across ranks). All
ranks write into one temporary directory that rank 0 renames into place after every rank has
finished; an error on any rank is gathered and raised on all ranks, and the temporary directory
is removed, so a failure leaves nothing. Each grid point's value depends only on its own plan
entry, so the output is bit-identical for any number of ranks or threads.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
import zipfile
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import numba
import numpy as np

from ..common.atomic import clean_stale, replace_dir, tmp_sibling
from ..common.errors import UrbannavError, fail
from ..common.lock import output_lock
from ..common.manifest import sha256_file
from ..common.runtime import numba_threads
from ..nek.reader import NekSeries, read_series
from .io import GridSnapshot, snapshot_path, write_snapshot
from .sem import InterpolationPlan, build_plan, evaluate, grid_axes, mesh_digest, plan_blocks
from .xdmf import POINTS_FILE, write_points, write_xdmf

PLAN_FILE = "plan.npz"
XDMF_FILE = "grid.xdmf"
MPI_ENV = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "MPI_LOCALNRANKS", "HYDI_CONTROL_FD")


class SerialComm:
    """Stand-in for an MPI communicator of one rank."""

    rank, size = 0, 1

    def allgather(self, value):
        return [value]

    def bcast(self, value, root=0):
        return value

    def Allreduce(self, send, recv, op=None):
        recv[...] = send


def world():
    """``mpi4py.MPI.COMM_WORLD`` when launched by mpiexec with more than one rank, else a serial stand-in."""
    if not any(k in os.environ for k in MPI_ENV):
        return SerialComm()
    from mpi4py import MPI

    return MPI.COMM_WORLD if MPI.COMM_WORLD.Get_size() > 1 else SerialComm()


def _sum_op():
    from mpi4py import MPI

    return MPI.SUM, MPI.MAX


IDLE_POLL_S = 0.002  # seconds between checks of a rank waiting for the others (idle_barrier)


def idle_barrier(comm) -> None:
    """Wait for every rank without burning a core. A blocking MPI collective busy-polls while it waits
    (MPICH and Open MPI both spin by default), so a rank that finished its share early would take
    CPU from the ranks still working whenever there are no more cores than ranks (a laptop, a shared
    node, the writer threads beside the ranks). Here the waiting rank sleeps between tests of a
    non-blocking barrier; the collective that follows then finds every rank ready."""
    if comm.size == 1:
        return
    request = comm.Ibarrier()
    while not request.Test():
        time.sleep(IDLE_POLL_S)


def collective(comm, func, *args):
    """Run ``func`` on every rank; if it fails on any rank, raise the first failure on all ranks."""
    result, error, local = None, None, None
    try:
        result = func(*args)
    except UrbannavError as exc:
        error = str(exc)
    except Exception as exc:  # noqa: BLE001 - a bug: reported on all ranks, re-raised with traceback locally
        error, local = f"rank {comm.rank}: {type(exc).__name__}: {exc}", exc
    idle_barrier(comm)
    errors = [e for e in comm.allgather(error) if e]
    if local is not None:
        raise local
    if errors:
        raise UrbannavError(errors[0])
    return result


@dataclass
class ConvertResult:
    out: Path
    files: list[Path]
    plan: InterpolationPlan
    plan_reused: bool
    nsnap: int
    ranks: int
    hashes: dict[str, str] = dc_field(default_factory=dict)  # sha256 per resolved path: grid files and case files


def threads_per_rank(ranks: int) -> int:
    """numba threads for each of ``ranks`` ranks on this node: the cores this process may use, shared
    evenly (at least 1, at most numba's thread pool)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    return max(1, min(numba.config.NUMBA_NUM_THREADS, cores // max(1, ranks)))


def _check_bounds(plan: InterpolationPlan, case: Path, allow_outside: bool) -> None:
    if plan.n_outside and not allow_outside:
        fail(f"{case}: {plan.n_outside} of {plan.element.size} requested grid points lie outside the mesh's "
             f"bounding box; fix --bounds or pass --allow-outside to mark them solid")


def _get_plan(comm, series: NekSeries, axes, reuse: list[Path]) -> tuple[InterpolationPlan, bool]:
    geo = series.read(series.geometry_step(), fields=("X",))
    coords = geo.coords
    if coords.ndim != 5 or coords.shape[1] != 3:
        fail(f"{series.first.path}: 2D case (lz1 = 1); convert needs a 3D mesh")
    digest = mesh_digest(coords)
    for k, path in enumerate(reuse):
        if path is not None and Path(path).is_file():
            try:
                plan = load_plan(Path(path))
            except UrbannavError:
                if k == 0:  # the plan the user named with --plan: its corruption is their error
                    raise
                continue  # the cached plan of a previous run: corrupt → rebuilt, like a stale one
            if plan.matches(digest, axes):
                return plan, True
    _, nbtotal = plan_blocks([len(a) for a in axes])
    mine = np.array_split(np.arange(nbtotal, dtype=np.int64), comm.size)[comm.rank]
    plan = build_plan(coords, axes, blocks=mine, digest=digest)
    if comm.size > 1:
        SUM, MAX = _sum_op()
        element, ref = np.empty_like(plan.element), np.empty_like(plan.ref)
        idle_barrier(comm)  # the ranks' block shares take unequal times
        comm.Allreduce(plan.element, element, op=MAX)
        comm.Allreduce(plan.ref, ref, op=SUM)  # each point is set by one rank, zeros elsewhere: exact
        plan.element, plan.ref = element, ref
    return plan, False


def load_plan(path: Path) -> InterpolationPlan:
    """:meth:`InterpolationPlan.load` with every kind of corrupt file (bad zip, CRC, truncation) a one-line error."""
    try:
        return InterpolationPlan.load(path)
    except (zipfile.BadZipFile, EOFError, TypeError, IndexError) as exc:
        fail(f"{path}: unreadable interpolation plan ({type(exc).__name__}: {exc})")


def convert_case(case: Path, out: Path, bounds, shape, allow_outside: bool = False, plan_path: Path | None = None,
                 progress=None, comm=None, pressure: bool = False, threads: int | None = None) -> ConvertResult:
    """Convert the series at ``case`` onto the grid ``bounds`` × ``shape``, written atomically to ``out``.

    ``pressure``: also interpolate P (in the same pass as U) into each file's ``pressure`` dataset.
    ``threads``: numba threads of this rank's interpolation (restored afterwards); None leaves numba's
    setting as it is (the CLI passes :func:`threads_per_rank` of the world size).
    """
    comm = comm or world()
    with numba_threads(threads):
        return _convert_case(comm, case, out, bounds, shape, allow_outside, plan_path, progress, pressure)


def _convert_case(comm, case, out, bounds, shape, allow_outside, plan_path, progress, pressure) -> ConvertResult:
    case, out = Path(case), Path(out)
    axes = grid_axes(bounds, shape)
    series = collective(comm, read_series, case)
    reuse = [plan_path, out / PLAN_FILE]
    plan, reused = collective(comm, _get_plan, comm, series, axes, reuse)
    collective(comm, _check_bounds, plan, case, allow_outside)

    tmp, lock = None, contextlib.ExitStack()
    if comm.rank == 0:  # rank 0 holds the output's write lock: a second convert into ``out`` is refused
        tmp = collective(comm, _make_tmp, out, lock)
    else:
        collective(comm, lambda: None)
    tmp = Path(comm.bcast(str(tmp) if tmp else None, root=0))
    with lock:
        try:
            mine = np.array_split(np.arange(len(series)), comm.size)[comm.rank]
            # the last rank also writes the plan file and rank 0 the points file, each on its writer
            # thread beside its evaluations, so that no rank waits at the end while one writes them
            # serially (250 MB and 187 MB at paper-local size)
            written = collective(comm, lambda: _convert_snapshots(
                series, plan, tmp, mine, progress, pressure, save_plan=comm.rank == comm.size - 1,
                save_points=comm.rank == 0))
            hashes = _in_output(_merge(comm.allgather(written)), tmp, out)
            if comm.rank == 0:
                collective(comm, _finish, series, plan, tmp, out)
            else:
                collective(comm, lambda: None)
        except BaseException:
            if comm.rank == 0 and tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
            raise
    files = [snapshot_path(out, i) for i in range(len(series))]
    return ConvertResult(out, files, plan, reused, len(series), comm.size, hashes)


def _merge(parts: list[dict[str, str]]) -> dict[str, str]:
    merged: dict[str, str] = {}
    for part in parts:
        merged.update(part)
    return merged


def _in_output(hashes: dict[str, str], tmp: Path, out: Path) -> dict[str, str]:
    """``hashes`` with paths inside the temporary folder renamed to where :func:`_finish` puts them."""
    tmp_s, out_s = str(tmp.resolve()), str(out.resolve())
    return {(out_s + k[len(tmp_s):] if k.startswith(tmp_s + os.sep) else k): v for k, v in hashes.items()}


def _make_tmp(out: Path, lock: contextlib.ExitStack) -> Path:
    """Take ``out``'s write lock (into ``lock``), remove temporaries of killed runs, make a fresh one."""
    out.parent.mkdir(parents=True, exist_ok=True)
    lock.enter_context(output_lock(out))
    clean_stale(out)
    tmp = tmp_sibling(out)
    tmp.mkdir()
    return tmp


def _read_field(series: NekSeries, i: int, pressure: bool) -> np.ndarray:
    """Snapshot ``i`` as one (nel, 3 or 4, n, n, n) array: velocity, then pressure if asked for."""
    snap = series.read(i, fields=("U", "P") if pressure else ("U",))
    if snap.velocity is None:
        fail(f"{series.steps[i][0].path}: rdcode '{series.steps[i][0].rdcode}' has no velocity (U)")
    if not pressure:
        return snap.velocity
    if snap.pressure is None:
        fail(f"{series.steps[i][0].path}: rdcode '{series.steps[i][0].rdcode}' has no pressure (P)")
    return np.concatenate([snap.velocity, snap.pressure[:, None]], axis=1)


def _write_and_hash(path: Path, snap: GridSnapshot, sources: list[Path], hashes: dict[str, str]) -> None:
    """Write one snapshot file, then put the sha256 of it and of the Nek5000 files it came from into
    ``hashes`` (resolved path → digest). Both are still in the page cache, and this runs on the
    writer thread beside the next evaluation, so the manifest record needs no serial hashing pass
    over the whole grid on rank 0 afterwards."""
    _save_and_hash(lambda out: write_snapshot(out, snap), path, hashes)
    for src in sources:
        key = str(src.resolve())
        if key not in hashes:
            hashes[key] = sha256_file(src)


def _convert_snapshots(series: NekSeries, plan: InterpolationPlan, tmp: Path, mine, progress,
                       pressure: bool = False, hashes: dict[str, str] | None = None,
                       save_plan: bool = False, save_points: bool = False) -> dict[str, str]:
    """Read, evaluate and write the snapshots ``mine``. A writer thread writes snapshot i (and
    hashes it and its source files, see :func:`_write_and_hash`) while the (GIL-free) evaluation
    of snapshot i + 1 runs; two output buffers alternate. ``save_plan`` / ``save_points``: the
    writer first writes (and hashes) the plan file ``tmp/PLAN_FILE`` / the points file
    ``tmp/POINTS_FILE``, beside the first evaluation. Returns the hashes, keyed by the resolved
    path in ``tmp``."""
    hashes = {} if hashes is None else hashes
    solid = plan.solid
    ncomp = 4 if pressure else 3
    buffers = [np.empty(plan.shape + (ncomp,), np.float32) for _ in range(2)]
    pending: list[Future | None] = [None, None]
    task = progress.add_task("convert", total=len(mine)) if progress is not None else None

    def wait(slot):
        if pending[slot] is not None:
            pending[slot].result()
            pending[slot] = None
            if task is not None:
                progress.advance(task)

    with ThreadPoolExecutor(max_workers=1) as writer:
        saved = []
        if save_plan:
            saved.append(writer.submit(_save_and_hash, plan.save, tmp / PLAN_FILE, hashes))
        if save_points:
            saved.append(writer.submit(_save_and_hash, lambda path: write_points(path, plan.x, plan.y, plan.z),
                                       tmp / POINTS_FILE, hashes))
        for count, i in enumerate(mine):
            slot = count % 2
            wait(slot)
            field = _read_field(series, int(i), pressure)
            out = evaluate(plan, field, out=buffers[slot])
            pending[slot] = writer.submit(_write_and_hash, snapshot_path(tmp, int(i)), GridSnapshot(
                x=plan.x, y=plan.y, z=plan.z, velocity=out[..., :3], solid=solid, time=series.steps[i][0].time,
                index=int(i), source=series.steps[i][0].path.name, pressure=out[..., 3] if pressure else None),
                [h.path for h in series.steps[i]], hashes)
        wait(len(mine) % 2)
        wait((len(mine) + 1) % 2)
        for future in saved:
            future.result()
    return hashes


def _save_and_hash(save, path: Path, hashes: dict[str, str]) -> None:
    """``save(path)``, then put the file's sha256 into ``hashes`` (see :func:`_write_and_hash`)."""
    save(path)
    hashes[str(path.resolve())] = sha256_file(path)


def _finish(series: NekSeries, plan: InterpolationPlan, tmp: Path, out: Path) -> None:
    """The XDMF index (the plan and points files are already there), then ``tmp`` → ``out``."""
    names = [snapshot_path(Path("."), i).name for i in range(len(series))]
    write_xdmf(tmp / XDMF_FILE, names, [float(t) for t in series.times], plan.shape)
    replace_dir(tmp, out)
