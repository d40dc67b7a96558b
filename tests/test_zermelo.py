"""Zermelo planner: B-spline exactness, the rollout = the env's dynamics, optimality, collision
avoidance, warm start, the plan cache and the CLI's bad-input errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import BSpline
from typer.testing import CliRunner

from helpers import smoke_yaml
from urbannav_cli.cli import app
from urbannav_cli.common.config import load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.env.vector_env import UrbanFlowNavVec
from urbannav_cli.flow.dense import from_function
from urbannav_cli.zermelo import rollout as ro
from urbannav_cli.zermelo.blas import blas_thread_counts, single_threaded_blas
from urbannav_cli.zermelo.planner import ZermeloProblem, frozen_model, plan_many, unsteady_model
from urbannav_cli.zermelo.plans import planning_snapshots, read_plans

REPO = Path(__file__).resolve().parents[1]


def uniform_flow(cfg, u=(0.6, 0.0, 0.1), n_times=4):
    """A constant flow on the smoke grid: trilinear and Catmull-Rom are exact for it."""
    dom = cfg["domain"]
    lower = [dom["x"][0], dom["y"][0], dom["z"][0]]
    upper = [dom["x"][1], dom["y"][1], dom["z"][1]]
    first = cfg["snapshots"]["test"][0]
    times = (first + np.arange(n_times)) * cfg["snapshots"]["dt"]
    flow = from_function(lambda x, y, z, t: (np.full_like(x, u[0]), np.full_like(x, u[1]), np.full_like(x, u[2])),
                         lower, upper, cfg["grid"]["shape"], times)
    return flow._replace(first_snapshot=first)


@pytest.fixture(scope="module")
def cfg():
    return load_config(REPO / "config" / "smoke.yaml")


@pytest.fixture(scope="module")
def problem(cfg):
    return ZermeloProblem.from_config(cfg)


def test_bspline_matches_scipy_and_reproduces_linear(problem):
    rng = np.random.default_rng(0)
    cps = rng.normal(size=problem.n_cp)
    reference = BSpline(problem.knots, cps, 3)
    for s in np.linspace(0.0, 1.0, 57):
        assert ro.bspline_value(cps, problem.knots, s) == pytest.approx(float(reference(s)), abs=1e-12)
    # control points at the Greville abscissae of a line reproduce the line exactly
    greville = np.array([problem.knots[j + 1:j + 4].mean() for j in range(problem.n_cp)])
    for s in np.linspace(0.0, 1.0, 11):
        assert ro.bspline_value(2.0 * greville - 0.5, problem.knots, s) == pytest.approx(2.0 * s - 0.5, abs=1e-12)


def test_rollout_equals_env_dynamics_in_uniform_flow(cfg):
    """With the env's 40 substeps, the planner's rollout and the env give the same positions."""
    cfg40 = {**cfg, "zermelo": {**cfg["zermelo"], "substeps": cfg["env"]["substeps"]}}
    problem = ZermeloProblem.from_config(cfg40)
    flow = uniform_flow(cfg)
    rng = np.random.default_rng(3)
    params = np.concatenate([rng.uniform(-0.3, 0.3, 2 * problem.n_cp), rng.uniform(0.4, 1.0, problem.n_cp),
                             [12 * problem.dt / problem.t_max]])
    state0 = np.array([-1.8, 2.2, 0.0, 0.1, 0.05])
    target = np.array([4.5, 2.0, 0.5])
    predicted = problem.planned_path(params, frozen_model(flow.data[0], flow.origin, flow.spacing), state0, target)
    venv = UrbanFlowNavVec(1, cfg=cfg, flow=flow, split="test", autoreset=False)
    venv.reset(seed=0, options={"start": state0[None, :3], "target": target[None], "heading": state0[None, 3:],
                                "snapshot": np.array([flow.first_snapshot])})
    actions = problem.actions(params)
    for k in range(12):
        venv.step(actions[k][None])
        assert venv._core.outcome[0] == 0, "the test path must stay in free space"
        np.testing.assert_allclose(venv._core.state[0, :3], predicted[k + 1], atol=1e-9)


def test_plan_reaches_target_and_beats_initial_guess(cfg, problem):
    flow = uniform_flow(cfg)
    grid = frozen_model(flow.data[0], flow.origin, flow.spacing)
    state0 = np.array([-1.5, 1.3, 0.4, 2.5, 0.0])  # facing upstream: it has to turn around
    target = np.array([3.8, 1.0, -0.3])
    with single_threaded_blas():
        res = problem.solve(grid, state0, target)
    guesses = [problem.cost(g, grid, state0, target) for g in problem.guesses(state0, target)]
    assert res.cost < min(guesses)
    assert res.feasible
    path = problem.planned_path(res.params, grid, state0, target)
    assert np.linalg.norm(path[-1] - target) < cfg["env"]["target_radius"]
    actions = problem.actions(res.params)
    assert np.all(np.abs(actions[:, 0]) <= cfg["env"]["speed_max"] + 1e-12)
    assert np.all(np.abs(actions[:, 1:]) <= cfg["env"]["turn_max"] + 1e-12)


def test_plan_goes_around_the_building(cfg, problem):
    """B1 stands between start and target at low height: the planned path never enters it."""
    flow = uniform_flow(cfg, u=(0.0, 0.0, 0.0))
    grid = frozen_model(flow.data[0], flow.origin, flow.spacing)
    state0 = np.array([-1.2, 0.4, 0.0, 0.0, 0.0])
    target = np.array([1.0, 0.4, 0.0])
    with single_threaded_blas():
        res = problem.solve(grid, state0, target)
    assert res.feasible
    path = problem.planned_path(res.params, grid, state0, target)
    # densify the polyline: the check must not step over the 0.5 h wide building
    fine = np.concatenate([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])])
    distance = [ro.box_distance(*p, problem.buildings[0]) for p in fine]
    assert min(distance) > 0.0
    assert np.linalg.norm(path[-1] - target) < cfg["env"]["target_radius"]


def test_shift_by_zero_keeps_the_controls_and_warm_start_is_cheaper(cfg, problem):
    flow = uniform_flow(cfg)
    grid = frozen_model(flow.data[0], flow.origin, flow.spacing)
    state0 = np.array([-1.5, 1.0, 0.0, 0.3, 0.0])
    target = np.array([3.0, 1.2, 0.2])
    with single_threaded_blas():
        cold = problem.solve(grid, state0, target)
    same = problem.shift(cold.params, 0.0)
    np.testing.assert_allclose(same, np.clip(cold.params, -1, 1), atol=1e-9)
    k = 4
    path = problem.planned_path(cold.params, grid, state0, target)
    # heading after k steps: integrate the planned turn (constant per step)
    turns = problem.actions(cold.params)[:k, 1:].sum(axis=0)
    state_k = np.array([*path[k], state0[3] + turns[0], state0[4] + turns[1]])
    warm = problem.shift(cold.params, k * problem.dt)
    assert problem.cost(warm, grid, state_k, target) < \
        min(problem.cost(g, grid, state_k, target) for g in problem.guesses(state_k, target)) + 1.0
    with single_threaded_blas():
        res = problem.solve(grid, state_k, target, warm=warm)
    assert res.start == 0 and res.starts_run == 1, "a feasible warm start needs no cold start"
    assert res.iterations <= problem.warm_iterations
    assert np.linalg.norm(problem.planned_path(res.params, grid, state_k, target)[-1]
                          - target) < cfg["env"]["target_radius"]


def test_plan_many_threads_give_the_same_plans(cfg, problem):
    flow = uniform_flow(cfg)
    grids = [frozen_model(flow.data[0], flow.origin, flow.spacing)] * 3
    states = np.array([[-1.5, 1.0, 0.0, 0.0, 0.0], [-1.0, 0.5, 0.5, 1.0, 0.1], [-1.7, 1.4, -0.6, -2.0, 0.0]])
    targets = np.array([[3.0, 1.0, 0.0], [2.5, 0.3, -0.5], [4.4, 1.4, 0.7]])
    serial = plan_many(problem, grids, states, targets, threads=1)
    threaded = plan_many(problem, grids, states, targets, threads=2)
    for a, b in zip(serial, threaded):
        np.testing.assert_array_equal(a.params, b.params)


def test_single_threaded_blas_restores_thread_counts():
    from threadpoolctl import threadpool_limits

    import scipy.optimize  # noqa: F401 - scipy's own OpenBLAS, besides numpy's

    with threadpool_limits(limits=2, user_api="blas"):  # a known multi-threaded start, even on 1 core
        before = blas_thread_counts()
        assert len(before) >= 1 and max(before) == 2
        with single_threaded_blas():
            assert blas_thread_counts() == [1] * len(before)
        assert blas_thread_counts() == before


def test_cli_plans_pairs_and_reuses_the_cache(tmp_path):
    path = smoke_yaml(tmp_path)
    out = tmp_path / "plans"
    runner = CliRunner()
    result = runner.invoke(app, ["zermelo", "--config", str(path), "--out", str(out), "--n-pairs", "3"])
    assert result.exit_code == 0, result.output
    arrays, meta = read_plans(out)
    assert meta["solved"] == 3 and meta["cached"] == 0
    cfg = load_config(path)
    lo, hi = cfg["snapshots"]["test"]
    assert np.all((arrays["plan_snapshot"] >= lo) & (arrays["plan_snapshot"] < hi))
    record = json.loads((tmp_path / "manifest" / "smoke" / "zermelo.json").read_text())
    assert record["inputs"] == [] and len(record["params"]["settings"]) == 16  # the config as a hash, not a file
    again = runner.invoke(app, ["zermelo", "--config", str(path), "--out", str(out), "--n-pairs", "4"])
    assert again.exit_code == 0, again.output
    arrays2, meta2 = read_plans(out)
    assert meta2["cached"] == 3 and meta2["solved"] == 1
    np.testing.assert_array_equal(arrays2["params"][:3], arrays["params"])
    # a changed cost weight invalidates every cached plan
    changed = smoke_yaml(tmp_path, zermelo={"kappa": 10.0})
    third = runner.invoke(app, ["zermelo", "--config", str(changed), "--out", str(out), "--n-pairs", "2"])
    assert third.exit_code == 0, third.output
    assert json.loads((out / "plans.json").read_text())["solved"] == 2


def test_planning_snapshot_is_one_random_test_snapshot(cfg):
    flow = uniform_flow(cfg, n_times=4)
    snaps = planning_snapshots(cfg, flow, 200)
    assert set(np.unique(snaps)) == set(range(flow.first_snapshot, flow.first_snapshot + 4))
    np.testing.assert_array_equal(snaps, planning_snapshots(cfg, flow, 200))


def test_cli_bad_inputs(tmp_path):
    runner = CliRunner()
    path = smoke_yaml(tmp_path)
    out = tmp_path / "plans"
    result = runner.invoke(app, ["zermelo", "--config", str(path), "--out", str(out), "--n-pairs", "0"])
    assert result.exit_code != 0 and "--n-pairs 0" in str(result.exception)
    assert not out.exists()
    missing = tmp_path / "nope.yaml"
    result = runner.invoke(app, ["zermelo", "--config", str(missing), "--out", str(out)])
    assert result.exit_code != 0 and str(missing) in str(result.exception)
    result = runner.invoke(app, ["zermelo", "--config", str(path), "--out", str(out), "--index", str(tmp_path / "noidx")])
    assert result.exit_code != 0 and "noidx" in str(result.exception)
    assert not out.exists()
    bad = smoke_yaml(tmp_path, zermelo={"n_control_points": 2})
    result = runner.invoke(app, ["zermelo", "--config", str(bad), "--out", str(out)])
    assert isinstance(result.exception, UrbannavError) and "n_control_points" in str(result.exception)


def test_read_plans_names_the_missing_file(tmp_path):
    with pytest.raises(UrbannavError, match="plans.npz"):
        read_plans(tmp_path)


# ---- exact gradients, known optimum, feasibility, bad plans files (issue 12) ----------------------

def random_plan(problem, rng):
    return np.concatenate([rng.uniform(-0.8, 0.8, 2 * problem.n_cp), rng.uniform(0.2, 1.0, problem.n_cp),
                           [rng.uniform(0.15, 0.6)]])


@pytest.mark.parametrize("unsteady", [False, True])
def test_gradient_matches_central_differences(cfg, problem, unsteady):
    """Forward-mode dJ/dp equals central differences to 1e-5 relative, in a frozen snapshot and in the
    time-varying flow (time interpolation included), on random plans of the analytic test flow."""
    from urbannav_cli.env.episodes import make_flow

    flow = make_flow(cfg, None, "test")
    rng = np.random.default_rng(7)
    for trial in range(4):
        model = (unsteady_model(flow, flow.t0 + 0.37 * flow.dt * (trial + 1)) if unsteady
                 else frozen_model(flow.data[trial % flow.n_times], flow.origin, flow.spacing))
        state0 = np.array([rng.uniform(-1.8, -0.6), rng.uniform(0.3, 1.4), rng.uniform(-0.7, 0.7),
                           rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)])
        target = np.array([rng.uniform(2.2, 4.6), rng.uniform(0.2, 1.4), rng.uniform(-0.7, 0.7)])
        params = random_plan(problem, rng)
        grad = np.empty(problem.n_params)
        j, _ = problem.cost_and_gradient(params, model, state0, target, grad)
        assert j == pytest.approx(problem.cost(params, model, state0, target), rel=1e-14)
        fd = np.empty_like(grad)
        for i in range(problem.n_params):
            step = np.zeros_like(params)
            step[i] = 1e-6
            fd[i] = (problem.cost(params + step, model, state0, target)
                     - problem.cost(params - step, model, state0, target)) / 2e-6
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


def test_frozen_rollout_value_equals_the_trilinear_reference(cfg, problem):
    """The gradient-carrying rollout gives the cost of the plain trilinear rollout :func:`plan_cost`."""
    from urbannav_cli.env.episodes import make_flow

    flow = make_flow(cfg, None, "test")
    rng = np.random.default_rng(1)
    params = random_plan(problem, rng)
    state0, target = np.array([-1.5, 0.8, 0.2, 0.1, 0.0]), np.array([3.5, 0.9, -0.2])
    grid = np.ascontiguousarray(flow.data[1])
    reference = ro.plan_cost(params, problem.knots, state0, target, grid, flow.origin, flow.spacing,
                             problem.buildings, problem.lower, problem.upper, problem.weights,
                             np.empty((problem.max_steps + 1, 3)))
    assert problem.cost(params, frozen_model(grid, flow.origin, flow.spacing), state0, target) == \
        pytest.approx(reference, rel=1e-13)


def test_still_air_without_buildings_recovers_the_straight_line_at_full_thrust(tmp_path):
    """Known optimum: no flow, no buildings, facing the target → fly straight at V_max for
    T_f = (d − e*) / V_max, e* = (1 + r V_max²/2) / (2 κ V_max) the optimal terminal miss."""
    cfg = load_config(smoke_yaml(tmp_path, domain={"buildings": []}, zermelo={"ftol": 1e-10}))
    problem = ZermeloProblem.from_config(cfg)
    still = uniform_flow(cfg, u=(0.0, 0.0, 0.0))
    model = frozen_model(still.data[0], still.origin, still.spacing)
    start, target = np.array([-1.5, 2.0, -0.3]), np.array([3.5, 2.4, 0.4])
    delta = target - start
    state0 = np.array([*start, np.arctan2(delta[2], delta[0]), np.arctan2(delta[1], np.hypot(delta[0], delta[2]))])
    with single_threaded_blas():
        res = problem.solve(model, state0, target)
    n, v_max = problem.n_cp, cfg["env"]["speed_max"]
    assert res.converged and res.feasible
    np.testing.assert_allclose(res.params[2 * n:3 * n], 1.0, atol=1e-4)  # full thrust throughout
    np.testing.assert_allclose(res.params[:2 * n], 0.0, atol=1e-3)  # no turn
    kappa, r_thrust = cfg["zermelo"]["kappa"], cfg["zermelo"]["control_weights"][2]
    miss = (1.0 + 0.5 * r_thrust * v_max ** 2) / (2.0 * kappa * v_max)
    assert res.params[3 * n] * problem.t_max == pytest.approx((np.linalg.norm(delta) - miss) / v_max, abs=1e-3)
    path = problem.planned_path(res.params, model, state0, target)
    off_line = np.linalg.norm(np.cross(path - start, delta / np.linalg.norm(delta)), axis=1)
    assert off_line.max() < 1e-3


def test_a_plan_reported_feasible_replays_to_success_in_its_frozen_snapshot(tmp_path):
    """Feasible plans, replayed by the env itself in their frozen planning snapshot, reach the target.

    The flow is a linear shear (where trilinear and the env's Catmull-Rom agree) and the env uses
    the planner's substeps, so the env replay is the planner's own model."""
    cfg = load_config(smoke_yaml(tmp_path))
    cfg["env"] = {**cfg["env"], "substeps": cfg["zermelo"]["substeps"]}
    problem = ZermeloProblem.from_config(cfg)
    dom = cfg["domain"]
    first = cfg["snapshots"]["test"][0]
    flow = from_function(lambda x, y, z, t: (0.3 + 0.25 * y, 0.02 * x, -0.05 + 0.03 * y),
                         [dom["x"][0], dom["y"][0], dom["z"][0]], [dom["x"][1], dom["y"][1], dom["z"][1]],
                         cfg["grid"]["shape"], (first + np.arange(2)) * cfg["snapshots"]["dt"])
    flow = flow._replace(first_snapshot=first, data=np.ascontiguousarray(np.repeat(flow.data[:1], 2, axis=0)))
    model = frozen_model(flow.data[0], flow.origin, flow.spacing)
    states = np.array([[-1.5, 0.5, 0.0, 0.0, 0.0], [-1.2, 1.2, 0.5, 0.4, 0.1], [-1.7, 0.3, -0.4, -0.3, 0.0],
                       [-0.8, 0.6, 0.1, 3.0, 0.0]])
    targets = np.array([[3.0, 0.4, 0.0], [2.5, 0.3, -0.5], [4.4, 1.2, 0.5], [2.4, 0.5, 0.0]])
    results = plan_many(problem, [model] * len(states), states, targets, threads=1)
    feasible = [r.feasible for r in results]
    assert sum(feasible) >= 3
    venv = UrbanFlowNavVec(len(states), cfg=cfg, flow=flow, split="test", autoreset=False)
    venv.reset(seed=0, options={"start": states[:, :3], "target": targets, "heading": states[:, 3:],
                                "snapshot": np.full(len(states), first)})
    actions = np.stack([problem.actions(r.params) for r in results])
    for k in range(problem.max_steps):
        venv.step(actions[:, k])
        if not venv.batch.active.any():
            break
    outcome = venv.batch.episode_totals()["outcome"]
    for r, o, s0, tg in zip(results, outcome, states, targets):
        assert problem.replay(r.params, model, s0, tg)[0] == o
        if r.feasible:
            assert o == 1


def plans_dir_for(tmp_path, n=2, **sections):
    path = smoke_yaml(tmp_path, **sections)
    out = tmp_path / "plans"
    result = CliRunner().invoke(app, ["zermelo", "--config", str(path), "--out", str(out), "--n-pairs", str(n)])
    assert result.exit_code == 0, result.output
    return path, out


def test_corrupted_plans_are_refused_with_one_line_naming_the_file(tmp_path):
    """Any flipped byte of plans.npz (header, array data, central directory) is refused by read_plans,
    by `urbannav evaluate` and by the `urbannav zermelo` cache, with one line naming the file."""
    path, out = plans_dir_for(tmp_path)
    npz = out / "plans.npz"
    original = npz.read_bytes()
    for pos in (10, 100, len(original) // 3, len(original) // 2, len(original) - 30):
        data = bytearray(original)
        data[pos] ^= 0xFF
        npz.write_bytes(bytes(data))
        with pytest.raises(UrbannavError) as err:
            read_plans(out)
        assert str(npz) in str(err.value) and "\n" not in str(err.value)
    result = CliRunner().invoke(app, ["evaluate", "--config", str(path), "--method", "zermelo", "--plans", str(out),
                                      "--out", str(tmp_path / "eval.csv")])
    assert isinstance(result.exception, UrbannavError) and str(npz) in str(result.exception)
    assert not (tmp_path / "eval.csv").exists()
    result = CliRunner().invoke(app, ["zermelo", "--config", str(path), "--out", str(out), "--n-pairs", "2"])
    assert isinstance(result.exception, UrbannavError) and str(npz) in str(result.exception)
    (out / "plans.json").write_text("{not json")
    with pytest.raises(UrbannavError, match="plans.json"):
        read_plans(out)


def test_plans_of_another_config_or_model_are_refused(tmp_path):
    path, out = plans_dir_for(tmp_path, zermelo={"kappa": 10.0})
    other = smoke_yaml(tmp_path)  # same profile, default kappa
    result = CliRunner().invoke(app, ["evaluate", "--config", str(other), "--method", "zermelo", "--plans", str(out),
                                      "--out", str(tmp_path / "eval.csv")])
    assert isinstance(result.exception, UrbannavError)
    assert str(out / "plans.npz") in str(result.exception) and "config hash" in str(result.exception)
    result = CliRunner().invoke(app, ["evaluate", "--config", str(path), "--method", "zermelo-clairvoyant",
                                      "--plans", str(out), "--out", str(tmp_path / "eval.csv")])
    assert isinstance(result.exception, UrbannavError) and "clairvoyant" in str(result.exception)
    assert not (tmp_path / "eval.csv").exists()


def test_plans_record_convergence_and_own_model_feasibility(tmp_path):
    """Every plan row says converged / iterations / cost / feasible, and ``feasible`` is the
    own-model replay (outcome 1) of its params."""
    from urbannav_cli.env.episodes import make_flow, sample_pairs
    from urbannav_cli.zermelo.plans import initial_states, plan_models

    path, out = plans_dir_for(tmp_path, n=3)
    arrays, meta = read_plans(out)
    cfg = load_config(path)
    problem = ZermeloProblem.from_config(cfg)
    flow = make_flow(cfg, None, "test")
    pairs = sample_pairs(cfg, 3, int(cfg["evaluate"]["seed"]), split="test")
    models = plan_models(flow, pairs, arrays["plan_snapshot"], "frozen-random")
    for i, (m, s0) in enumerate(zip(models, initial_states(pairs))):
        outcome = problem.replay(arrays["params"][i], m, s0, pairs["target"][i])[0]
        assert outcome == arrays["model_outcome"][i] and arrays["feasible"][i] == (outcome == 1)
        assert arrays["cost"][i] == pytest.approx(problem.cost(arrays["params"][i], m, s0, pairs["target"][i]))
    assert meta["feasible"] == int(arrays["feasible"].sum()) and meta["converged"] == int(arrays["converged"].sum())
    assert np.all(arrays["iterations"] >= 1)


def test_report_shows_convergence_and_the_decomposition(tmp_path):
    """The report's Zermelo section: plan statistics read from the plans, one decomposition row per
    protocol present, Table 1's failure column and footnote, and no claim the tables do not show."""
    from urbannav_cli.report.cli import build_report
    from urbannav_cli.report.metrics import read_csv

    path = smoke_yaml(tmp_path, evaluate={"n_pairs": 3})
    res = tmp_path / "results"
    runner = CliRunner()
    for model, name in (("frozen-random", "zermelo_plans"), ("frozen-start", "zermelo_plans_start")):
        r = runner.invoke(app, ["zermelo", "--config", str(path), "--out", str(res / name), "--model", model])
        assert r.exit_code == 0, r.output
    for method, plans in (("zermelo", "zermelo_plans"), ("zermelo-start", "zermelo_plans_start"), ("straight", None)):
        args = ["evaluate", "--config", str(path), "--method", method, "--out", str(res / "eval" / f"{method}.csv")]
        r = runner.invoke(app, args + (["--plans", str(res / plans)] if plans else []))
        assert r.exit_code == 0, r.output
    out = tmp_path / "report"
    out.mkdir()
    metrics = build_report(load_config(path), res, out)
    arrays, _ = read_plans(res / "zermelo_plans")
    z = metrics["zermelo"]
    assert z["plans"]["frozen-random"]["feasible"] == pytest.approx(100.0 * arrays["feasible"].mean())
    rows = {r["row"]: r for r in z["decomposition"]}
    assert set(rows) == {"1", "2", "3"}
    own = arrays["model_outcome"]
    assert rows["1"]["success"] == pytest.approx(100.0 * np.mean(own == 1))
    table = read_csv(res / "eval" / "zermelo-start.csv", ("success",))
    assert rows["3"]["success"] == pytest.approx(100.0 * table["success"].mean())
    md = (out / "report.md").read_text()
    assert "Zermelo: what open-loop execution costs" in md and "Failure % (ours)¹" in md
    assert "counts every failure" in md and "supports the paper's claim" not in md


# ---- starts deep in the penalty, fallback starts (issue 12) -------------------------------------

def test_a_start_deep_in_the_collision_penalty_is_left(cfg, problem):
    """From the "right" start of this pair (J(x0) ~ 1.6e4, through the collision penalty) SLSQP on
    the unscaled J stalled at the start, reporting success; on J / J(x0) it makes progress."""
    flow = uniform_flow(cfg, u=(0.0, 0.0, 0.0))
    model = frozen_model(flow.data[0], flow.origin, flow.spacing)
    state0, target = np.array([-1.5, 0.5, 0.1, 0.0, 0.0]), np.array([3.0, 0.3, 0.0])
    x0 = problem.guesses(state0, target)[3]
    with single_threaded_blas():
        params, j, nit, converged, j0 = problem._slsqp(x0, model, state0, target, problem.max_iterations)
    assert j0 == pytest.approx(problem.cost(x0, model, state0, target)) and j0 > 1e4
    assert j < j0 / 10 and nit > 5
    assert j == pytest.approx(problem.cost(params, model, state0, target))


def test_fallback_starts_run_only_while_no_start_is_feasible(cfg, monkeypatch):
    """With only the start "right" feasible, ``starts: 1`` stops after one start without fallback
    starts, and with ``fallback_starts: 5`` goes on in initial-cost order up to that start, keeps it
    and stops there; a feasible first start runs no fallback start."""
    problem = ZermeloProblem.from_config({**cfg, "zermelo": {**cfg["zermelo"], "starts": 1}})
    flow = uniform_flow(cfg, u=(0.0, 0.0, 0.0))
    model = frozen_model(flow.data[0], flow.origin, flow.spacing)
    state0, target = np.array([-1.5, 0.5, 0.1, 0.0, 0.0]), np.array([3.0, 0.3, 0.0])
    guesses = problem.guesses(state0, target)
    order = list(np.argsort([problem.cost(g, model, state0, target) for g in guesses], kind="stable"))
    assert order[0] != 3  # "right" is not the first start

    def fake_slsqp(x0, *args):  # no optimisation: each start ends where it began
        return np.array(x0), float(np.sum(x0 ** 2)), 1, True, float(np.sum(x0 ** 2))

    monkeypatch.setattr(problem, "_slsqp", fake_slsqp)
    for feasible_start in (3, order[0]):
        monkeypatch.setattr(problem, "feasible", lambda p, *a, k=feasible_start: bool(np.array_equal(p, guesses[k])))
        without = problem.solve(model, state0, target, fallback_starts=1)
        with_fallback = problem.solve(model, state0, target, fallback_starts=5)
        assert without.starts_run == 1 and without.start == 1 + order[0]
        assert with_fallback.feasible and with_fallback.start == 1 + feasible_start
        assert with_fallback.starts_run == order.index(feasible_start) + 1
        assert without.feasible == (feasible_start == order[0])


def test_report_counts_the_infeasible_plans_another_method_solves(tmp_path):
    """The report names how many own-model-infeasible plans sit on pairs some method solves in the env."""
    from urbannav_cli.report.zermelo import solved_elsewhere, statements
    from urbannav_cli.zermelo.plans import write_plans

    _, out = plans_dir_for(tmp_path, n=3)
    arrays, meta = read_plans(out)
    arrays["feasible"] = np.array([False, True, False])
    res = tmp_path / "results"
    (res / "zermelo_plans").mkdir(parents=True)
    write_plans(res / "zermelo_plans", arrays, meta)
    table = tmp_path / "straight.csv"
    table.write_text("pair_id,success\n0,1\n1,1\n2,0\n")
    found = solved_elsewhere(res, {"methods": {"straight": {"tables": {"None": str(table)}}}})
    assert found == {"infeasible": [0, 2], "solved_by": {"straight": [0]}, "solved_by_none": [2]}
    text = " ".join(statements({"plans": {}, "decomposition": [], "infeasible": found}))
    assert "2 paper-protocol plans are infeasible" in text and "on 1 of these pairs" in text and "on 1 none" in text
