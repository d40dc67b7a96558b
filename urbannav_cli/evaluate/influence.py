"""The flow-influence diagnostic: does the wind change what happens to a UAV? (issue 11)

The same fixed evaluation pairs (:func:`urbannav_cli.evaluate.protocol.evaluation_pairs`) are flown
in the real test-split flow and in three *flow variants* built from it
(:func:`flow_variants`, each with the real flow's grid, time axis and split, only its velocity
replaced: a :class:`~urbannav_cli.flow.dense.DenseFlow` copy of the split in memory, or on the block
pool a steady :class:`~urbannav_cli.flow.blockflow.BlockFlow` holding one snapshot's blocks; the same bits):

- ``still``: still air, u = 0 everywhere;
- ``uniform``: a uniform wind ``cfg["influence"]["uniform_wind"]`` (U∞; default (1, 0, 0), the
  inlet free-stream velocity U∞ = 1 along +x: a tailwind for every pair, which flies in +x);
- ``time_mean``: the split's own time-mean field, the mean over its snapshots (float64 sum, stored
  float32), frozen. Comparing it with the real flow isolates the unsteadiness.

Measured (:func:`diagnose`):

- straight line (:class:`~urbannav_cli.evaluate.controllers.StraightController`): per variant, the
  fraction of pairs whose outcome (success / crash / out of bounds / timeout) differs from the real
  flow's, with a Wilson 95 % interval;
- every trained agent given: success in the real flow, the time-mean field and still air, and the
  changed-outcome fraction versus the real flow;
- the rms change in flow velocity over one env step Δt relative to V_max (:func:`lagrangian_rms_change`,
  :func:`eulerian_rms_change`; definitions there).

See docs/architecture.md for where this sits in the pipeline (after training, before the report).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np

from ..common.errors import fail
from ..common.stats import wilson_interval
from ..env.params import env_spec
from ..flow.blockflow import BlockFlow
from ..flow.dense import DenseFlow
from .controllers import PolicyController, StraightController
from .runner import run_episodes

VARIANTS = ("real", "time_mean", "uniform", "still")
Flow = DenseFlow | BlockFlow  # the test split in memory, or on the block pool (flow.dense_max_mb)


# ---- flow variants ------------------------------------------------------------------------------

def still_air(flow: Flow) -> Flow:
    """``flow`` with u = 0 everywhere (same grid, times and split)."""
    if isinstance(flow, BlockFlow):
        return flow.steady(np.zeros(flow.blocks_shape, np.float32))
    return flow._replace(data=np.zeros_like(flow.data, dtype=np.float32))


def uniform_wind(flow: Flow, velocity) -> Flow:
    """``flow`` with the same velocity (3,) in U∞ at every point and time."""
    velocity = np.asarray(velocity, np.float32).reshape(3)
    if isinstance(flow, BlockFlow):
        return flow.steady(np.broadcast_to(velocity, flow.blocks_shape))
    return flow._replace(data=np.broadcast_to(velocity, flow.data.shape).copy())


def time_mean(flow: Flow) -> Flow:
    """``flow`` with every snapshot replaced by the mean over its snapshots (accumulated in float64,
    stored float32): a steady field on the same time axis, so episodes start on the same snapshots."""
    if isinstance(flow, BlockFlow):
        return flow.steady(flow.time_mean_blocks())
    mean = np.asarray(flow.data).mean(axis=0, dtype=np.float64).astype(np.float32)
    return flow._replace(data=np.broadcast_to(mean, flow.data.shape).copy())


def flow_variant(flow: Flow, name: str, cfg: dict, mean: Flow | None = None) -> Flow:
    """The variant ``name`` (one of :data:`VARIANTS`) of the real ``flow``; ``mean``: its
    :func:`time_mean`, when already computed. On the block pool (:class:`BlockFlow`) a steady variant
    holds one snapshot's blocks, resident (:meth:`BlockFlow.steady`); a dense split is copied whole."""
    if name == "real":
        return flow
    if name == "still":
        return still_air(flow)
    if name == "uniform":
        return uniform_wind(flow, cfg["influence"]["uniform_wind"])
    if name == "time_mean":
        return time_mean(flow) if mean is None else mean
    fail(f"flow variant {name!r}: expected one of {', '.join(VARIANTS)}")


