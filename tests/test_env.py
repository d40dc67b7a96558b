"""UrbanFlowNav: physics (straight flight, drift, turn rates, energy, walls), sensors, reward terms,
episodes and the split rule, batched == single, bad input, gymnasium/SB3 checkers, rendering."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import urbannav_cli.env as uenv
from urbannav_cli.common.config import deep_merge, load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.env import UrbanFlowNav, UrbanFlowNavVec, make_flow, sample_pairs
from urbannav_cli.env import kernels as K
from urbannav_cli.env.analytic_flow import analytic_velocity
from urbannav_cli.flow.dense import from_function

from helpers import uniform_flow


@pytest.fixture(scope="module")
def cfg(repo):
    return load_config(repo / "config" / "smoke.yaml")


def fixed(start, heading=(0.0, 0.0), target=(4.0, 2.5, 0.9), snapshot=0):
    return {"start": np.array(start, float), "target": np.array(target, float), "snapshot": snapshot,
            "heading": np.array(heading, float)}


DT = 0.0875


# ---------------------------------------------------------------- physics
def test_zero_flow_constant_thrust_flies_straight_at_speed_v(cfg):
    env = UrbanFlowNav(cfg, flow=uniform_flow(cfg, (0.0, 0.0, 0.0)))
    yaw, pitch, speed = 0.3, 0.2, 1.5
    start = np.array([-1.8, 1.6, -0.5])
    env.reset(seed=0, options=fixed(start, (yaw, pitch)))
    e = np.array([math.cos(pitch) * math.cos(yaw), math.sin(pitch), math.cos(pitch) * math.sin(yaw)])
    for k in range(1, 6):
        _, _, term, trunc, info = env.step(np.array([speed, 0.0, 0.0], np.float32))
        assert not term and not trunc
        np.testing.assert_allclose(env.uav_state[:3], start + speed * k * DT * e, atol=1e-12)
        np.testing.assert_allclose(env.uav_state[3:6], speed * e, atol=1e-12)  # u_g = V e
        assert info["path_length"] == pytest.approx(speed * DT, abs=1e-12)
        assert info["energy"] == pytest.approx(speed * DT, abs=1e-12)


def test_uniform_flow_drift_is_exact(cfg):
    wind = np.array([0.75, -0.125, 0.375])  # float32-exact
    env = UrbanFlowNav(cfg, flow=uniform_flow(cfg, wind))
    start = np.array([-1.8, 2.0, 0.0])
    env.reset(seed=0, options=fixed(start, (1.0, -0.3)))
    for k in range(1, 5):
        _, _, _, _, info = env.step(np.zeros(3, np.float32))
        np.testing.assert_allclose(env.uav_state[:3], start + wind * k * DT, atol=1e-12)
        np.testing.assert_allclose(info["flow_next"], wind, atol=1e-12)
        assert info["energy"] == 0.0 and info["r_energy"] == 0.0
    np.testing.assert_allclose(env.uav_state[3:6], wind, atol=1e-12)


def test_pitch_saturates_at_pitch_max_and_reads_one_in_the_observation(cfg):
    limit = 0.5
    env = UrbanFlowNav(deep_merge(cfg, {"env": {"pitch_max": limit}}), flow=uniform_flow(cfg, (0.0, 0.0, 0.0)))
    start = np.array([-1.8, 0.5, 0.0])
    env.reset(seed=0, options=fixed(start, (0.0, 0.0)))
    for _ in range(3):  # +π/4 per step: saturates during the first step
        obs, *_ = env.step(np.array([1.0, 0.0, math.pi / 4], np.float32))
    assert env.uav_state[7] == pytest.approx(limit)
    assert obs[1] == pytest.approx(1.0)
    # climbing at the limit: the last step's rise is V Δt sin(pitch_max)
    y_before = env.uav_state[1]
    env.step(np.array([1.0, 0.0, 0.0], np.float32))
    assert env.uav_state[1] - y_before == pytest.approx(DT * math.sin(limit), abs=1e-12)


def test_yaw_and_pitch_follow_turn_rates_and_trace_the_exact_arc(cfg):
    env = UrbanFlowNav(cfg, flow=uniform_flow(cfg, (0.0, 0.0, 0.0)))
    psi0, speed, dpsi = -0.4, 1.2, 0.5
    start = np.array([-1.5, 2.0, 0.0])
    env.reset(seed=0, options=fixed(start, (psi0, 0.0)))
    env.step(np.array([speed, dpsi, 0.0], np.float32))
    omega = dpsi / DT
    x = start[0] + speed / omega * (math.sin(psi0 + omega * DT) - math.sin(psi0))
    z = start[2] - speed / omega * (math.cos(psi0 + omega * DT) - math.cos(psi0))
    np.testing.assert_allclose(env.uav_state[[0, 1, 2]], [x, start[1], z], atol=1e-10)
    assert env.uav_state[6] == pytest.approx(psi0 + dpsi, abs=1e-12)
    env.step(np.array([0.0, 0.0, -0.25], np.float32))
    assert env.uav_state[7] == pytest.approx(-0.25, abs=1e-12)
    assert env.uav_state[6] == pytest.approx(psi0 + dpsi, abs=1e-12)


def test_energy_term_is_the_papers_definition(cfg):
    flow = make_flow(cfg)  # the unsteady analytic flow
    env = UrbanFlowNav(cfg, flow=flow)
    env.reset(seed=3, options=fixed([-1.2, 0.8, 0.2], (0.1, 0.0), snapshot=2))
    speed = -1.25
    _, _, _, _, info = env.step(np.array([speed, 0.2, 0.1], np.float32))
    state = env.uav_state
    t_now = flow.t0 + 2 * flow.dt + DT
    u_flow = flow.velocity(state[None, :3], t_now)[0]
    np.testing.assert_allclose(info["flow_next"], u_flow, atol=1e-12)
    propulsion = np.linalg.norm(state[3:6] - u_flow)
    assert propulsion == pytest.approx(abs(speed), abs=1e-12)
    assert info["r_energy"] == pytest.approx(-cfg["reward"]["energy_coef"] * propulsion, abs=1e-12)
    assert info["energy"] == pytest.approx(abs(speed) * DT, abs=1e-12)  # ∫‖u_g − u_flow‖dt


@pytest.mark.parametrize("wind", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
def test_full_speed_into_a_wall_is_caught_at_the_wall(cfg, wind):
    env = UrbanFlowNav(cfg, flow=uniform_flow(cfg, wind))
    env.reset(seed=0, options=fixed([-1.0, 0.5, 0.0], (0.0, 0.0)))  # B1's upstream face is x = -0.25
    for _ in range(10):
        _, reward, term, _, info = env.step(np.array([2.0, 0.0, 0.0], np.float32))
        if term:
            break
    assert term and info["outcome"] == K.CRASH
    substep = (2.0 + wind[0]) * DT / cfg["env"]["substeps"]
    assert -0.25 - substep <= env.uav_state[0] < -0.25
    assert info["r_terminal"] == cfg["reward"]["collision_penalty"]
    with pytest.raises(UrbannavError, match="episode has ended"):
        env.step(np.zeros(3, np.float32))


def test_ground_and_domain_wall_end_the_episode_inside_the_domain(cfg):
    env = UrbanFlowNav(cfg, flow=uniform_flow(cfg, (0.0, 0.0, 0.0)))
    env.reset(seed=0, options=fixed([-1.5, 0.3, 0.0], (0.0, -math.pi / 2)))
    for _ in range(3):
        _, _, term, _, info = env.step(np.array([2.0, 0.0, 0.0], np.float32))
        if term:
            break
    assert term and info["outcome"] == K.CRASH and 0.0 < env.uav_state[1] < 0.01
    env.reset(seed=0, options=fixed([-1.7, 1.0, 0.0], (math.pi, 0.0)))
    for _ in range(5):
        _, _, term, _, info = env.step(np.array([2.0, 0.0, 0.0], np.float32))
        if term:
            break
    assert info["outcome"] == K.OUT_OF_BOUNDS and -2.0 <= env.uav_state[0] < -2.0 + 0.01
    assert info["r_terminal"] == cfg["reward"]["out_of_bounds_penalty"]


def test_reaching_the_target_succeeds_with_bonus(cfg):
    env = UrbanFlowNav(cfg, flow=uniform_flow(cfg, (0.0, 0.0, 0.0)))
    env.reset(seed=0, options=fixed([2.0, 1.0, 0.0], (0.0, 0.0), target=(2.6, 1.0, 0.0)))
    for _ in range(5):
        _, _, term, _, info = env.step(np.array([2.0, 0.0, 0.0], np.float32))
        if term:
            break
    assert info["outcome"] == K.SUCCESS
    assert np.linalg.norm(env.uav_state[:3] - [2.6, 1.0, 0.0]) <= cfg["env"]["target_radius"] + 1e-12
    rw = cfg["reward"]
    assert info["r_terminal"] == rw["target_bonus"] + rw["near_target_bonus"]
    assert info["episode_totals"]["outcome"] == K.SUCCESS and info["episode_totals"]["l"] == 3


# ---------------------------------------------------------------- sensors and reward terms
def test_rays_and_proprioceptive_observation(cfg):
    env = UrbanFlowNav(cfg, flow=uniform_flow(cfg, (0.0, 0.0, 0.0)))
    obs, info = env.reset(seed=0, options=fixed([-1.0, 0.5, 0.0], (0.0, 0.0), target=(3.0, 0.5, 0.0)))
    ne, na, ray_max = 9, 5, cfg["env"]["ray_max_distance"]
    rays = obs[8:].reshape(ne, na)
    assert rays[4, 2] == pytest.approx(0.75 / ray_max, abs=1e-6)  # forward: B1 face at x = -0.25
    assert rays[0, 2] == pytest.approx(0.5 / ray_max, abs=1e-6)  # straight down: the ground
    assert rays[8, 2] == pytest.approx(1.0)  # straight up: 2.5 h to the lid > ray_max
    assert np.all((rays >= 0) & (rays <= 1))
    assert obs[2] == pytest.approx(0.0, abs=1e-7) and obs[3] == pytest.approx(0.0, abs=1e-7)
    assert info["d_target"] == pytest.approx(4.0)
    np.testing.assert_allclose(obs[5:8], [2 * 1.0 / 7 - 1, 2 * 0.5 / 3 - 1, 0.0], atol=1e-6)
    # forward blocked → no r_free, r_best = −c(|Δψ*|+|Δϑ*|) of the closest free ray; r_obs from d_min
    _, _, _, _, info = env.step(np.zeros(3, np.float32))
    rw = cfg["reward"]
    assert info["r_free"] == 0.0
    assert info["r_obs"] == pytest.approx(-rw["xi"] * math.exp(-rw["beta"] * 0.5), rel=1e-9)
    assert info["r_best"] < 0 and info["r_step"] == -rw["r_step"]
    assert info["r_trans"] == 0.0 and info["r_prox"] == 0.0


def test_free_forward_and_proximity_terms(cfg):
    env = UrbanFlowNav(cfg, flow=uniform_flow(cfg, (0.0, 0.0, 0.0)))
    env.reset(seed=0, options=fixed([2.2, 1.5, 0.0], (0.0, 0.0), target=(3.0, 1.5, 0.0)))
    _, reward, _, _, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
    rw = cfg["reward"]
    assert info["r_free"] == rw["r_free"] and info["r_best"] == 0.0
    assert info["r_trans"] == pytest.approx(rw["sigma"] * DT, abs=1e-12)
    assert info["r_prox"] == pytest.approx(-rw["prox_coef"] * 1.0, abs=1e-12)
    assert reward == pytest.approx(sum(info[name] for name in uenv.TERM_NAMES), abs=1e-12)


# ---------------------------------------------------------------- episodes and splits
def test_sample_pairs_deterministic_clear_of_buildings_and_equal_to_reset(cfg):
    a = sample_pairs(cfg, 200, seed=7, split="test")
    b = sample_pairs(cfg, 200, seed=7, split="test")
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    lo, hi = cfg["snapshots"]["test"]
    assert a["snapshot"].min() >= lo and a["snapshot"].max() < hi
    assert np.all(a["start"][:, 0] < -0.25) and np.all(a["target"][:, 0] > 1.75)
    for p in np.concatenate([a["start"], a["target"]]):
        assert not K.in_solid(p[0], p[1], p[2], uenv.env_spec(cfg).buildings)
    env = UrbanFlowNav(cfg, split="test")
    _, info = env.reset(seed=7)
    np.testing.assert_array_equal(info["start"], a["start"][0])
    assert info["snapshot"] == a["snapshot"][0]


def test_split_rule_test_flow_holds_only_test_snapshots_and_clamps(cfg):
    flow = make_flow(cfg, split="test")
    lo, hi = cfg["snapshots"]["test"]
    assert flow.first_snapshot == lo and flow.n_times == hi - lo
    assert flow.t0 == pytest.approx(lo * cfg["snapshots"]["dt"])
    p = np.array([[1.0, 1.2, 0.1]])
    past = flow.velocity(p, flow.t_end + 5.0)
    np.testing.assert_allclose(past, flow.velocity(p, flow.t_end), atol=1e-12)
    env = UrbanFlowNav(cfg, flow=flow)
    with pytest.raises(UrbannavError, match="snapshot"):
        env.reset(options={"snapshot": lo - 1})


def test_analytic_flow_zero_in_solids_recirculating_wake_divergence_free_upstream(cfg):
    buildings = cfg["domain"]["buildings"]
    u, v, w = analytic_velocity(np.array([0.0, 1.5, 2.0]), np.array([0.5, 0.25, 0.0]), np.zeros(3), 1.3, buildings)
    np.testing.assert_array_equal(np.stack([u, v, w]), 0.0)  # inside B1, inside B2, at the ground
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1.9, 0.4, -0.9], [-0.7, 2.9, 0.9], (200, 3))  # upstream: vortices and gusts only
    eps = 1e-5
    div = 0.0
    for axis, comp in ((0, 0), (1, 1), (2, 2)):
        d = np.zeros(3)
        d[axis] = eps
        plus = analytic_velocity(*(pts + d).T, 0.7, buildings)[comp]
        minus = analytic_velocity(*(pts - d).T, 0.7, buildings)[comp]
        div = div + (plus - minus) / (2 * eps)
    assert np.max(np.abs(div)) < 1e-4
    speed = np.sqrt(sum(c**2 for c in analytic_velocity(*pts.T, 0.7, buildings)))
    assert 0.5 < speed.mean() < 1.5  # a real wind, not a degenerate field
    wake_u = analytic_velocity(np.linspace(0.3, 1.2, 10), np.full(10, 0.1), np.zeros(10), 0.7, buildings)[0]
    assert wake_u.min() < -0.1  # reverse flow near the ground behind B1


# ---------------------------------------------------------------- batched == single
@pytest.mark.parametrize("obs_mode", ["flat", "dict"])
def test_batched_env_matches_single_envs_across_autoresets(cfg, obs_mode):
    n, steps = 4, 60
    flow = make_flow(cfg)
    venv = UrbanFlowNavVec(n, cfg, flow=flow, obs_mode=obs_mode)
    singles = [UrbanFlowNav(cfg, flow=flow, obs_mode=obs_mode) for _ in range(n)]
    vobs, _ = venv.reset(seed=11)
    for i, env in enumerate(singles):
        env.reset(seed=11 + i)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(steps):
        actions = rng.uniform(venv.action_space.low, venv.action_space.high).astype(np.float32)
        actions[:, 0] = np.abs(actions[:, 0])
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(actions)
        for i, env in enumerate(singles):
            obs, rew, term, trunc, info = env.step(actions[i])
            assert rew == vrew[i] and term == vterm[i] and trunc == vtrunc[i]
            assert info["outcome"] == vinfo["outcome"][i] and info["energy"] == vinfo["energy"][i]
            if term or trunc:
                ends += 1
                final = vinfo["final_obs"] if obs_mode == "flat" else vinfo["final_obs"]["main_obs"]
                ref = obs if obs_mode == "flat" else obs["main_obs"]
                np.testing.assert_array_equal(final[i], ref)
                assert vinfo["episode_totals"]["r"][i] == info["episode_totals"]["r"]
                obs, _ = env.reset()
            if obs_mode == "flat":
                np.testing.assert_array_equal(obs, vobs[i])
            else:
                for key in obs:
                    np.testing.assert_array_equal(obs[key], vobs[key][i])
    assert ends >= 2  # the comparison crossed autoresets


def test_vector_env_fixed_episodes_and_disabled_autoreset(cfg):
    pairs = sample_pairs(cfg, 3, seed=5, split="train")
    venv = UrbanFlowNavVec(3, cfg, autoreset=False)
    obs, info = venv.reset(seed=0, options=pairs)
    np.testing.assert_array_equal(info["snapshot"], pairs["snapshot"])
    np.testing.assert_allclose(info["d_target"], np.linalg.norm(pairs["start"] - pairs["target"], axis=1))
    done = np.zeros(3, bool)
    for _ in range(cfg["env"]["max_steps"]):
        _, rew, term, trunc, info = venv.step(np.tile([2.0, 0.0, 0.0], (3, 1)))
        assert np.all(rew[done] == 0.0) and not np.any((term | trunc)[done])
        done |= term | trunc
        if done.all():
            break
    assert done.all()
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.DISABLED


END_ONLY = ("episode_totals", "final_obs", "final_info")  # info keys of the steps that end episodes


def step_keys(info):
    return sorted(k for k in info if k.lstrip("_") not in END_ONLY)


def test_single_env_info_has_the_same_keys_at_reset_and_every_step(cfg):
    """reset's info has every step key (step values 0) and every step's the episode's snapshot, start,
    target and heading, with the types of the reset's."""
    env = UrbanFlowNav(deep_merge(cfg, {"env": {"max_steps": 4}}))
    _, first = env.reset(seed=3, options={"heading": [4.0, 0.1]})  # yaw past π: the info keeps it as given
    assert first["heading"].tolist() == [4.0, 0.1] and env.uav_state[6] == pytest.approx(4.0 - 2 * math.pi)
    assert all(first[name] == 0.0 for name in uenv.TERM_NAMES) and first["outcome"] == 0
    assert first["energy"] == 0.0 and first["path_length"] == 0.0
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.array([1.0, 0.1, 0.0], np.float32))
        done = term or trunc
        assert step_keys(info) == sorted(first), "step and reset info keys differ"
        for key, value in first.items():
            assert type(info[key]) is type(value), key
            if key in ("snapshot", "start", "target", "heading"):
                np.testing.assert_array_equal(info[key], value, err_msg=key)
    _, second = env.reset()
    assert sorted(second) == sorted(first) and not np.array_equal(second["start"], first["start"])


