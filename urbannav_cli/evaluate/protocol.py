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


def with_condition(cfg: dict, condition: str | None) -> dict:
    """``cfg`` with the zero-shot condition ``evaluate.conditions[condition]`` merged over its
    ``evaluate`` section (None or "nominal": ``cfg`` itself)."""
    if condition in (None, "nominal"):
        return cfg
    conditions = cfg["evaluate"].get("conditions") or {}
    if condition not in conditions:
        fail(f"--condition {condition!r}: not in evaluate.conditions (known: nominal, {', '.join(conditions)})")
    return {**cfg, "evaluate": deep_merge(cfg["evaluate"], conditions[condition])}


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
    if meta.get("model", "frozen-random") != model:
        fail(f"{where}: plans of model {meta.get('model')!r}, this method needs {model!r} "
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


def make_controller(cfg: dict, method: str, flow, pairs: dict, checkpoint: Path | None, plans_dir: Path | None,
                    index_dir: Path | None = None):
    """(controller, obs_mode, extra manifest params) for ``method`` (``index_dir``: the flow source,
    which an agent's checkpoint must have been trained on; None = the analytic flow). For an agent,
    ``extra["flow_input"]`` is the checkpoint's flow input, which the evaluation env reproduces."""
    env = cfg["env"]
    if method in agent_methods(cfg):
        if checkpoint is None:
            fail(f"--checkpoint: required for --method {method}")
        from ..agents.policy import load_policy  # torch is imported only for the agents

        policy = load_policy(checkpoint, cfg, index_dir)
        if getattr(policy, "variant", method) != method:
            fail(f"{checkpoint}: a {policy.variant} checkpoint, but --method is {method}")
        extra = {"checkpoint": str(checkpoint), "arch": policy.arch, "flow_input": policy.flow_input}
        return PolicyController(policy), policy.obs_mode, extra
    if method == "straight":
        return StraightController(env["speed_max"], env["turn_max"]), "flat", {}
    plans = checked_plans(cfg, plans_dir, pairs, ZERMELO_PLAN_MODEL[method])
    problem = ZermeloProblem.from_config(cfg)
    extra = {"plans": str(plans_dir), "plan_model": ZERMELO_PLAN_MODEL[method],
             "plan_snapshots": np.unique(plans["plan_snapshot"]).tolist()}
    if method != "zermelo-mpc":  # open loop: replay the plan's action table
        actions = np.stack([problem.actions(p) for p in plans["params"]])
        return OpenLoopController(actions), "flat", extra
    replan_every = int(cfg["zermelo"]["replan_every"])
    controller = RecedingHorizonController(problem, flow, plans["params"], replan_every,
                                           threads=int(cfg["zermelo"]["threads"]))
    return controller, "flat", {**extra, "replan_every": replan_every}


def evaluate_method(cfg: dict, method: str, checkpoint: Path | None = None, plans_dir: Path | None = None,
                    index_dir: Path | None = None, on_step=None,
                    trained_index: Path | None = None) -> tuple[dict, dict, dict]:
    """(per-episode table, trajectories, extra manifest params) of ``method`` on the evaluation pairs,
    flown in the test split of ``index_dir`` under ``cfg["evaluate"]``'s sensor noise and wind scale
    (see :func:`with_condition`). ``trained_index``: the flow source the checkpoint was trained on,
    when it is another realisation than ``index_dir`` (default: ``index_dir``)."""
    check_method(cfg, method)
    pairs = evaluation_pairs(cfg)
    scale = float(cfg["evaluate"]["wind_scale"])
    flow = scaled_flow(make_flow(cfg, index_dir, split="test"), scale)
    noise = sensor_noise(cfg["evaluate"]["sensor_noise"])
    controller, obs_mode, extra = make_controller(cfg, method, flow, pairs, checkpoint, plans_dir,
                                                  index_dir if trained_index is None else trained_index)
    table, trajectories = run_episodes(cfg, flow, pairs, controller, obs_mode=obs_mode,
                                       n_trajectories=int(cfg["evaluate"]["n_trajectories"]), on_step=on_step,
                                       sensor_noise=noise,
                                       flow_input=getattr(getattr(controller, "policy", None), "flow_input", None))
    if isinstance(controller, RecedingHorizonController):
        extra = {**extra, "replans": controller.n_replans, "replan_seconds": controller.replan_seconds}
    return table, trajectories, extra
