"""Benchmark of SEM → grid conversion (prints numbers; asserts nothing about time).

1. A synthetic axis-aligned mesh of realistic size at lx1 = 8 (default 40×20×16 elements over the
   urban domain): plan build time, per-snapshot evaluation throughput (grid points/s) against
   scipy's RegularGridInterpolator (trilinear, same points) as the same-run reference, numba
   threads 1 vs all, and peak RSS vs one snapshot in + one grid out.
2. The real hemi mesh (2042 elements, 328 curved, lx1 = 5): plan build and evaluation.
3. 1 vs 2 MPI ranks of the full ``urbannav convert`` on a synthetic series (subprocess).
4. The projected wall time of the paper profile (250³ × 300 snapshots) for N ranks.

Usage: python benchmarks/bench_convert.py [--quick]
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
from scipy.interpolate import RegularGridInterpolator

from urbannav_cli.grid.sem import build_plan, evaluate, grid_axes
from urbannav_cli.nek import gll_points, read_series, write_series, write_std

ROOT = Path(__file__).resolve().parents[1]
QUICK = "--quick" in sys.argv


def box_mesh(nex, ney, nez, n, bounds):
    """Axis-aligned elements (nel, 3, n, n, n) over ``bounds`` and a smooth velocity on them."""
    g = (gll_points(n) + 1) / 2
    edges = [np.linspace(b[0], b[1], k + 1) for b, k in zip(bounds, (nex, ney, nez))]
    ex, ey, ez = np.meshgrid(np.arange(nex), np.arange(ney), np.arange(nez), indexing="ij")
    ex, ey, ez = ex.ravel(), ey.ravel(), ez.ravel()
    def axis(e, k):
        return edges[k][e][:, None] + np.diff(edges[k])[e][:, None] * g[None, :]
    X, Y, Z = axis(ex, 0), axis(ey, 1), axis(ez, 2)
    nel = ex.size
    coords = np.empty((nel, 3, n, n, n), np.float32)
    coords[:, 0] = X[:, None, None, :]
    coords[:, 1] = Y[:, None, :, None]
    coords[:, 2] = Z[:, :, None, None]
    x, y, z = coords[:, 0], coords[:, 1], coords[:, 2]
    vel = np.stack([np.sin(x) * np.cos(y), np.cos(z) * y, x * z], axis=1).astype(np.float32)
    return coords, vel


def timed(func, *args, repeat=3, **kw):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = func(*args, **kw)
        best = min(best, time.perf_counter() - t)
    return best, out


def peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main():
    bounds = [(-2.0, 5.0), (0.0, 3.0), (-1.0, 1.0)]
    nelem = (20, 10, 8) if QUICK else (40, 20, 16)
    shape = (113, 49, 33) if QUICK else (250, 120, 80)
    n = 8
    coords, vel = box_mesh(*nelem, n, bounds)
    axes = grid_axes(bounds, shape)
    npts = int(np.prod(shape))
    print(f"[synthetic] {coords.shape[0]} affine elements, lx1 = {n}, grid {shape} = {npts / 1e6:.2f} M points, "
          f"{numba.get_num_threads()} numba threads (machine shared: timings are noisy)")
    build_plan(coords[:8], grid_axes([(-2, -1.6), (0, 0.3), (-1, -0.75)], (4, 4, 4)))  # compile
    t_plan, plan = timed(build_plan, coords, axes, repeat=1)
    print(f"  plan build: {t_plan:.2f} s ({npts / t_plan / 1e6:.2f} M points/s), solid = {int((plan.element < 0).sum())}")
    out = np.empty(shape + (3,), np.float32)
    evaluate(plan, vel, out=out)
    t_eval, _ = timed(evaluate, plan, vel, out=out)
    rate = npts / t_eval
    print(f"  evaluation, all threads: {t_eval * 1e3:.1f} ms/snapshot = {rate / 1e6:.2f} M points/s (target >= 5)")
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    t1, _ = timed(evaluate, plan, vel, out=out)
    numba.set_num_threads(threads)
    print(f"  evaluation, 1 thread: {npts / t1 / 1e6:.2f} M points/s; speed-up {threads} threads / 1 = {t1 / t_eval:.2f}x")
    # reference: scipy RegularGridInterpolator (trilinear) on the same number of points
    ref_grid = [np.linspace(b[0], b[1], k * (n - 1) + 1) for b, k in zip(bounds, nelem)]
    data = np.random.default_rng(0).standard_normal(tuple(len(a) for a in ref_grid) + (3,)).astype(np.float32)
    rgi = RegularGridInterpolator(ref_grid, data)
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    sub = pts[:: max(1, npts // 2_000_000)]
    t_ref, _ = timed(rgi, sub, repeat=1)
    ref_rate = sub.shape[0] / t_ref
    print(f"  reference scipy RegularGridInterpolator (trilinear!): {ref_rate / 1e6:.2f} M points/s; "
          f"ratio ours (degree-{n - 1} Lagrange) / scipy = {rate / ref_rate:.1f}x")
    snap_in = vel.nbytes / 2**20
    grid_out = (out.nbytes + npts) / 2**20
    plan_mb = (plan.element.nbytes + plan.ref.nbytes) / 2**20
    print(f"  memory: one snapshot in {snap_in:.0f} MB, one grid out {grid_out:.0f} MB, plan {plan_mb:.0f} MB, "
          f"mesh coords {coords.nbytes / 2**20:.0f} MB; peak RSS of this process so far {peak_rss_mb():.0f} MB "
          f"= {peak_rss_mb() / (snap_in + grid_out):.1f}x (snapshot in + grid out), interpreter and libraries included")
    del pts, sub, rgi, data

    hemi = ROOT.parent / "shared" / "nek5000-samples" / "hemi" / "hemi.nek5000"
    if not hemi.exists():
        hemi = Path("/work/shared/nek5000-samples/hemi/hemi.nek5000")
    if hemi.exists():
        series = read_series(hemi)
        hx = series.read(0, fields=("X",)).coords
        hv = series.read(10, fields=("U",)).velocity
        haxes = grid_axes([(-3.2, 15.0), (-3.2, 3.2), (0.0, 3.25)], (160, 60, 40) if QUICK else (250, 90, 50))
        hn = int(np.prod([len(a) for a in haxes]))
        t_hp, hplan = timed(build_plan, hx, haxes, repeat=1)
        evaluate(hplan, hv)
        t_he, _ = timed(evaluate, hplan, hv)
        print(f"[hemi] 2042 elements ({hplan.n_affine} affine), lx1 = 5, grid {hn / 1e6:.2f} M points: plan "
              f"{t_hp:.2f} s, evaluation {hn / t_he / 1e6:.2f} M points/s, solid {int((hplan.element < 0).sum())}")

    # 1 vs 2 MPI ranks of the whole stage on a synthetic series
    nsnap = 8 if QUICK else 16
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        c2, v2 = box_mesh(16, 8, 6, n, bounds)
        for s in range(1, nsnap + 1):
            write_std(tmp / f"b0.f{s:05d}", lx1=n, ly1=n, lz1=n, time=0.1 * s, istep=s,
                      element_ids=np.arange(1, c2.shape[0] + 1), coords=c2 if s == 1 else None, velocity=v2 * s)
        write_series(tmp / "b.nek5000", "b%01d.f%05d", 1, nsnap)
        exe = Path(sys.executable).parent
        args = [str(exe / "urbannav"), "convert", "--config", str(ROOT / "config" / "smoke.yaml"), "--case",
                str(tmp / "b.nek5000"), "--shape", "160", "70", "48"]
        times = {}
        for ranks in (1, 2):
            cmd = ([str(exe / "mpiexec"), "-n", str(ranks)] if ranks > 1 else []) + args + ["--out", str(tmp / f"g{ranks}")]
            t = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, cwd=tmp)
            times[ranks] = time.perf_counter() - t
        print(f"[mpi] convert {nsnap} snapshots of 160x70x48 (incl. start-up, plan, HDF5 writes): 1 rank "
              f"{times[1]:.2f} s, 2 ranks {times[2]:.2f} s, speed-up {times[1] / times[2]:.2f}x (target >= 1.7)")

    paper_pts = 250 ** 3
    per_snap = paper_pts / rate
    print(f"[paper projection] 250^3 x 300 at lx1 = 8 with {rate / 1e6:.2f} M points/s per {threads}-core rank "
          f"(evaluation only, plus plan ~{paper_pts / (npts / t_plan):.0f} s once):")
    for ranks in (1, 2, 8, 32):
        print(f"  {ranks:3d} ranks of {threads} cores: {300 * per_snap / ranks / 60:.1f} min")


if __name__ == "__main__":
    main()