@pytest.mark.parametrize("autoreset", ["same_step", "next_step", "disabled"])
def test_vector_env_info_has_the_same_keys_at_reset_and_every_step(cfg, autoreset):
    """UrbanFlowNavVec's reset and step infos carry the same keys in every autoreset mode, and each step's
    snapshot, start, target and heading are those of the episode the step belongs to (SAME_STEP: the
    ending step's are the ended episode's, the new episode's follow at its first step)."""
    n = 3
    venv = UrbanFlowNavVec(n, deep_merge(cfg, {"env": {"max_steps": 5}}), autoreset=autoreset)
    _, info = venv.reset(seed=4)
    keys = step_keys(info)
    episode = {key: info[key].copy() for key in ("snapshot", "start", "target", "heading")}
    rng = np.random.default_rng(0)
    ended = 0
    pending = np.zeros(n, bool)
    for _ in range(14):
        actions = rng.uniform([0.0, -0.5, -0.5], [2.0, 0.5, 0.5], (n, 3)).astype(np.float32)
        _, _, term, trunc, info = venv.step(actions)
        assert step_keys(info) == keys
        for key, value in episode.items():
            assert info[key].dtype == value.dtype and info[key].shape == value.shape, key
            if autoreset == "next_step":  # the envs reset by this step report their new episode
                value[pending] = getattr(venv.batch, key)[pending]
            stepped = info["_" + key]
            np.testing.assert_array_equal(info[key][stepped], value[stepped], err_msg=key)
        done = term | trunc
        ended += int(done.sum())
        if autoreset == "same_step" and done.any():
            np.testing.assert_array_equal(info["final_info"]["start"], info["start"])
            for key, value in episode.items():  # the new episodes, reported from their first step on
                value[done] = getattr(venv.batch, key)[done]
            assert not np.any(np.all(episode["start"][done] == info["start"][done], axis=1))
        pending = done
        if autoreset == "disabled" and done.any():
            _, reset_info = venv.reset(options={"reset_mask": done})
            assert step_keys(reset_info) == keys
            np.testing.assert_array_equal(reset_info["_start"], done)
            for key in episode:
                episode[key][done] = reset_info[key][done]
    assert ended >= n


