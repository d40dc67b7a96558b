"""Analytic grids written with grid/io.py, decomposed and indexed, for the blocks/flow tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from urbannav_cli.blocks.decompose import decompose
from urbannav_cli.blocks.index import build_index
from urbannav_cli.grid.io import GridSnapshot, snapshot_path, write_snapshot

LOWER = np.array([-2.0, 0.0, -1.0])
UPPER = np.array([5.0, 3.0, 1.0])


def quadratic_field(X, Y, Z, t):
    """Tri-quadratic in space (incl. x²y²z² cross terms) and quadratic in t: Catmull-Rom reproduces it."""
    u = 0.3 * X**2 * Y**2 * Z**2 / 50.0 + 0.5 * X * Y - 0.2 * Z + 0.4 * t**2 - 0.1 * t * X
    v = 0.1 * Y**2 - 0.3 * X * Z + 1.0 + 0.25 * t**2 * Y
    w = 0.05 * X**2 * Z - Y * Z + 0.6 * t - 0.3 * t**2
    return u, v, w


def smooth_field(X, Y, Z, t):
    return np.sin(X + t) * np.cos(Y), np.cos(2 * Z) + np.sin(t) * Y, np.sin(X * Y) - Z * np.cos(t)


def write_grid(grid_dir: Path, shape, n_snap: int, func, dt: float = 0.0875) -> None:
    grid_dir.mkdir(parents=True, exist_ok=True)
    axes = [np.linspace(LOWER[a], UPPER[a], shape[a]) for a in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    for n in range(n_snap):
        t = n * dt
        vel = np.stack(func(X, Y, Z, t), axis=-1).astype(np.float32)
        write_snapshot(snapshot_path(grid_dir, n), GridSnapshot(*axes, vel, np.zeros(shape, np.uint8), t, n))


def build_dataset(root: Path, cfg: dict, shape=(43, 19, 13), n_snap: int = 12, func=quadratic_field,
                  size: int = 10) -> Path:
    """grid → blocks → index under ``root``; returns the index directory."""
    write_grid(root / "grid", shape, n_snap, func)
    decompose(root / "grid", root / "blocks", size)
    build_index(cfg, root / "blocks", root / "index")
    return root / "index"
