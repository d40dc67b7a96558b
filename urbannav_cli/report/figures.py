"""The report's pictures (matplotlib, Agg): learning curves with seed bands, trajectories (side and
top view, axes in h), failure maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..common.errors import fail
from ..common.vocabulary import OUTCOME_CODES, Outcome
from .metrics import DISPLAY, read_trajectories

VARIANT_COLORS = {"lstm": "tab:blue", "gtrxl": "tab:orange", "flow-gtrxl": "tab:green"}  # paper's Figure 1
EXTRA_COLORS = ("tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray", "black")
OUTCOME_COLORS = {Outcome.SUCCESS: "limegreen", Outcome.CRASH: "red", Outcome.OUT_OF_BOUNDS: "orange",
                  Outcome.TIMEOUT: "gray", Outcome.RUNNING: "white"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def variant_colors(variants) -> dict[str, str]:
    """The paper's colours for its three agents, then a fixed cycle for the others (in the given order)."""
    extra = iter(EXTRA_COLORS * 4)
    return {v: VARIANT_COLORS.get(v) or next(extra) for v in variants}


def seed_band(curves: dict, key: str, n_points: int = 200) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(env steps (n,), mean, min, max over seeds) of ``curves[seed][key]`` interpolated onto a common
    env-step grid, from the latest first full window of any seed to the shortest run's end (empty when
    no seed has a full window)."""
    series = []
    for c in curves.values():
        ok = np.isfinite(c[key])
        if ok.any():
            series.append((np.asarray(c["global_step"], float)[ok], np.asarray(c[key], float)[ok]))
    if not series:
        return (np.empty(0),) * 4
    lo, hi = max(s[0][0] for s in series), min(s[0][-1] for s in series)
    if hi <= lo:
        return (np.empty(0),) * 4
    grid = np.linspace(lo, hi, n_points)
    values = np.array([np.interp(grid, x, y) for x, y in series])
    return grid, values.mean(axis=0), values.min(axis=0), values.max(axis=0)


def plot_learning_curves(curves: dict, path: Path, window: int, labels: dict | None = None) -> None:
    """Figure 1 with seed bands: the training return (min–max normalised over every training episode of
    every run: not the evaluation's normalised return), success and crash, and the conflict rate when
    the runs flew shared airspaces, ``window``-episode moving averages (from the first full window on)
    against env steps; line: mean over seeds, band: min–max."""
    plt = _pyplot()
    labels = DISPLAY if labels is None else labels
    colors = variant_colors(curves)
    panels = [("return", "training return\n(min–max over training episodes)"), ("success", "success rate"),
              ("crash", "crash rate")]
    if any("conflict" in c for seeds in curves.values() for c in seeds.values()):
        panels.append(("conflict", "conflict rate"))
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 10 * len(panels) / 3), sharex=True)
    for ax, (key, label) in zip(axes, panels):
        for variant, seeds in curves.items():
            if not all(key in c for c in seeds.values()):
                continue  # a single-UAV run beside airspace runs has no conflict curve
            x, mean, low, high = seed_band(seeds, key)
            if not x.size:
                continue
            n = len(seeds)
            ax.plot(x, mean, color=colors[variant], lw=1.4, label=f"{labels.get(variant, variant)} ({n} seed{'s' * (n > 1)})")
            if n > 1:
                ax.fill_between(x, low, high, color=colors[variant], alpha=0.2, lw=0)
        ax.set_ylabel(label)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right", fontsize=7)
    axes[0].set_title(f"Training ({window}-episode moving averages; band: min–max over seeds)")
    axes[-1].set_xlabel("env steps")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _buildings(ax, domain: dict, axes_idx: tuple[int, int]) -> None:
    from matplotlib.patches import Rectangle

    for b in np.asarray(domain["buildings"], float).reshape(-1, 3, 2):
        (a0, a1), (b0, b1) = b[axes_idx[0]], b[axes_idx[1]]
        ax.add_patch(Rectangle((a0, b0), a1 - a0, b1 - b0, color="0.55", zorder=3))


def _frame(ax, domain: dict, axes_idx: tuple[int, int], names: tuple[str, str]) -> None:
    keys = ("x", "y", "z")
    ax.set_xlim(*domain[keys[axes_idx[0]]])
    ax.set_ylim(*domain[keys[axes_idx[1]]])
    ax.set_aspect("equal")
    ax.set_xlabel(f"{names[0]} / h")
    ax.set_ylabel(f"{names[1]} / h")


def plot_trajectories(npz_path: Path, domain: dict, path: Path, title: str) -> None:
    """The saved episodes of one method: side view (x–y over the u slice near z = 0, colour map
    centred at u = 0, colour bar with rounded ticks) beside the top view (x–z, building footprints);
    lines coloured by outcome."""
    from matplotlib.ticker import MaxNLocator

    plt = _pyplot()
    data = read_trajectories(npz_path)
    u = data["slice_u"]  # (nx, ny)
    origin, spacing = data["grid_origin"], data["grid_spacing"]
    x = origin[0] + spacing[0] * np.arange(u.shape[0])
    y = origin[1] + spacing[1] * np.arange(u.shape[1])
    fig, (side, top) = plt.subplots(1, 2, figsize=(14, 3.9), gridspec_kw={"width_ratios": [1.0, 1.0]})
    from matplotlib.colors import TwoSlopeNorm

    # centred at u = 0 (white), so reversed flow (blue) stands apart from the forward stream (red)
    low, high = min(float(np.nanmin(u)), -1e-3), max(float(np.nanmax(u)), 1e-3)
    mesh = side.pcolormesh(x, y, u.T, cmap="coolwarm", shading="auto", alpha=0.75,
                           norm=TwoSlopeNorm(vcenter=0.0, vmin=low, vmax=high))
    bar = fig.colorbar(mesh, ax=side, fraction=0.03, pad=0.02)
    bar.locator = MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10])
    bar.formatter.set_useOffset(False)
    bar.update_ticks()
    bar.set_label(f"u / U_inf (z = {float(data['slice_z']):.2f} h)")
    for ax, idx, names in ((side, (0, 1), ("x", "y")), (top, (0, 2), ("x", "z"))):
        _buildings(ax, domain, idx)
        for pos, outcome, start, target in zip(data["positions"], data["outcome"], data["start"], data["target"]):
            pts = pos[np.isfinite(pos[:, 0])]
            color = OUTCOME_COLORS.get(int(outcome), "black")
            if len(pts) >= 2:
                ax.plot(pts[:, idx[0]], pts[:, idx[1]], color=color, lw=1.8, zorder=4)
            ax.plot(start[idx[0]], start[idx[1]], "o", color="blue", ms=4, zorder=5)
            ax.plot(target[idx[0]], target[idx[1]], "*", color="gold", mec="k", ms=10, zorder=5)
        _frame(ax, domain, idx, names)
    side.set_title("side view")
    top.set_title("top view")
    fig.suptitle(f"{title}: green success, red crash, orange out of bounds, gray timeout; "
                 "blue start, gold target")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_paired_trajectories(npz_paths: dict[str, Path], domain: dict, path: Path, labels: dict) -> dict:
    """The saved flights of two methods over the same pairs (``npz_paths``: method → trajectories file,
    e.g. the flow-aware agent and its flow-zeroed twin, seed 0): one row per method, side view (x–y,
    y the height) and top view (x–z), each flight coloured by the wind speed |u| / U∞ the UAV met
    (one colour scale for all), buildings grey, starts blue, targets gold. Returns per method the mean
    height (h) and mean wind speed (U∞) over its saved flight points."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize

    plt = _pyplot()
    data = {m: read_trajectories(p) for m, p in npz_paths.items()}
    if any("wind_speed" not in d for d in data.values()):
        fail(f"{', '.join(map(str, npz_paths.values()))}: trajectories without wind speeds (evaluated before "
             "they were recorded); re-run `urbannav evaluate`")
    top = max(float(np.nanmax(d["wind_speed"])) for d in data.values())
    norm = Normalize(0.0, top)
    fig, axes = plt.subplots(len(data), 2, figsize=(14, 3.6 * len(data)), squeeze=False)
    stats = {}
    for row, (method, d) in zip(axes, data.items()):
        pos, speed = d["positions"], d["wind_speed"]
        ok = np.isfinite(pos[..., 0])
        stats[method] = {"mean_height": float(pos[..., 1][ok].mean()), "mean_wind_speed": float(speed[ok].mean())}
        for ax, idx, names in ((row[0], (0, 1), ("x", "y")), (row[1], (0, 2), ("x", "z"))):
            _buildings(ax, domain, idx)
            for p, u, start, target in zip(pos, speed, d["start"], d["target"]):
                keep = np.isfinite(p[:, 0])
                pts = p[keep][:, list(idx)]
                if len(pts) >= 2:
                    segments = np.stack([pts[:-1], pts[1:]], axis=1)
                    lines = LineCollection(segments, cmap="viridis", norm=norm, lw=2.0, zorder=4)
                    lines.set_array(0.5 * (u[keep][:-1] + u[keep][1:]))
                    ax.add_collection(lines)
                ax.plot(start[idx[0]], start[idx[1]], "o", color="blue", ms=4, zorder=5)
                ax.plot(target[idx[0]], target[idx[1]], "*", color="gold", mec="k", ms=10, zorder=5)
            _frame(ax, domain, idx, names)
        row[0].set_title(f"{labels.get(method, method)}: side view (mean height {stats[method]['mean_height']:.2f} h, "
                         f"mean |u| met {stats[method]['mean_wind_speed']:.2f} U∞)", fontsize=9)
        row[1].set_title(f"{labels.get(method, method)}: top view", fontsize=9)
    mappable = plt.cm.ScalarMappable(norm=norm, cmap="viridis")
    fig.colorbar(mappable, ax=axes.ravel().tolist(), fraction=0.02, pad=0.01, label="wind speed met |u| / U∞")
    fig.suptitle("The same test pairs (seed 0 of each): each flight coloured by the wind speed the UAV met; "
                 "blue start, gold target", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return stats


def plot_failure_maps(tables: dict, domain: dict, path: Path, labels: dict, methods: list[str]) -> None:
    """Top view (x–z, h) per method of every pair's start (circle) and target (cross) coloured by the
    outcome of its first seed's table (columns start_x/z, target_x/z, outcome); failures on top."""
    plt = _pyplot()
    n = len(methods)
    cols = min(3, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 2.4 * rows + 0.6), squeeze=False)
    for ax, method in zip(axes.ravel(), methods):
        seeds = tables[method]
        table = seeds[sorted(seeds, key=lambda s: -1 if s is None else s)[0]]
        code = np.array([OUTCOME_CODES.get(str(o), int(Outcome.RUNNING)) for o in table["outcome"]])
        _buildings(ax, domain, (0, 2))
        # successes first, so failures are drawn on top
        for c in (Outcome.SUCCESS, Outcome.TIMEOUT, Outcome.OUT_OF_BOUNDS, Outcome.CRASH):
            sel = code == c
            color = OUTCOME_COLORS[c]
            ax.scatter(table["start_x"][sel], table["start_z"][sel], s=6, color=color, marker="o",
                       alpha=0.35 if c == Outcome.SUCCESS else 0.9, lw=0)
            ax.scatter(table["target_x"][sel], table["target_z"][sel], s=10, color=color, marker="x",
                       alpha=0.35 if c == Outcome.SUCCESS else 0.9, lw=0.8)
        fails = int(np.sum(code != Outcome.SUCCESS))
        ax.set_title(f"{labels.get(method, method)}: {fails} of {len(code)} failed", fontsize=9)
        _frame(ax, domain, (0, 2), ("x", "z"))
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle("Failure maps (first seed): start ○, target ×; green success, red crash, orange out of bounds, "
                 "gray timeout", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
