"""Physical targets of the embedded flow, measured from the written Nek5000 case (issue 11).

Reads every snapshot of ``<case>/urban.nek5000`` (as ``urbannav simulate`` wrote it: GLL points of
0.25 h elements whose faces lie on x, y, z multiples of 0.25 h, so the planes z = 0 and y = 0.5 h and
the stations below are GLL points of the case itself, no interpolation) and prints:

* streamwise turbulence intensity u_rms/U∞ at x = -0.5 h, y = 0.5 h and 1.0 h, z = 0 (and the
  local u_rms/ū);
* the peak u_rms in B1's roof shear layer (z = 0 plane, within 0.25 h above the roof, 1.0 <= y <= 1.25)
  and side shear layers (y = 0.5 h plane, within 0.25 h of a side face, 0.25 <= |z| <= 0.5), from B1's
  leading edge (x = -0.25) to its lee face (x = 0.25), and to 0.5 h behind it (x = 0.75);
* the mean reversed-flow extent behind B1 (y = 0.5 h, z = 0);
* probe spectra (Welch) of u' in the wake, at the probe point and averaged over the GLL points within
  ±0.125 h of it (less variance, same scales), with the fitted log-log slope over f h/U∞ ∈ [0.3, 2.5]
  (wavelengths U∞/f from 3.3 h down to 0.4 h, i.e. 13 cells of the h/32 lattice: the scales the LES
  resolves) and over [0.5, 4].

Pictures in docs/img/: ``simulate_urms_maps.png`` (u_rms, x–y at z = 0 and x–z at y = 0.5 h),
``simulate_u_maps.png`` (instantaneous and mean u, diverging colour map centred at u = 0),
``simulate_spectra.png`` (the point-averaged spectra and the compensated f^{5/3} E(f)). Axes in h,
flow from left to right (arrow).

    python scripts/validate_default_flow.py --case data/default/case/urban.nek5000 [--tag default]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from urbannav_cli.nek.reader import read_series

ROOT = Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"
BUILDINGS = [((-0.25, 0.25), (0.0, 1.0), (-0.25, 0.25)), ((1.25, 1.75), (0.0, 0.5), (-0.25, 0.25))]
PROBES = {"wake B1 (0.75, 0.5, 0)": (0.75, 0.5, 0.0), "B1 roof layer (0.5, 1.0, 0)": (0.5, 1.0, 0.0),
          "wake B2 (2.5, 0.5, 0)": (2.5, 0.5, 0.0), "far wake (4.0, 1.0, 0)": (4.0, 1.0, 0.0)}
TOL = 1e-4
CLUSTER_HALF = 0.125          # h: spectra are also averaged over the GLL points in a box of this half-size about each probe
# f h/U∞ bands of the fitted slopes: the LES-resolved scales (wavelengths 3.3 h to 0.4 h), a higher band,
# and the part where the compensated spectra of the default dataset are flat (read off that plot)
BANDS = ((0.3, 2.5), (0.5, 4.0), (0.35, 1.1))


class Plane:
    """The GLL points of the case lying on ``axis`` = ``value``, as a tensor grid of the other two
    axes (unique coordinates; NaN where no point, i.e. inside a building)."""

    def __init__(self, pts: np.ndarray, axis: int, value: float):
        self.mask = np.abs(pts[:, axis] - value) < TOL
        self.axes = [a for a in range(3) if a != axis]
        sub = pts[self.mask]
        self.coords = [np.unique(np.round(sub[:, a], 5)) for a in self.axes]
        self.idx = [np.searchsorted(c, np.round(sub[:, a], 5)) for c, a in zip(self.coords, self.axes)]
        self.sum = np.zeros(self.mask.sum())
        self.sq = np.zeros(self.mask.sum())
        self.last = None

    def add(self, u: np.ndarray) -> None:
        v = u[self.mask].astype(np.float64)
        self.sum += v
        self.sq += v * v
        self.last = v

    def grid(self, values: np.ndarray) -> np.ndarray:
        out = np.full((len(self.coords[0]), len(self.coords[1])), np.nan)
        out[self.idx[0], self.idx[1]] = values            # duplicates (shared faces) carry equal values
        return out


def nearest_point(pts: np.ndarray, where) -> int:
    d = np.linalg.norm(pts - np.asarray(where)[None, :], axis=1)
    i = int(np.argmin(d))
    if d[i] > 1e-3:
        raise SystemExit(f"no GLL point at {where} (nearest at distance {d[i]:.3g} h)")
    return i


def probe_cluster(pts: np.ndarray, where, half: float = CLUSTER_HALF) -> np.ndarray:
    """Indices of the GLL points within the box of half-size ``half`` (h) about ``where``."""
    return np.flatnonzero((np.abs(pts - np.asarray(where)[None, :]) <= half + TOL).all(axis=1))


def slope(f: np.ndarray, psd: np.ndarray, lo: float, hi: float) -> float:
    """Least-squares log-log slope of ``psd`` over ``lo`` <= f <= ``hi``."""
    band = (f >= lo) & (f <= hi)
    return float(np.polyfit(np.log(f[band]), np.log(psd[band]), 1)[0])


def welch(x: np.ndarray, dt: float, nseg: int = 4):
    """One-sided PSD of ``x`` (Hann windows, 50 % overlap, ``nseg`` ≈ segments)."""
    n = len(x)
    seg = max(16, int(2 * n / (nseg + 1)))
    step = seg // 2
    win = np.hanning(seg)
    spectra = []
    for start in range(0, n - seg + 1, step):
        s = x[start:start + seg] - x[start:start + seg].mean()
        spectra.append(np.abs(np.fft.rfft(s * win)) ** 2)
    psd = np.mean(spectra, axis=0) * 2 * dt / (win ** 2).sum()
    return np.fft.rfftfreq(seg, dt), psd


def draw_buildings(ax, axes) -> None:
    import matplotlib.pyplot as plt
    for b in BUILDINGS:
        lo, hi = (b[axes[0]][0], b[axes[1]][0]), (b[axes[0]][1], b[axes[1]][1])
        ax.add_patch(plt.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], color="0.55", zorder=3))


def flow_arrow(ax, x0, y0) -> None:
    ax.annotate("", xy=(x0 + 0.6, y0), xytext=(x0, y0), arrowprops={"arrowstyle": "->", "lw": 2}, zorder=4)
    ax.text(x0, y0 + 0.08, "flow", fontsize=8, zorder=4)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default=str(ROOT / "data" / "default" / "case" / "urban.nek5000"))
    ap.add_argument("--tag", default="default", help="picture name suffix: simulate_<what>_<tag>.png")
    ap.add_argument("--snapshots", type=int, default=None, help="use the first N snapshots (all by default)")
    args = ap.parse_args()
    series = read_series(args.case)
    count = len(series) if args.snapshots is None else min(args.snapshots, len(series))
    first = series.read(0, fields=("X", "U"))
    pts = first.coords.transpose(0, 2, 3, 4, 1).reshape(-1, 3).astype(np.float64)   # (npts, 3) x fastest
    z0_plane, y05_plane = Plane(pts, 2, 0.0), Plane(pts, 1, 0.5)
    stations = {f"x=-0.5, y={yy}, z=0": nearest_point(pts, (-0.5, yy, 0.0)) for yy in (0.5, 1.0)}
    probes = {name: nearest_point(pts, p) for name, p in PROBES.items()}
    series_u = {name: [] for name in list(stations) + list(probes)}
    clusters = {name: probe_cluster(pts, p) for name, p in PROBES.items()}
    series_c = {name: [] for name in probes}
    for i in range(count):
        u = series.read(i, fields=("U",)).velocity[:, 0].reshape(-1)           # streamwise, (npts,)
        z0_plane.add(u)
        y05_plane.add(u)
        for name, p in {**stations, **probes}.items():
            series_u[name].append(float(u[p]))
        for name, idx in clusters.items():
            series_c[name].append(u[idx].astype(np.float64))
    dt = float(np.median(np.diff(series.times[:count])))
    print(f"case {args.case}: {series.nelgt} elements, lx1 = {series.lx1}, {count} snapshots, "
          f"Δt = {dt:.4f} h/U∞ ({count * dt:.1f} h/U∞ averaged)")
    for name in stations:
        s = np.array(series_u[name])
        print(f"turbulence intensity at {name}: u_rms/U∞ = {s.std():.3f} "
              f"(u_rms/ū = {s.std() / s.mean():.3f}, ū = {s.mean():.3f})")

    def stats(plane):
        mean = plane.sum / count
        return mean, np.sqrt(np.maximum(plane.sq / count - mean ** 2, 0.0))

    m0, r0 = stats(z0_plane)
    _, r5 = stats(y05_plane)
    p0 = pts[z0_plane.mask]
    p5 = pts[y05_plane.mask]
    for x_end, where in ((0.25, "over B1 (x <= 0.25, its lee face)"), (0.75, "to 0.5 h behind B1 (x <= 0.75)")):
        along = (p0[:, 0] >= -0.25 - TOL) & (p0[:, 0] <= x_end + TOL)
        roof = along & (p0[:, 1] >= 1.0 - TOL) & (p0[:, 1] <= 1.25 + TOL)
        along5 = (p5[:, 0] >= -0.25 - TOL) & (p5[:, 0] <= x_end + TOL)
        side = along5 & (np.abs(p5[:, 2]) >= 0.25 - TOL) & (np.abs(p5[:, 2]) <= 0.5 + TOL)
        ir, is_ = np.flatnonzero(roof)[np.argmax(r0[roof])], np.flatnonzero(side)[np.argmax(r5[side])]
        print(f"peak u_rms {where}: roof shear layer {r0[ir]:.3f} U∞ at (x, y) = ({p0[ir, 0]:.3f}, {p0[ir, 1]:.3f}); "
              f"side shear layers {r5[is_]:.3f} U∞ at (x, z) = ({p5[is_, 0]:.3f}, {p5[is_, 2]:.3f})")
    line = (np.abs(p0[:, 1] - 0.5) < TOL) & (p0[:, 0] > 0.25) & (p0[:, 0] < 1.25)
    neg = p0[line & (m0 < 0), 0]
    print(f"mean u at y=0.5, z=0 between B1 and B2: min {m0[line].min():.3f}; reversed for x in "
          f"[{neg.min():.3f}, {neg.max():.3f}]" if neg.size else "no reversed mean flow at y=0.5, z=0 behind B1")
    slopes = {}
    spectra = {}
    for name in probes:
        f, psd = welch(np.array(series_u[name]), dt)
        block = np.array(series_c[name])                                     # (count, npoints)
        psd_c = np.mean([welch(block[:, j], dt)[1] for j in range(block.shape[1])], axis=0)
        fits = {band: slope(f, psd, *band) for band in BANDS}
        fits_c = {band: slope(f, psd_c, *band) for band in BANDS}
        slopes[name] = (fits[BANDS[0]], fits_c[BANDS[0]])
        spectra[name] = (f, psd, psd_c, block.shape[1])
        one = ", ".join(f"{list(band)}: {fits[band]:.2f}" for band in BANDS)
        avg = ", ".join(f"{list(band)}: {fits_c[band]:.2f}" for band in BANDS)
        print(f"probe {name}: u_rms = {np.std(series_u[name]):.3f} U∞, spectral slope over f h/U∞ in {one}; "
              f"averaged over the {block.shape[1]} GLL points within ±{CLUSTER_HALF} h: {avg} (inertial range: -5/3)")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    IMG.mkdir(parents=True, exist_ok=True)
    xs, ys = z0_plane.coords

    # u_rms maps.
    fig, axs = plt.subplots(2, 1, figsize=(11, 7.8))
    vmax = max(0.3, float(np.nanmax(r0)))
    for ax, plane, vals, (h_ax, v_ax), title, lab in (
            (axs[0], z0_plane, r0, (0, 1), "u_rms / U∞, x–y plane at z = 0", "y / h"),
            (axs[1], y05_plane, r5, (0, 2), "u_rms / U∞, x–z plane at y = 0.5 h", "z / h")):
        a, b = plane.coords
        im = ax.pcolormesh(a, b, plane.grid(vals).T, cmap="magma", vmin=0, vmax=vmax, shading="nearest")
        draw_buildings(ax, (h_ax, v_ax))
        ax.set_aspect("equal")
        ax.set_xlabel("x / h")
        ax.set_ylabel(lab)
        ax.set_title(f"{title} ({count} snapshots)")
        flow_arrow(ax, -1.9, b[-1] - 0.3)
        fig.colorbar(im, ax=ax, shrink=0.85, label="u_rms / U∞")
    axs[0].plot([-0.5, -0.5], [0.5, 1.0], "c+", ms=10, mew=2, zorder=5)
    fig.tight_layout()
    fig.savefig(IMG / f"simulate_urms_maps_{args.tag}.png", dpi=110)
    plt.close(fig)

    # Instantaneous and mean u, diverging around u = 0.
    fig, axs = plt.subplots(2, 1, figsize=(11, 7.8))
    norm = TwoSlopeNorm(vcenter=0.0, vmin=-0.6, vmax=1.4)
    for ax, vals, title in ((axs[0], z0_plane.last, "instantaneous u / U∞ (last snapshot), z = 0"),
                            (axs[1], m0, f"mean u / U∞ over {count} snapshots, z = 0 (black: ū = 0)")):
        g = z0_plane.grid(vals)
        im = ax.pcolormesh(xs, ys, g.T, cmap="RdBu_r", norm=norm, shading="nearest")
        if vals is m0:
            ax.contour(xs, ys, np.ma.masked_invalid(g).T, levels=[0.0], colors="k", linewidths=0.8)
        draw_buildings(ax, (0, 1))
        ax.set_aspect("equal")
        ax.set_xlabel("x / h")
        ax.set_ylabel("y / h")
        ax.set_title(title)
        flow_arrow(ax, -1.9, 2.6)
        fig.colorbar(im, ax=ax, shrink=0.85, label="u / U∞ (blue: reversed)")
    fig.tight_layout()
    fig.savefig(IMG / f"simulate_u_maps_{args.tag}.png", dpi=110)
    plt.close(fig)

    # Spectra: point-averaged E(f), and compensated f^{5/3} E(f) (flat over an inertial range).
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5))
    for name, (f, _, psd_c, npts) in spectra.items():
        label = f"{name}: slope {slopes[name][1]:.2f} ({npts} pts; one point {slopes[name][0]:.2f})"
        line, = ax.loglog(f[1:], psd_c[1:], label=label)
        bx.loglog(f[1:], f[1:] ** (5 / 3) * psd_c[1:], color=line.get_color(), label=name)
    ref_f = np.array(BANDS[0])
    top = max(v[2][1:].max() for v in spectra.values())
    ax.loglog(ref_f, 0.3 * top * (ref_f / 0.3) ** (-5 / 3), "k--", label="-5/3 (slopes fitted over this band)")
    for a in (ax, bx):
        a.axvspan(*BANDS[0], color="0.9", zorder=0)
        a.set_xlabel("f h / U∞")
        a.legend(fontsize=7)
    ax.set_ylabel("E_uu(f)  (U∞² h/U∞)")
    ax.set_title(f"u' spectra, Welch, averaged over the GLL points within ±{CLUSTER_HALF} h of each probe\n"
                 f"({count} snapshots, Δt = {dt:.4f} h/U∞; Nyquist {0.5 / dt:.1f})", fontsize=9)
    bx.set_ylabel("f^(5/3) E_uu(f)  (flat over an inertial range)")
    bx.set_title("compensated spectra (grey: fitted band)", fontsize=9)
    fig.tight_layout()
    fig.savefig(IMG / f"simulate_spectra_{args.tag}.png", dpi=110)
    plt.close(fig)
    print(f"pictures: {IMG}/simulate_{{urms_maps,u_maps,spectra}}_{args.tag}.png")


if __name__ == "__main__":
    main()
