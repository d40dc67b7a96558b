"""The shared airspace (env.airspace, docs/multi.md): one UAV gives the env's bits as they were before
the airspace existed; config checks; starts, conflicts, the other UAVs in the rays, the neighbour
observation, idle UAVs and whole-airspace resets."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from urbannav_cli.common.config import defaults, load_config, section_hash
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.common.vocabulary import Outcome
from urbannav_cli.env import UrbanFlowNav, UrbanFlowNavVec

from env_digests import DIGESTS_PATH, digests
from helpers import REPO, uniform_flow

SEP = 0.2
START = np.array([-1.5, 0.8, 0.0])  # clear of B1 ([-0.25, 0.25] in x) and the ground
TARGET = np.array([4.0, 0.8, 0.0])


def airspace_cfg(**airspace):
    return load_config(overrides={"env": {"airspace": {"separation": SEP, **airspace}}})


def pair_options(starts, yaws, targets=(TARGET, TARGET + [0.0, 0.0, 0.5]), snapshot=None):
    """Fixed episodes of the rows of airspaces of two UAVs (level flight, yaw ``yaws``)."""
    n = len(starts)
    options = {"start": np.array(starts, float), "target": np.array(list(targets) * (n // 2), float),
               "heading": np.array([[yaw, 0.0] for yaw in yaws])}
    if snapshot is not None:
        options["snapshot"] = np.full(n, snapshot, np.int64)
    return options


# ---------------------------------------------------------------- one UAV: the env as it was
def test_one_uav_gives_the_bits_recorded_before_the_airspace_existed():
    """UrbanFlowNavVec (SAME_STEP flat, NEXT_STEP dict) and UrbanFlowNav (flat, dict): 100 steps of
    obs, rewards, flags and every info array hash to the digests recorded on the code without the
    airspace (tests/env_digests.py); the airspace's other keys act on no single UAV."""
    recorded = json.loads(DIGESTS_PATH.read_text())
    assert digests(load_config()) == recorded
    other_keys = load_config(overrides={"env": {"airspace": {"separation": 0.7, "on_conflict": "penalty",
                                                             "conflict_penalty": -3.0}}})
    assert digests(other_keys) == recorded


def test_the_lone_uav_airspace_leaves_every_config_hash_as_it_was():
    """Checkpoints, plans and evaluations tie themselves to section hashes of the env section: with
    one UAV and no neighbours, the airspace block is left out, so they keep their hashes."""
    cfg = load_config()
    before = defaults()
    del before["env"]["airspace"]
    assert section_hash(cfg, "env", "reward") == section_hash(before, "env", "reward")
    assert section_hash(airspace_cfg(n_uavs=2), "env") != section_hash(before, "env")


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("airspace, message", [
    ({"n_uavs": 0}, r"env\.airspace\.n_uavs: 0 is less than the minimum of 1"),
    ({"separation": 0.0}, r"env\.airspace\.separation: 0\.0 is less than or equal to the minimum of 0"),
    ({"separation": -0.1}, r"env\.airspace\.separation: -0\.1 is less than or equal to the minimum of 0"),
    ({"n_uavs": 3, "neighbours": 3}, r"env\.airspace\.neighbours: 3 is more than the 2 other UAVs"),
    ({"neighbours": 1}, r"env\.airspace\.neighbours: 1 is more than the 0 other UAVs"),
    ({"on_conflict": "bounce"}, r"env\.airspace\.on_conflict: 'bounce' is not one of \['end', 'penalty'\]"),
    ({"n_uavs": 200, "separation": 0.3}, r"env\.airspace\.n_uavs: 200 UAVs cannot start env\.airspace\.separation = "
                                         r"0\.3 apart in env\.start_box \(at most 68"),
])
def test_bad_airspace_is_a_one_line_error_naming_the_key(airspace, message):
    with pytest.raises(UrbannavError, match=message) as err:
        load_config(overrides={"env": {"airspace": airspace}})
    assert "\n" not in str(err.value)


def test_the_start_box_rule_admits_what_the_draws_can_place():
    """The most UAVs the rule admits at the default start box start separation apart (68 at 0.3 h)."""
    cfg = airspace_cfg(n_uavs=68, separation=0.3)
    env = UrbanFlowNavVec(68, cfg, flow=uniform_flow(cfg, (0.0, 0.0, 0.0)), parallel=False)
    _, info = env.reset(seed=3)
    gaps = np.linalg.norm(info["start"][:, None] - info["start"][None], axis=-1) + np.eye(68)
    assert gaps.min() >= 0.3
    with pytest.raises(UrbannavError, match="env.airspace.n_uavs: 69 UAVs cannot start"):
        airspace_cfg(n_uavs=69, separation=0.3)


