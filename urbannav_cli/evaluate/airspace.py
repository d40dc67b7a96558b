"""Evaluation against the number of UAVs in one airspace (docs/multi.md, "Evaluation against N").

For each N of ``evaluate.airspace.n_uavs_list``, a fixed set of ``evaluate.airspace.n_airspaces``
airspaces of N UAVs each is drawn on the test split (:func:`airspace_sets`) and every method flies
the same sets: the env of ``cfg`` with ``env.airspace.n_uavs`` = N (:func:`flown_config`), its
separation, conflict rule and penalty, with the neighbour count the method was trained with.

- **Agents trained together** (under ``cfg`` itself): flown at every N with N − 1 ≥ their
  ``env.airspace.neighbours`` (an observation of k neighbours needs k other UAVs; smaller N are left
  out of the table, and the report shows them as absent).
- **Agents trained alone** (``alone``: the checkpoint was trained under ``cfg`` with one UAV an
  airspace and no neighbour observation, :func:`alone_config`, e.g. a regime study's run of the same
  env): flown zero-shot with the others, seen only in their rays. The checkpoint check is the usual
  one against the alone config, which differs from ``cfg`` only in ``env.airspace``.
- **Zermelo** (``zermelo``): the plans of ``urbannav zermelo --airspace``, made for every UAV-episode
  of every set alone (:func:`all_sets`, planned under the alone config), replayed open loop together:
  the conflicts plans made alone cause. **Zermelo receding horizon** (``zermelo-mpc``): the same plans
  as the initial ones, re-planned every ``zermelo.replan_every`` steps on the current snapshot (as the
  single-UAV ``zermelo-mpc``) with the others as obstacles: cubes of half-width
  ``env.airspace.separation`` at the present positions of the other UAVs of the airspace still flying
  (:func:`urbannav_cli.evaluate.controllers.neighbour_boxes`). With one UAV it is the single-UAV
  ``zermelo-mpc``. **Straight** (``straight``): the straight line, together.

The table (:data:`TABLE_COLUMNS`): one row per UAV-episode, ``n_uavs``, ``airspace`` (index in its
set), ``uav`` (index in its airspace), then the columns of a shared airspace's evaluation table
(:data:`urbannav_cli.evaluate.runner.AIRSPACE_COLUMNS`; ``pair_id`` is the row in its set).
The trajectories of the first :data:`KEPT_AIRSPACES` airspaces of each set are kept (``<key>_n<N>``,
rows a·N … a·N + N − 1 airspace a).
"""

from __future__ import annotations

import numpy as np

from ..common.config import deep_merge, validate
from ..common.errors import fail
from ..env.episodes import make_flow, sample_episode, split_range
from ..env.params import env_spec
from .controllers import RecedingHorizonController
from .protocol import ZERMELO_PLAN_MODEL, agent_methods, checked_plans, flown_by, zermelo_controller
from .runner import AIRSPACE_COLUMNS, run_episodes

TABLE_COLUMNS = ("n_uavs", "airspace", "uav", *AIRSPACE_COLUMNS)
# the baselines flown together: the plans made alone, replayed or re-planned around the others; the straight line
BASELINES = ("zermelo", "zermelo-mpc", "straight")
TRAJECTORY_KEYS = ("positions", "conflict", "start", "target", "outcome", "steps")
KEPT_AIRSPACES = 10  # the first airspaces of each set whose trajectories are kept (the report's picture)
START_DRAWS = 1000  # redraws of a UAV's episode until its start keeps the separation (as env/airspace.py)


def airspace_settings(cfg: dict) -> tuple[list[int], int]:
    """(the N of ``evaluate.airspace.n_uavs_list``, ``evaluate.airspace.n_airspaces``) of a validated
    config (the schema and :func:`urbannav_cli.common.config.check_cross_fields` check them: distinct
    N ≥ 1 whose starts fit the start box, a positive count; one-line errors naming the key)."""
    air = cfg["evaluate"]["airspace"]
    return [int(n) for n in air["n_uavs_list"]], int(air["n_airspaces"])


def flown_config(cfg: dict, n_uavs: int, neighbours: int) -> dict:
    """``cfg`` with airspaces of ``n_uavs`` UAVs observing ``neighbours`` neighbours (validated)."""
    out = deep_merge(cfg, {"env": {"airspace": {"n_uavs": int(n_uavs), "neighbours": int(neighbours)}}})
    validate(out, f"env.airspace.n_uavs = {n_uavs}")
    return out


