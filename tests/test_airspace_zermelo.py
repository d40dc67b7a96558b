"""The receding-horizon Zermelo of a shared airspace (docs/multi.md, "Evaluation against N"): a plan
keeps out of the boxes added to it, each UAV re-plans around cubes at the other flying UAVs' present
positions (its own cube left out), and without the option the re-plans ignore the others. Still air,
no buildings unless said, smoke sizes; the CLI and the N = 1 rows are in tests/test_multi_eval.py."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import smoke_yaml, uniform_flow
from urbannav_cli.common.config import load_config
from urbannav_cli.env.episodes import make_flow
from urbannav_cli.env.vector_env import UrbanFlowNavVec
from urbannav_cli.evaluate.airspace import airspace_sets, flown_config
from urbannav_cli.evaluate.controllers import RecedingHorizonController, neighbour_boxes
from urbannav_cli.evaluate.runner import run_episodes
from urbannav_cli.zermelo import rollout as ro
from urbannav_cli.zermelo.planner import ZermeloProblem, frozen_model, plan_many

SEPARATION = 0.3
NO_BOXES = np.empty((0, 3, 2))


@pytest.fixture(scope="module")
def still(tmp_path_factory):
    """(config without buildings in airspaces of two UAVs, its problem, the still-air flow of the test split)."""
    tmp = tmp_path_factory.mktemp("still")
    cfg = load_config(smoke_yaml(tmp, domain={"buildings": []},
                                 env={"airspace": {"n_uavs": 2, "separation": SEPARATION}}))
    return cfg, ZermeloProblem.from_config(cfg), uniform_flow(cfg, (0.0, 0.0, 0.0), split="test")


def facing(start, target) -> np.ndarray:
    """The state (5,) at ``start`` facing ``target``: (x, y, z, ψ, ϑ)."""
    d = np.asarray(target) - np.asarray(start)
    return np.array([*start, np.arctan2(d[2], d[0]), np.arctan2(d[1], np.hypot(d[0], d[2]))])


def clearance(path: np.ndarray, box: np.ndarray) -> float:
    """The least signed distance (h) of the polyline ``path`` (n, 3), densified 20 times, to ``box`` (3, 2)."""
    fine = np.concatenate([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])])
    return min(ro.box_distance(*p, box) for p in fine)


def cube(centre, half: float = SEPARATION) -> np.ndarray:
    return np.stack([np.asarray(centre) - half, np.asarray(centre) + half], axis=-1)


def test_a_plan_keeps_out_of_a_box_added_to_it_and_goes_through_it_without(still):
    cfg, problem, flow = still
    model = frozen_model(flow.data[0], flow.origin, flow.spacing)
    state0, target = facing([-1.5, 1.0, 0.0], [3.5, 1.0, 0.0]), np.array([3.5, 1.0, 0.0])
    box = cube([1.0, 1.05, 0.02])  # on the straight line, a little off its middle
    states, targets = np.stack([state0] * 2), np.stack([target] * 2)
    free, around = plan_many(problem, [model] * 2, states, targets, threads=1, obstacles=[NO_BOXES, box[None]])
    assert clearance(problem.planned_path(free.params, model, state0, target), box) < 0.0
    assert around.feasible and clearance(problem.planned_path(around.params, model, state0, target), box) > 0.0
    path = problem.planned_path(around.params, model, state0, target)
    assert np.linalg.norm(path[-1] - target) < cfg["env"]["target_radius"]
    # the box is an obstacle of the feasibility replay too; no boxes: the very same problem and plan
    assert not problem.with_obstacles(box[None]).feasible(free.params, model, state0, target)
    assert problem.with_obstacles(NO_BOXES) is problem
    alone = plan_many(problem, [model], states[:1], targets[:1], threads=1)[0]
    np.testing.assert_array_equal(alone.params, free.params)


def test_the_cubes_are_the_other_flying_uavs_of_the_airspace_less_one_holding_the_uav():
    # two airspaces of three UAVs: rows 0-2 and 3-5; row 5 has ended
    position = np.array([[0.0, 1.0, 0.0], [0.5, 1.0, 0.0], [0.1, 1.1, 0.0],
                         [3.0, 1.0, 0.0], [3.0, 1.0, 0.8], [0.0, 1.0, 0.0]])
    flying = np.array([True, True, True, True, True, False])
    boxes, left_out = neighbour_boxes(position, flying, np.array([0, 1, 3, 4]), 3, 0.2)
    np.testing.assert_allclose(boxes[0], cube([0.5, 1.0, 0.0], 0.2)[None])  # row 2 holds row 0: left out
    np.testing.assert_allclose(boxes[1], np.stack([cube(position[0], 0.2), cube(position[2], 0.2)]))
    np.testing.assert_allclose(boxes[2], cube(position[4], 0.2)[None])  # the ended row 5 is no obstacle,
    np.testing.assert_allclose(boxes[3], cube(position[3], 0.2)[None])  # nor row 0 of the other airspace
    assert left_out == 1
    alone, none = neighbour_boxes(position[:1], flying[:1], np.array([0]), 1, 0.2)
    assert alone[0].shape == (0, 3, 2) and none == 0


def test_a_replan_goes_around_the_other_uav_of_the_airspace_with_the_option_and_through_it_without(still):
    """UAV 1 stands on UAV 0's straight line: UAV 0's first re-plan keeps out of UAV 1's cube only
    when the others are obstacles."""
    cfg, problem, flow = still
    start = np.array([[-1.5, 1.0, 0.0], [1.0, 1.05, 0.02]])
    target = np.array([[3.5, 1.0, 0.0], [3.5, 2.0, 0.5]])
    states = np.stack([facing(s, t) for s, t in zip(start, target)])
    initial = np.stack([problem.guesses(s, t)[0] for s, t in zip(states, target)])  # the straight lines
    model = frozen_model(flow.data[0], flow.origin, flow.spacing)
    plans = {}
    for avoid in (None, (2, SEPARATION)):
        venv = UrbanFlowNavVec(2, cfg=cfg, flow=flow, split="test", autoreset=False)
        obs, _ = venv.reset(seed=0, options={"start": start, "target": target, "heading": states[:, 3:],
                                             "snapshot": np.full(2, flow.first_snapshot)})
        controller = RecedingHorizonController(problem, flow, initial, 5, threads=1, avoid=avoid)
        controller.start(venv)
        controller.act(venv, obs, 0)
        assert controller.n_replans == 2 and controller.cubes_left_out == 0
        plans[avoid] = controller.params[0]
    other = cube(start[1])
    assert clearance(problem.planned_path(plans[None], model, states[0], target[0]), other) < 0.0
    assert clearance(problem.planned_path(plans[(2, SEPARATION)], model, states[0], target[0]), other) > 0.0


def test_without_the_option_the_uavs_of_an_airspace_replan_as_if_alone(tmp_path):
    """Without ``avoid`` a UAV's re-plans ignore the others: in airspaces of two UAVs each flies the
    path it flies alone, until its episode ends (in a conflict, possibly). Analytic flow, buildings."""
    cfg = load_config(smoke_yaml(tmp_path, env={"airspace": {"n_uavs": 2, "separation": SEPARATION}}))
    flow = make_flow(cfg, None, split="test")
    problem = ZermeloProblem.from_config(cfg)
    pairs = airspace_sets(cfg, 2, 2, 7)
    states = np.concatenate([pairs["start"], pairs["heading"]], axis=1)
    initial = np.stack([problem.guesses(s, t)[0] for s, t in zip(states, pairs["target"])])
    flights = {}
    for n_uavs in (1, 2):
        flown = flown_config(cfg, n_uavs, 0)
        controller = RecedingHorizonController(problem, flow, initial, int(cfg["zermelo"]["replan_every"]), threads=1)
        flights[n_uavs] = run_episodes(flown, flow, pairs, controller, n_trajectories=4)
    (alone, alone_traj), (together, together_traj) = flights[1], flights[2]
    assert (together["steps"] <= alone["steps"]).all() and together["steps"].min() > 1
    for i, steps in enumerate(together["steps"]):
        np.testing.assert_array_equal(together_traj["positions"][i, :steps + 1],
                                      alone_traj["positions"][i, :steps + 1])