def assert_info_equal(ours, theirs, where):
    """Same keys, same masks, same values bit for bit (recursing into nested info dicts)."""
    assert sorted(ours) == sorted(theirs), f"{where}: keys {sorted(ours)} != {sorted(theirs)}"
    for key, value in theirs.items():
        if isinstance(value, dict):
            assert_info_equal(ours[key], value, f"{where}.{key}")
        else:
            assert np.asarray(ours[key]).dtype == value.dtype, f"{where}.{key}: dtype"
            np.testing.assert_array_equal(ours[key], value, err_msg=f"{where}.{key}")


@pytest.mark.parametrize("obs_mode", ["flat", "dict"])
def test_next_step_autoreset_equals_sync_vector_env_bit_for_bit(cfg, obs_mode):
    """make_vec's NEXT_STEP UrbanFlowNavVec == gymnasium's SyncVectorEnv over N UrbanFlowNav, across
    autoresets: observations, rewards, flags and the whole info dict (keys, masks, values, dtypes)."""
    n, steps = 4, 70
    flow = make_flow(cfg)
    ours = gym.make_vec(uenv.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", cfg=cfg, flow=flow,
                        obs_mode=obs_mode)
    assert isinstance(ours, UrbanFlowNavVec)
    assert ours.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    sync = gym.vector.SyncVectorEnv([lambda: UrbanFlowNav(cfg, flow=flow, obs_mode=obs_mode) for _ in range(n)],
                                    autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    (o1, i1), (o2, i2) = ours.reset(seed=7), sync.reset(seed=7)
    for key in (o1 if isinstance(o1, dict) else [None]):
        np.testing.assert_array_equal(o1 if key is None else o1[key], o2 if key is None else o2[key],
                                      err_msg=f"reset obs {key}")
    assert_info_equal(i1, i2, "reset")
    rng = np.random.default_rng(1)
    resets = 0
    for t in range(steps):
        actions = rng.uniform(ours.action_space.low, ours.action_space.high).astype(np.float32)
        actions[:, 0] = np.abs(actions[:, 0])
        a, b = ours.step(actions), sync.step(actions)
        for k, name in enumerate(("obs", "reward", "terminated", "truncated")):
            if isinstance(a[k], dict):
                for key in a[k]:
                    np.testing.assert_array_equal(a[k][key], b[k][key], err_msg=f"step {t} {name}.{key}")
            else:
                assert a[k].dtype == b[k].dtype
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"step {t} {name}")
        assert_info_equal(a[4], b[4], f"step {t} info")
        resets += int((a[2] | a[3]).sum())  # reset at the next step
    assert resets >= 2  # the comparison crossed NEXT_STEP resets


