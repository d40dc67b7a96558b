"""The receding-horizon Zermelo of a shared airspace (docs/multi.md, "Evaluation against N"): a plan
keeps out of the boxes added to it. Still air, no buildings, smoke sizes."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import smoke_yaml, uniform_flow
from urbannav_cli.common.config import load_config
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