def flow_variants(flow: DenseFlow, cfg: dict, names=VARIANTS, mean: DenseFlow | None = None):
    """Yield ``(name, variant)`` one at a time (each variant is a full copy of the split's data)."""
    for name in names:
        yield name, flow_variant(flow, name, cfg, mean)


# ---- statistics ---------------------------------------------------------------------------------

def fraction(k: int, n: int) -> dict:
    """{"k", "n", "fraction", "ci95": [low, high]} of a binomial count."""
    lo, hi = wilson_interval(int(k), int(n))
    return {"k": int(k), "n": int(n), "fraction": k / n if n else math.nan, "ci95": [lo, hi]}


def changed_outcomes(reference: np.ndarray, other: np.ndarray) -> dict:
    """:func:`fraction` of pairs whose outcome name in ``other`` (N,) differs from ``reference`` (N,)."""
    reference, other = np.asarray(reference), np.asarray(other)
    if reference.shape != other.shape:
        fail(f"outcome tables of different length: {reference.shape} and {other.shape}")
    return fraction(int(np.sum(reference != other)), reference.size)


# ---- velocity change met over one Δt -------------------------------------------------------------

def start_times(flow: DenseFlow, pairs: dict) -> np.ndarray:
    """Flow time (N,) at which each pair's episode starts (its snapshot's time), in h/U∞."""
    return flow.t0 + (np.asarray(pairs["snapshot"]) - flow.first_snapshot) * flow.dt


def lagrangian_rms_change(flow: DenseFlow, positions: np.ndarray, steps: np.ndarray, t_start: np.ndarray,
                          dt: float, mean_flow: DenseFlow | None = None) -> dict:
    """rms over the UAV steps of ‖u(x_{k+1}, t_k + Δt) − u(x_k, t_k)‖ (U∞), where x_k (positions
    (N, max_steps + 1, 3), h) is the UAV's position after k env steps and t_k = t_start + kΔt.

    Every step k → k+1 with k + 1 < steps of its episode counts (the final step is left out: it
    may end part-way through Δt). Returns {"rms": U∞, "n_steps": count}; with ``mean_flow`` (the
    time-mean field ū) also "rms_mean" (the same for ū: the steady spatial change met) and
    "rms_fluctuation" (the same for u − ū: the unsteady part).
    """
    deltas, deltas_mean = [], []
    for i in range(positions.shape[0]):
        m = int(steps[i]) - 1  # full steps k = 0 .. m-1
        if m < 1:
            continue
        x = positions[i, : m + 1]
        t = t_start[i] + dt * np.arange(m + 1)
        u = flow.velocity(x, t)
        deltas.append(u[1:] - u[:-1])
        if mean_flow is not None:
            um = mean_flow.velocity(x, t)
            deltas_mean.append(um[1:] - um[:-1])
    if not deltas:
        return {"rms": math.nan, "n_steps": 0}

    def rms(parts):
        d = np.concatenate(parts)
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))

    out = {"rms": rms(deltas), "n_steps": int(sum(len(d) for d in deltas))}
    if mean_flow is not None:
        out["rms_mean"] = rms(deltas_mean)
        out["rms_fluctuation"] = rms([d - dm for d, dm in zip(deltas, deltas_mean)])
    return out


