"""Plans for the evaluation pairs: which model each pair plans in, the per-pair cache, the files.

Three planning models (``MODELS``), one plans directory each:

- ``frozen-random``: one random frozen test snapshot per pair (the paper's protocol);
- ``frozen-start``: the frozen snapshot the episode starts on;
- ``clairvoyant``: the true time-varying test flow from the episode's start time, interpolated in
  time as the env does (:func:`.planner.unsteady_model`).

``PLANS_DIR/plans.npz`` holds one row per pair (arrays below) and ``PLANS_DIR/plans.json`` the
metadata (its ``format_version``, :data:`PLANS_VERSION`; model, config hash, pair seed, counts,
timing, convergence statistics; an older version is read through :func:`migrate`). A row's ``key``
is the sha256 of everything the plan depends on (model, pair, planning flow data, the
zermelo/env/domain/snapshots config), so a re-run re-solves only the pairs whose key changed.
Every row records SLSQP's convergence, its iterations, the final cost and ``model_outcome``: the
env outcome code of the plan replayed open loop in its own model (1 = success, i.e. feasible).
"""

from __future__ import annotations

import hashlib
import json
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..common.config import section_hash
from ..common.errors import fail
from ..common.formats import format_version
from ..common.manifest import sha256_file
from ..flow.blockflow import require_dense
from ..flow.dense import DenseFlow
from .planner import Model, ZermeloProblem, frozen_model, plan_many, unsteady_model

PLAN_SECTIONS = ("zermelo", "env", "domain", "snapshots")
ARRAYS = ("pair_id", "start", "target", "heading", "start_snapshot", "plan_snapshot", "params", "cost",
          "iterations", "converged", "feasible", "model_outcome", "start_kind", "seconds", "key")
MODELS = ("frozen-random", "frozen-start", "clairvoyant")
# 1: format_version in plans.json. 0 (no format_version: every plans directory committed under results/):
# the same arrays and metadata, except that the first plans (before --model) recorded no model.
PLANS_VERSION = 1
RESULT_FIELDS = ("params", "cost", "iterations", "converged", "feasible", "model_outcome", "start_kind", "seconds")


def plan_config_hash(cfg: dict) -> str:
    return section_hash(cfg, *PLAN_SECTIONS)


def planning_snapshots(cfg: dict, flow: DenseFlow, n: int) -> np.ndarray:
    """The one random frozen snapshot (global index) each of ``n`` pairs plans on, drawn in the
    flow's split from ``default_rng(zermelo.seed)`` (paper: a randomly selected snapshot)."""
    rng = np.random.default_rng(int(cfg["zermelo"]["seed"]))
    first = int(flow.first_snapshot)
    return rng.integers(first, first + flow.n_times, size=n).astype(np.int64)


def snapshot_grid(flow: DenseFlow, snapshot: int) -> np.ndarray:
    """The frozen (nx, ny, nz, 3) float32 velocity of global snapshot ``snapshot``."""
    i = int(snapshot) - int(flow.first_snapshot)
    if not 0 <= i < flow.n_times:
        fail(f"snapshot {snapshot}: not in the flow's snapshots [{flow.first_snapshot}, "
             f"{flow.first_snapshot + flow.n_times})")
    return np.ascontiguousarray(flow.data[i], dtype=np.float32)


def pair_keys(cfg: dict, flow: DenseFlow, pairs: dict, plan_snapshot: np.ndarray, model: str) -> np.ndarray:
    """sha256 per pair over the model name, its start, target, heading, start snapshot, the planning
    flow data (the snapshot, or for ``clairvoyant`` the whole split) and the config."""
    config = plan_config_hash(cfg)
    if model == "clairvoyant":
        whole = hashlib.sha256(np.ascontiguousarray(flow.data).tobytes()).hexdigest()
        snap_digest = {int(s): whole for s in np.unique(plan_snapshot)}
    else:
        snap_digest = {int(s): hashlib.sha256(snapshot_grid(flow, s).tobytes()).hexdigest()
                       for s in np.unique(plan_snapshot)}
    keys = []
    for i in range(len(plan_snapshot)):
        h = hashlib.sha256(config.encode())
        h.update(model.encode())
        for name in ("start", "target", "heading"):
            h.update(np.ascontiguousarray(pairs[name][i], np.float64).tobytes())
        h.update(np.int64(pairs["snapshot"][i]).tobytes())
        h.update(snap_digest[int(plan_snapshot[i])].encode())
        h.update(np.ascontiguousarray([flow.origin, flow.spacing], np.float64).tobytes())
        h.update(np.float64([flow.t0, flow.dt]).tobytes())
        keys.append(h.hexdigest())
    return np.array(keys)