def test_vector_wrappers_and_record_episode_statistics_run_on_the_env(cfg):
    """gymnasium's vector wrappers accept the NEXT_STEP env, and RecordEpisodeStatistics (single and
    vector) sees the same returns and lengths as the env's own ``episode_totals``."""
    from gymnasium.wrappers import RecordEpisodeStatistics
    from gymnasium.wrappers.vector import NormalizeObservation
    from gymnasium.wrappers.vector import RecordEpisodeStatistics as VecRecord

    venv = VecRecord(NormalizeObservation(gym.make_vec(uenv.ENV_ID, num_envs=3, cfg=cfg)))
    venv.reset(seed=0)
    ended = 0
    for _ in range(60):
        _, _, term, trunc, info = venv.step(np.tile([2.0, 0.0, 0.0], (3, 1)))
        if (term | trunc).any():
            done = term | trunc
            np.testing.assert_array_equal(info["_episode"], done)
            np.testing.assert_allclose(info["episode"]["r"][done], info["episode_totals"]["r"][done], rtol=1e-12)
            np.testing.assert_array_equal(info["episode"]["l"][done], info["episode_totals"]["l"][done])
            ended += int(done.sum())
    assert ended >= 3
    env = RecordEpisodeStatistics(gym.make(uenv.ENV_ID, cfg=cfg))
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.array([2.0, 0.0, 0.0], np.float32))
        done = term or trunc
    assert info["episode"]["l"] == info["episode_totals"]["l"]
    assert info["episode"]["r"] == pytest.approx(info["episode_totals"]["r"], rel=1e-12)


