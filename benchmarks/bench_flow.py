"""FlowField benchmarks: every figure is a ratio against a reference measured in the same run.

    .venv/bin/python benchmarks/bench_flow.py [--snapshots 40] [--paper-snapshots 4] [--skip-paper] [--record PATH]

1. batched in memory (default 113×49×33 grid): space-time queries/s of FlowField and DenseFlow, and
   of the env's block source (BlockFlow) beside a serial DenseFlow;
   spatial-only at 64³ against scipy RegularGridInterpolator (cubic incl. its build, and linear);
2. the scalar call ``velocity_at``: µs per query;
3. trajectory-like streams vs random points, with the cache hit rate;
4. paper-sized pool (250³ grid, blocks on disk, 1 GB pool, run in a subprocess): queries/s along
   trajectories and the peak RSS.

Writes the record ``results/benchmarks/bench_flow/`` (``benchmarks/records.py``), its headline FlowField
and the env's block source against scipy and a serial DenseFlow, the tricubic spatial query against
scipy's cubic interpolator, and trajectory-like streams against random points.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from flow_fixtures import LOWER, UPPER, build_dataset, smooth_field  # noqa: E402
from records import Headline, machine, write_record  # noqa: E402

from urbannav_cli.common.config import load_config  # noqa: E402
from urbannav_cli.flow import FlowField  # noqa: E402
from urbannav_cli.flow.blockflow import BlockFlow  # noqa: E402
from urbannav_cli.flow.dense import from_function  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def best_rate(fn, n, repeat=3):
    fn()
    best = min(_timed(fn) for _ in range(repeat))
    return n / best, best


def _timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def trajectories(rng, n_paths, n_steps, ds=0.004):
    """Smooth random-walk paths (n_steps, n_paths, 3) like UAVs at ~1 h/U_inf sampled every RK4 stage."""
    pos = rng.uniform(LOWER + 0.5, UPPER - 0.5, (n_paths, 3))
    heading = rng.normal(size=(n_paths, 3))
    out = np.empty((n_steps, n_paths, 3))
    for s in range(n_steps):
        heading += 0.1 * rng.normal(size=heading.shape)
        heading /= np.linalg.norm(heading, axis=1, keepdims=True)
        pos = np.clip(pos + ds * heading, LOWER, UPPER)
        out[s] = pos
    return out


def section_memory(cfg, tmp: Path, n_snap: int):
    from scipy.interpolate import RegularGridInterpolator

    rng = np.random.default_rng(0)
    index = build_dataset(tmp / "default", cfg, shape=(113, 49, 33), n_snap=n_snap, func=smooth_field)
    ff = FlowField.open(index, "all", cfg=cfg, pool_mb=4096, cache=False)
    dense = ff.dense()
    n = 2_000_000
    pts = rng.uniform(LOWER, UPPER, (n, 3))
    ts = rng.uniform(0.0, (n_snap - 1) * 0.0875, n)
    t_cold = _timed(lambda: ff.velocity(pts, ts))  # fills the pool from disk
    r_ff, _ = best_rate(lambda: ff.velocity(pts, ts), n)
    r_dense, _ = best_rate(lambda: dense.velocity(pts, ts), n)
    # the env's block source (one owning block per query, serial, as inside the env's step kernel)
    blocks = BlockFlow(FlowField.open(index, "all", cfg=cfg, pool_mb=4096, cache=False), 0.0)
    m_blk = 200_000
    t_blk_cold = _timed(lambda: blocks.velocity(pts[:m_blk], ts[:m_blk]))
    r_blk, _ = best_rate(lambda: blocks.velocity(pts[:m_blk], ts[:m_blk]), m_blk)
    r_dense_serial, _ = best_rate(lambda: dense.velocity(pts[:m_blk // 100], ts[:m_blk // 100]), m_blk // 100)
    # scipy on the same space-time grid and the same points (a subset: it is slow), linear in x, y, z, t
    lay = ff.index.layout
    axes4 = [lay.origin[a] + lay.spacing[a] * np.arange(lay.shape[a]) for a in range(3)] + [ff.times]
    values = np.ascontiguousarray(np.moveaxis(dense.data, 0, 3))  # (nx, ny, nz, T, 3)
    t_lin_build = time.perf_counter()
    rgi4 = RegularGridInterpolator(axes4, values, method="linear")
    t_lin_build = time.perf_counter() - t_lin_build
    m4 = 200_000
    q4 = np.column_stack([pts[:m4], ts[:m4]])
    r_lin4, _ = best_rate(lambda: rgi4(q4), m4, repeat=2)
    print(f"[1] space-time, 113x49x33 x {n_snap} snapshots, {n} random points, {numba.get_num_threads()} numba threads:")
    print(f"    FlowField (blocks, pool warm) {r_ff / 1e6:6.2f} M q/s   DenseFlow {r_dense / 1e6:6.2f} M q/s   "
          f"target 4 M q/s: FlowField x{r_ff / 4e6:.2f}, DenseFlow x{r_dense / 4e6:.2f}")
    print(f"    cold first call (loads all {ff.pool.loads} blocks from disk): {t_cold:.2f} s")
    print(f"    env block source (BlockFlow, 1 thread, warm pool) {r_blk / 1e6:6.2f} M q/s beside DenseFlow on 1 "
          f"thread (batch under PARALLEL_MIN) {r_dense_serial / 1e6:6.2f} M q/s: x{r_blk / r_dense_serial:.2f}; "
          f"its cold first call {t_blk_cold:.2f} s, hit rate {blocks.stats()['flow_hit_rate']:.3f}")
    print(f"    scipy RGI linear 4-D (x,y,z,t) on the same grid/points: {r_lin4 / 1e6:.3f} M q/s (build "
          f"{t_lin_build:.2f} s) → FlowField x{r_ff / r_lin4:.1f}, DenseFlow x{r_dense / r_lin4:.1f} "
          f"(and ours is cubic)")

    N = 64
    flow = from_function(smooth_field, [0, 0, 0], [1, 1, 1], (N, N, N), [0.0])
    axes = [np.linspace(0, 1, N)] * 3
    grid = flow.data[0]
    m = 100_000
    q = rng.uniform(0, 1, (m, 3))
    t_build = time.perf_counter()
    rgi_cubic = RegularGridInterpolator(axes, grid, method="cubic")
    t_build = time.perf_counter() - t_build
    t_query = _timed(lambda: rgi_cubic(q[:20000])) * m / 20000
    r_cubic = m / t_query
    rgi_lin = RegularGridInterpolator(axes, grid, method="linear")
    r_lin, _ = best_rate(lambda: rgi_lin(q), m)
    r_ours, t_ours = best_rate(lambda: flow.velocity(q, 0.0), m)
    print(f"[1] spatial only, 64^3, {m} random points: ours (tricubic) {r_ours / 1e6:.2f} M q/s;")
    print(f"    scipy cubic: build {t_build:.2f} s + query {t_query:.2f} s ({r_cubic / 1e6:.3f} M q/s) → ours is "
          f"x{(t_build + t_query) / t_ours:.0f} faster incl. build, x{t_query / t_ours:.0f} query only (target x10)")
    print(f"    scipy linear {r_lin / 1e6:.2f} M q/s → ours (cubic) x{r_ours / r_lin:.1f}")
    figures = {
        "space_time": {"points": n, "numba_threads": numba.get_num_threads(), "flowfield_q_s": r_ff, "dense_q_s": r_dense,
                       "flowfield_over_4m": r_ff / 4e6, "dense_over_4m": r_dense / 4e6, "cold_first_call_s": t_cold,
                       "cold_block_loads": int(ff.pool.loads), "blockflow_q_s": r_blk, "dense_serial_q_s": r_dense_serial,
                       "ratio_blockflow_dense_serial": r_blk / r_dense_serial, "blockflow_cold_s": t_blk_cold,
                       "blockflow_hit_rate": float(blocks.stats()["flow_hit_rate"]), "scipy_linear_4d_q_s": r_lin4,
                       "scipy_linear_4d_build_s": t_lin_build, "ratio_flowfield_scipy": r_ff / r_lin4,
                       "ratio_dense_scipy": r_dense / r_lin4},
        "spatial_64": {"points": m, "ours_q_s": r_ours, "ours_s": t_ours, "scipy_cubic_build_s": t_build,
                       "scipy_cubic_query_s": t_query, "scipy_cubic_q_s": r_cubic,
                       "ratio_incl_build": (t_build + t_query) / t_ours, "ratio_query": t_query / t_ours,
                       "scipy_linear_q_s": r_lin, "ratio_ours_scipy_linear": r_ours / r_lin}}
    return ff, index, figures


def section_scalar_and_streams(cfg, index, n_snap):
    rng = np.random.default_rng(1)
    ff = FlowField.open(index, "all", cfg=cfg, pool_mb=4096, cache=False)
    ffc = FlowField.open(index, "all", cfg=cfg, pool_mb=4096)
    pts = rng.uniform(LOWER, UPPER, (20000, 3))
    ts = rng.uniform(0.0, (n_snap - 1) * 0.0875, 20000)
    ff.velocity(pts, ts)
    ffc.velocity(pts, ts)
    m = 20000
    va = ff.velocity_at

    def scalar():
        for p in range(m):
            va(pts[p, 0], pts[p, 1], pts[p, 2], ts[p])
    _, t = best_rate(scalar, m)
    print(f"[2] scalar velocity_at: {t / m * 1e6:.2f} µs/query (target ≤ 5 µs; paper-style Python path ~250 µs "
          f"→ x{250 / (t / m * 1e6):.0f})")

    n_paths, n_steps = 64, 2000
    figures = {"scalar_us_per_query": t / m * 1e6, "streams": {"paths": n_paths, "stages": n_steps}}
    paths = trajectories(rng, n_paths, n_steps)
    times = (np.arange(n_steps) * 0.0875 / 40 / 4)[:, None].repeat(n_paths, 1) + rng.uniform(0, 0.3, n_paths)
    flat_p, flat_t = paths.reshape(-1, 3), times.reshape(-1)
    rnd_p = rng.uniform(LOWER, UPPER, flat_p.shape)
    def stream(field, P, T):
        for s in range(n_steps):
            field.velocity(P[s * n_paths:(s + 1) * n_paths], T[s * n_paths:(s + 1) * n_paths])
    for name, field in (("no cache", ff), ("cache", ffc)):
        r_traj, _ = best_rate(lambda: stream(field, flat_p, flat_t), len(flat_t), repeat=1)
        r_rand, _ = best_rate(lambda: stream(field, rnd_p, flat_t), len(flat_t), repeat=1)
        print(f"[3] {n_paths} paths x {n_steps} stages, batches of {n_paths} ({name}): trajectories "
              f"{r_traj / 1e6:.2f} M q/s, random {r_rand / 1e6:.2f} M q/s (x{r_traj / r_rand:.2f})"
              + (f", cache hit rate {field.cache_hit_rate:.2f}" if field is ffc else ""))
        figures["streams"][name.replace(" ", "_")] = {
            "trajectories_q_s": r_traj, "random_q_s": r_rand, "ratio": r_traj / r_rand,
            **({"cache_hit_rate": float(field.cache_hit_rate)} if field is ffc else {})}
    return figures


def section_paper(n_snap: int, pool_mb: float):
    cfg = load_config(REPO / "config" / "paper.yaml", overrides={"snapshots": {"count": n_snap, "train": [0, n_snap - 1],
                                                                                "test": [n_snap - 1, n_snap]}})
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        index = build_dataset(Path(tmp), cfg, shape=(250, 250, 250), n_snap=n_snap, func=smooth_field)
        build_s = time.perf_counter() - t
        for f in Path(tmp, "grid").glob("*.h5"):
            f.unlink()
        disk = sum(f.stat().st_size for f in Path(tmp, "blocks").glob("*.h5"))
        ff = FlowField.open(index, "all", cfg=cfg, pool_mb=pool_mb, cache=False)
        rng = np.random.default_rng(2)
        n_paths, n_steps = 256, 400
        paths = trajectories(rng, n_paths, n_steps, ds=0.01)
        times = np.linspace(0, (n_snap - 1) * 0.0875, n_steps)[:, None].repeat(n_paths, 1)
        t = time.perf_counter()
        for s in range(n_steps):
            ff.velocity(paths[s], times[s])
        cold = time.perf_counter() - t
        t = time.perf_counter()
        for s in range(n_steps):
            ff.velocity(paths[s], times[s])
        warm = time.perf_counter() - t
        n = n_paths * n_steps
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
        print(f"[4] paper-sized: 250^3 x {n_snap} snapshots, {disk / 1e9:.2f} GB of blocks on disk (built in "
              f"{build_s:.0f} s), pool {pool_mb:.0f} MB ({ff.pool.n_slots} blocks): {n_paths} trajectories x {n_steps}"
              f" steps: cold {n / cold / 1e6:.3f} M q/s ({ff.pool.loads} block loads), warm {n / warm / 1e6:.2f} M q/s;"
              f" peak RSS {rss:.2f} GB (target ≤ 4 GB)")
        return {"snapshots": n_snap, "disk_gb": disk / 1e9, "disk_gib": disk / 2 ** 30, "build_s": build_s, "pool_mb": pool_mb,
                "pool_blocks": int(ff.pool.n_slots), "paths": n_paths, "steps": n_steps, "cold_q_s": n / cold,
                "cold_block_loads": int(ff.pool.loads), "warm_q_s": n / warm, "peak_rss_gib": rss}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--snapshots", type=int, default=40)
    ap.add_argument("--paper-snapshots", type=int, default=4)
    ap.add_argument("--pool-mb", type=float, default=1024)
    ap.add_argument("--skip-paper", action="store_true")
    ap.add_argument("--paper-only", action="store_true")
    ap.add_argument("--paper-json", default=None, help=argparse.SUPPRESS)  # --paper-only's figures for the parent
    ap.add_argument("--record", default=None, help="record path (default: a new file in results/benchmarks/bench_flow/)")
    args = ap.parse_args()
    started = machine()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (timings are noisy when loaded)")
    if args.paper_only:
        paper = section_paper(args.paper_snapshots, args.pool_mb)
        if args.paper_json:  # a child of the full run: the parent writes the record
            Path(args.paper_json).write_text(json.dumps(paper))
            return
        headline = [Headline.compare(
            f"paper-sized block pool, peak RSS (250^3 x {paper['snapshots']} snapshots, pool {paper['pool_mb']:.0f} MB, "
            f"{paper['paths']} trajectories x {paper['steps']} steps)", paper["peak_rss_gib"], "GiB",
            "the dataset's blocks on disk, same run", paper["disk_gib"], higher_is_better=False)]
        path = write_record("bench_flow", vars(args), {"paper": paper}, started, args.record, headline)
        print(f"record: {path}")
        return
    cfg = load_config(REPO / "config" / "config.yaml",
                      overrides={"snapshots": {"count": args.snapshots, "train": [0, args.snapshots - 4],
                                               "test": [args.snapshots - 4, args.snapshots]}})
    with tempfile.TemporaryDirectory() as tmp:
        _, index, results = section_memory(cfg, Path(tmp), args.snapshots)
        results.update(section_scalar_and_streams(cfg, index, args.snapshots))
        if not args.skip_paper:  # own process, so its peak RSS is its own
            paper_json = Path(tmp) / "paper.json"
            subprocess.run([sys.executable, __file__, "--paper-only", "--paper-snapshots", str(args.paper_snapshots),
                            "--pool-mb", str(args.pool_mb), "--paper-json", str(paper_json)], check=True)
            results["paper"] = json.loads(paper_json.read_text())
    st, sp, cached = results["space_time"], results["spatial_64"], results["streams"]["cache"]
    grid = f"113x49x33 x {args.snapshots} snapshots, {st['points']} random points, {st['numba_threads']} numba threads"
    headline = [
        Headline.compare(f"FlowField space-time queries, tricubic, pool warm ({grid})", st["flowfield_q_s"] / 1e6, "M q/s",
                         "scipy RegularGridInterpolator linear 4-D (x, y, z, t) on the same grid and points, same run",
                         st["scipy_linear_4d_q_s"] / 1e6),
        Headline.compare("env block source BlockFlow, 1 thread, warm pool (113x49x33 grid, 200000 random points)",
                         st["blockflow_q_s"] / 1e6, "M q/s", "DenseFlow on 1 thread, same run", st["dense_serial_q_s"] / 1e6),
        Headline.compare(f"tricubic spatial queries, 64^3 grid, {sp['points']} random points, our DenseFlow",
                         sp["ours_s"], "s", "scipy RegularGridInterpolator cubic, its build included, same run",
                         sp["scipy_cubic_build_s"] + sp["scipy_cubic_query_s"], higher_is_better=False),
        Headline.compare(f"FlowField with its cache on trajectory-like streams ({results['streams']['paths']} paths x "
                         f"{results['streams']['stages']} stages, batches of {results['streams']['paths']})",
                         cached["trajectories_q_s"] / 1e6, "M q/s", "the same queries at random points, same run",
                         cached["random_q_s"] / 1e6)]
    path = write_record("bench_flow", vars(args), results, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
