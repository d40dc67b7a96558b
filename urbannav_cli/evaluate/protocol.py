"""The evaluation protocol (docs/architecture.md, "Conventions"): the same ``evaluate.n_pairs``
pairs, drawn from ``sample_pairs(cfg, n, evaluate.seed, split="test")``, for every method;
deterministic controllers.

The Zermelo methods (the report's decomposition table): ``zermelo`` replays plans made in one random
frozen snapshot (the paper's protocol), ``zermelo-start`` plans made in the start snapshot,
``zermelo-clairvoyant`` plans made in the true time-varying flow, all open loop in the time-varying
env; ``zermelo-mpc`` re-plans every ``zermelo.replan_every`` steps in the current snapshot.

Trained agents are named by their variant (``agents.variants``, :mod:`urbannav_cli.agents.variants`).
Zero-shot conditions (:func:`with_condition`): ``evaluate.sensor_noise`` on the observations
(:mod:`urbannav_cli.env.noise`) and ``evaluate.wind_scale`` on the whole flow field (:func:`scaled_flow`);
another flow realisation is another ``--index``. The pairs are the same in every condition."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..common.config import deep_merge
from ..common.errors import fail
from ..common.variants import variant_names
from ..env.episodes import make_flow, sample_pairs
from ..env.noise import sensor_noise
from ..flow.blockflow import BlockFlow
from ..zermelo.planner import ZermeloProblem
from ..zermelo.plans import plan_config_hash, read_plans
from .controllers import OpenLoopController, PolicyController, RecedingHorizonController, StraightController
from .runner import run_episodes

# The agent methods are the config's training variants (agents.variants, read through
# urbannav_cli.common.variants.variant_names): `--method NAME --checkpoint train/NAME_sS/checkpoint.pt`.
# method → the planning model (`urbannav zermelo --model`) its plans must come from
ZERMELO_PLAN_MODEL = {"zermelo": "frozen-random", "zermelo-mpc": "frozen-random", "zermelo-start": "frozen-start",
                      "zermelo-clairvoyant": "clairvoyant"}
ZERMELO_METHODS = tuple(ZERMELO_PLAN_MODEL)
BASELINE_METHODS = (*ZERMELO_METHODS, "straight")


# What a regime condition (``evaluate.conditions.<name>.regime``) may not change: the flow the UAV
# flies and how its flights are scored. Only the env section (the UAV and its task) is the regime's.
REGIME_SHARED_SECTIONS = ("domain", "snapshots", "flow", "reward")


def regime_env(cfg: dict, regime: str | Path, condition: str) -> dict:
    """The ``env`` section of the regime profile ``regime`` (a profile YAML, read and validated like
    any profile), after checking that it flies the same dataset and scores by the same rules as
    ``cfg``: a one-line error naming the file and the first section that differs."""
    from ..common.config import load_config

    path = Path(regime)
    if not path.is_file():
        fail(f"evaluate.conditions.{condition}.regime: {path}: no such profile file")
    other = load_config(path)
    if other["paths"]["data"] != cfg["paths"]["data"]:
        fail(f"evaluate.conditions.{condition}.regime: {path} flies paths.data {other['paths']['data']!r}, "
             f"this profile {cfg['paths']['data']!r}; a regime condition changes the env only")
    for section in REGIME_SHARED_SECTIONS:
        if other[section] != cfg[section]:
            fail(f"evaluate.conditions.{condition}.regime: {path} differs from this profile in section "
                 f"{section!r}; a regime condition changes the env only")
    return other["env"]


def with_condition(cfg: dict, condition: str | None) -> dict:
    """``cfg`` with the zero-shot condition ``evaluate.conditions[condition]`` merged over its
    ``evaluate`` section (None or "nominal": ``cfg`` itself). A condition with a ``regime`` (a
    profile YAML) also takes that profile's ``env`` section: the agents trained under ``cfg`` fly
    the other regime's UAV and task (its V_max, turn limits, boxes and max_steps) zero-shot, in the
    same flow, scored by the same reward (:func:`regime_env`)."""
    if condition in (None, "nominal"):
        return cfg
    conditions = cfg["evaluate"].get("conditions") or {}
    if condition not in conditions:
        fail(f"--condition {condition!r}: not in evaluate.conditions (known: nominal, {', '.join(conditions)})")
    change = dict(conditions[condition])
    regime = change.pop("regime", None)
    out = {**cfg, "evaluate": deep_merge(cfg["evaluate"], change)}
    if regime is not None:
        out["env"] = regime_env(cfg, regime, condition)
    return out


def is_regime_condition(cfg: dict, condition: str) -> bool:
    """Whether zero-shot condition ``condition`` flies another regime's env (only trained agents are
    flown there: a baseline's plans and the straight line belong to the regime they were made in)."""
    return "regime" in ((cfg["evaluate"].get("conditions") or {}).get(condition) or {})