@pytest.mark.parametrize("autoreset", [True, "next_step"])
def test_get_state_set_state_continues_bit_for_bit(cfg, autoreset):
    """A fresh env given another's get_state() continues exactly as the original (RNGs, pending
    NEXT_STEP resets and running totals included); the state holds no flow and is refused by an env
    of another batch size."""
    import pickle

    flow = make_flow(cfg)
    flow = flow._replace(data=flow.data.copy())  # writable, as a dataset's DenseFlow is
    rng = np.random.default_rng(3)
    actions = rng.uniform([0.0, -0.7, -0.7], [2.0, 0.7, 0.7], (80, 3, 3)).astype(np.float32)
    a = UrbanFlowNavVec(3, cfg, flow=flow, autoreset=autoreset)
    a.reset(seed=5)
    for act in actions[:37]:
        a.step(act)
    state = pickle.loads(pickle.dumps(a.get_state()))
    assert len(pickle.dumps(state)) < flow.data.nbytes / 100
    b = UrbanFlowNavVec(3, cfg, flow=flow, autoreset=autoreset)
    b.set_state(state)
    for act in actions[37:]:
        ra, rb = a.step(act), b.step(act)
        for x, y in zip(ra[:4], rb[:4]):
            np.testing.assert_array_equal(x, y)
        assert_info_equal(ra[4], rb[4], "info")
    with pytest.raises(UrbannavError, match="env state: saved for 3 envs"):
        UrbanFlowNavVec(2, cfg, flow=flow, autoreset=autoreset).set_state(state)
    single = UrbanFlowNav(cfg, flow=flow)
    single.reset(seed=2)
    for act in actions[:5, 0]:
        single.step(act)
    copy = UrbanFlowNav(cfg, flow=flow)
    copy.set_state(pickle.loads(pickle.dumps(single.get_state())))
    np.testing.assert_array_equal(copy.trajectory, single.trajectory)
    for act in actions[5:9, 0]:
        assert single.step(act)[1] == copy.step(act)[1]
    assert single.reset()[0].tolist() == copy.reset()[0].tolist()  # np_random restored


def test_a_state_saved_without_the_episode_start_and_heading_still_restores(cfg):
    """A get_state() from before the core kept each episode's start and heading (checkpoints on disk)
    restores: the same observations, rewards, flags and other info; the info's start and heading are
    NaN until the env's episode ends, then the new episode's."""
    short = deep_merge(cfg, {"env": {"max_steps": 6}})
    a = UrbanFlowNavVec(2, short, autoreset=True)
    a.reset(seed=8)
    state = a.get_state()
    for key in ("start", "heading"):
        del state["core"][key]
    b = UrbanFlowNavVec(2, short, autoreset=True)
    b.set_state(state)
    rng = np.random.default_rng(4)
    ended = np.zeros(2, bool)  # an episode of the env ended at an earlier step
    for _ in range(14):
        act = rng.uniform([0.0, -0.5, -0.5], [2.0, 0.5, 0.5], (2, 3)).astype(np.float32)
        ra, rb = a.step(act), b.step(act)
        for x, y in zip(ra[:4], rb[:4]):
            np.testing.assert_array_equal(x, y)
        for key in ("start", "heading"):
            assert np.all(np.isnan(rb[4][key][~ended])) and not np.isnan(ra[4][key]).any()
            np.testing.assert_array_equal(rb[4][key][ended], ra[4][key][ended])
            for info in (ra[4], rb[4]):
                for part in (info, info.get("final_info", {})):
                    part.pop(key, None)
        assert_info_equal(rb[4], ra[4], "info")
        ended |= ra[2] | ra[3]
    assert ended.all()


def test_checkpoints_take_the_env_state_only_through_get_state(cfg, tmp_path):
    """train's checkpoint helpers use get_state/set_state and nothing else: an env without them and a
    checkpoint from the old reflection walk are refused with a one-line error naming the env or file."""
    from urbannav_cli.agents.train import env_snapshot, restore_env

    class NoState(gym.vector.VectorEnv):
        pass

    with pytest.raises(UrbannavError, match="NoState: a training env needs get_state"):
        env_snapshot(NoState())
    venv = UrbanFlowNavVec(2, cfg)
    venv.reset(seed=0)
    saved = env_snapshot(venv)
    assert set(saved) == {"get_state"}
    with pytest.raises(UrbannavError, match="iter_000002.pt: its env state predates get_state"):
        restore_env(venv, {"vars": {}}, tmp_path / "iter_000002.pt")
    with pytest.raises(UrbannavError, match="env state: missing array 'obs'"):
        bad = env_snapshot(venv)
        del bad["get_state"]["core"]["obs"]
        restore_env(venv, bad, tmp_path / "iter_000002.pt")


def test_bad_autoreset_mode_is_refused(cfg):
    with pytest.raises(UrbannavError, match="autoreset: expected True, False or one of"):
        UrbanFlowNavVec(2, cfg, autoreset="sometimes")


THREADS_CHILD = """
import sys, numpy as np, numba
from urbannav_cli.common.config import load_config
from urbannav_cli.env import UrbanFlowNavVec
venv = UrbanFlowNavVec(4, load_config(sys.argv[1]))
venv.reset(seed=0)
venv.step(np.tile([1.0, 0.0, 0.0], (4, 1)))
print("layer", numba.threading_layer())
"""


