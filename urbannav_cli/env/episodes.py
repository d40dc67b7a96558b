"""Where the env's flow comes from, and how start–goal episodes are drawn.

Split rule (docs/architecture.md, "Conventions"): a flow (DenseFlow or BlockFlow) holds only its split's snapshots,
``first_snapshot`` .. ``first_snapshot + n_times - 1``; an episode starts on one of them, and time
past the split's last snapshot clamps (the flow is frozen at that snapshot), so an episode never
reads the other split.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..common.config import load_config
from ..common.errors import fail
from ..flow.dense import DenseFlow
from .analytic_flow import analytic_dense_flow
from .params import EnvSpec, env_spec

SPLITS = ("train", "test")
BUILDING_CLEARANCE = 0.05  # h: sampled starts/targets keep at least this from every building


def split_range(cfg: dict, split: str) -> tuple[int, int]:
    """Half-open global snapshot range ``[first, stop)`` of ``split`` in ``cfg["snapshots"]``."""
    if split not in SPLITS:
        fail(f"split: expected one of {SPLITS}, got {split!r}")
    lo, hi = cfg["snapshots"][split]
    return int(lo), int(hi)


def analytic_flow(cfg: dict, split: str = "train") -> DenseFlow:
    """The packaged analytic flow on ``cfg["env"]["analytic_grid_shape"]`` points over the domain, at the split's
    snapshot times ``n * snapshots.dt`` (n global); cached per (domain, grid, snapshots, split), read-only;
    it pickles by reference (:func:`~urbannav_cli.env.analytic_flow.analytic_dense_flow`)."""
    dom = cfg["domain"]
    key = json.dumps({
        "range": split_range(cfg, split), "dt": float(cfg["snapshots"]["dt"]),
        "shape": [int(n) for n in cfg["env"]["analytic_grid_shape"]],
        "buildings": dom["buildings"],
        "lower": [dom["x"][0], dom["y"][0], dom["z"][0]], "upper": [dom["x"][1], dom["y"][1], dom["z"][1]],
    }, sort_keys=True)
    return analytic_dense_flow(key)


def make_flow(cfg: dict | None = None, index_dir: str | Path | None = None, split: str = "train",
              copies: int = 1):
    """The flow of ``split`` every consumer (env, training, evaluation, Zermelo, ``urbannav env``) uses:
    the analytic DenseFlow when ``index_dir`` is None; else the pipeline's index, only that split's
    snapshots, as a DenseFlow in memory when ``copies`` of the split fit ``flow.dense_max_mb``,
    otherwise a :class:`~urbannav_cli.flow.blockflow.BlockFlow` on the block pool (``flow.pool_mb``).
    Both give the same numbers, bit for bit. ``copies``: how many split-sized arrays the consumer
    holds on the dense path (the influence diagnostic: the split, its time mean and one variant)."""
    cfg = load_config() if cfg is None else cfg
    split_range(cfg, split)
    if index_dir is None:
        return analytic_flow(cfg, split)
    index_dir = Path(index_dir)
    if not index_dir.exists():
        fail(f"{index_dir}: flow index not found")
    from ..flow.blockflow import open_flow

    return open_flow(index_dir, split, cfg, copies)


def _inside_any_building(point: np.ndarray, buildings: np.ndarray, clearance: float) -> bool:
    lo = buildings[:, 0::2] - clearance
    hi = buildings[:, 1::2] + clearance
    return bool(np.any(np.all((point >= lo) & (point <= hi), axis=1)))


def _uniform_in_box(rng: np.random.Generator, box: np.ndarray, buildings: np.ndarray, where: str) -> np.ndarray:
    for _ in range(1000):
        point = rng.uniform(box[:, 0], box[:, 1])
        if not _inside_any_building(point, buildings, BUILDING_CLEARANCE):
            return point
    fail(f"{where}: no point outside the buildings found in {box.tolist()}")


def sample_episode(rng: np.random.Generator, spec: EnvSpec, snapshot_range: tuple[int, int]) -> dict:
    """One episode: start (3,) in the start box, target (3,) in the target box (both clear of the
    buildings), snapshot (global index, uniform in ``[first, stop)``), heading (yaw, pitch) (2,).
    The draws are made in this order, so the same generator state gives the same episode."""
    start = _uniform_in_box(rng, spec.start_box, spec.buildings, "env.start_box")
    target = _uniform_in_box(rng, spec.target_box, spec.buildings, "env.target_box")
    snapshot = int(rng.integers(snapshot_range[0], snapshot_range[1]))
    heading = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-spec.start_pitch_max, spec.start_pitch_max)])
    return {"start": start, "target": target, "snapshot": snapshot, "heading": heading}


def sample_pairs(cfg: dict | None, n: int, seed: int, split: str = "test") -> dict:
    """``n`` episodes drawn from ``np.random.default_rng(seed)`` (deterministic in ``seed``):
    start (n, 3), target (n, 3), snapshot (n,) int64 global indices in the split, heading (n, 2).
    ``sample_pairs(cfg, 1, s)`` is the episode ``UrbanFlowNav.reset(seed=s)`` draws."""
    cfg = load_config() if cfg is None else cfg
    spec = env_spec(cfg)
    snap_range = split_range(cfg, split)
    rng = np.random.default_rng(seed)
    episodes = [sample_episode(rng, spec, snap_range) for _ in range(int(n))]
    return {
        "start": np.array([e["start"] for e in episodes]).reshape(-1, 3),
        "target": np.array([e["target"] for e in episodes]).reshape(-1, 3),
        "snapshot": np.array([e["snapshot"] for e in episodes], np.int64),
        "heading": np.array([e["heading"] for e in episodes]).reshape(-1, 2),
    }