def test_a_bad_airspace_stops_train_before_it_writes_anything(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("profile: bad\nenv:\n  airspace:\n    n_uavs: 2\n    neighbours: 2\n")
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "urbannav_cli.cli", "train", "--config", str(bad), "--variant", "mlp",
                           "--out", str(out)], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "env.airspace.neighbours" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def test_rows_must_make_whole_airspaces():
    cfg = airspace_cfg(n_uavs=3)
    flow = uniform_flow(cfg, (0.0, 0.0, 0.0))
    with pytest.raises(UrbannavError, match=r"num_envs: 4 is not a multiple of env\.airspace\.n_uavs = 3"):
        UrbanFlowNavVec(4, cfg, flow=flow)
    with pytest.raises(UrbannavError, match="env.airspace.n_uavs: UrbanFlowNav flies one UAV"):
        UrbanFlowNav(cfg, flow=flow)
    env = UrbanFlowNavVec(6, cfg, flow=flow, autoreset=False, parallel=False)
    env.reset(seed=0)
    with pytest.raises(UrbannavError, match="reset_mask: resets part of airspace 1"):
        env.reset(options={"reset_mask": np.array([1, 1, 1, 1, 0, 0], bool)})
    with pytest.raises(UrbannavError, match="reset options start: rows 0 to 1 of one airspace start closer"):
        UrbanFlowNavVec(2, airspace_cfg(n_uavs=2), flow=flow, parallel=False).reset(
            seed=0, options=pair_options([START, START + [0.1, 0.0, 0.0]], [0.0, 0.0]))


# ---------------------------------------------------------------- starts
def test_an_airspace_starts_on_one_snapshot_its_uavs_apart_and_its_first_uav_as_alone():
    cfg = airspace_cfg(n_uavs=4, separation=0.4)
    flow = uniform_flow(cfg, (0.0, 0.0, 0.0))
    env = UrbanFlowNavVec(8, cfg, flow=flow, parallel=False)
    _, info = env.reset(seed=10)
    snaps = info["snapshot"].reshape(2, 4)
    assert (snaps == snaps[:, :1]).all() and snaps[0, 0] != snaps[1, 0]
    times = env.batch.time.reshape(2, 4)
    assert (times == times[:, :1]).all()
    for a in range(2):
        starts = info["start"][4 * a:4 * a + 4]
        gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1) + np.eye(4)
        assert gaps.min() >= 0.4
    alone = UrbanFlowNav(load_config(), flow=flow)  # row 4 leads airspace 1: its episode is seed 14's alone
    _, first = alone.reset(seed=14)
    np.testing.assert_array_equal(info["start"][4], first["start"])
    assert info["snapshot"][4] == first["snapshot"]


# ---------------------------------------------------------------- conflicts
def head_on(on_conflict, gap=0.6, speed=1.0, k=0, separation=SEP, autoreset=True):
    """Two UAVs level at START and START + gap x̂ flying at each other at ``speed`` in still air."""
    cfg = airspace_cfg(n_uavs=2, on_conflict=on_conflict, conflict_penalty=-7.0, neighbours=k, separation=separation)
    env = UrbanFlowNavVec(2, cfg, flow=uniform_flow(cfg, (0.0, 0.0, 0.0)), parallel=False, autoreset=autoreset)
    env.reset(seed=0, options=pair_options([START, START + [gap, 0.0, 0.0]], [0.0, -np.pi]))
    return env, np.array([[speed, 0.0, 0.0], [speed, 0.0, 0.0]])


def test_a_conflict_ends_both_episodes_at_the_step_they_come_within_the_separation():
    """Closing at 2 U_inf: the gap is 0.6 − 0.175 k h after step k, below 0.2 h in step 3."""
    env, actions = head_on("end")
    for _ in (1, 2):
        _, reward, term, _, info = env.step(actions)
        assert not term.any() and not info["conflict"].any() and (info["r_conflict"] == 0).all()
        assert (info["outcome"] == Outcome.RUNNING).all()
    _, reward, term, trunc, info = env.step(actions)
    assert term.all() and not trunc.any()
    assert (info["outcome"] == Outcome.CONFLICT).all() and info["conflict"].all()
    np.testing.assert_array_equal(info["r_conflict"], [-7.0, -7.0])
    terms = sum(info[name] for name in ("r_trans", "r_obs", "r_free", "r_best", "r_step", "r_prox", "r_energy",
                                        "r_terminal"))
    np.testing.assert_allclose(reward, terms - 7.0, rtol=0, atol=1e-12)
    totals = info["episode_totals"]
    assert (totals["outcome"] == Outcome.CONFLICT).all() and (totals["conflicts"] == 1).all()
    assert (totals["l"] == 3).all()