def scaled_flow(flow, scale: float):
    """``flow`` with its velocity field multiplied by ``scale`` (float32; ``flow`` itself when 1). A
    dense split is copied scaled; a :class:`BlockFlow` scales its blocks as it reads them (the same bits)."""
    if float(scale) == 1.0:
        return flow
    if isinstance(flow, BlockFlow):
        return flow.scaled(scale)
    return flow._replace(data=(np.asarray(flow.data, np.float32) * np.float32(scale)).astype(np.float32))


def agent_methods(cfg: dict) -> list[str]:
    """The trained-policy methods of ``cfg``: the names of ``agents.variants``."""
    return variant_names(cfg)


def methods(cfg: dict) -> list[str]:
    """Every method ``--method`` accepts under ``cfg``: its variants, then the baselines."""
    return [*agent_methods(cfg), *BASELINE_METHODS]


def check_method(cfg: dict, method: str) -> None:
    """One-line error unless ``method`` is one of :func:`methods`."""
    if method not in methods(cfg):
        fail(f"--method {method!r}: expected one of {', '.join(methods(cfg))}")


def evaluation_pairs(cfg: dict) -> dict:
    """The fixed pairs every method is evaluated on."""
    return sample_pairs(cfg, int(cfg["evaluate"]["n_pairs"]), int(cfg["evaluate"]["seed"]), split="test")


def checked_plans(cfg: dict, plans_dir: Path | None, pairs: dict, model: str = "frozen-random") -> dict:
    """The plan rows for ``pairs``; one-line errors naming the plans file when they do not match
    (absent, corrupted, another planning model, another config, other pairs)."""
    if plans_dir is None:
        fail("--plans: required for the zermelo methods (the output of `urbannav zermelo`)")
    arrays, meta = read_plans(plans_dir)
    where = Path(plans_dir) / "plans.npz"
    if meta["model"] != model:  # read_plans gives the metadata of every version in the current shape
        fail(f"{where}: plans of model {meta['model']!r}, this method needs {model!r} "
             f"(`urbannav zermelo --model {model}`)")
    if meta.get("config_hash") != plan_config_hash(cfg):
        fail(f"{where}: planned with zermelo/env/domain/snapshots config hash {meta.get('config_hash')}, "
             f"but this config has {plan_config_hash(cfg)}; re-run `urbannav zermelo`")
    n = len(pairs["start"])
    if len(arrays["pair_id"]) < n:
        fail(f"{where}: holds {len(arrays['pair_id'])} plans, the evaluation needs {n}")
    for key in ("start", "target", "heading"):
        if not np.allclose(arrays[key][:n], pairs[key]):
            fail(f"{where}: the planned pairs' {key} differ from the evaluation pairs "
                 f"(evaluate.seed {cfg['evaluate']['seed']}); re-run `urbannav zermelo`")
    return {k: v[:n] for k, v in arrays.items()}


def flown_by(policy, trained_cfg: dict, cfg: dict, checkpoint: Path):
    """``policy`` (trained under ``trained_cfg``) set up to fly ``cfg``'s env: the same observation
    space is required (a one-line error otherwise), and its normalised actions in [-1, 1] are scaled
    to the flown UAV's limits (V_max, turn_max): the policy commands a fraction of full thrust and of
    the largest turn, on whichever airframe it flies."""
    if trained_cfg["env"] == cfg["env"]:
        return policy
    from ..env.core import action_space, observation_space
    from ..env.params import env_spec

    trained, flown = env_spec(trained_cfg), env_spec(cfg)
    if observation_space(trained, policy.obs_mode) != observation_space(flown, policy.obs_mode):
        fail(f"{checkpoint}: its observation space under the profile it was trained in differs from the "
             "flown regime's; a regime condition may not change what the UAV observes")
    policy.action_scale = np.asarray(action_space(flown).high, np.float32)
    return policy


