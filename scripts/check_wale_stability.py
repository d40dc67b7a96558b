"""Stability of the WALE subgrid model on a short default-like run (issue 11).

Runs the default profile's lattice (``config/config.yaml``: h/32, Re_h = 10⁴, the SEM inflow, both
buildings) with ``simulate.sgs_model = wale`` from the solver's initial state for ``--steps`` lattice
steps and prints, every ``--every`` steps, the peak speed |u|/U∞, where it is, and the largest
ν_t/ν (WALE's eddy viscosity over the molecular one). Stops with the solver's blow-up message if
the run blows up. ``--span`` narrows the periodic span (h) to make the check cheaper.

    python scripts/check_wale_stability.py [--steps 2000] [--span 2.0] [--sgs-model wale] [--cells-per-h 16 --re 5000]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from urbannav_cli.common.config import load_config
from urbannav_cli.simulate.inflow import make_inflow
from urbannav_cli.simulate.solver import BlowUpError, LBMRun, lattice_spec

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(ROOT / "config" / "config.yaml"))
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--span", type=float, default=None, help="periodic span (h); default: the profile's")
    ap.add_argument("--sgs-model", default="wale", choices=["smagorinsky", "wale"])
    ap.add_argument("--inflow-model", default=None, choices=["sem", "fourier"])
    ap.add_argument("--cells-per-h", type=int, default=None, help="default: the profile's (elements of 0.25 h)")
    ap.add_argument("--re", type=float, default=None, help="Re_h; default: the profile's")
    args = ap.parse_args()
    over = {"simulate": {"sgs_model": args.sgs_model}}
    if args.cells_per_h:
        over["simulate"].update(cells_per_h=args.cells_per_h, element_cells=max(1, args.cells_per_h // 4))
    if args.re:
        over["simulate"]["re_h"] = args.re
    if args.inflow_model:
        over["simulate"]["inflow_model"] = args.inflow_model
    if args.span is not None:
        over["domain"] = {"z": [-0.5 * args.span, 0.5 * args.span]}
    cfg = load_config(args.config, overrides=over)
    spec = lattice_spec(cfg)
    run = LBMRun(spec, make_inflow(cfg, spec))
    nu0 = (spec.tau0 - 0.5) / 3.0
    print(f"lattice {spec.shape} (h/{spec.cells_per_h}), Re_h = {spec.re_h:g}, sgs_model = {spec.sgs_model}, "
          f"inflow {cfg['simulate']['inflow_model']}, u_lattice = {spec.u_lattice:.4f}, tau0 - 1/2 = {spec.tau0 - 0.5:.3g}")
    t0 = time.perf_counter()
    try:
        while run.step_count < args.steps:
            run.advance(min(args.every, args.steps - run.step_count))
            run.update_macroscopic()
            run.check()
            speed = np.linalg.norm(run.u, axis=1) / spec.u_lattice
            worst = int(np.argmax(speed))
            nut = f", max nu_t/nu = {run.nu_t.max() / nu0:.3g}" if run.wale else ""
            print(f"step {run.step_count} (t = {run.t:.2f} h/U): max |u| = {speed[worst]:.3f} U at "
                  f"{spec.cell_location(worst)}{nut}; {time.perf_counter() - t0:.0f} s", flush=True)
    except BlowUpError as exc:
        print(f"BLOW-UP: {exc}")
        raise SystemExit(1) from None
    print(f"stable for {run.step_count} steps ({run.t:.2f} h/U∞)")


if __name__ == "__main__":
    main()
