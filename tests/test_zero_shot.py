"""Zero-shot evaluation conditions: sensor noise (env/noise.py), the wind scale, --condition; the
nominal condition is bit for bit the evaluation without them; the eval table's thrust/smoothness columns."""

from __future__ import annotations

import numpy as np
import pytest

from urbannav_cli.common.config import load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.env import kernels as K
from urbannav_cli.env.episodes import make_flow
from urbannav_cli.env.noise import SensorNoise, sensor_noise
from urbannav_cli.env.vector_env import UrbanFlowNavVec
from urbannav_cli.evaluate.controllers import StraightController
from urbannav_cli.evaluate.protocol import evaluate_method, evaluation_pairs, scaled_flow, with_condition
from urbannav_cli.evaluate.runner import run_episodes

N = 12


@pytest.fixture(scope="module")
def cfg():
    c = load_config("config/smoke.yaml")
    c["evaluate"]["n_pairs"] = N
    return c


@pytest.fixture(scope="module")
def flow(cfg):
    return make_flow(cfg, None, split="test")


def _straight(cfg):
    return StraightController(cfg["env"]["speed_max"], cfg["env"]["turn_max"])


def _rollout(cfg, flow, obs_mode, noise, steps=6):
    """Observations of N UAVs flown straight for ``steps`` steps with sensor model ``noise``."""
    pairs = evaluation_pairs(cfg)
    venv = UrbanFlowNavVec(N, cfg=cfg, flow=flow, split="test", obs_mode=obs_mode, autoreset=False, sensor_noise=noise)
    obs, _ = venv.reset(seed=0, options={k: pairs[k] for k in ("start", "target", "snapshot", "heading")})
    seen, states = [obs], [venv.batch.state.copy()]
    ctrl = _straight(cfg)
    for step in range(steps):
        obs, *_ = venv.step(ctrl.act(venv, obs, step))
        seen.append(obs)
        states.append(venv.batch.state.copy())
    return seen, states


def _main(o):
    return o["main_obs"] if isinstance(o, dict) else o


def test_nominal_condition_is_bit_identical_to_no_condition(cfg, flow):
    """noise 0 and wind scale 1 (the defaults): the nominal table equals the one of today's code path."""
    assert sensor_noise(cfg["evaluate"]["sensor_noise"]) is None
    assert scaled_flow(flow, 1.0) is flow
    nominal = with_condition(cfg, "nominal")
    assert nominal is cfg
    today, _ = run_episodes(cfg, flow, evaluation_pairs(cfg), _straight(cfg), n_trajectories=0)
    table, _, _ = evaluate_method(nominal, "straight")
    for key in today:
        np.testing.assert_array_equal(table[key], today[key], err_msg=key)


def test_zero_sigma_noise_model_leaves_every_observation_unchanged(cfg, flow):
    clean, _ = _rollout(cfg, flow, "dict", None)
    zero, _ = _rollout(cfg, flow, "dict", SensorNoise(0.0, 0.0, 0.0, seed=3))
    for a, b in zip(clean, zero):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


def test_displaced_kernel_with_zero_offset_rewrites_the_same_observation(cfg, flow):
    venv = UrbanFlowNavVec(N, cfg=cfg, flow=flow, split="test", autoreset=False)
    obs, _ = venv.reset(seed=1)
    core = venv.batch
    again = obs.copy()
    K.main_obs_displaced(again, core.state, core.target, np.zeros((N, 3)), core.spec.params, core.rays)
    np.testing.assert_array_equal(again, obs)


def test_noise_is_bounded_seeded_and_leaves_the_true_state_alone(cfg, flow):
    noise = dict(rays=0.05, position=0.05, velocity=0.05)
    clean, states = _rollout(cfg, flow, "dict", None)
    noisy, noisy_states = _rollout(cfg, flow, "dict", SensorNoise(**noise, seed=7))
    again, _ = _rollout(cfg, flow, "dict", SensorNoise(**noise, seed=7))
    other, _ = _rollout(cfg, flow, "dict", SensorNoise(**noise, seed=8))
    n_prop = K.N_PROPRIO
    np.testing.assert_array_equal(states[0], noisy_states[0])
    for c, n, a, o in zip(clean, noisy, again, other):
        for key in c:
            np.testing.assert_array_equal(n[key], a[key])  # same seed, same bits
        assert not np.array_equal(n["main_obs"], o["main_obs"])  # another seed, other noise
        ray_diff = n["main_obs"][:, n_prop:] - c["main_obs"][:, n_prop:]
        assert np.all(np.abs(ray_diff) <= 0.05 + 1e-6) and np.abs(ray_diff).max() > 0
        assert np.all((n["main_obs"][:, n_prop:] >= 0) & (n["main_obs"][:, n_prop:] <= 1))
        np.testing.assert_array_equal(n["main_obs"][:, :2], c["main_obs"][:, :2])  # heading, pitch exact
        assert not np.array_equal(n["main_obs"][:, 5:8], c["main_obs"][:, 5:8])  # position-derived
        dv = n["flow_obs"] - c["flow_obs"]
        assert 0.02 < dv.std() < 0.08  # Gaussian s.d. 0.05 U_inf
        break  # first observation: same true state in both runs


def test_noise_condition_changes_outcomes_deterministically(cfg):
    noisy_cfg = with_condition(cfg, "noise")
    assert noisy_cfg["evaluate"]["sensor_noise"]["rays"] == 0.05 and cfg["evaluate"]["sensor_noise"]["rays"] == 0.0
    a, _, _ = evaluate_method(noisy_cfg, "straight")
    b, _, _ = evaluate_method(noisy_cfg, "straight")
    nominal, _, _ = evaluate_method(cfg, "straight")
    np.testing.assert_array_equal(a["return"], b["return"])
    assert not np.array_equal(a["return"], nominal["return"])
    np.testing.assert_array_equal(a["start_x"], nominal["start_x"])  # the same pairs


def test_wind_condition_scales_the_whole_field(cfg, flow):
    wind = with_condition(cfg, "wind")
    assert wind["evaluate"]["wind_scale"] == 1.2
    scaled = scaled_flow(flow, 1.2)
    np.testing.assert_allclose(scaled.data, flow.data * np.float32(1.2), rtol=1e-6)
    assert scaled.data.dtype == np.float32
    a, _, _ = evaluate_method(wind, "straight")
    nominal, _, _ = evaluate_method(cfg, "straight")
    assert not np.array_equal(a["energy"], nominal["energy"])


def test_unknown_condition_and_bad_noise_are_one_line_errors(cfg):
    with pytest.raises(UrbannavError, match="--condition 'gale': not in evaluate.conditions"):
        with_condition(cfg, "gale")
    with pytest.raises(UrbannavError, match=r"evaluate.sensor_noise.rays: expected a number >= 0"):
        sensor_noise({"rays": -0.1, "position": 0.0, "velocity": 0.0, "seed": 0})


def test_thrust_and_action_change_columns(cfg, flow):
    """The straight line flies at V_max with a constant thrust: thrust = V_max; its heading
    corrections make action_change small but >= 0; every start/target column matches the pairs."""
    table, _ = run_episodes(cfg, flow, evaluation_pairs(cfg), _straight(cfg), n_trajectories=0)
    np.testing.assert_allclose(table["thrust"], cfg["env"]["speed_max"])
    ok = table["steps"] > 1
    assert np.all(table["action_change"][ok] >= 0) and np.all(table["action_change"][ok] < 1)
    pairs = evaluation_pairs(cfg)
    np.testing.assert_array_equal(table["target_z"], pairs["target"][:, 2])