def make_controller(cfg: dict, method: str, flow, pairs: dict, checkpoint: Path | None, plans_dir: Path | None,
                    index_dir: Path | None = None, trained_cfg: dict | None = None):
    """(controller, obs_mode, extra manifest params) for ``method`` (``index_dir``: the flow source,
    which an agent's checkpoint must have been trained on; None = the analytic flow). For an agent,
    ``extra["flow_input"]`` is the checkpoint's flow input, which the evaluation env reproduces.
    ``trained_cfg``: the config the checkpoint was trained under, when ``cfg`` flies another regime
    (:func:`with_condition`); default ``cfg``."""
    env = cfg["env"]
    if method in agent_methods(cfg):
        if checkpoint is None:
            fail(f"--checkpoint: required for --method {method}")
        from ..agents.policy import load_policy  # torch is imported only for the agents

        trained_cfg = cfg if trained_cfg is None else trained_cfg
        policy = flown_by(load_policy(checkpoint, trained_cfg, index_dir), trained_cfg, cfg, checkpoint)
        if getattr(policy, "variant", method) != method:
            fail(f"{checkpoint}: a {policy.variant} checkpoint, but --method is {method}")
        extra = {"checkpoint": str(checkpoint), "arch": policy.arch, "flow_input": policy.flow_input}
        return PolicyController(policy), policy.obs_mode, extra
    if method == "straight":
        return StraightController(env["speed_max"], env["turn_max"]), "flat", {}
    return zermelo_controller(cfg, method, flow, checked_plans(cfg, plans_dir, pairs, ZERMELO_PLAN_MODEL[method]),
                              plans_dir)


def zermelo_controller(cfg: dict, method: str, flow, plans: dict, plans_dir: Path | None,
                       avoid: tuple[int, float] | None = None):
    """(controller, obs_mode, extra manifest params) of Zermelo method ``method`` flying the rows of
    ``plans`` (checked against the flown pairs: :func:`checked_plans`), one plan per env row.
    ``avoid`` = (n_uavs, separation in h): ``zermelo-mpc`` re-plans around the other UAVs of each
    airspace of ``n_uavs`` rows (:class:`RecedingHorizonController`); None: the buildings only."""
    problem = ZermeloProblem.from_config(cfg)
    extra = {"plans": str(plans_dir), "plan_model": ZERMELO_PLAN_MODEL[method],
             "plan_snapshots": np.unique(plans["plan_snapshot"]).tolist()}
    if method != "zermelo-mpc":  # open loop: replay the plan's action table
        actions = np.stack([problem.actions(p) for p in plans["params"]])
        return OpenLoopController(actions), "flat", extra
    replan_every = int(cfg["zermelo"]["replan_every"])
    controller = RecedingHorizonController(problem, flow, plans["params"], replan_every,
                                           threads=int(cfg["zermelo"]["threads"]), avoid=avoid)
    return controller, "flat", {**extra, "replan_every": replan_every}


def evaluate_method(cfg: dict, method: str, checkpoint: Path | None = None, plans_dir: Path | None = None,
                    index_dir: Path | None = None, on_step=None,
                    trained_index: Path | None = None, trained_cfg: dict | None = None) -> tuple[dict, dict, dict]:
    """(per-episode table, trajectories, extra manifest params) of ``method`` on the evaluation pairs,
    flown in the test split of ``index_dir`` under ``cfg["evaluate"]``'s sensor noise and wind scale
    and ``cfg["env"]`` (see :func:`with_condition`). ``trained_index``: the flow source the checkpoint
    was trained on, when it is another realisation than ``index_dir`` (default: ``index_dir``);
    ``trained_cfg``: the config it was trained under, when ``cfg`` flies another regime."""
    check_method(cfg, method)
    pairs = evaluation_pairs(cfg)
    scale = float(cfg["evaluate"]["wind_scale"])
    flow = scaled_flow(make_flow(cfg, index_dir, split="test"), scale)
    noise = sensor_noise(cfg["evaluate"]["sensor_noise"])
    controller, obs_mode, extra = make_controller(cfg, method, flow, pairs, checkpoint, plans_dir,
                                                  index_dir if trained_index is None else trained_index,
                                                  trained_cfg)
    table, trajectories = run_episodes(cfg, flow, pairs, controller, obs_mode=obs_mode,
                                       n_trajectories=int(cfg["evaluate"]["n_trajectories"]), on_step=on_step,
                                       sensor_noise=noise,
                                       flow_input=getattr(getattr(controller, "policy", None), "flow_input", None))
    if isinstance(controller, RecedingHorizonController):
        extra = {**extra, "replans": controller.n_replans, "replan_seconds": controller.replan_seconds}
    return table, trajectories, extra
