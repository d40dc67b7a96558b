"""The shared airspace's APIs (docs/multi.md): the PettingZoo ParallelEnv passes PettingZoo's own
parallel API test, and gives the numbers of the batched vector form that training uses."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from urbannav_cli.common.config import load_config
from urbannav_cli.common.vocabulary import Outcome
from urbannav_cli.env import UrbanFlowNavVec, make_flow
from urbannav_cli.env.cli import go_to_target

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test  # noqa: E402

from urbannav_cli.env.multi import UrbanAirspace  # noqa: E402

N = 4


@pytest.fixture(scope="module")
def cfg():
    return load_config(overrides={"env": {"airspace": {"n_uavs": N, "separation": 0.3, "neighbours": 2}}})


@pytest.mark.parametrize("obs_mode", ["flat", "dict"])
def test_urban_airspace_passes_pettingzoo_parallel_api_test(cfg, obs_mode):
    """PettingZoo's checker, with its warnings (an agent given values after it ended, a live agent given
    none) made errors."""
    env = UrbanAirspace(cfg, obs_mode=obs_mode)
    assert env.possible_agents == ["uav_0", "uav_1", "uav_2", "uav_3"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=120)


def test_the_vector_form_flies_airspaces_as_the_parallel_env_does(cfg):
    """Airspace a of UrbanFlowNavVec(2 N) reset with seed 3 (SAME_STEP, as training runs it) against
    UrbanAirspace reset with seed 3 + a N: the same observations, rewards, flags and outcomes, bit for
    bit, under a go-to-target controller with noise, until every UAV of both airspaces has ended."""
    flow = make_flow(cfg)
    vec = UrbanFlowNavVec(2 * N, cfg, flow=flow, parallel=True)
    obs, _ = vec.reset(seed=3)
    pars = [UrbanAirspace(cfg, flow=flow) for _ in range(2)]
    par_obs = [par.reset(seed=3 + a * N)[0] for a, par in enumerate(pars)]
    for a in range(2):
        np.testing.assert_array_equal(np.stack([par_obs[a][f"uav_{i}"] for i in range(N)]), obs[a * N:a * N + N])
    rng = np.random.default_rng(0)
    outcomes = set()
    spec = vec.nav_spec
    for _ in range(spec.max_steps):
        if not any(par.agents for par in pars):
            break
        actions = go_to_target(obs, 0.6 * spec.speed_max, spec.turn_max) + rng.normal(0.0, 0.2, (2 * N, 3))
        obs, reward, term, trunc, info = vec.step(actions)
        final = np.where(info.get("_final_obs", np.zeros(2 * N, bool))[:, None], info.get("final_obs", obs), obs)
        for a, par in enumerate(pars):
            live = list(par.agents)
            if not live:  # this airspace's episode is over (the vector form has started its next one)
                continue
            p_obs, p_rew, p_term, p_trunc, p_info = par.step({u: actions[a * N + int(u[4:])] for u in live})
            assert sorted(p_obs) == live
            for agent in live:
                row = a * N + int(agent[4:])
                np.testing.assert_array_equal(p_obs[agent], final[row])
                assert (p_rew[agent], p_term[agent], p_trunc[agent]) == (reward[row], term[row], trunc[row])
                assert p_info[agent]["outcome"] == info["outcome"][row]
                assert p_info[agent]["r_conflict"] == info["r_conflict"][row]
                outcomes.add(int(info["outcome"][row]))
            idle = [a * N + i for i in range(N) if f"uav_{i}" not in live]
            assert not info["active"][idle].any()
    assert not any(par.agents for par in pars)
    assert Outcome.SUCCESS in outcomes and len(outcomes) >= 3, outcomes


def test_a_missing_action_is_refused(cfg):
    from urbannav_cli.common.errors import UrbannavError

    env = UrbanAirspace(cfg)
    env.reset(seed=0)
    with pytest.raises(UrbannavError, match="step: no action for uav_3"):
        env.step({f"uav_{i}": np.zeros(3) for i in range(3)})