def test_penalty_mode_charges_every_step_in_conflict_and_flies_on():
    """Passing through each other at 0.4 U_inf closing speed (0.035 h a step): in conflict while the
    gap is below 0.2 h over the step, from step 12 (0.215 → 0.18 h) through the pass to step 23
    (−0.17 → −0.205 h)."""
    env, actions = head_on("penalty", gap=0.6, speed=0.2)
    charged = []
    for _ in range(30):
        _, reward, term, _, info = env.step(actions)
        assert not term.any()
        assert np.array_equal(info["r_conflict"] != 0, info["conflict"])
        charged.append(bool(info["conflict"][0]))
    in_conflict = np.flatnonzero(charged) + 1
    gaps = 0.6 - 0.035 * np.arange(31)
    step_min = np.minimum(np.abs(gaps[:-1]), np.abs(gaps[1:]))
    step_min[(gaps[:-1] > 0) & (gaps[1:] < 0)] = 0.0  # the pass itself
    np.testing.assert_array_equal(in_conflict, np.flatnonzero(step_min < SEP) + 1)
    assert env.batch.episode_totals()["conflicts"][0] == len(in_conflict)


def test_uavs_that_cross_within_one_step_are_in_conflict():
    """Separation 0.1 h, 0.12 h apart, closing at 4 U_inf: after one step 0.23 h apart on the other side,
    farther than the separation at both ends of the step, but their paths crossed."""
    env, actions = head_on("end", gap=0.12, speed=2.0, separation=0.1, autoreset=False)
    _, _, term, _, info = env.step(actions)
    positions = env.batch.state[:, 0]
    assert positions[0] - positions[1] == pytest.approx(0.23)  # they passed each other
    assert term.all() and (info["outcome"] == Outcome.CONFLICT).all()


# ---------------------------------------------------------------- sensing
FORWARD_RAY = 8 + 4 * 5 + 2  # obs column of the level forward ray (elevation 4 of 9, azimuth 2 of 5)


def test_the_rays_see_the_other_uavs_as_spheres_of_the_separation():
    """UAV 0 looks along +x at UAV 1 0.5 h ahead: its forward ray stops 0.3 h out (0.5 − s), where alone
    it reaches B1 1.25 h out; the nearest ray (0.3 h) sets r_obs."""
    env, _ = head_on("end", gap=0.5)
    obs, _ = env.reset(seed=0, options=pair_options([START, START + [0.5, 0.0, 0.0]], [0.0, 0.0]))
    assert obs[0, FORWARD_RAY] == pytest.approx(0.3 / 2.0, abs=1e-6)
    alone = UrbanFlowNavVec(1, load_config(), flow=env.flow, parallel=False)
    single, _ = alone.reset(seed=0, options={k: v[:1] for k, v in pair_options([START, START], [0.0, 0.0]).items()})
    assert single[0, FORWARD_RAY] == pytest.approx(1.25 / 2.0, abs=1e-6)
    _, _, _, _, info = env.step(np.zeros((2, 3)))
    assert obs[1, FORWARD_RAY] == pytest.approx(0.75 / 2.0, abs=1e-6)  # UAV 1 looks along +x at B1 (UAV 0 behind)
    _, _, _, _, alone_info = alone.step(np.zeros((1, 3)))
    assert info["r_obs"][0] == pytest.approx(-0.5 * np.exp(-5.0 * 0.3))
    assert alone_info["r_obs"][0] > -0.5 * np.exp(-5.0 * 0.6)  # alone, nothing within 0.6 h


