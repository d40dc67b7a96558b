"""LBM speed against the machine's memory bandwidth, measured in the same run (prints, asserts nothing).

For the calm lattice (h/16, 112x48x32) and the default DRAM-sized one (h/32, 224x96x64) it prints,
for the in-place AA scheme (``solver.LBMRun``, one population array) and the previous two-array
pull scheme (``tests/lbm_reference.PullLBMRun``) timed alternately in the same run so both see the same load:
the MLUPS of a full step (inlet + boundary slot copies + kernel), the AA kernel alone, the AA full
step on 1 thread and with the WALE subgrid model (and the share of its velocity + gradient pass),
and the ratio to the bandwidth bound  copy_bandwidth / (19 * 4 B * 2)  (each update reads and
writes 19 float32; the pull scheme also pays the write-allocate of its second array).

With ``--fastmath-cost`` it also times the AA kernel pair compiled with the reassociating fastmath
flags the kernels used before they were made deterministic, alternating with the exact build in the
same run, and prints the speed ratio (the cost of determinism).

Writes the record ``results/benchmarks/bench_lbm/`` (``benchmarks/records.py``), its headline per
lattice the AA full step against the pull scheme and against the bandwidth bound.

    .venv/bin/python benchmarks/bench_lbm.py [--steps 30] [--cells-per-h 16 32] [--fastmath-cost] [--record PATH]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the pull reference: test-only code
from lbm_reference import PullLBMRun  # noqa: E402
from records import Headline, machine, write_record  # noqa: E402

from urbannav_cli.common.config import load_config  # noqa: E402
from urbannav_cli.simulate import lattice as lbm  # noqa: E402
from urbannav_cli.simulate.inflow import make_inflow  # noqa: E402
from urbannav_cli.simulate.solver import LBMRun, lattice_spec  # noqa: E402

BYTES_PER_UPDATE = lbm.Q * 4 * 2


def copy_bandwidth(nbytes: int, repeats: int = 15) -> float:
    """Best-of ``repeats`` numpy copy bandwidth in B/s (read + write counted; single-threaded copy)."""
    src = np.ones(nbytes // 4, np.float32)
    dst = np.empty_like(src)
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - t)
    return 2 * nbytes / best


def best_time(fn, steps: int, repeats: int = 3) -> float:
    """Least seconds per step of ``fn(2)`` over ``repeats · steps / 2`` calls. On a shared machine a
    2-thread step often waits for a core; the least time of short calls is the one that was not
    descheduled (a mean over many steps measures the load more than the kernel)."""
    best = np.inf
    for _ in range(repeats * max(1, steps // 2)):
        t = time.perf_counter()
        fn(2)
        best = min(best, (time.perf_counter() - t) / 2)
    return best


def alternate(fns: dict, steps: int, rounds: int = 3) -> dict:
    """Best seconds per step of each ``fns[name](steps)``, timed in turn ``rounds`` times."""
    best = dict.fromkeys(fns, np.inf)
    for _ in range(rounds):
        for name, fn in fns.items():
            best[name] = min(best[name], best_time(fn, steps, repeats=1))
    return best


def kernel_only(run: LBMRun, kernels=None):
    """``fn(steps)``: the AA kernels alone (no inlet, no slot copies), odd and even in turn."""
    nz = run.spec.shape[2]
    odd_k, even_k = kernels or (lbm._aa_odd_kernel, lbm._aa_even_kernel)
    stride = np.uint64(run.nu_t_stride)

    def fn(steps):
        for s in range(steps):
            if s % 2 == 0:
                odd_k(*run._views, run.nyp, run.pplane, nz, *run.runs, run.tau0, run.smag2, run.nu_t, stride)
            else:
                even_k(*run._views, run.pplane, nz, *run.runs, run.tau0, run.smag2, run.nu_t, stride)
    return fn


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=30,
                        help="steps per timing round, timed as 2-step calls (AA steps come in pairs)")
    parser.add_argument("--cells-per-h", type=int, nargs="+", default=[16, 32], help="lattices to time")
    parser.add_argument("--fastmath-cost", action="store_true",
                        help="also time the AA kernels built with the old fastmath flags")
    parser.add_argument("--record", default=None, help="record path (default: a new file in results/benchmarks/bench_lbm/)")
    args = parser.parse_args()
    started = machine()
    steps = args.steps + args.steps % 2
    results: dict = {"numba_threads": numba.get_num_threads(), "lattices": {}}
    headline = []
    print(f"numba threads {numba.get_num_threads()}, load average at start {os.getloadavg()[0]:.2f}")
    for cells_per_h in args.cells_per_h:
        # 0.25 h elements at every resolution (the building faces lie on element faces)
        lattice = {"cells_per_h": cells_per_h, "element_cells": max(1, cells_per_h // 4)}
        cfg = load_config(None, overrides={"simulate": lattice})
        spec = lattice_spec(cfg)
        nx, ny, nz = spec.shape
        aa = LBMRun(spec, make_inflow(cfg, spec))
        pull = PullLBMRun(spec, make_inflow(cfg, spec))
        aa.advance(2)    # compile
        pull.advance(2)
        bandwidth = copy_bandwidth(max(aa.f.nbytes, 1 << 28))
        bound = bandwidth / BYTES_PER_UPDATE / 1e6
        fns = {"aa": aa.advance, "pull": pull.advance, "kernel": kernel_only(aa)}
        if args.fastmath_cost:
            opts = dict(parallel=True, **lbm.NOALIAS, error_model="numpy", fastmath={"nsz", "arcp", "contract", "reassoc"})
            fns["fastmath"] = kernel_only(aa, (numba.njit(**opts)(lbm._aa_odd_kernel.py_func),
                                               numba.njit(**opts)(lbm._aa_even_kernel.py_func)))
            fns["fastmath"](2)   # compile
        t = alternate(fns, steps)
        pull = None      # free its two arrays
        wale_cfg = load_config(None, overrides={"simulate": {**lattice, "sgs_model": "wale"}})
        wale = LBMRun(lattice_spec(wale_cfg), make_inflow(wale_cfg, spec))
        wale.advance(2)  # compile
        t_wale = best_time(wale.advance, steps)
        t_wale_nu = best_time(lambda n: [wale.update_wale_viscosity() for _ in range(n)], steps)
        wale = None
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        t_aa_1 = best_time(aa.advance, steps)
        numba.set_num_threads(threads)
        mlups = {name: spec.ncell / sec / 1e6 for name, sec in t.items()}
        print(f"lattice {nx}x{ny}x{nz} (h/{cells_per_h}, AA array {aa.f.nbytes / 2**20:.0f} MiB): copy bandwidth "
              f"{bandwidth / 1e9:.1f} GB/s -> bound {bound:.0f} MLUPS at {BYTES_PER_UPDATE} B/update")
        print(f"  full step, two-array pull (before) {mlups['pull']:7.1f} MLUPS  ratio to bound {mlups['pull'] / bound:.2f}")
        print(f"  full step, in-place AA (now)       {mlups['aa']:7.1f} MLUPS  ratio to bound {mlups['aa'] / bound:.2f}"
              f"  AA/pull speed {t['pull'] / t['aa']:.2f}")
        print(f"  AA kernel alone                    {mlups['kernel']:7.1f} MLUPS  ratio to bound "
              f"{mlups['kernel'] / bound:.2f}  (inlet + slot copies share {1 - t['kernel'] / t['aa']:.0%}, "
              f"{aa.fixups[0][0].size} slot copies)")
        if args.fastmath_cost:
            print(f"  AA kernel, old fastmath flags      {mlups['fastmath']:7.1f} MLUPS: exact/fastmath speed "
                  f"{t['fastmath'] / t['kernel']:.2f}")
        print(f"  full step, AA, 1 thread            {spec.ncell / t_aa_1 / 1e6:7.1f} MLUPS")
        print(f"  full step, AA, WALE                {spec.ncell / t_wale / 1e6:7.1f} MLUPS (its macroscopic + "
              f"gradient pass {t_wale_nu * 1e3:.2f} ms = {t_wale_nu / t_wale:.0%} of the step; "
              f"WALE/Smagorinsky step time {t_wale / t['aa']:.2f})")
        steps_default = round(float(cfg["simulate"]["spinup"]) / spec.dt_step) + (int(cfg["snapshots"]["count"]) - 1) \
            * spec.steps_per_snapshot
        print(f"  -> {steps_default} steps for spin-up + {cfg['snapshots']['count']} snapshots: "
              f"{steps_default * t['aa']:.0f} s of solver time (AA), {steps_default * t['pull']:.0f} s (pull)")
        shape = f"{nx}x{ny}x{nz}"
        results["lattices"][f"h/{cells_per_h}"] = {
            "shape": [int(nx), int(ny), int(nz)], "cells": int(spec.ncell), "aa_array_mib": aa.f.nbytes / 2 ** 20,
            "copy_bandwidth_gb_s": bandwidth / 1e9, "bound_mlups": bound, "seconds_per_step": t, "mlups": mlups,
            "ratio_to_bound": {name: m / bound for name, m in mlups.items()}, "aa_over_pull_speed": t["pull"] / t["aa"],
            "inlet_slot_share": 1 - t["kernel"] / t["aa"], "slot_copies": int(aa.fixups[0][0].size),
            "aa_1_thread_mlups": spec.ncell / t_aa_1 / 1e6, "wale_mlups": spec.ncell / t_wale / 1e6,
            "wale_viscosity_pass_ms": t_wale_nu * 1e3, "wale_viscosity_share": t_wale_nu / t_wale,
            "wale_over_smagorinsky_time": t_wale / t["aa"], "steps_default": int(steps_default),
            "solver_s_aa": steps_default * t["aa"], "solver_s_pull": steps_default * t["pull"]}
        if args.fastmath_cost:
            results["lattices"][f"h/{cells_per_h}"]["exact_over_fastmath_speed"] = t["fastmath"] / t["kernel"]
        what = f"h/{cells_per_h}, {numba.get_num_threads()} numba threads"
        headline.append(Headline.compare(f"LBM full step on {shape}, in-place AA against the two-array pull scheme ({what})",
                                         mlups["aa"], "MLUPS", "two-array pull scheme, same run", mlups["pull"]))
        headline.append(Headline.compare(f"LBM full step on {shape}, in-place AA against the memory bandwidth bound ({what}; "
                                         f"bound: copy bandwidth / {BYTES_PER_UPDATE} B per update)", mlups["aa"], "MLUPS",
                                         "numpy copy bandwidth bound, same run", bound))
        if args.fastmath_cost:
            headline.append(Headline.compare(f"LBM AA kernel on {shape}, exact build against the old fastmath flags ({what})",
                                             mlups["kernel"], "MLUPS", "fastmath build, same run", mlups["fastmath"]))
        aa = None
    path = write_record("bench_lbm", vars(args), results, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