@pytest.mark.parametrize("chosen, expected", [(None, "workqueue"), ("omp", "omp")])
def test_parallel_env_chooses_workqueue_threads_from_plain_python(repo, chosen, expected):
    """A plain script (no CLI, no environment variable) gets the workqueue layer the CLI uses (the omp
    default ran several times slower on a busy machine); a layer the user chose is kept."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if chosen:
        env["NUMBA_THREADING_LAYER"] = chosen
    out = subprocess.run([sys.executable, "-c", THREADS_CHILD, str(repo / "config" / "smoke.yaml")], env=env,
                         capture_output=True, text=True, timeout=300)
    if chosen and out.returncode != 0 and "threading layer" in out.stderr:
        pytest.skip(f"numba's {chosen} layer is not available here")
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == expected


# ---------------------------------------------------------------- bad input
def test_nan_and_inf_actions_are_rejected(cfg):
    env = UrbanFlowNav(cfg)
    env.reset(seed=0)
    with pytest.raises(UrbannavError, match="non-finite value nan in component 1"):
        env.step(np.array([1.0, np.nan, 0.0], np.float32))
    venv = UrbanFlowNavVec(2, cfg)
    venv.reset(seed=0)
    with pytest.raises(UrbannavError, match="inf in component 0 .* of env 1"):
        venv.step(np.array([[1.0, 0.0, 0.0], [np.inf, 0.0, 0.0]]))


def test_out_of_range_actions_are_clipped(cfg):
    flow = uniform_flow(cfg, (0.25, 0.0, 0.0))
    results = []
    for action in ([5.0, 2.0, -3.0], [2.0, math.pi / 4, -math.pi / 4]):
        env = UrbanFlowNav(cfg, flow=flow)
        env.reset(seed=0, options=fixed([-1.8, 1.5, 0.0]))
        env.step(np.array(action))
        results.append(env.uav_state)
    np.testing.assert_array_equal(results[0], results[1])


@pytest.mark.parametrize("options, match", [
    ({"start": [0.0, 0.5, 0.0]}, "inside a building"),
    ({"target": [9.0, 0.5, 0.0]}, "outside the domain"),
    ({"heading": [np.nan, 0.0]}, "heading"),
    ({"start": [1.0, 2.0]}, "start"),
])
def test_bad_reset_options(cfg, options, match):
    env = UrbanFlowNav(cfg)
    with pytest.raises(UrbannavError, match=match):
        env.reset(seed=0, options=options)


def test_bad_config_and_arguments(cfg):
    with pytest.raises(UrbannavError, match="env.ray_max_distance"):
        UrbanFlowNav(deep_merge(cfg, {"env": {"ray_max_distance": -1.0}}))
    with pytest.raises(UrbannavError, match="env.start_box"):
        UrbanFlowNav(deep_merge(cfg, {"env": {"start_box": [[-9.0, -1.0], [0.1, 1.0], [-0.5, 0.5]]}}))
    with pytest.raises(UrbannavError, match="reward.sigma"):
        UrbanFlowNav(deep_merge(cfg, {"reward": {"sigma": float("nan")}}))
    with pytest.raises(UrbannavError, match="env.pitch_max"):
        UrbanFlowNav(deep_merge(cfg, {"env": {"pitch_max": 2.0}}))
    with pytest.raises(UrbannavError, match="obs_mode"):
        UrbanFlowNav(cfg, obs_mode="pixels")
    with pytest.raises(UrbannavError, match="split"):
        make_flow(cfg, split="validation")
    with pytest.raises(UrbannavError, match="no_such_index"):
        make_flow(cfg, index_dir="/nonexistent/no_such_index")
    with pytest.raises(UrbannavError, match="reset options start: expected 2 rows"):
        UrbanFlowNavVec(2, cfg).reset(seed=0, options={"start": np.zeros((3, 3))})


# ---------------------------------------------------------------- clients of the API
@pytest.mark.parametrize("obs_mode", ["flat", "dict"])
def test_gymnasium_and_sb3_checkers_pass(cfg, obs_mode):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with pytest.warns(UserWarning):  # both checkers only advise a [-1, 1] action box
        check_env(UrbanFlowNav(cfg, obs_mode=obs_mode, render_mode="rgb_array"), skip_render_check=True)
        sb3_check_env(UrbanFlowNav(cfg, obs_mode=obs_mode))


def test_gym_make_registered_id(cfg):
    env = gym.make(uenv.ENV_ID, cfg=cfg, obs_mode="dict")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)


def test_render_rgb_array_shows_the_scene(cfg):
    env = UrbanFlowNav(cfg, render_mode="rgb_array")
    env.reset(seed=2)
    for _ in range(5):
        env.step(np.array([1.5, 0.0, 0.0], np.float32))
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # buildings, slice colours, trajectory


# UAV positions at (or within 0.02 h of) every face of the domain box x [-2, 5], y [0, 3], z [-1, 1],
# on its edges and at its corners; the ground (y = 0) itself is solid, so y stops just above it.
NEAR_FACES = {
    "x_min": [-2.0, 1.5, 0.0], "x_max": [5.0, 1.5, 0.0], "ground": [-1.0, 0.01, 0.0], "y_max": [-1.0, 3.0, 0.0],
    "z_min": [-1.0, 1.5, -1.0], "z_min_inside": [-1.04, 0.48, -0.86], "z_max": [-1.0, 1.5, 1.0],
    "edge": [5.0, 3.0, 0.5], "corner_low": [-2.0, 0.01, -1.0], "corner_high": [5.0, 3.0, 1.0],
}


def assert_shows_a_scene(image):
    """An RGB frame of the env's window size with the scene in it (no constant or near-blank picture)."""
    from urbannav_cli.env.render import WINDOW_SIZE

    assert image.dtype == np.uint8 and image.shape == (WINDOW_SIZE[1], WINDOW_SIZE[0], 3)
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # buildings, slice colours, spheres
    assert image.std() > 10


@pytest.mark.parametrize("where", sorted(NEAR_FACES))
def test_render_never_raises_near_a_face_edge_or_corner(cfg, where):
    """The velocity slice stays strictly inside the grid, so a UAV at any face of the box renders
    (pyvista's slice exactly on a face of the grid is empty and refused to plot)."""
    env = gym.make(uenv.ENV_ID, cfg=cfg, render_mode="rgb_array")
    env.reset(seed=0, options={"start": NEAR_FACES[where]})
    assert_shows_a_scene(env.render())
    env.step(np.array([0.5, 0.3, -0.3], np.float32))
    assert_shows_a_scene(env.render())