def alone_config(cfg: dict) -> dict:
    """The profile ``cfg`` flown by one UAV an airspace without neighbours: what an agent trained alone
    was trained under (its ``env`` differs from ``cfg``'s in ``env.airspace`` only; with one UAV and no
    neighbours the airspace enters no hash, so a run of the same env without an airspace matches)."""
    return flown_config(cfg, 1, 0)


def airspace_sets(cfg: dict, n_uavs: int, n_airspaces: int, seed: int) -> dict:
    """``n_airspaces`` airspaces of ``n_uavs`` UAVs on the test split, drawn from
    ``np.random.default_rng(seed)``: pairs arrays (start (M, 3), target (M, 3), snapshot (M,), heading
    (M, 2); M = n_airspaces · n_uavs, airspace a in rows a·n_uavs …). Each airspace's first UAV draws
    its episode as :func:`~urbannav_cli.env.episodes.sample_episode` does; each further UAV redraws
    until its start is at least ``env.airspace.separation`` from the starts already drawn, and takes
    the first UAV's snapshot (the rule of the env's own draws). With one UAV the set is
    ``sample_pairs(cfg, n_airspaces, seed)``: the first pairs of the single-UAV protocol."""
    spec = env_spec(cfg)
    sep = float(cfg["env"]["airspace"]["separation"])
    snaps = split_range(cfg, "test")
    rng = np.random.default_rng(seed)
    episodes: list[dict] = []
    for a in range(int(n_airspaces)):
        placed: list[dict] = []
        for u in range(int(n_uavs)):
            for _ in range(START_DRAWS):
                episode = sample_episode(rng, spec, snaps)
                if all(np.linalg.norm(episode["start"] - other["start"]) >= sep for other in placed):
                    break
            else:
                fail(f"evaluate.airspace.n_uavs_list: no start for UAV {u} of airspace {a} of N = {n_uavs} "
                     f"at least env.airspace.separation = {sep:g} from the others in {START_DRAWS} draws")
            if placed:
                episode["snapshot"] = placed[0]["snapshot"]
            placed.append(episode)
        episodes.extend(placed)
    return {"start": np.array([e["start"] for e in episodes]).reshape(-1, 3),
            "target": np.array([e["target"] for e in episodes]).reshape(-1, 3),
            "snapshot": np.array([e["snapshot"] for e in episodes], np.int64),
            "heading": np.array([e["heading"] for e in episodes]).reshape(-1, 2)}


def all_sets(cfg: dict) -> tuple[dict, dict[int, slice]]:
    """Every set of ``evaluate.airspace`` one after the other (the pairs ``urbannav zermelo --airspace``
    plans, each UAV alone) and the rows of each N in them."""
    values, count = airspace_settings(cfg)
    seed = int(cfg["evaluate"]["seed"])
    sets = [airspace_sets(cfg, n, count, seed) for n in values]
    rows, first = {}, 0
    for n, pairs in zip(values, sets):
        rows[n] = slice(first, first + len(pairs["start"]))
        first += len(pairs["start"])
    return {k: np.concatenate([p[k] for p in sets]) for k in sets[0]}, rows


def check_airspace_method(cfg: dict, method: str, alone: bool) -> None:
    """One-line error unless ``method`` is a variant of ``cfg`` or one of :data:`BASELINES`; ``alone``
    is for agents only."""
    agents = agent_methods(cfg)
    if method not in (*agents, *BASELINES):
        fail(f"--method {method!r}: expected one of {', '.join((*agents, *BASELINES))}")
    if alone and method not in agents:
        fail(f"--alone: for a trained agent; {method} is a baseline")


