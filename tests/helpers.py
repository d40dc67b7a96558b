"""Helpers shared by several test files (plain functions, no tests): import them as
``from helpers import ...`` (the tests folder is on the path pytest gives its test modules)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import yaml

from urbannav_cli.env import kernels as K
from urbannav_cli.evaluate.runner import COLUMNS
from urbannav_cli.flow.dense import from_function

REPO = Path(__file__).resolve().parents[1]


def smoke_yaml(tmp_path: Path, **sections) -> Path:
    """A copy of the smoke profile with its manifest in tmp_path and ``sections`` merged in."""
    cfg = yaml.safe_load((REPO / "config" / "smoke.yaml").read_text())
    cfg.setdefault("paths", {})["manifest"] = str(tmp_path / "manifest")
    for name, values in sections.items():
        cfg.setdefault(name, {}).update(values)
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def write_eval(path: Path, success: np.ndarray, rng, thrust: float = 1.0) -> None:
    """A per-episode table of ``evaluate``'s columns: ``success`` (N,) bool, the others crash;
    pair i starts at (-1, 0.5, z_i) and ends at (3, 0.5, z_i) with z_i spread over [-0.8, 0.8]."""
    n = len(success)
    outcome = np.where(success, "success", "crash")
    z = np.linspace(-0.8, 0.8, n)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for i in range(n):
            terms = rng.normal(size=K.N_TERMS)
            w.writerow([i, outcome[i], int(success[i]), int(not success[i]), 0, 0, 10 + i, 1.5, 3.0,
                        terms.sum(), *terms, 0.1, 8, thrust, 0.05, -1.0, 0.5, z[i], 3.0, 0.5, z[i]])


def plan_and_evaluate(cfg_path: Path, plans: Path, methods: tuple[str, ...]) -> dict[str, Path]:
    """Run ``urbannav zermelo`` into ``plans`` and ``urbannav evaluate`` of each of ``methods`` (baselines)
    into ``plans.parent/eval/<method>.csv``, asserting that each succeeds; returns the tables' paths."""
    from typer.testing import CliRunner

    from urbannav_cli.cli import app

    runner = CliRunner()
    result = runner.invoke(app, ["zermelo", "--config", str(cfg_path), "--out", str(plans)])
    assert result.exit_code == 0, result.output
    tables = {}
    for method in methods:
        tables[method] = plans.parent / "eval" / f"{method}.csv"
        result = runner.invoke(app, ["evaluate", "--config", str(cfg_path), "--method", method,
                                     "--plans", str(plans), "--out", str(tables[method])])
        assert result.exit_code == 0, result.output
    return tables


def uniform_flow(cfg, velocity, split="train"):
    """A DenseFlow of constant ``velocity`` (U_inf) over ``cfg``'s domain, on the split's snapshots."""
    lo, hi = cfg["snapshots"][split]
    u, v, w = velocity
    dom = cfg["domain"]
    flow = from_function(lambda x, y, z, t: (np.full_like(x, u), np.full_like(x, v), np.full_like(x, w)),
                         [dom["x"][0], dom["y"][0], dom["z"][0]], [dom["x"][1], dom["y"][1], dom["z"][1]],
                         (8, 6, 5), np.arange(lo, hi) * cfg["snapshots"]["dt"])
    return flow._replace(first_snapshot=lo)