def video_frames(path):
    """The frames of an mp4 file (read with imageio's ffmpeg plugin, which moviepy installs)."""
    import imageio.v2 as imageio

    reader = imageio.get_reader(str(path), "ffmpeg")
    frames = [frame for frame in reader]
    reader.close()
    return frames


def test_vector_env_renders_each_env_as_the_single_env_does(cfg, monkeypatch):
    """UrbanFlowNavVec(render_mode="rgb_array").render(): one frame per env (a sequence, as SyncVectorEnv's
    tuple, drawing a frame only when it is read), env i's the very picture UrbanFlowNav draws after the
    same actions; None without a render mode; a bad render mode is refused."""
    from urbannav_cli.env import render

    drawn = []
    draw = render.render_rgb
    monkeypatch.setattr(render, "render_rgb", lambda *scene: drawn.append(scene) or draw(*scene))
    flow = make_flow(cfg)
    start = np.array([NEAR_FACES["z_min_inside"], NEAR_FACES["corner_low"]])
    venv = UrbanFlowNavVec(2, cfg, flow=flow, render_mode="rgb_array", autoreset="next_step")
    assert venv.metadata["render_modes"] == ["rgb_array"] and venv.metadata["render_fps"] > 0
    heading = np.array([[0.0, 0.0], [0.3, 0.2]])
    venv.reset(seed=3, options={"start": start, "heading": heading})
    single = UrbanFlowNav(cfg, flow=flow, render_mode="rgb_array")
    single.reset(seed=4, options={"start": start[1], "heading": heading[1]})
    for _ in range(3):
        venv.step(np.tile([1.0, 0.2, 0.1], (2, 1)).astype(np.float32))
        single.step(np.array([1.0, 0.2, 0.1], np.float32))
    frames = venv.render()
    assert len(frames) == 2 and not drawn
    assert frames[-2].shape == frames[0].shape and len(drawn) == 1  # drawn once, when first read
    assert len(list(frames)) == 2 and len(frames[1:]) == 1 and len(drawn) == 2
    venv.step(np.tile([1.0, 0.2, 0.1], (2, 1)).astype(np.float32))  # drawn from the state at render()
    for frame in frames:
        assert_shows_a_scene(frame)
    np.testing.assert_array_equal(frames[1], single.render())
    assert np.array(frames).shape == (2, *frames[0].shape)
    assert UrbanFlowNavVec(2, cfg, flow=flow).render() is None
    with pytest.raises(UrbannavError, match="render_mode"):
        UrbanFlowNavVec(2, cfg, flow=flow, render_mode="human")


@pytest.mark.parametrize("autoreset", ["next_step", "same_step"])
def test_vector_record_video_writes_the_tiled_episode(cfg, tmp_path, autoreset):
    """gymnasium.wrappers.vector.RecordVideo over gym.make_vec(..., render_mode="rgb_array") records the
    first episode, every env's frame tiled side by side, into an mp4 (UAVs next to the z-min face)."""
    pytest.importorskip("moviepy")
    from gymnasium.wrappers.vector import RecordVideo

    from urbannav_cli.env.render import WINDOW_SIZE

    venv = gym.make_vec(uenv.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array",
                        cfg=deep_merge(cfg, {"env": {"max_steps": 3}}), autoreset=autoreset)
    env = RecordVideo(venv, str(tmp_path / "videos"), episode_trigger=lambda episode: episode == 0)
    env.reset(seed=0, options={"start": np.array([NEAR_FACES["z_min_inside"], NEAR_FACES["z_min"]])})
    for _ in range(5):
        env.step(np.tile([1.0, 0.0, 0.0], (2, 1)).astype(np.float32))
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    frames = video_frames(video)
    # the reset and 3 steps (SAME_STEP: the wrapper leaves out the ending step's frame, already the next episode's)
    assert len(frames) == (4 if autoreset == "next_step" else 3)
    assert frames[0].shape == (WINDOW_SIZE[1], 2 * WINDOW_SIZE[0], 3) and frames[-1].std() > 10


def test_single_env_record_video_of_an_episode_next_to_a_face(cfg, tmp_path):
    """gymnasium.wrappers.RecordVideo over gym.make(..., render_mode="rgb_array"): a whole episode
    started 0.14 h above the z-min face (where render() raised) is recorded, one frame per step."""
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gym.make(uenv.ENV_ID, cfg=deep_merge(cfg, {"env": {"max_steps": 5}}), render_mode="rgb_array"),
                      str(tmp_path / "videos"), episode_trigger=lambda episode: episode == 0)
    env.reset(seed=0, options={"start": NEAR_FACES["z_min_inside"], "heading": [0.0, -0.3]})
    steps, done = 0, False
    while not done:
        _, _, term, trunc, _ = env.step(np.array([1.0, 0.0, -0.2], np.float32))
        steps, done = steps + 1, term or trunc
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    assert len(video_frames(video)) == steps + 1


# ---------------------------------------------------------------- the pipeline's index as flow source
def test_env_on_a_pipeline_index_reads_only_its_split(cfg, tmp_path):
    from flow_fixtures import build_dataset, smooth_field

    index_dir = build_dataset(tmp_path, cfg, shape=(15, 7, 5), n_snap=12, func=smooth_field)
    flow = make_flow(cfg, index_dir, split="test")
    lo, hi = cfg["snapshots"]["test"]
    assert flow.first_snapshot == lo and flow.n_times == hi - lo
    p = np.array([1.0, 2.0, 0.5])
    t = flow.t0 + 0.5 * flow.dt
    exact = np.array(smooth_field(*p, t))
    np.testing.assert_allclose(flow.velocity(p[None], t)[0], exact, atol=0.05)  # tricubic on a coarse grid
    env = UrbanFlowNav(cfg, split="test", index_dir=index_dir, obs_mode="dict")
    _, info = env.reset(seed=4)
    assert lo <= info["snapshot"] < hi
    _, _, _, _, info = env.step(np.array([1.0, 0.1, 0.0], np.float32))
    t_now = flow.t0 + (env._core.snapshot[0] - lo) * flow.dt + DT
    np.testing.assert_allclose(info["flow_next"], flow.velocity(env.uav_state[None, :3], t_now)[0], atol=1e-12)