def evaluate_airspace(cfg: dict, method: str, checkpoint=None, plans_dir=None, index_dir=None,
                      trained_index=None, alone: bool = False, on_set=None) -> tuple[dict, dict, dict]:
    """(table of every UAV-episode (:data:`TABLE_COLUMNS`), the first airspaces' trajectories of each
    set (``<key>_n<N>``), extra manifest params) of ``method`` on the sets of ``evaluate.airspace``,
    flown in the test split of ``index_dir`` (``trained_index``: where the checkpoint was trained,
    default ``index_dir``). ``alone``: the checkpoint was trained under :func:`alone_config` (zero-shot).
    ``on_set(n_uavs)`` after each set."""
    check_airspace_method(cfg, method, alone)
    values, count = airspace_settings(cfg)
    flow = make_flow(cfg, index_dir, split="test")
    trained_cfg = alone_config(cfg) if alone else cfg
    policy, extra, plans, rows = None, {}, None, {}
    if method in agent_methods(cfg):
        if checkpoint is None:
            fail(f"--checkpoint: required for --method {method}")
        from ..agents.policy import load_policy

        policy = load_policy(checkpoint, trained_cfg, index_dir if trained_index is None else trained_index)
        if getattr(policy, "variant", method) != method:
            fail(f"{checkpoint}: a {policy.variant} checkpoint, but --method is {method}")
        extra = {"checkpoint": str(checkpoint), "arch": policy.arch, "alone": alone}
    elif method in ZERMELO_PLAN_MODEL:
        pairs, rows = all_sets(alone_config(cfg))
        plans = checked_plans(alone_config(cfg), plans_dir, pairs, ZERMELO_PLAN_MODEL[method])
    neighbours = int(trained_cfg["env"]["airspace"]["neighbours"])
    seed = int(cfg["evaluate"]["seed"])
    tables, trajectories, skipped = [], {}, []
    for n in values:
        if n - 1 < neighbours:
            skipped.append(n)
            continue
        flown = flown_config(cfg, n, neighbours)
        pairs = airspace_sets(flown, n, count, seed)
        controller, obs_mode, flow_input = _controller(flown, method, flow, pairs, policy, trained_cfg, checkpoint,
                                                       None if plans is None else
                                                       {k: v[rows[n]] for k, v in plans.items()}, plans_dir)
        table, traj = run_episodes(flown, flow, pairs, controller, obs_mode=obs_mode, n_trajectories=n * KEPT_AIRSPACES,
                                   flow_input=flow_input)
        if isinstance(controller, RecedingHorizonController):
            extra = _with_replans(extra, n, controller)
        if n == 1:  # a UAV alone: the table has no conflict columns
            m = len(pairs["start"])
            table = {**table, "conflict": np.zeros(m, int), "conflicts": np.zeros(m, np.int64),
                     "closest": np.full(m, np.inf), "near_steps": np.zeros(m, np.int64),
                     "thrust_near": np.full(m, np.nan)}
            traj = {**traj, "conflict": np.zeros(traj["positions"].shape[:2], bool)}
        index = np.arange(len(pairs["start"]))
        tables.append({"n_uavs": np.full(len(index), n), "airspace": index // n, "uav": index % n, **table})
        trajectories.update({f"{key}_n{n}": traj[key] for key in TRAJECTORY_KEYS})
        if on_set is not None:
            on_set(n)
    if not tables:
        fail(f"evaluate.airspace.n_uavs_list: {values}: no N with the {neighbours} neighbours "
             f"{checkpoint} observes")
    table = {col: np.concatenate([t[col] for t in tables]) for col in TABLE_COLUMNS}
    return table, trajectories, {**extra, "n_uavs_list": values, "n_airspaces": count, "skipped_n_uavs": skipped}


def _with_replans(extra: dict, n_uavs: int, controller) -> dict:
    """``extra`` with the re-plans of the set of N = ``n_uavs`` flown by ``controller`` (a
    :class:`RecedingHorizonController`) added: totals ``replans``, ``replan_seconds`` (s, summed over
    the plans), ``cubes_left_out``, and the same per N under ``replans_by_n``."""
    done = {"replans": controller.n_replans, "replan_seconds": controller.replan_seconds,
            "cubes_left_out": controller.cubes_left_out}
    out = {**extra, "replan_every": controller.replan_every,
           "replans_by_n": {**extra.get("replans_by_n", {}), str(n_uavs): done}}
    return {**out, **{k: extra.get(k, 0) + v for k, v in done.items()}}


def _controller(flown: dict, method: str, flow, pairs: dict, policy, trained_cfg: dict, checkpoint, plans,
                plans_dir):
    """(controller, obs_mode, flow_input) of one set (``zermelo-mpc``: around the others of its airspace)."""
    from .controllers import PolicyController, StraightController

    if policy is not None:
        policy = flown_by(policy, trained_cfg, flown, checkpoint)
        return PolicyController(policy), policy.obs_mode, policy.flow_input
    if method == "straight":
        return StraightController(flown["env"]["speed_max"], flown["env"]["turn_max"]), "flat", None
    air = flown["env"]["airspace"]
    avoid = (int(air["n_uavs"]), float(air["separation"])) if method == "zermelo-mpc" else None
    return zermelo_controller(flown, method, flow, plans, plans_dir, avoid=avoid)[:2] + (None,)
