"""Benchmark of SEM → grid conversion (prints numbers; asserts nothing about time).

1. A synthetic axis-aligned mesh at lx1 = 8 (40×20×16 elements over the urban domain) on the
   default grid 113×49×33 and on a 1.2 M-point grid: plan build and schedule time, per-snapshot
   evaluation throughput (best of repeats, all threads and 1 thread) against two references run
   in the same process: the previous implementation (per-point Lagrange, commit 9232527, copied
   below) and scipy's RegularGridInterpolator (trilinear). Also the per-point path alone (what
   deformed elements use) and the largest difference from the previous implementation.
2. Peak memory (VmHWM, i.e. ru_maxrss without the fork carry-over) of fresh processes that builds the plan and converts
   one snapshot of the 1.2 M grid, against one snapshot in + one grid out.
3. The real hemi mesh (2042 elements, 328 curved, lx1 = 5): plan build and evaluation.
4. The full stage on a synthetic series: 1 rank × 1 thread, 1 rank × 2 threads, 2 ranks × 1 thread
   (mpiexec), through the ``urbannav convert`` console script and through a lean launcher of the
   same command (without the CLI's imports of every other stage).
5. The projected paper-profile wall time (250³ × 300 snapshots) for N ranks.

Writes the record ``results/benchmarks/bench_convert/`` (``benchmarks/records.py``; ``--record PATH``
writes it elsewhere), its headline the evaluation against the previous implementation and scipy, the
peak memory of one snapshot against its data, and the stage on 2 ranks against 1 rank.

Usage: python benchmarks/bench_convert.py [--quick] [--stage-only] [--record PATH]
       python benchmarks/bench_convert.py --paper-local [N]   # section 4 only, on the paper-local
       convert's per-snapshot size (h/32 LES elements -> 250^3 grid), N snapshots (default 12);
       BENCH_TMP=<dir> puts its temporary series and grids there (N x 0.2 GB per run);
       BENCH_REPS=<k> runs each configuration of section 4 k times (default 2) and keeps the best
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numba as nb
import numpy as np

from records import Headline, machine, write_record

from urbannav_cli.grid.io import GridSnapshot, write_snapshot
from urbannav_cli.grid.sem import build_plan, eval_schedule, evaluate, grid_axes, lagrange_tables, _basis
from urbannav_cli.nek import gll_points, read_series, write_series, write_std

ROOT = Path(__file__).resolve().parents[1]
QUICK = "--quick" in sys.argv
BOUNDS = [(-2.0, 5.0), (0.0, 3.0), (-1.0, 1.0)]
LX1 = 8
MESH = (40, 20, 16)
BIG_GRID = (200, 96, 64)
REPS = int(os.environ.get("BENCH_REPS", "2"))  # runs per configuration in section 4 (best taken)
JSON_TAG = "@json "  # a memory child's line of figures for the parent
LEAN = ("import sys, typer; from urbannav_cli.grid.cli import command; sys.argv[0] = 'convert'; "
        "typer.run(command)")


@nb.njit(parallel=True, fastmath=True, cache=True)
def _previous_evaluate(field, element, ref, nodes, inv_denom, out):
    """The previous implementation (commit 9232527), kept as the same-run reference."""
    n = nodes.size
    ncomp = field.shape[1]
    npts = element.size
    nchunks = (npts + 2047) // 2048
    for chunk in nb.prange(nchunks):
        lr64 = np.empty(n)
        ls64 = np.empty(n)
        lt64 = np.empty(n)
        lr = np.empty(n, np.float32)
        for p in range(chunk * 2048, min(npts, (chunk + 1) * 2048)):
            e = element[p]
            if e < 0:
                for c in range(ncomp):
                    out[p, c] = 0.0
                continue
            _basis(np.float64(ref[p, 0]), nodes, inv_denom, lr64)
            _basis(np.float64(ref[p, 1]), nodes, inv_denom, ls64)
            _basis(np.float64(ref[p, 2]), nodes, inv_denom, lt64)
            for i in range(n):
                lr[i] = lr64[i]
            for c in range(ncomp):
                acc = np.float32(0.0)
                for k in range(n):
                    for j in range(n):
                        a = np.float32(0.0)
                        for i in range(n):
                            a += lr[i] * field[e, c, k, j, i]
                        acc += np.float32(lt64[k] * ls64[j]) * a
                out[p, c] = acc


def box_mesh(nex, ney, nez, n, bounds):
    """Axis-aligned elements (nel, 3, n, n, n) over ``bounds`` and a smooth velocity on them."""
    g = (gll_points(n) + 1) / 2
    edges = [np.linspace(b[0], b[1], k + 1) for b, k in zip(bounds, (nex, ney, nez))]
    ex, ey, ez = np.meshgrid(np.arange(nex), np.arange(ney), np.arange(nez), indexing="ij")
    ex, ey, ez = ex.ravel(), ey.ravel(), ez.ravel()

    def axis(e, k):
        return edges[k][e][:, None] + np.diff(edges[k])[e][:, None] * g[None, :]
    X, Y, Z = axis(ex, 0), axis(ey, 1), axis(ez, 2)
    coords = np.empty((ex.size, 3, n, n, n), np.float32)
    coords[:, 0] = X[:, None, None, :]
    coords[:, 1] = Y[:, None, :, None]
    coords[:, 2] = Z[:, :, None, None]
    x, y, z = coords[:, 0], coords[:, 1], coords[:, 2]
    vel = np.stack([np.sin(x) * np.cos(y), np.cos(z) * y, x * z], axis=1).astype(np.float32)
    return coords, vel


def best_time(func, *args, repeat=5):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        func(*args)
        best = min(best, time.perf_counter() - t)
    return best


def peak_rss_mb():
    """Peak resident set of this process in MB: VmHWM (ru_maxrss on Linux carries the parent's peak
    over fork + exec, so a fresh child would report the benchmark's own peak)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def synthetic(coords, vel, shape, threads):
    """Section 1 for one grid; returns (eval rate points/s, plan rate points/s, read+write s per point)."""
    from scipy.interpolate import RegularGridInterpolator

    axes = grid_axes(BOUNDS, shape)
    npts = int(np.prod(shape))
    t_plan = best_time(build_plan, coords, axes, repeat=1)
    plan = build_plan(coords, axes)
    t = time.perf_counter()
    sched = eval_schedule(plan)
    t_sched = time.perf_counter() - t
    out = evaluate(plan, vel)
    t_eval = best_time(evaluate, plan, vel, out)
    numba.set_num_threads(1)
    t_eval1 = best_time(evaluate, plan, vel, out)
    numba.set_num_threads(threads)
    nodes, inv_denom, _ = lagrange_tables(LX1)
    prev = np.empty_like(out)
    args = (vel, plan.element, plan.ref, nodes, inv_denom, prev.reshape(-1, 3))
    _previous_evaluate(*args)
    t_prev = best_time(_previous_evaluate, *args, repeat=3)
    # the per-point path alone, over every point (deformed/curved elements take it)
    from urbannav_cli.grid.sem import _evaluate_points
    allpts = np.arange(npts, dtype=np.int64)
    pts_out = np.empty_like(out)
    pargs = (vel.reshape(vel.shape[0], 3, LX1, LX1 * LX1), plan.element, plan.ref, allpts, nodes, inv_denom,
             pts_out.reshape(-1, 3))
    _evaluate_points(*pargs)
    t_pts = best_time(_evaluate_points, *pargs, repeat=3)
    ref_grid = [np.linspace(b[0], b[1], k * (LX1 - 1) + 1) for b, k in zip(BOUNDS, MESH)]
    data = np.random.default_rng(0).standard_normal(tuple(len(a) for a in ref_grid) + (3,)).astype(np.float32)
    rgi = RegularGridInterpolator(ref_grid, data)
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)[:: max(1, npts // 500_000)]
    t_rgi = best_time(rgi, pts, repeat=2)
    rate, rgi_rate = npts / t_eval, pts.shape[0] / t_rgi
    print(f"  grid {shape[0]}x{shape[1]}x{shape[2]} = {npts / 1e6:.2f} M points "
          f"({npts / coords.shape[0]:.1f} per element; {sched.n_box_points} on the box path, "
          f"{sched.points.size} per-point)")
    print(f"    plan build {t_plan:.2f} s ({npts / t_plan / 1e6:.2f} M points/s), schedule {t_sched * 1e3:.0f} ms "
          f"(once per plan, {sched.nbytes / 2**20:.1f} MB)")
    print(f"    evaluation {t_eval * 1e3:.1f} ms/snapshot = {rate / 1e6:.2f} M points/s on {threads} threads "
          f"(target >= 5), {npts / t_eval1 / 1e6:.2f} M points/s on 1 thread ({t_eval1 / t_eval:.2f}x)")
    print(f"    previous implementation {npts / t_prev / 1e6:.2f} M points/s -> new / previous = "
          f"{t_prev / t_eval:.1f}x; max |new - previous| = {np.abs(out - prev).max():.1e} "
          f"(max |u| {np.abs(prev).max():.1f})")
    print(f"    per-point path alone {npts / t_pts / 1e6:.2f} M points/s; scipy RegularGridInterpolator "
          f"(trilinear) {rgi_rate / 1e6:.2f} M points/s -> new / scipy = {rate / rgi_rate:.1f}x")
    # serial per-snapshot I/O of the stage at this size: one HDF5 write (the read is a memmap copy)
    with tempfile.TemporaryDirectory() as tmp:
        snap = GridSnapshot(x=plan.x, y=plan.y, z=plan.z, velocity=out, solid=plan.solid, time=0.0, index=0)
        t_write = best_time(write_snapshot, Path(tmp) / "g.h5", snap, repeat=3)
    print(f"    one HDF5 snapshot write {t_write * 1e3:.1f} ms ({out.nbytes / t_write / 2**20:.0f} MB/s)")
    figures = {"shape": list(shape), "points": npts, "box_path_points": int(sched.n_box_points),
               "per_point_points": int(sched.points.size), "plan_s": t_plan, "schedule_s": t_sched,
               "schedule_mb": sched.nbytes / 2 ** 20, "eval_s": t_eval, "eval_points_s": rate,
               "eval_1_thread_points_s": npts / t_eval1, "threads": threads, "previous_points_s": npts / t_prev,
               "ratio_new_previous": t_prev / t_eval, "max_diff_previous": float(np.abs(out - prev).max()),
               "per_point_path_points_s": npts / t_pts, "scipy_rgi_points_s": rgi_rate, "ratio_new_scipy": rate / rgi_rate,
               "hdf5_write_s": t_write, "hdf5_write_mb_s": out.nbytes / t_write / 2 ** 20}
    return rate, npts / t_plan, t_write / npts, figures


def memory_child(mode: str, folder: str) -> None:
    """Section 2 in a fresh process: ``plan`` builds and saves the big grid's plan; ``snapshot``
    loads it and converts one snapshot as the stage does (read, evaluate, write)."""
    from urbannav_cli.grid.convert import _convert_snapshots
    from urbannav_cli.grid.sem import InterpolationPlan

    folder = Path(folder)
    base = peak_rss_mb()
    if mode == "plan":
        coords = np.load(folder / "coords.npy")
        plan = build_plan(coords, grid_axes(BOUNDS, BIG_GRID))
        plan.save(folder / "plan.npz")
        print(f"  plan build: peak RSS {peak_rss_mb():.0f} MB ({base:.0f} MB after imports; mesh coords "
              f"{coords.nbytes / 2**20:.0f} MB)")
        print(JSON_TAG + json.dumps({"peak_rss_mb": peak_rss_mb(), "imports_mb": base,
                                     "coords_mb": coords.nbytes / 2 ** 20}))
        return
    plan = InterpolationPlan.load(folder / "plan.npz")
    series = read_series(folder / "m.nek5000")
    _convert_snapshots(series, plan, folder, [0], None)
    sched = eval_schedule(plan)
    snap_in = series.nelgt * 3 * LX1 ** 3 * 4 / 2**20
    grid_out = plan.element.size * 13 / 2**20
    plan_mb = (plan.element.nbytes + plan.ref.nbytes + sched.nbytes) / 2**20
    print(f"  one snapshot (plan reused): peak RSS {peak_rss_mb():.0f} MB ({base:.0f} MB after imports); one "
          f"snapshot in {snap_in:.0f} MB + one grid out {grid_out:.0f} MB = {snap_in + grid_out:.0f} MB; plan + "
          f"schedule {plan_mb:.0f} MB; (peak - imports) / (in + out) = {(peak_rss_mb() - base) / (snap_in + grid_out):.1f}x")
    print(JSON_TAG + json.dumps({"peak_rss_mb": peak_rss_mb(), "imports_mb": base, "snapshot_in_mb": snap_in,
                                 "grid_out_mb": grid_out, "plan_schedule_mb": plan_mb,
                                 "ratio_peak_over_in_out": (peak_rss_mb() - base) / (snap_in + grid_out)}))


def memory_section() -> dict:
    """Section 2; returns the figures of both children (``plan``, ``snapshot``)."""
    figures = {}
    print(f"[memory] fresh processes, {MESH[0] * MESH[1] * MESH[2]} elements lx1 = {LX1}, grid "
          f"{BIG_GRID[0]}x{BIG_GRID[1]}x{BIG_GRID[2]}:")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        coords, vel = box_mesh(*MESH, LX1, BOUNDS)
        np.save(tmp / "coords.npy", coords)
        write_std(tmp / "m0.f00001", lx1=LX1, ly1=LX1, lz1=LX1, time=0.1, istep=1,
                  element_ids=np.arange(1, coords.shape[0] + 1), coords=coords, velocity=vel)
        write_series(tmp / "m.nek5000", "m%01d.f%05d", 1, 1)
        del coords, vel
        for mode in ("plan", "snapshot"):
            res = subprocess.run([sys.executable, __file__, "--memory-child", mode, str(tmp)], capture_output=True,
                                 text=True, check=True)
            lines = res.stdout.rstrip().splitlines()
            print("\n".join(line for line in lines if not line.startswith(JSON_TAG)))
            figures[mode] = next(json.loads(line[len(JSON_TAG):]) for line in lines if line.startswith(JSON_TAG))
    return figures


def hemi_section() -> dict | None:
    hemi = Path("/work/shared/nek5000-samples/hemi/hemi.nek5000")
    if not hemi.exists():
        print("[hemi] samples not found, skipped")
        return None
    series = read_series(hemi)
    hx = series.read(0, fields=("X",)).coords
    hv = series.read(10, fields=("U",)).velocity
    haxes = grid_axes([(-3.2, 15.0), (-3.2, 3.2), (0.0, 3.25)], (160, 60, 40) if QUICK else (250, 90, 50))
    hn = int(np.prod([len(a) for a in haxes]))
    t_hp = best_time(build_plan, hx, haxes, repeat=1)
    hplan = build_plan(hx, haxes)
    evaluate(hplan, hv)
    t_he = best_time(evaluate, hplan, hv)
    sched = eval_schedule(hplan)
    print(f"[hemi] 2042 elements ({hplan.n_affine} affine), lx1 = 5, grid {hn / 1e6:.2f} M points: plan "
          f"{t_hp:.2f} s, evaluation {hn / t_he / 1e6:.2f} M points/s ({sched.n_box_points} box-path points, "
          f"{sched.points.size} per-point incl. {int((hplan.element < 0).sum())} solid)")
    return {"elements": int(hx.shape[0]), "affine": int(hplan.n_affine), "points": hn, "plan_s": t_hp,
            "eval_points_s": hn / t_he, "box_path_points": int(sched.n_box_points),
            "per_point_points": int(sched.points.size), "solid_points": int((hplan.element < 0).sum())}


def stage_section(mesh=None, lx1=LX1, shape=None, nsnap=None, launcher_names=None, runs=((1, 1), (1, 2), (2, 1))):
    """Section 4: the whole stage, in fresh processes, on a synthetic series of ``nsnap`` snapshots
    of a ``mesh`` of axis-aligned ``lx1`` elements onto ``shape``. Prints wall time (best of 2),
    the children's CPU seconds and the load average around each run (the machine is shared),
    whether 1 and 2 ranks wrote the same bytes, and the same-run reference of the write path alone
    (:func:`write_path_reference`: the stage's output files written by 1 and by 2 processes, process
    start-up included), which bounds what more ranks can gain where the writes dominate. The ceiling
    on the rank ratio follows from CPU time: 2 ranks cannot end before their CPU seconds spread over
    all the machine's CPUs, so T1/T2 <= ncpu * T1 / CPU2; a 1-rank run whose writer threads already
    keep more than one CPU busy leaves less for a second rank to gain. Returns these figures."""
    nsnap = nsnap or (8 if QUICK else 24)
    shape = tuple(map(str, shape or ((160, 70, 48) if QUICK else (250, 120, 80))))
    mesh = mesh or ((16, 8, 6) if QUICK else (24, 12, 8))
    exe = Path(sys.executable).parent
    figures = {"snapshots": nsnap, "elements": int(np.prod(mesh)), "lx1": lx1, "shape": [int(v) for v in shape],
               "reps": REPS, "cpus": os.cpu_count(), "launchers": {}}
    with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_TMP")) as tmp:
        tmp = Path(tmp)
        c2, v2 = box_mesh(*mesh, lx1, BOUNDS)
        for s in range(1, nsnap + 1):
            write_std(tmp / f"b0.f{s:05d}", lx1=lx1, ly1=lx1, lz1=lx1, time=0.1 * s, istep=s,
                      element_ids=np.arange(1, c2.shape[0] + 1), coords=c2 if s == 1 else None, velocity=v2 * s)
        write_series(tmp / "b.nek5000", "b%01d.f%05d", 1, nsnap)
        args = ["--config", str(ROOT / "config" / "smoke.yaml"), "--case", str(tmp / "b.nek5000"), "--shape", *shape]
        launchers = {"urbannav convert": [str(exe / "urbannav"), "convert"],
                     "lean launcher": [sys.executable, "-c", LEAN]}
        launchers = {k: v for k, v in launchers.items() if launcher_names is None or k in launcher_names}
        print(f"[stage] convert {nsnap} snapshots, {c2.shape[0]} elements lx1 = {lx1} -> {'x'.join(shape)} "
              f"(start-up, plan build, reads, evaluation, HDF5 writes, record hashing; best of {REPS}; "
              f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start):")
        for name, launcher in launchers.items():
            times, cpu, load = {}, {}, {}
            for ranks, threads in runs:
                env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
                mpi = [str(exe / "mpiexec"), "-n", str(ranks)] if ranks > 1 else []
                best = np.inf
                for rep in range(REPS):  # a fresh --out each time, so the plan is built every run
                    out = tmp / f"g{ranks}x{threads}-{rep}"
                    before = resource.getrusage(resource.RUSAGE_CHILDREN)
                    load_before = os.getloadavg()[0]
                    t = time.perf_counter()
                    subprocess.run(mpi + launcher + args + ["--out", str(out)], check=True, capture_output=True,
                                   cwd=tmp, env=env)
                    wall = time.perf_counter() - t
                    after = resource.getrusage(resource.RUSAGE_CHILDREN)
                    print(f"    ({ranks} x {threads}, run {rep + 1}: {wall:.2f} s)", flush=True)
                    if wall < best:
                        best = wall
                        cpu[(ranks, threads)] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
                        load[(ranks, threads)] = (load_before, os.getloadavg()[0])
                    if (ranks, threads, rep) == (2, 1, 0):
                        same = all((tmp / "g1x1-0" / f).read_bytes() == (out / f).read_bytes()
                                   for f in os.listdir(tmp / "g1x1-0"))
                    if (ranks, threads, rep) != (1, 1, 0):
                        shutil.rmtree(out)
                times[(ranks, threads)] = best
            sizes = [f.stat().st_size for f in sorted((tmp / "g1x1-0").rglob("*")) if f.is_file()]
            shutil.rmtree(tmp / "g1x1-0")
            for key in runs:
                print(f"  {name}: {key[0]} rank(s) x {key[1]} thread(s) {times[key]:.2f} s wall, {cpu[key]:.1f} CPU s, "
                      f"load average {load[key][0]:.1f} -> {load[key][1]:.1f}")
            # 2 ranks cannot finish before their CPU seconds spread over every CPU: T2 >= CPU2 / ncpu
            ceiling = os.cpu_count() * times[(1, 1)] / cpu[(2, 1)]
            line = (f"  {name}: 2 ranks / 1 rank (1 thread) = {times[(1, 1)] / times[(2, 1)]:.2f}x (target >= 1.7; "
                    f"at most {ceiling:.2f}x here: {os.cpu_count()} CPUs x {times[(1, 1)]:.2f} s / "
                    f"{cpu[(2, 1)]:.1f} CPU s of the 2 ranks; 1 rank keeps {cpu[(1, 1)] / times[(1, 1)]:.2f} CPUs busy)")
            if (1, 2) in times:
                line += f", 2 ranks / 1 rank (2 threads) = {times[(1, 2)] / times[(2, 1)]:.2f}x"
            print(line + f"; output identical 1 vs 2 ranks: {same}")
            figures["launchers"][name] = {
                "runs": {f"{r}x{t}": {"wall_s": times[(r, t)], "cpu_s": cpu[(r, t)], "load_before": load[(r, t)][0],
                                      "load_after": load[(r, t)][1]} for r, t in runs},
                "ratio_2_ranks_1_rank": times[(1, 1)] / times[(2, 1)], "ceiling": ceiling,
                "cpus_busy_1_rank": cpu[(1, 1)] / times[(1, 1)], "identical_1_vs_2_ranks": bool(same),
                **({"ratio_2_ranks_1_rank_2_threads": times[(1, 2)] / times[(2, 1)]} if (1, 2) in times else {})}
        # same-run reference: the stage's output files written with nothing else to do, by 1 and 2 processes
        write = {n: min(write_path_reference(sizes, tmp / f"w{n}-{rep}", n) for rep in range(REPS)) for n in (1, 2)}
        print(f"  write path alone ({len(sizes)} files, {sum(sizes) / 1e9:.2f} GB, buffered as the stage writes, "
              f"best of {REPS}): 1 writer {write[1]:.2f} s ({sum(sizes) / write[1] / 1e6:.0f} MB/s), 2 writers "
              f"{write[2]:.2f} s ({sum(sizes) / write[2] / 1e6:.0f} MB/s), ratio {write[1] / write[2]:.2f}x; "
              f"the stage's time beyond it ({name}): 1 rank {times[(1, 1)] - write[1]:.2f} s, 2 ranks "
              f"{times[(2, 1)] - write[2]:.2f} s")
        figures["write_path"] = {"files": len(sizes), "bytes": int(sum(sizes)), "1_writer_s": write[1],
                                 "2_writers_s": write[2], "ratio": write[1] / write[2]}
    return figures


def stage_headline(stage: dict) -> list[Headline]:
    """The stage on 2 ranks x 1 thread against 1 rank x 1 thread, for each launcher timed."""
    shape = "x".join(map(str, stage["shape"]))
    return [Headline.compare(
        f"convert stage through {name} on 2 ranks x 1 thread ({stage['snapshots']} snapshots, {stage['elements']} "
        f"elements lx1 = {stage['lx1']} -> {shape}, {stage['cpus']} CPUs; best of {stage['reps']})",
        f["runs"]["2x1"]["wall_s"], "s", "1 rank x 1 thread, same run", f["runs"]["1x1"]["wall_s"], higher_is_better=False)
        for name, f in stage["launchers"].items()]


WRITER = ("import sys, numpy as np\n"
          "sizes = [int(v) for v in sys.argv[2::2]]\n"
          "block = np.ones(max(sizes), np.uint8)\n"
          "for path, size in zip(sys.argv[1::2], sizes):\n"
          "    with open(path, 'wb') as f:\n"
          "        f.write(block[:size])\n")


def write_path_reference(sizes: list[int], folder: Path, writers: int) -> float:
    """Wall seconds for ``writers`` fresh processes to write files of ``sizes`` bytes (the stage's own
    output files, shared out round-robin) into ``folder``, as the stage writes them (buffered, no
    fsync): the write path alone (page cache, then the disk), with no reading or evaluation."""
    folder.mkdir()
    jobs = [[] for _ in range(writers)]
    for i, size in enumerate(sizes):
        jobs[i % writers] += [str(folder / f"f{i}"), str(size)]
    t = time.perf_counter()
    children = [subprocess.Popen([sys.executable, "-c", WRITER, *job]) for job in jobs]
    if any(child.wait() for child in children):
        raise RuntimeError("a write-path reference writer failed")
    wall = time.perf_counter() - t
    shutil.rmtree(folder)
    return wall


def paper_local_section(nsnap: int):
    """The paper-local convert (config/paper-local.yaml) at its real size per snapshot: the
    element layout of the h/32 LES (0.25 h elements: 28 x 12 x 8 over the 7 x 3 x 2 h domain,
    lx1 = 6) onto the 250^3 grid, with ``nsnap`` snapshots instead of the profile's count (the
    per-snapshot work is the same; the fixed start-up weighs more with fewer snapshots)."""
    import yaml

    profile = yaml.safe_load((ROOT / "config" / "paper-local.yaml").read_text())
    from urbannav_cli.common.config import deep_merge, defaults
    cfg = deep_merge(defaults(), profile)
    sim = cfg["simulate"]
    size = [b[1] - b[0] for b in (cfg["domain"][a] for a in ("x", "y", "z"))]
    mesh = tuple(int(round(n * sim["cells_per_h"] / sim["element_cells"])) for n in size)
    print(f"[paper-local] mesh {mesh} elements lx1 = {sim['lx1']} (h/{sim['cells_per_h']}, {sim['element_cells']} "
          f"cells per element), grid {cfg['grid']['shape']}, {nsnap} of the profile's {cfg['snapshots']['count']} "
          f"snapshots")
    return stage_section(mesh=mesh, lx1=int(sim["lx1"]), shape=tuple(cfg["grid"]["shape"]), nsnap=nsnap,
                         launcher_names=("urbannav convert",), runs=((1, 1), (2, 1)))


def record_path() -> str | None:
    """``--record PATH`` of the command line (None: a new file in results/benchmarks/bench_convert/)."""
    if "--record" not in sys.argv:
        return None
    k = sys.argv.index("--record")
    if k + 1 >= len(sys.argv):
        sys.exit("--record needs a path")
    return sys.argv[k + 1]


def record(mode: str, results: dict, started: dict, headline: list[Headline], **args) -> None:
    args = {"mode": mode, "quick": QUICK, "bench_reps": REPS, "bench_tmp": os.environ.get("BENCH_TMP"), **args,
            "record": record_path()}
    path = write_record("bench_convert", args, results, started, args["record"], headline)
    print(f"record: {path}")


def main():
    if "--memory-child" in sys.argv:
        k = sys.argv.index("--memory-child")
        memory_child(sys.argv[k + 1], sys.argv[k + 2])
        return
    started = machine()
    if "--paper-local" in sys.argv:
        k = sys.argv.index("--paper-local")
        nsnap = int(sys.argv[k + 1]) if k + 1 < len(sys.argv) and sys.argv[k + 1].isdigit() else 12
        stage = paper_local_section(nsnap)
        record("paper-local", {"stage": stage}, started, stage_headline(stage), paper_local_snapshots=nsnap)
        return
    if "--stage-only" in sys.argv:
        stage = stage_section()
        record("stage-only", {"stage": stage}, started, stage_headline(stage))
        return
    threads = numba.get_num_threads()
    coords, vel = box_mesh(*MESH, LX1, BOUNDS)
    print(f"[synthetic] {coords.shape[0]} affine elements, lx1 = {LX1}, {threads} numba threads "
          f"(machine shared with other jobs: timings are noisy; best of repeats)")
    build_plan(coords[:8], grid_axes([(-2, -1.6), (0, 0.3), (-1, -0.75)], (4, 4, 4)))  # compile
    results = {"synthetic": {"elements": int(coords.shape[0]), "lx1": LX1, "threads": threads}}
    results["synthetic"]["default_grid"] = synthetic(coords, vel, (113, 49, 33), threads)[3]
    rate, plan_rate, write_per_pt, big = synthetic(coords, vel, BIG_GRID if not QUICK else (150, 72, 48), threads)
    results["synthetic"]["big_grid"] = big
    del coords, vel
    results["memory"] = memory_section()
    results["hemi"] = hemi_section()
    results["stage"] = stage_section()
    paper = 250 ** 3
    per_snap = paper / rate + paper * write_per_pt
    print(f"[paper projection] 250^3 x 300 snapshots at lx1 = 8: evaluation at {rate / 1e6:.2f} M points/s + "
          f"HDF5 write at the measured rate = {per_snap:.1f} s per snapshot per {threads}-core rank, plan "
          f"~{paper / plan_rate:.0f} s once (split across ranks):")
    for ranks in (1, 2, 8, 32):
        print(f"  {ranks:3d} ranks of {threads} cores: {(300 * per_snap + paper / plan_rate) / ranks / 60:.1f} min")
    results["paper_projection"] = {"s_per_snapshot": per_snap, "plan_s": paper / plan_rate,
                                   "minutes": {str(r): (300 * per_snap + paper / plan_rate) / r / 60 for r in (1, 2, 8, 32)}}
    grid = "x".join(map(str, big["shape"]))
    what = f"{results['synthetic']['elements']} affine elements lx1 = {LX1} onto {grid}, {threads} numba threads"
    snap = results["memory"]["snapshot"]
    headline = [
        Headline.compare(f"SEM -> grid evaluation of one snapshot ({what}; best of repeats)", big["eval_points_s"] / 1e6,
                         "M points/s", "the previous implementation (per-point Lagrange, commit 9232527), same run",
                         big["previous_points_s"] / 1e6),
        Headline.compare(f"SEM -> grid evaluation against trilinear interpolation ({what})", big["eval_points_s"] / 1e6,
                         "M points/s", "scipy RegularGridInterpolator (trilinear), same run", big["scipy_rgi_points_s"] / 1e6),
        Headline.compare(f"convert peak memory of one snapshot, beyond the imports ({MESH[0] * MESH[1] * MESH[2]} elements "
                         f"lx1 = {LX1} onto {'x'.join(map(str, BIG_GRID))}, plan reused)",
                         snap["peak_rss_mb"] - snap["imports_mb"], "MiB", "one snapshot in + one grid out, same run",
                         snap["snapshot_in_mb"] + snap["grid_out_mb"], higher_is_better=False),
        *stage_headline(results["stage"])[:1]]
    record("full", results, started, headline)


if __name__ == "__main__":
    main()