# ---------------------------------------------------------------- the `urbannav env` command
def test_env_cli_flies_episodes_and_renders(smoke_cfg, repo, tmp_path):
    import yaml
    from typer.testing import CliRunner

    from urbannav_cli.cli import app

    profile = tmp_path / "smoke.yaml"
    profile.write_text(yaml.safe_dump({**yaml.safe_load((repo / "config" / "smoke.yaml").read_text()),
                                       "paths": smoke_cfg["paths"]}))
    png = tmp_path / "out" / "demo.png"
    result = CliRunner().invoke(app, ["env", "--config", str(profile), "--episodes", "6", "--render", str(png)])
    assert result.exit_code == 0, result.output
    assert png.stat().st_size > 1000 and "success" in result.output
    assert (tmp_path / "manifest" / "smoke" / "env.json").exists()
    bad = tmp_path / "bad.jpg"
    result = CliRunner().invoke(app, ["env", "--config", str(profile), "--render", str(bad)])
    assert result.exit_code != 0 and "bad.jpg" in str(result.exception) and not bad.exists()
    result = CliRunner().invoke(app, ["env", "--config", str(tmp_path / "missing.yaml")])
    assert result.exit_code != 0 and "missing.yaml" in str(result.exception)


def test_dict_observation_flow_history_and_heading_aligned_patch(cfg):
    lo, hi = cfg["snapshots"]["train"]
    dom = cfg["domain"]
    flow = from_function(lambda x, y, z, t: (0.25 * x, np.zeros_like(x), np.full_like(x, 0.125)),
                         [dom["x"][0], dom["y"][0], dom["z"][0]], [dom["x"][1], dom["y"][1], dom["z"][1]],
                         (29, 7, 9), np.arange(lo, hi) * DT)
    env = UrbanFlowNav(cfg, flow=flow, obs_mode="dict")
    s = cfg["env"]["flow_patch_spacing"]
    offsets = (np.arange(5) - 2) * s
    for yaw, along_a in ((0.0, True), (math.pi / 2, False)):
        obs, _ = env.reset(seed=0, options=fixed([-1.0, 2.0, 0.3], (yaw, 0.0)))
        x = -1.0
        expected = 0.25 * (x + offsets)[:, None] * np.ones((1, 5)) if along_a else \
            0.25 * (x - offsets)[None, :] * np.ones((5, 1))
        np.testing.assert_allclose(obs["flow_patch"][0], expected, atol=1e-6)
        np.testing.assert_allclose(obs["flow_patch"][2], 0.125, atol=1e-7)
        np.testing.assert_allclose(obs["flow_obs"], np.tile([0.25 * x, 0.0, 0.125], (8, 1)), atol=1e-6)
    env.reset(seed=0, options=fixed([-1.0, 2.0, 0.3], (0.0, 0.0)))
    seen = []
    for _ in range(3):
        obs, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
        seen.append(info["flow_next"])
        np.testing.assert_allclose(obs["flow_obs"][-len(seen):], np.array(seen), atol=1e-6)  # newest last


def test_env_spec_checks_what_the_schema_cannot(cfg):
    """The schema types and bounds every env and reward key; env_spec refuses what it lets through
    (an infinite or NaN number, a box out of order or outside the domain), naming the key."""
    for section, key, value in (("env", "dt", math.inf), ("reward", "sigma", math.nan)):
        bad = deep_merge(cfg, {section: {key: value}})
        load_config(overrides={section: {key: value}})  # the schema accepts it
        with pytest.raises(UrbannavError, match=f"{section}.{key}: expected a finite number"):
            uenv.env_spec(bad)
    box = [list(reversed(b)) for b in cfg["env"]["start_box"]]
    with pytest.raises(UrbannavError, match="env.start_box: expected"):
        uenv.env_spec(deep_merge(cfg, {"env": {"start_box": box}}))
    spec = uenv.env_spec(cfg)
    assert spec.params[K.P_SUBSTEPS] == cfg["env"]["substeps"] and spec.max_steps == cfg["env"]["max_steps"]
    assert spec.params[K.P_PITCH_MAX] == cfg["env"]["pitch_max"] and spec.patch_channels == cfg["env"]["flow_patch_channels"]


def test_the_reward_terms_table_is_what_the_schema_defaults_params_and_columns_hold():
    """``kernels.REWARD_TERMS`` is the one source of the reward terms: the defaults state its keys in its
    order, the schema the same keys, each key's params slot holds its config value, each ``T_*``
    column constant is its row, and the info keys and the env docstring list every term."""
    from urbannav_cli.common.config import _schema, defaults

    keys = [key for term in K.REWARD_TERMS for key in term.keys]
    assert len(set(keys)) == len(keys) and list(K.REWARD_KEYS) == keys
    assert list(defaults()["reward"]) == keys
    assert sorted(_schema()["properties"]["reward"]["properties"]) == sorted(keys)
    assert K.TERM_NAMES == tuple(term.name for term in K.REWARD_TERMS) and K.N_TERMS == len(K.REWARD_TERMS)
    for column, name in enumerate(K.TERM_NAMES):
        assert getattr(K, "T_" + name.removeprefix("r_").upper()) == column, name
    slots = {name: value for name, value in vars(K).items() if name.startswith("P_") and name != "P_REWARD"}
    assert sorted(slots.values()) == list(range(K.N_PARAMS))  # every slot named once, none left over
    cfg = load_config(overrides={"reward": {key: float(k) + 0.5 for k, key in enumerate(keys)}})
    spec = uenv.env_spec(cfg)
    assert [spec.params[K.REWARD_KEYS[key]] for key in keys] == [float(k) + 0.5 for k in range(len(keys))]
    from urbannav_cli.env.core import STEP_KEYS

    assert set(K.TERM_NAMES) <= set(STEP_KEYS)
    assert all(f"``{name}`` = " in uenv.UrbanFlowNav.__doc__ for name in K.TERM_NAMES)