def initial_states(pairs: dict) -> np.ndarray:
    """(n, 5) = (x, y, z, ψ, ϑ) at the start of each pair."""
    return np.concatenate([pairs["start"], pairs["heading"]], axis=1).astype(np.float64)


def migrate(meta: dict) -> dict:
    """The metadata ``meta`` of a plans directory (any version up to :data:`PLANS_VERSION`) in the
    shape of version :data:`PLANS_VERSION`: from version 0, plans that recorded no ``model`` were
    planned in ``frozen-random``, the only model there was. The arrays are the same in every version."""
    if meta.get("format_version", 0) == PLANS_VERSION:
        return meta
    return {**meta, "format_version": PLANS_VERSION, "model": meta.get("model", "frozen-random")}


def read_plans(plans_dir: str | Path) -> tuple[dict, dict]:
    """(arrays, metadata) of ``PLANS_DIR``, the metadata in the current version's shape (:func:`migrate`);
    a one-line error naming the file when it is absent or bad, or of a version newer than this code."""
    plans_dir = Path(plans_dir)
    npz, meta_path = plans_dir / "plans.npz", plans_dir / "plans.json"
    for path in (npz, meta_path):
        if not path.is_file():
            fail(f"{path}: Zermelo plans not found (run `urbannav zermelo` first)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        fail(f"{meta_path}: not a readable plans metadata file ({type(exc).__name__}); "
             "delete the plans directory and re-run `urbannav zermelo`")
    if isinstance(meta, dict):
        format_version(meta, PLANS_VERSION, meta_path, "Zermelo plans metadata")
    if not isinstance(meta, dict) or meta.get("plans_npz_sha256") != sha256_file(npz):
        fail(f"{npz}: its sha256 differs from the one recorded in {meta_path.name} (corrupted, or written "
             "by an older version); delete the plans directory and re-run `urbannav zermelo`")
    try:
        with np.load(npz, allow_pickle=False) as f:
            arrays = {name: f[name] for name in ARRAYS}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        fail(f"{npz}: not a readable plans file, corrupted or from an older version "
             f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'unreadable'}); "
             "delete it and re-run `urbannav zermelo`")
    n = len(arrays["pair_id"])
    bad = [name for name in ARRAYS if arrays[name].shape[:1] != (n,)]
    if bad:
        fail(f"{npz}: inconsistent plans file (arrays {bad} do not have {n} rows); "
             "delete it and re-run `urbannav zermelo`")
    return arrays, migrate(meta)


def write_plans(plans_dir: Path, arrays: dict, meta: dict) -> None:
    """``plans.npz`` and ``plans.json``, the metadata in version :data:`PLANS_VERSION`; it records the
    sha256 of the npz, so any changed byte is refused on reading (:func:`read_plans`)."""
    np.savez(plans_dir / "plans.npz", **arrays)
    meta = {**meta, "format_version": PLANS_VERSION, "plans_npz_sha256": sha256_file(plans_dir / "plans.npz")}
    (plans_dir / "plans.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")


def previous_plans(plans_dir: Path) -> tuple:
    """Cache of an existing ``PLANS_DIR``: (key → row, arrays), or () when there is none.

    A plans directory that exists but is unreadable (corrupted, or written by an older version) is
    refused with :func:`read_plans`'s one-line error rather than silently overwritten."""
    plans_dir = Path(plans_dir)
    if not (plans_dir / "plans.npz").exists() and not (plans_dir / "plans.json").exists():
        return ()
    arrays, _ = read_plans(plans_dir)
    return {str(k): i for i, k in enumerate(arrays["key"])}, arrays