def navigation_points(flow: DenseFlow, cfg: dict) -> np.ndarray:
    """Grid points (n, 3) of ``flow`` inside the bounding box of the env's start and target boxes and
    outside every building (the fixed points of :func:`eulerian_rms_change`)."""
    spec = env_spec(cfg)
    lo = np.minimum(spec.start_box[:, 0], spec.target_box[:, 0])
    hi = np.maximum(spec.start_box[:, 1], spec.target_box[:, 1])
    axes = [flow.origin[a] + flow.spacing[a] * np.arange(flow.data.shape[1 + a]) for a in range(3)]
    axes = [ax[(ax >= lo[a]) & (ax <= hi[a])] for a, ax in enumerate(axes)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    b = spec.buildings  # (nb, 6): x0, x1, y0, y1, z0, z1 — the same test as env.kernels.in_solid
    inside = np.all((points[:, None, :] >= b[None, :, 0::2]) & (points[:, None, :] <= b[None, :, 1::2]), axis=2)
    solid = (points[:, 1] <= 0.0) | inside.any(axis=1)
    return points[~solid]


def eulerian_rms_change(flow: DenseFlow, points: np.ndarray, dt: float) -> dict:
    """rms over fixed ``points`` (n, 3) and times t_k = t0 + kΔt (t_k + Δt ≤ the split's last
    snapshot) of ‖u(x, t_k + Δt) − u(x, t_k)‖ (U∞). Returns {"rms", "n_points", "n_times"}."""
    n_times = math.floor((flow.t_end - flow.t0) / dt + 1e-9)
    if n_times < 1 or len(points) == 0:
        return {"rms": math.nan, "n_points": len(points), "n_times": 0}
    total = 0.0
    before = flow.velocity(points, flow.t0)
    for k in range(n_times):
        after = flow.velocity(points, flow.t0 + (k + 1) * dt)
        total += float(np.sum((after - before) ** 2))
        before = after
    return {"rms": math.sqrt(total / (n_times * len(points))), "n_points": len(points), "n_times": n_times}


# ---- runs ---------------------------------------------------------------------------------------

def fly(cfg: dict, flow: DenseFlow, pairs: dict, controller, obs_mode: str,
        flow_input: str | None = None) -> tuple[dict, dict]:
    """``run_episodes`` keeping every episode's positions (for the Lagrangian velocity change);
    ``flow_input``: a flow-aware policy's (its checkpoint's ``agents.flow_gtrxl.flow_input``)."""
    return run_episodes(cfg, flow, pairs, controller, obs_mode=obs_mode, n_trajectories=len(pairs["start"]),
                        flow_input=flow_input)


def straight_controller(cfg: dict) -> StraightController:
    return StraightController(cfg["env"]["speed_max"], cfg["env"]["turn_max"])


def find_runs(train_dir: Path) -> list[tuple[str, Path]]:
    """``(run name, checkpoint.pt)`` of every run directory in ``train_dir``, sorted by name;
    one-line error when the directory is missing, holds no run, or a run has no checkpoint."""
    train_dir = Path(train_dir)
    if not train_dir.is_dir():
        fail(f"{train_dir}: training directory not found")
    runs = sorted(p for p in train_dir.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not runs:
        fail(f"{train_dir}: no training runs (expected <variant>_s<seed>/checkpoint.pt)")
    return [(run.name, run_checkpoint(run)) for run in runs]


def run_checkpoint(run_dir: Path) -> Path:
    """The final ``checkpoint.pt`` of the training run in ``run_dir``; one-line error when it is missing."""
    checkpoint = Path(run_dir) / "checkpoint.pt"
    if not checkpoint.is_file():
        fail(f"{checkpoint}: checkpoint not found")
    return checkpoint


def agent_flow_names(cfg: dict) -> list[str]:
    """The flow variants every agent flies: ``"real"`` and then ``cfg["influence"]["agent_flows"]``
    (checked, duplicates dropped)."""
    agent_flows = [str(v) for v in cfg["influence"]["agent_flows"]]
    for name in agent_flows:
        if name not in VARIANTS[1:]:
            fail(f"influence.agent_flows: {name!r} is not one of {', '.join(VARIANTS[1:])}")
    return ["real", *dict.fromkeys(agent_flows)]


def pairs_key(cfg: dict, flow: DenseFlow, pairs: dict) -> dict:
    """What makes two diagnostics comparable pair by pair: the pairs (count and seed), the split and
    its snapshots, and the flows the agents fly. Every per-agent record carries it (:func:`agent_record`)."""
    return {"n_pairs": len(pairs["start"]), "seed": int(cfg["evaluate"]["seed"]), "split": "test",
            "snapshots": [int(flow.first_snapshot), int(flow.first_snapshot + flow.n_times)],
            "agent_flows": agent_flow_names(cfg), "flow_sha256": flow_fingerprint(flow)}


def flow_fingerprint(flow: DenseFlow) -> str:
    """sha256 (hex, 16 digits) of the split's first, middle and last snapshot (float32 bytes): tells one
    dataset from another (another realisation, a rebuilt flow) without hashing the whole split."""
    digest = hashlib.sha256()
    for k in sorted({0, flow.n_times // 2, flow.n_times - 1}):
        digest.update(np.ascontiguousarray(flow.data[k], np.float32).tobytes())
    return digest.hexdigest()[:16]


def agent_record(cfg: dict, flow: DenseFlow, pairs: dict, run: str, checkpoint: Path, policy,
                 mean_flow: DenseFlow | None = None, log=print) -> dict:
    """One trained agent (``policy``, loaded from ``checkpoint`` of run ``run``) in the real test-split
    ``flow`` and each of its :func:`agent_flow_names` variants: the record ``urbannav influence --run``
    writes and :func:`diagnose` merges. Keys: ``run``, the :func:`pairs_key` fields, ``result`` (variant,
    checkpoint, success per flow, changed-outcome fraction against the real flow), ``lagrangian`` (the
    velocity change met along its real-flow trajectories) and ``outcomes`` (per flow, (N,) outcome names)."""
    names = agent_flow_names(cfg)
    mean_flow = time_mean(flow) if mean_flow is None and "time_mean" in names else mean_flow
    dt = float(cfg["env"]["dt"])
    result = {"variant": policy.variant, "checkpoint": str(checkpoint)}
    outcomes, lagrangian = {}, None
    for name, variant in flow_variants(flow, cfg, names, mean_flow):
        table, traj = fly(cfg, variant, pairs, PolicyController(policy), policy.obs_mode,
                          getattr(policy, "flow_input", None))
        outcomes[name] = np.asarray(table["outcome"]).tolist()
        result[name] = {"success": fraction(int(table["success"].sum()), len(pairs["start"]))}
        if name == "real":
            lagrangian = lagrangian_rms_change(flow, traj["positions"], traj["steps"], start_times(flow, pairs), dt,
                                               mean_flow)
        else:
            result[name]["changed"] = changed_outcomes(outcomes["real"], outcomes[name])
        log(f"{run}, {name}: success {table['success'].mean():.3f}")
        del variant, table, traj  # before the next variant is built (INFLUENCE_DENSE_COPIES)
    return {"run": run, **pairs_key(cfg, flow, pairs), "result": result, "lagrangian": lagrangian,
            "outcomes": outcomes}


def check_agent_record(record: dict, expected: dict, where: str) -> None:
    """One-line error naming ``where`` (the record's file) when ``record`` lacks a key, or was made for
    other pairs, another split or other flows than ``expected`` (:func:`pairs_key` of this run)."""
    for key in ("run", "result", "lagrangian", "outcomes", *expected):
        if key not in record:
            fail(f"{where}: missing key {key!r}: not a per-agent influence record (urbannav influence --run)")
    for key, value in expected.items():
        if record[key] != value:
            fail(f"{where}: {key} is {record[key]!r}, this diagnostic's is {value!r}: the record was made for "
                 f"other pairs or flows; rerun urbannav influence --run")
    for name in expected["agent_flows"]:
        got = record["outcomes"].get(name) if isinstance(record["outcomes"], dict) else None
        if not isinstance(got, list) or len(got) != expected["n_pairs"] or name not in record["result"]:
            fail(f"{where}: outcomes.{name} is not a list of {expected['n_pairs']} outcomes")


def diagnose(cfg: dict, flow: DenseFlow, pairs: dict, checkpoints: list[tuple[str, Path]] = (),
             log=print, index_dir: str | Path | None = None, records: list[tuple[str, dict]] = ()) -> tuple[dict, dict]:
    """Run the diagnostic on the real test-split ``flow``.

    Returns (summary dict for influence.json, per-pair outcome columns {column: (N,) array}).
    ``checkpoints``: (run name, checkpoint.pt) of the trained agents to compare; each flies the real
    flow and the variants ``cfg["influence"]["agent_flows"]`` (:func:`agent_record`). ``index_dir``: the
    flow index ``flow`` came from (None: the analytic flow), checked against the flow source each
    checkpoint was trained on. ``records``: (file, record) of agents already flown, one per file
    (``urbannav influence --run``), checked against this diagnostic's pairs and flows and merged as if
    flown here; a run may come from one of the two, not both.
    """
    expected = pairs_key(cfg, flow, pairs)
    for where, record in records:
        check_agent_record(record, expected, where)
    runs = [run for run, _ in checkpoints] + [record["run"] for _, record in records]
    if len(set(runs)) != len(runs):
        fail(f"influence: run {sorted(r for r in runs if runs.count(r) > 1)[0]!r} given twice")
    policies = []
    if checkpoints:
        from ..agents.policy import load_policy  # torch only when agents are compared

        policies = [(run, checkpoint, load_policy(checkpoint, cfg, index_dir))
                    for run, checkpoint in checkpoints]  # fail early
    dt, v_max = float(cfg["env"]["dt"]), float(cfg["env"]["speed_max"])
    n = len(pairs["start"])
    t_start = start_times(flow, pairs)
    mean_flow = time_mean(flow)  # ū, for the steady / unsteady split of the velocity change
    columns = {"pair_id": np.arange(n)}
    straight = {}
    lagrangian = {}
    for name, variant in flow_variants(flow, cfg, VARIANTS, mean_flow):
        table, traj = fly(cfg, variant, pairs, straight_controller(cfg), "flat")
        columns[f"straight_{name}"] = table["outcome"]
        straight[name] = {"success": fraction(int(table["success"].sum()), n)}
        if name == "real":
            lagrangian["straight"] = lagrangian_rms_change(flow, traj["positions"], traj["steps"], t_start, dt,
                                                              mean_flow)
        else:
            straight[name]["changed"] = changed_outcomes(columns["straight_real"], table["outcome"])
        log(f"straight, {name}: success {table['success'].mean():.3f}"
            + (f", changed {straight[name]['changed']['fraction']:.3f}" if name != "real" else ""))
        del variant, table, traj  # before the next variant is built (INFLUENCE_DENSE_COPIES)
    flown = [agent_record(cfg, flow, pairs, run, checkpoint, policy, mean_flow, log)
             for run, checkpoint, policy in policies]
    agents = {}
    for record in sorted(flown + [record for _, record in records], key=lambda r: r["run"]):
        run = record["run"]
        agents[run] = record["result"]
        lagrangian[run] = record["lagrangian"]
        for name in expected["agent_flows"]:
            columns[f"{run}_{name}"] = np.asarray(record["outcomes"][name])
    eulerian = eulerian_rms_change(flow, navigation_points(flow, cfg), dt)
    velocity_change = {
        "definition": "rms of |u(x_{k+1}, t_k + dt) - u(x_k, t_k)| over one env step dt, relative to V_max; "
                      "lagrangian: along the trajectories flown in the real flow (every full step but each "
                      "episode's last; _mean: the time-mean field along the same path, _fluctuation: u minus it); "
                      "eulerian: at the fluid grid points of the start/target boxes' bounding box",
        "dt": dt, "speed_max": v_max,
        "lagrangian": {k: {**v, **{f"relative{key[3:]}": v[key] / v_max for key in v if key.startswith("rms")}}
                       for k, v in lagrangian.items()},
        "eulerian": {**eulerian, "relative": eulerian["rms"] / v_max},
    }
    summary = {"n_pairs": n, "seed": expected["seed"], "split": "test", "snapshots": expected["snapshots"],
               "uniform_wind": [float(v) for v in cfg["influence"]["uniform_wind"]],
               "straight": straight, "agents": agents, "velocity_change": velocity_change}
    return summary, columns