def test_the_neighbour_observation_holds_the_nearest_uavs_relative_state():
    env, actions = head_on("penalty", gap=0.6, speed=1.0, k=1)
    obs, _ = env.reset(seed=0, options=pair_options([START, START + [0.6, 0.0, 0.0]], [0.0, -np.pi]))
    first = 8 + 45
    np.testing.assert_allclose(obs[0, first:first + 7], [1.0, 0.3, 0, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(obs[1, first:first + 7], [1.0, -0.3, 0, 0, 0, 0, 0], atol=1e-6)
    obs, *_ = env.step(actions)
    # after one step: 0.425 h apart, closing at 2 U_inf (relative velocity ∓2 / (2 V_max) = ∓0.5)
    np.testing.assert_allclose(obs[0, first:first + 7], [1.0, 0.2125, 0, 0, -0.5, 0, 0], atol=1e-6)
    assert env.single_observation_space.contains(obs[0]) and obs.shape == (2, 60)


# ---------------------------------------------------------------- episodes of an airspace
def test_an_ended_uav_waits_idle_until_its_whole_airspace_restarts():
    """UAV 1 flies into the ground at once; UAV 0 hovers on: UAV 1 is idle (not stepped, reward 0, not
    in UAV 0's rays) until UAV 0 times out, then both start a new airspace episode together."""
    cfg = airspace_cfg(n_uavs=2)
    env = UrbanFlowNavVec(2, cfg, flow=uniform_flow(cfg, (0.0, 0.0, 0.0)), parallel=False)
    low = START.copy()
    low[1] = 0.1
    env.reset(seed=0, options={"start": np.array([START, low]), "target": np.array([TARGET, TARGET]),
                               "heading": np.array([[0.0, 0.0], [0.0, -np.pi / 2]])})
    actions = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    _, reward, term, _, info = env.step(actions)
    assert term.tolist() == [False, True] and info["outcome"][1] == Outcome.CRASH
    parked = env.batch.state[1].copy()
    for _ in range(2, 100):
        _, reward, term, trunc, info = env.step(actions)
        assert info["active"].tolist() == [True, False] and reward[1] == 0.0 and not term[1] and not trunc[1]
        np.testing.assert_array_equal(env.batch.state[1], parked)
    _, reward, term, trunc, info = env.step(actions)
    assert trunc.tolist() == [True, False] and info["outcome"][0] == Outcome.TIMEOUT
    assert env.batch.active.all() and (env.batch.steps == 0).all()  # the airspace restarted
    assert env.batch.snapshot[0] == env.batch.snapshot[1]


def test_the_airspace_gives_the_same_bits_on_any_thread_count():
    cfg = airspace_cfg(n_uavs=4, neighbours=3, separation=0.3)
    flow = uniform_flow(cfg, (0.4, 0.0, 0.1))
    runs = []
    for parallel in (False, True):
        env = UrbanFlowNavVec(8, cfg, flow=flow, parallel=parallel)
        obs, _ = env.reset(seed=4)
        rng = np.random.default_rng(0)
        out = [obs]
        for _ in range(40):
            obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, (8, 3)) * [2.0, 0.7, 0.7])
            out += [obs, reward, info["outcome"], info["conflict"]]
        runs.append(out)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


def test_rows_with_no_other_uav_in_reach_keep_the_step_kernels_fan_bit_for_bit():
    """The airspace re-casts a UAV's fan only when another flying UAV's centre is within ray_max + s
    (airspace_kernels._observe_row); every other row keeps the step kernel's rays and sensor terms. A
    re-cast with the others as spheres (sense_among) must give those same bits for every flown row."""
    from urbannav_cli.env import kernels as K
    from urbannav_cli.env.airspace_kernels import sense_among

    cfg = airspace_cfg(n_uavs=4, neighbours=0, separation=0.3)
    env = UrbanFlowNavVec(16, cfg, flow=uniform_flow(cfg, (0.4, 0.0, 0.1)), parallel=False)
    env.reset(seed=5)
    core, spec = env.batch, env.batch.spec
    rng = np.random.default_rng(1)
    reach = float(cfg["env"]["ray_max_distance"]) + 0.3
    counted = {True: 0, False: 0}
    for _ in range(60):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, (16, 3)) * [2.0, 0.7, 0.7])
        for i in np.flatnonzero(info["active"]):
            lo = (i // 4) * 4
            others = [j for j in range(lo, lo + 4) if j != i and info["active"][j]]
            gaps = [np.linalg.norm(core.state[j, :3] - core.state[i, :3]) for j in others]
            counted[bool(gaps) and min(gaps) <= reach] += 1
            rays = np.empty(core.rays.shape[1])
            d_min, free, bpsi, bth = sense_among(i, lo, lo + 4, info["active"], core.state, spec.buildings,
                                                 spec.params, spec.elevations, spec.azimuths, 0.3, rays)
            np.testing.assert_array_equal(rays, core.rays[i])
            assert core.terms[i, K.T_OBS] == -spec.params[K.P_XI] * math.exp(-spec.params[K.P_BETA] * d_min)  # as the kernel
            assert core.terms[i, K.T_FREE] == (spec.params[K.P_R_FREE] if free else 0.0)
    assert counted[True] > 50 and counted[False] > 20  # both paths ran