def plan_models(flow: DenseFlow, pairs: dict, plan_snapshot: np.ndarray, model: str) -> list[Model]:
    """The planning model of each pair (see the module docstring)."""
    if model == "clairvoyant":
        t_start = flow.t0 + (np.asarray(pairs["snapshot"]) - flow.first_snapshot) * flow.dt
        return [unsteady_model(flow, t) for t in t_start]
    grids = {int(s): snapshot_grid(flow, s) for s in np.unique(plan_snapshot)}
    return [frozen_model(grids[int(s)], flow.origin, flow.spacing) for s in plan_snapshot]


def make_plans(cfg: dict, flow: DenseFlow, pairs: dict, model: str = "frozen-random", cache: tuple = (),
               threads: int = 2, on_done=None) -> tuple[dict, dict]:
    """Plan every pair in ``model`` (reusing ``cache`` rows with the same key); returns (arrays, stats)."""
    if model not in MODELS:
        fail(f"--model {model!r}: expected one of {', '.join(MODELS)}")
    if model == "clairvoyant":
        require_dense(flow, "zermelo --model clairvoyant (it plans in the time-resolved split)")
    problem = ZermeloProblem.from_config(cfg)
    n = len(pairs["start"])
    if model == "frozen-random":
        plan_snapshot = planning_snapshots(cfg, flow, n)
    else:  # the start snapshot (clairvoyant: where its time-varying model begins)
        plan_snapshot = np.asarray(pairs["snapshot"], np.int64).copy()
    keys = pair_keys(cfg, flow, pairs, plan_snapshot, model)
    lookup, old = cache if cache else ({}, None)
    hits = np.array([k in lookup for k in keys], bool)
    out = {
        "pair_id": np.arange(n, dtype=np.int64), "start": pairs["start"], "target": pairs["target"],
        "heading": pairs["heading"], "start_snapshot": pairs["snapshot"], "plan_snapshot": plan_snapshot,
        "params": np.zeros((n, problem.n_params)), "cost": np.zeros(n), "iterations": np.zeros(n, np.int64),
        "converged": np.zeros(n, bool), "feasible": np.zeros(n, bool), "model_outcome": np.zeros(n, np.int64),
        "start_kind": np.zeros(n, np.int64), "seconds": np.zeros(n), "key": keys,
    }
    for i in np.flatnonzero(hits):
        j = lookup[keys[i]]
        for name in RESULT_FIELDS:
            out[name][i] = old[name][j]
        if on_done is not None:
            on_done()
    todo = np.flatnonzero(~hits)
    tic = time.perf_counter()
    if len(todo):
        models = plan_models(flow, {k: v[todo] for k, v in pairs.items()}, plan_snapshot[todo], model)
        states, targets = initial_states(pairs)[todo], pairs["target"][todo]
        results = plan_many(problem, models, states, targets, threads=threads, on_done=on_done)
        for i, m, res, s0, tg in zip(todo, models, results, states, targets):
            out["params"][i], out["cost"][i], out["iterations"][i] = res.params, res.cost, res.iterations
            out["converged"][i], out["feasible"][i], out["seconds"][i] = res.converged, res.feasible, res.seconds
            out["start_kind"][i] = res.start
            out["model_outcome"][i] = problem.replay(res.params, m, s0, tg)[0]
    wall = time.perf_counter() - tic
    seconds = out["seconds"][todo]
    stats = {"model": model, "n_pairs": n, "cached": int(hits.sum()), "solved": int(len(todo)), "wall_s": wall,
             "wall_s_per_plan": wall / len(todo) if len(todo) else 0.0,
             "median_s_per_plan": float(np.median(seconds)) if len(todo) else 0.0,
             "mean_iterations": float(out["iterations"].mean()) if n else 0.0,
             "converged": int(out["converged"].sum()), "feasible": int(out["feasible"].sum()),
             "converged_and_feasible": int((out["converged"] & out["feasible"]).sum())}
    return out, stats
