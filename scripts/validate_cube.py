"""Validation: a surface-mounted cube in a channel (Martinuzzi & Tropea 1993) with the urbannav LBM.

The experiment (ERCOFTAC/IAHR workshop case 6.3; data in ``scripts/data/martinuzzi_tropea_1993.csv``):
a cube of height H in a fully developed channel of height 2H, Re = U_b H/ν = 4·10⁴ on the bulk
velocity. Its mean reattachment length behind the cube on the centre plane is X_R = 1.61 H from the
rear face (Martinuzzi & Tropea 1993; Hussein & Martinuzzi 1996), and the workshop gives profiles of
U and <u'u'> at x/H = -3 (approach flow), 1.5, 2.0 and 2.5 (front face at x = 0, rear face at x = H).

The LBM run uses the solver of ``urbannav simulate`` as it is (``simulate`` keys from the default
profile, ``sgs_model`` from ``--sgs-model``) on the published setup: a box x ∈ [-4, 8] H,
y ∈ [0, 2.25] H, z ∈ [-2.5, 2.5] H at ``--cells-per-h`` (16) with a solid slab over y ∈ [2, 2.25] H
as the channel's no-slip upper wall; Re on U_max = the experiment's U_b H/ν over its measured
U_b/U_max (4.5·10⁴); the synthetic-eddy inflow (:class:`ChannelInflow`) on the measured x/H = -3
profile of U and σ_u over the whole channel height with smooth-channel ratios for σ_v, σ_w and an
antisymmetric u'v'; periodic span (5 H: the experiment's channel is wider). Velocities are scaled
by the approach flow's maximum U_max (21.7 m/s measured; U∞ = 1 in the LBM).

Prints X_R and the profile errors, and writes ``docs/img/simulate_validation_cube.png``.

    python scripts/validate_cube.py [--sgs-model wale] [--spinup 10] [--average 30] [--save s.npz | --load s.npz]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from urbannav_cli.common.config import load_config
from urbannav_cli.simulate.inflow import SyntheticEddyInflow
from urbannav_cli.simulate.solver import LBMRun, lattice_spec

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "scripts" / "data" / "martinuzzi_tropea_1993.csv"
IMG = ROOT / "docs" / "img"
H_MM = 25.0
X_R_PUBLISHED = 1.61          # H, rear face to mean reattachment on the centre plane
STATIONS = (-3.0, 1.5, 2.0, 2.5)


WALL_TOP = 2.0                # H: the channel's upper wall (a solid slab from here to the domain top)
RE_BULK = 4.0e4               # U_b H / ν of the experiment (workshop case 6.3)
STRESS_RATIOS = (2.0, 1.0, 1.3)   # (σ_u, σ_v, σ_w)/u_τ in a smooth channel (Pope 2000 §7.3): σ_v/σ_u, σ_w/σ_u
RHO_UV_WALL = -0.5            # correlation -<u'v'>/(σ_u σ_v) near the wall (= -1/(2.0·1.0)), linear to 0 at y = H


def case_config(cells_per_h: int, re: float, smagorinsky: float | None = None, sgs_model: str | None = None) -> dict:
    """The default profile with the cube channel's domain (a solid slab above ``WALL_TOP`` is the
    channel's upper no-slip wall) and resolution; the inflow is :class:`ChannelInflow` (built in
    :func:`main`), so the ``inflow_*`` keys are not used."""
    sim = {"cells_per_h": cells_per_h, "re_h": re, "element_cells": max(1, cells_per_h // 4),   # 0.25 H elements
           "inflow_model": "sem"}
    if smagorinsky is not None:
        sim["smagorinsky"] = smagorinsky
    if sgs_model is not None:
        sim["sgs_model"] = sgs_model
    return load_config(None, overrides={
        "domain": {"x": [-4.0, 8.0], "y": [0.0, WALL_TOP + 0.25], "z": [-2.5, 2.5],
                   "buildings": [[[0.0, 1.0], [0.0, 1.0], [-0.5, 0.5]],
                                 [[-4.0, 8.0], [WALL_TOP, WALL_TOP + 0.25], [-2.5, 2.5]]]},
        "simulate": sim,
    })


class ChannelInflow(SyntheticEddyInflow):
    """Synthetic eddies (the simulate solver's :class:`SyntheticEddyInflow`, same eddies and
    hashing) on the measured approach flow of the channel: mean U(y) and σ_u(y) interpolated from
    the workshop profile at x/H = -3 over the whole channel height (0 at both walls), σ_v and σ_w
    from the smooth-channel ratios ``STRESS_RATIOS`` and a u'v' correlation going linearly from
    ``RHO_UV_WALL`` at the ground through 0 at the centre line (y = H) to −``RHO_UV_WALL`` at the upper
    wall (the sign of −dU/dy). Zero above ``WALL_TOP`` (inside the slab). ``y``, ``z``: inlet nodes (H)."""

    def __init__(self, y, z, *, y_meas, u_meas, urms_meas, length_scale, span, seed):
        r_u, r_v, r_w = STRESS_RATIOS
        super().__init__(y, z, ti=0.1, ti_height=0.5, z0=1e-3, delta=1.0, length_scale=length_scale,
                         span=span, stress_ratios=STRESS_RATIOS, seed=seed, y_top=WALL_TOP)
        yy = np.concatenate([[0.0], y_meas, [WALL_TOP]])
        y = np.asarray(y, float)
        mean = np.interp(y, yy, np.concatenate([[0.0], u_meas, [0.0]]), right=0.0)
        sigma_u = np.interp(y, yy, np.concatenate([[0.0], urms_meas, [0.0]]), right=0.0)
        rho = RHO_UV_WALL * (1.0 - np.clip(y, 0.0, WALL_TOP) / (0.5 * WALL_TOP))
        s_v, s_w = r_v / r_u, r_w / r_u
        self.mean = mean
        self._mean32 = mean.astype(np.float32)
        self.cholesky = np.stack([sigma_u, rho * s_v * sigma_u, s_v * np.sqrt(1.0 - rho ** 2) * sigma_u,
                                  s_w * sigma_u], axis=1).astype(np.float32)
        self.target_stress = np.stack([sigma_u ** 2, (s_v * sigma_u) ** 2, (s_w * sigma_u) ** 2,
                                       rho * s_v * sigma_u ** 2], axis=1)
        self.u_convect = float(mean[y < WALL_TOP].mean())


def channel_inflow(spec, exp: dict, seed: int = 0, length_scale: float = 0.3) -> ChannelInflow:
    """:class:`ChannelInflow` on the inlet nodes of ``spec`` from the x/H = -3 profile of ``exp``."""
    ye, ue, re_ = exp[-3.0]
    ok = np.isfinite(ue) & np.isfinite(re_)
    return ChannelInflow(spec.node_coords(1), spec.node_coords(2), y_meas=ye[ok], u_meas=ue[ok], urms_meas=re_[ok],
                         length_scale=length_scale, span=float(spec.shape[2] * spec.dx), seed=seed)


def bulk_ratio(exp: dict) -> float:
    """U_b / U_max of the measured approach flow (trapezoid over the channel, 0 at both walls)."""
    ye, ue, _ = exp[-3.0]
    ok = np.isfinite(ue)
    yy = np.concatenate([[0.0], ye[ok], [WALL_TOP]])
    uu = np.concatenate([[0.0], ue[ok], [0.0]])
    return float(np.sum(0.5 * (uu[1:] + uu[:-1]) * np.diff(yy)) / WALL_TOP)


def reattachment_length(x: np.ndarray, near: np.ndarray, gap: float = 0.25) -> float:
    """X_R (H, from the rear face at x = 1) from the mean u of the first fluid row: the downstream
    end (linear zero crossing) of the longest run of reversed flow that starts within 1 H of the
    rear face (the main bubble, not a lee-corner vortex or outlet noise). The first row's mean is
    noisy near u = 0, so runs separated by positive gaps shorter than ``gap`` (H) count as one."""
    runs, start = [], None
    for i in range(len(x)):
        if x[i] > 1.0 and near[i] < 0 and start is None:
            start = i
        if start is not None and (near[i] >= 0 or i == len(x) - 1):
            runs.append([start, i])
            start = None
    merged = []
    for r in runs:
        if merged and x[r[0]] - x[merged[-1][1]] < gap:
            merged[-1][1] = r[1]
        else:
            merged.append(r)
    merged = [r for r in merged if x[r[0]] < 2.0 and near[r[1]] >= 0]
    if not merged:
        return float("nan")
    _, b = max(merged, key=lambda r: r[1] - r[0])
    xr = x[b - 1] + (x[b] - x[b - 1]) * (-near[b - 1]) / (near[b] - near[b - 1])
    return float(xr - 1.0)


def load_experiment() -> dict:
    """{station: (y/H, U/U_max, u_rms/U_max)} from the workshop data."""
    lines = [ln for ln in DATA.read_text().splitlines() if ln and not ln.startswith("#")][1:]   # after the header
    raw = np.array([[float(v) for v in ln.split(",")] for ln in lines])                       # x/H, y mm, U, uu
    u_max = raw[raw[:, 0] == -3.0, 2].max()
    out = {}
    for x in STATIONS:
        row = raw[raw[:, 0] == x]
        out[x] = (row[:, 1] / H_MM, row[:, 2] / u_max, np.sqrt(row[:, 3]) / u_max)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells-per-h", type=int, default=16)
    ap.add_argument("--re", type=float, default=None,
                    help="U_max H / nu (default: the experiment's U_b H / nu = 4e4 over its measured U_b / U_max)")
    ap.add_argument("--spinup", type=float, default=10.0, help="H/U before averaging")
    ap.add_argument("--average", type=float, default=30.0, help="H/U averaged")
    ap.add_argument("--every", type=int, default=10, help="lattice steps between samples")
    ap.add_argument("--smagorinsky", type=float, default=None, help="Cs (default: the default profile's)")
    ap.add_argument("--sgs-model", default=None, choices=["smagorinsky", "wale"], help="default: the default profile's")
    ap.add_argument("--save", default=None, help="write the centre-plane statistics (npz) here")
    ap.add_argument("--load", default=None, help="plot statistics saved by --save instead of running")
    ap.add_argument("--tag", default="", help="picture name suffix")
    args = ap.parse_args()
    exp = load_experiment()
    if args.re is None:
        args.re = RE_BULK / bulk_ratio(exp)
    cfg = case_config(args.cells_per_h, args.re, args.smagorinsky, args.sgs_model)
    cs = cfg["simulate"]["smagorinsky"]
    spec = lattice_spec(cfg)
    if args.load:
        with np.load(args.load, allow_pickle=False) as d:
            mean, rms, n, wall, steps = d["mean"], d["rms"], int(d["n"]), float(d["wall"]), int(d["steps"])
            cs = float(d["cs"])
            half_means = d["half_means"] if "half_means" in d else None  # absent in files saved before it
        report(args, spec, mean, rms, n, wall, steps, cs, half_means)
        return
    run = LBMRun(spec, channel_inflow(spec, exp, seed=int(cfg["simulate"]["seed"])))
    zc = spec.node_coords(2)
    k0 = np.flatnonzero(np.abs(zc) < 0.6 * spec.dx)      # the nodes at z = ±Δx/2 (z = 0 is a cell face): mirror pair
    if k0.size == 0:
        k0 = np.array([int(np.argmin(np.abs(zc)))])
    spin = round(args.spinup / spec.dt_step)
    total = spin + round(args.average / spec.dt_step)
    t0 = time.perf_counter()
    while run.step_count < spin:
        run.advance(min(100, spin - run.step_count))
        run.update_macroscopic()
        run.check()
    s1 = np.zeros((2, spec.shape[0], spec.shape[1]))         # centre plane (x, y) per half of the window: Σu
    s2 = np.zeros((spec.shape[0], spec.shape[1]))            # Σu² over the whole window
    counts = np.zeros(2, int)
    half = spin + (total - spin) // 2
    while run.step_count < total:
        run.advance(args.every)
        run.update_macroscopic()
        second = int(run.step_count > half)    # which half of the averaging window this sample is in
        for k in k0:
            u = run.velocity_field()[:, :, k, 0].astype(np.float64)
            s1[second] += u
            s2 += u * u
            counts[second] += 1
        if counts.sum() % 50 == 0:
            run.check()
    run.check()
    wall = time.perf_counter() - t0
    n = int(counts.sum())
    mean = s1.sum(axis=0) / n
    rms = np.sqrt(np.maximum(s2 / n - mean ** 2, 0.0))
    half_means = s1 / counts[:, None, None]
    if args.save:
        np.savez(args.save, mean=mean, rms=rms, n=n, wall=wall, steps=run.step_count, cs=cs, half_means=half_means)
    report(args, spec, mean, rms, n, wall, run.step_count, cs, half_means)


def report(args, spec, mean, rms, n, wall, steps, cs, half_means=None) -> None:
    """Print X_R and the profile differences; draw the comparison figure. ``half_means``: (2, nx, ny)
    centre-plane mean u over each half of the averaging window, whose two X_R show the sampling spread."""
    x, y = spec.node_coords(0), spec.node_coords(1)
    x_r = reattachment_length(x, mean[:, 0])
    exp = load_experiment()
    model = spec.sgs_model if spec.sgs_model == "wale" else f"smagorinsky Cs = {cs:g}"
    print(f"lattice {spec.shape} (H/{args.cells_per_h}), Re_H = U_max H/nu = {args.re:.4g}, SGS {model}, {n} samples over "
          f"{args.average:g} H/U after {args.spinup:g} H/U; {steps} steps in {wall:.0f} s")
    print(f"mean reattachment length X_R = {x_r:.3f} H (published {X_R_PUBLISHED} H): "
          f"error {100 * (x_r / X_R_PUBLISHED - 1):+.1f} %")
    if half_means is not None:
        halves = [reattachment_length(x, m[:, 0]) for m in half_means]
        print(f"X_R over each half of the averaging window ({args.average / 2:g} H/U each): "
              f"{halves[0]:.3f} H and {halves[1]:.3f} H (errors {100 * (halves[0] / X_R_PUBLISHED - 1):+.1f} % and "
              f"{100 * (halves[1] / X_R_PUBLISHED - 1):+.1f} %)")
    errors = {}
    for st in STATIONS:
        i = int(np.argmin(np.abs(x - st)))
        ye, ue, re_ = exp[st]
        lower = ye <= WALL_TOP                   # above, the experiment's top wall differs
        ye, ue, re_ = ye[lower], ue[lower], re_[lower]
        um = np.interp(ye, y, mean[i])
        ur = np.interp(ye, y, rms[i])
        errors[st] = (np.sqrt(np.mean((um - ue) ** 2)), np.sqrt(np.mean((ur - re_) ** 2)))
        print(f"x/H = {st:+.1f}, y <= {WALL_TOP} H: rms difference U {errors[st][0]:.3f} U_max, "
              f"u_rms {errors[st][1]:.3f} U_max "
              f"(max measured u_rms {re_.max():.3f}, LBM {ur.max():.3f})")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    IMG.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(13, 7.5))
    ax = fig.add_subplot(2, 1, 1)
    view = (x > -2) & (x < 6)
    im = ax.pcolormesh(x[view], y, mean[view].T, cmap="RdBu_r", norm=TwoSlopeNorm(0.0, -0.5, 1.2), shading="nearest")
    fluid = y < WALL_TOP                                      # below the upper wall's slab
    ax.contour(x[view], y[fluid], mean[view][:, fluid].T, levels=[0.0], colors="k", linewidths=0.8)
    ax.add_patch(plt.Rectangle((0, 0), 1, 1, color="0.5"))
    ax.add_patch(plt.Rectangle((-2, WALL_TOP), 8, 0.25, color="0.5"))
    ax.text(2.0, WALL_TOP + 0.07, "channel wall (no slip)", fontsize=8, ha="center")
    ax.set_ylim(0, WALL_TOP + 0.25)
    ax.axvline(1 + X_R_PUBLISHED, color="g", ls="--", lw=1.2, label=f"published reattachment (X_R = {X_R_PUBLISHED} H)")
    if np.isfinite(x_r):
        ax.axvline(1 + x_r, color="m", ls=":", lw=1.5, label=f"LBM reattachment (X_R = {x_r:.2f} H)")
    for st in STATIONS[1:]:
        ax.axvline(st, color="0.3", lw=0.5)
    ax.annotate("", xy=(-1.2, 1.75), xytext=(-1.9, 1.75), arrowprops={"arrowstyle": "->", "lw": 2})
    ax.text(-1.9, 1.82, "flow", fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlabel("x / H (front face at 0)")
    ax.set_ylabel("y / H")
    ax.set_title(f"LBM mean u / U_max, centre plane z = 0 (black: u = 0), Re_H = {args.re:.3g}, "
                 f"H/{args.cells_per_h}, {model}")
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(im, ax=ax, shrink=0.8, label="u / U_max")
    for c, st in enumerate(STATIONS):
        i = int(np.argmin(np.abs(x - st)))
        ye, ue, re_ = exp[st]
        a = fig.add_subplot(2, 8, 9 + 2 * c)
        a.plot(ue, ye, "ko", ms=3, label="experiment")
        a.plot(np.r_[0.0, mean[i][fluid], 0.0], np.r_[0.0, y[fluid], WALL_TOP], "r-", label="LBM (0 at the walls)")
        a.axvline(0, color="0.6", lw=0.5)
        a.set_title(f"U, x/H = {st:g}", fontsize=9)
        a.set_ylim(0, 2)
        a.set_xlabel("U / U_max")
        if c == 0:
            a.set_ylabel("y / H")
            a.legend(fontsize=7)
        b = fig.add_subplot(2, 8, 10 + 2 * c)
        b.plot(re_, ye, "ko", ms=3)
        b.plot(rms[i][fluid], y[fluid], "r-")
        b.set_title(f"u_rms, x/H = {st:g}", fontsize=9)
        b.set_ylim(0, 2)
        b.set_yticklabels([])
        b.set_xlabel("u_rms / U_max")
    fig.tight_layout()
    out = IMG / f"simulate_validation_cube{args.tag}.png"
    fig.savefig(out, dpi=110)
    print(f"picture: {out}")


if __name__ == "__main__":
    main()
