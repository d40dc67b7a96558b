"""The two replay protocols of an open-loop Zermelo plan after its planned end time T_f (issue 30):
"hold" (the evaluated one: the final thrust, no turn, until env.max_steps) and "stop" (a timeout at
T_f), the second derived exactly from the first and the plans."""

from __future__ import annotations

import math

import numpy as np
import pytest
from urbannav_cli.common.config import load_config
from urbannav_cli.report.metrics import evaluation_metrics
from urbannav_cli.report.zermelo import replay_parts, replay_protocols, zermelo_metrics
from urbannav_cli.zermelo import rollout as ro
from urbannav_cli.zermelo.planner import ZermeloProblem
from urbannav_cli.zermelo.plans import read_plans

from helpers import plan_and_evaluate, smoke_yaml

N_PAIRS = 10


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A smoke results directory with the paper-protocol plans and their evaluated (hold) table."""
    tmp = tmp_path_factory.mktemp("replay")
    cfg_path = smoke_yaml(tmp, evaluate={"n_pairs": N_PAIRS, "n_trajectories": 0})
    plan_and_evaluate(cfg_path, tmp / "zermelo_plans", ("zermelo",))
    cfg = load_config(cfg_path)
    return {"dir": tmp, "cfg": cfg, "evaluation": evaluation_metrics(tmp, cfg)}


def test_planned_steps_is_where_the_replay_stops_turning(results):
    cfg = results["cfg"]
    problem = ZermeloProblem.from_config(cfg)
    arrays, _ = read_plans(results["dir"] / "zermelo_plans")
    dt, n = float(cfg["env"]["dt"]), problem.n_cp
    for params in arrays["params"]:
        planned = problem.planned_steps(params)
        t_final = params[3 * n] * cfg["env"]["max_steps"] * dt
        assert planned == math.ceil(t_final / dt - 1e-9)
        actions = problem.actions(params)
        assert np.all(actions[planned:, 1:] == 0.0)  # held: no turn after T_f
        np.testing.assert_array_equal(actions[planned:, 0], actions[planned:planned + 1, 0].repeat(
            actions.shape[0] - planned))  # the final thrust, held
        assert ro.plan_controls(params, problem.knots, problem.weights, 0, np.empty((0, 3))) == planned


def test_stop_protocol_turns_late_endings_into_timeouts_and_keeps_the_rest(results):
    replay = replay_protocols(results["cfg"], results["dir"], results["evaluation"])
    r = replay["zermelo"]
    assert r["episodes"] == N_PAIRS
    for protocol in ("hold", "stop"):
        assert math.isclose(sum(r[protocol].values()), 100.0)
    assert r["hold"]["success"] == pytest.approx(results["evaluation"]["methods"]["zermelo"]["aggregate"]["success"]["mean"])
    late_share = 100.0 * r["successes_after_t_final"] / N_PAIRS
    assert r["stop"]["success"] == pytest.approx(r["hold"]["success"] - late_share)
    assert r["stop"]["crash"] <= r["hold"]["crash"] and r["stop"]["timeout"] >= r["hold"]["timeout"]
    # what "stop" loses it loses to timeouts only
    lost = sum(r["hold"][o] - r["stop"][o] for o in ("success", "crash", "out_of_bounds"))
    assert r["stop"]["timeout"] - r["hold"]["timeout"] == pytest.approx(lost)


def test_the_report_shows_both_protocols(results):
    metrics = zermelo_metrics(results["dir"], results["evaluation"], results["cfg"])
    parts = replay_parts(metrics["replay"])
    assert parts[0] == ("heading", "Zermelo: the replay after the planned end time T_f")
    header, rows = parts[2][1]
    assert "success % (stop)" in header and rows[0][0] == "zermelo"
    assert "replay" not in zermelo_metrics(results["dir"], results["evaluation"])  # no cfg: no replay table


def test_the_paper_regime_reproduces_the_outside_figure(repo):
    """results/default: 58 of the 862 open-loop successes arrive after T_f; stopping there gives 80.4 %."""
    cfg = load_config(repo / "config" / "config.yaml")
    res = repo / "results" / "default"
    if not (res / "zermelo_plans" / "plans.npz").is_file():
        pytest.skip("results/default has no committed plans here")
    r = replay_protocols(cfg, res, evaluation_metrics(res, cfg))["zermelo"]
    assert (r["successes_after_t_final"], r["successes"]) == (58, 862)
    assert r["stop"]["success"] == pytest.approx(80.4)
