"""The env's block-pool flow source (flow/blockflow.py): the same bits as the dense split, the pool
bound, the prefetch counters, and the one-line errors for a too small pool and a bad block file."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from flow_fixtures import build_dataset, smooth_field
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.env import UrbanFlowNav, UrbanFlowNavVec, make_flow
from urbannav_cli.env import kernels as K
from urbannav_cli.env.core import BatchCore
from urbannav_cli.flow.blockflow import BlockFlow
from urbannav_cli.flow.dense import DenseFlow


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A smooth synthetic 43×19×13 × 12-snapshot dataset (20 blocks of 10 cells per snapshot), built
    with the project's own decompose and index code, and the smoke config."""
    from urbannav_cli.common.config import load_config
    from conftest import REPO
    cfg = load_config(REPO / "config" / "smoke.yaml")
    root = tmp_path_factory.mktemp("blockflow")
    return build_dataset(root, cfg, func=smooth_field), cfg


def on_blocks(cfg: dict, pool_mb: float | None = None) -> dict:
    """``cfg`` with flow.dense_max_mb forced to 0 (always the block pool) and optionally another pool."""
    flow = {**cfg["flow"], "dense_max_mb": 0}
    if pool_mb is not None:
        flow["pool_mb"] = pool_mb
    return {**cfg, "flow": flow}


def rollout(env, n_steps: int, seed: int) -> list[np.ndarray]:
    """Observations, rewards, flags and flows of ``n_steps`` random-action steps (autoreset on)."""
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [info["flow_next"]]
    for _ in range(n_steps):
        obs, reward, term, trunc, info = env.step(rng.uniform(-2, 2, (env.num_envs, 3)))
        parts = list(obs.values()) if isinstance(obs, dict) else [obs]
        out += [*parts, reward, term, trunc, info["flow_next"]]
    return out


def test_make_flow_picks_dense_when_it_fits_and_blocks_otherwise(dataset):
    index, cfg = dataset
    assert isinstance(make_flow(cfg, index, "train"), DenseFlow)
    flow = make_flow(on_blocks(cfg), index, "test")
    assert isinstance(flow, BlockFlow)
    assert (flow.first_snapshot, flow.n_times) == (8, 4)
    assert flow.data.shape == (4, 43, 19, 13, 3)


def test_a_consumer_of_several_copies_goes_to_the_pool_when_they_do_not_fit(dataset):
    """``make_flow(copies=k)``: dense only while k copies of the split fit flow.dense_max_mb (the
    influence diagnostic holds three); the limit between one and three copies splits the two."""
    from urbannav_cli.evaluate import INFLUENCE_DENSE_COPIES

    index, cfg = dataset
    split_mb = 4 * 43 * 19 * 13 * 3 * 4 / 2 ** 20  # the test split: 4 snapshots of 43 x 19 x 13 x (u, v, w)
    between = {**cfg, "flow": {**cfg["flow"], "dense_max_mb": 2 * split_mb}}
    assert isinstance(make_flow(between, index, "test"), DenseFlow)
    assert isinstance(make_flow(between, index, "test", copies=INFLUENCE_DENSE_COPIES), BlockFlow)


def test_the_env_sources_packed_vectors_are_the_head_of_the_fields_by_their_named_slots(dataset):
    """``fg``/``gp`` of a BlockFlow (and the env's flow geometry) are the first FG_SIZE/GP_SIZE slots of
    its FlowField's ``fp``/``ip``, each slot what its name says."""
    from urbannav_cli.flow import block_kernels as bk
    from urbannav_cli.flow.source import kernel_geometry

    index, cfg = dataset
    flow = make_flow(on_blocks(cfg), index, "test")
    fp, ip = flow.field.fp, flow.field.ip
    assert np.array_equal(flow.fg, fp[:bk.FG_SIZE]) and np.array_equal(flow.gp, ip[:bk.GP_SIZE])
    assert np.array_equal(kernel_geometry(flow), flow.fg)
    assert np.array_equal(kernel_geometry(make_flow(cfg, index, "test")), flow.fg)  # the dense split's
    assert (fp[bk.F_T0], fp[bk.F_DT], fp[bk.F_HY]) == (flow.t0, flow.dt, flow.spacing[1])
    assert (ip[bk.I_NX], ip[bk.I_NZ], ip[bk.I_NSNAP], ip[bk.I_BLOCK]) == (43, 13, 4, 10)
    assert ip[bk.I_LINEAR] == (cfg["flow"]["mode"] == "trilinear") and len(fp) == bk.FP_SIZE


def test_block_velocity_equals_dense_bit_for_bit(dataset):
    index, cfg = dataset
    dense = make_flow(cfg, index, "train")
    blocks = make_flow(on_blocks(cfg), index, "train")
    rng = np.random.default_rng(0)
    points = rng.uniform([-2.3, -0.2, -1.2], [5.3, 3.2, 1.2], (3000, 3))  # edges and outside: clamped
    times = rng.uniform(-0.2, 0.8, 3000)  # before, inside and past the split
    times[:50] = np.round(times[:50] / dense.dt) * dense.dt  # on snapshots: one time level
    assert np.array_equal(dense.velocity(points, times), blocks.velocity(points, times))
    assert np.array_equal(blocks.data[3], dense.data[3])
    assert np.array_equal(blocks.data[2, :, :, 4, 0], dense.data[2, :, :, 4, 0])


@pytest.mark.parametrize("obs_mode, parallel, flow_obs", [("flat", True, "simulated"), ("dict", False, "simulated"),
                                                          ("dict", True, "simulated"), ("dict", True, "onboard")])
def test_env_on_the_block_pool_equals_dense_env_bit_for_bit(dataset, obs_mode, parallel, flow_obs):
    """A pool smaller than the split (3.5 MB: 106 of 160 blocks), so blocks are evicted and re-read; with
    a simulated flow patch the block pool's step runs in two phases (flight, then the patch)."""
    index, cfg = dataset
    runs = []
    for c in (cfg, on_blocks(cfg, pool_mb=3.5)):
        env = UrbanFlowNavVec(8, cfg=c, index_dir=index, obs_mode=obs_mode, parallel=parallel, flow_obs=flow_obs)
        runs.append(rollout(env, 120, seed=4))
        stats = env.flow_stats()
    assert all(np.array_equal(a, b) for a, b in zip(*runs))
    assert stats["flow_pool_mb"] < 3.5 and stats["flow_resident_mb"] <= stats["flow_pool_mb"]
    assert 0.0 < stats["flow_hit_rate"] < 1.0 and stats["flow_stall_loads"] > 0
    assert stats["flow_prefetch_loads"] > 0  # the next step's blocks were read ahead


@pytest.mark.parametrize("obs_mode", ["flat", "dict"])
def test_steady_flight_on_the_block_pool_never_waits_on_disk(dataset, obs_mode, monkeypatch):
    """After the first step, every block a step needs was read ahead while the caller held the
    observation (the next flight from where each UAV is, and the flow patch around where it is headed):
    no stall loads, on a pool too small for the split. Without the prefetch the same flight stalls."""
    index, cfg = dataset

    def stalls() -> list[int]:
        env = UrbanFlowNavVec(8, cfg=on_blocks(cfg, pool_mb=3.5), index_dir=index, obs_mode=obs_mode,
                              autoreset=False)
        env.reset(seed=2)
        counts = []
        for _ in range(12):
            env.step(np.tile([1.0, 0.05, 0.0], (8, 1)))
            counts.append(env.flow_stats()["flow_stall_loads"])
        return counts

    counts = stalls()
    assert counts[-1] == counts[0] > 0  # the first step reads its flight's blocks; none after it
    monkeypatch.setattr(BatchCore, "prefetch_next", lambda self: None)
    assert stalls()[-1] > counts[-1]


def narrow_flights(monkeypatch, reach: float) -> None:
    """Make every try's flight box ``reach`` (h) wide around where the UAV is, and read nothing ahead:
    the flight leaves the box's blocks, so the step misses and reruns (with ``reach`` 0: every try)."""
    import urbannav_cli.env.core as core

    def box(state, actions, spec, flow_bound, flow_now=None):
        centre = np.ascontiguousarray(state[:, :3], np.float64)
        return centre, np.full_like(centre, reach)

    monkeypatch.setattr(core, "flight_box", box)
    monkeypatch.setattr(BatchCore, "prefetch_next", lambda self: None)


@pytest.mark.parametrize("obs_mode", ["flat", "dict"])
def test_steps_rerun_after_a_miss_equal_the_dense_env_bit_for_bit(dataset, obs_mode, monkeypatch):
    """The retry loop (flow/source.py, ``BlockFlow.run_resident``): with a flight box narrower than the
    flight and no prefetch, steps meet blocks that are not resident, restore the pre-step state and
    rerun on a doubled box; the results are the dense env's, and the reruns are counted."""
    index, cfg = dataset
    dense = rollout(UrbanFlowNavVec(8, cfg=cfg, index_dir=index, obs_mode=obs_mode), 60, seed=6)
    narrow_flights(monkeypatch, 0.05)
    env = UrbanFlowNavVec(8, cfg=on_blocks(cfg, pool_mb=3.5), index_dir=index, obs_mode=obs_mode)
    assert all(np.array_equal(a, b) for a, b in zip(dense, rollout(env, 60, seed=6)))
    assert env.flow_stats()["flow_step_retries"] > 0


def test_queries_that_miss_after_every_retry_stop_naming_the_blocks_dir(dataset, monkeypatch):
    """A neighbourhood that never grows (reach 0 on every try) misses on every try: one line naming the
    blocks directory and the number of tries, not a result that depends on residency."""
    from urbannav_cli.flow.source import MISS_RETRIES

    index, cfg = dataset
    narrow_flights(monkeypatch, 0.0)
    env = UrbanFlowNavVec(8, cfg=on_blocks(cfg, pool_mb=3.5), index_dir=index)
    env.reset(seed=1)
    with pytest.raises(UrbannavError, match=f"blocks.*still miss blocks after {MISS_RETRIES} larger prefetches"):
        for _ in range(40):
            env.step(np.tile([2.0, 0.0, 0.0], (8, 1)))
    assert env.flow_stats()["flow_step_retries"] >= MISS_RETRIES - 1


def test_flight_box_holds_every_flight_and_the_any_action_box_holds_each_action_box():
    """flight_box against flights integrated finely: the propulsion part from the action's yaw and pitch
    ramps, and the flow part at its worst, ±the bound per axis, from the start on."""
    from conftest import REPO
    from urbannav_cli.common.config import load_config
    from urbannav_cli.env.core import flight_box
    from urbannav_cli.env.params import env_spec

    spec = env_spec(load_config(REPO / "config" / "smoke.yaml"))
    rng = np.random.default_rng(3)
    n = 4000
    state = np.column_stack([rng.uniform(-1, 3, (n, 3)), rng.uniform(-np.pi, np.pi, n),
                             rng.uniform(-spec.pitch_max, spec.pitch_max, n)])
    limit = np.array([spec.speed_max, spec.turn_max, spec.turn_max])
    actions = rng.uniform(-limit, limit, (n, 3))
    bound = np.array([1.7, 0.5, 0.6])
    centre, half = flight_box(state, actions, spec, bound)
    any_centre, any_half = flight_box(state, None, spec, bound)
    dt = float(spec.params[K.P_DT])
    tau = np.linspace(0.0, 1.0 + 1.0 / float(spec.params[K.P_SUBSTEPS]), 401)  # fractions of Δt
    psi = state[:, 3:4] + actions[:, 1:2] * tau
    theta = state[:, 4:5] + actions[:, 2:3] * tau
    e = np.stack([np.cos(theta) * np.cos(psi), np.sin(theta), np.cos(theta) * np.sin(psi)], axis=-1)
    steps = 0.5 * (e[:, 1:] + e[:, :-1]) * np.diff(tau)[None, :, None] * dt * actions[:, 0, None, None]
    flown = np.concatenate([np.zeros((n, 1, 3)), np.cumsum(steps, axis=1)], axis=1)  # (n, 401, 3), h
    offset = (centre - state[:, :3])[:, None, :]
    for sign in (-1.0, 1.0):
        worst = flown + sign * bound * dt * tau[None, :, None]
        assert np.all(np.abs(worst - offset) <= half[:, None, :] + 1e-12)
    assert np.all(centre - half >= any_centre - any_half - 1e-12)
    assert np.all(centre + half <= any_centre + any_half + 1e-12)
    cube = (spec.speed_max + np.linalg.norm(bound)) * dt * (1.0 + 1.0 / float(spec.params[K.P_SUBSTEPS]))
    assert np.all(any_half <= cube + 1e-9)  # never wider than the cube of the previous reach
    # the predicted box: the flow anywhere in flow_now ± FLOW_MARGIN over the step, at its extremes
    from urbannav_cli.env.core import FLOW_MARGIN

    flow_now = rng.uniform(-1.5, 1.5, (n, 3))
    centre, half = flight_box(state, actions, spec, bound, flow_now)
    any_centre, any_half = flight_box(state, None, spec, bound, flow_now)
    offset = (centre - state[:, :3])[:, None, :]
    for sign in (-1.0, 1.0):
        worst = flown + (flow_now[:, None, :] + sign * FLOW_MARGIN) * dt * tau[None, :, None]
        assert np.all(np.abs(worst - offset) <= half[:, None, :] + 1e-12)
    assert np.all(centre - half >= any_centre - any_half - 1e-12)
    assert np.all(centre + half <= any_centre + any_half + 1e-12)
    calm = np.abs(flow_now) + FLOW_MARGIN <= bound  # (n, 3): on these axes the prediction is the narrower box
    assert calm.sum() > 1000 and np.all(half[calm] <= flight_box(state, actions, spec, bound)[1][calm] + 1e-12)


@pytest.mark.parametrize("t0", [0.0, 10.0])
def test_step_time_window_holds_every_stage_time_of_steps_that_end_on_snapshots(t0):
    """The snapshots a step's residency reads (``_time_levels`` over [t, t + Δt]) hold every time level
    the kernel's RK4 stages read, with t reached as the env reaches it (a sum of substeps) and Δt equal
    to the snapshot spacing, so each step ends on a snapshot, give or take rounding (the default
    dataset's case: without the margin 80 of 198 start snapshots read one level past the window)."""
    from urbannav_cli.flow.block_kernels import _time_levels
    from urbannav_cli.flow.kernels import time_bracket

    dt, n_snap, n_sub = 0.0875, 200, 40
    h = dt / n_sub
    t = t0
    for _ in range(n_snap - 2):
        lo, hi = _time_levels(t, t + dt, t0, dt, n_snap)
        for _sub in range(n_sub):
            for stage_time in (t, t + 0.5 * h, t + h):
                i0, i1, i2, i3, alpha = time_bracket(stage_time, t0, dt, n_snap)
                levels = (i1,) if alpha == 0.0 else (i0, i1, i2, i3)
                assert lo <= min(levels) and max(levels) <= hi, (t, stage_time, levels, lo, hi)
            t += h


def test_single_env_on_blocks_equals_dense(dataset):
    index, cfg = dataset
    trajectories = []
    for c in (cfg, on_blocks(cfg)):
        env = UrbanFlowNav(cfg=c, index_dir=index)
        env.reset(seed=11)
        for _ in range(40):
            _, _, term, trunc, _ = env.step(np.array([1.5, 0.1, 0.05]))
            if term or trunc:
                break
        trajectories.append(env.trajectory)
    assert np.array_equal(*trajectories)


def test_pool_smaller_than_one_time_level_of_the_batch_is_refused_naming_the_minimum(tmp_path):
    """4-cell blocks: 165 blocks (6 KB each) per snapshot, all within reach of 8 UAVs; 0.5 MB holds 85."""
    from urbannav_cli.common.config import load_config
    from conftest import REPO
    cfg = load_config(REPO / "config" / "smoke.yaml")
    index = build_dataset(tmp_path, cfg, func=smooth_field, size=4)
    with pytest.raises(UrbannavError, match=r"flow.pool_mb=0.49.*too small for 8 UAVs.*165 blocks.*at least 0\.97 MB"):
        UrbanFlowNavVec(8, cfg=on_blocks(cfg, pool_mb=0.5), index_dir=index)
    UrbanFlowNavVec(8, cfg=on_blocks(cfg, pool_mb=1.0), index_dir=index)  # one level fits: accepted


def test_whole_split_is_refused_with_the_size_and_the_key(dataset):
    index, cfg = dataset
    flow = make_flow(on_blocks(cfg), index, "test")
    with pytest.raises(UrbannavError, match=r"whole test split in memory .* > flow.dense_max_mb=0"):
        np.asarray(flow.data)


@pytest.mark.parametrize("consumer, message", [
    ("clairvoyant", r"zermelo --model clairvoyant \(it plans in the time-resolved split\) needs the whole test split"),
])
def test_consumers_of_the_whole_split_name_themselves_on_the_block_pool(dataset, consumer, message):
    """Found on the paper-local run: the clairvoyant planner stopped with "this consumer needs ...",
    and the steady influence variants would have met ``BlockFlow._replace`` (a traceback). Each
    consumer that needs the whole split as one array now says which it is, the size and the key."""
    from urbannav_cli.env import sample_pairs
    from urbannav_cli.evaluate.influence import flow_variant
    from urbannav_cli.evaluate.protocol import scaled_flow
    from urbannav_cli.zermelo.plans import make_plans

    index, cfg = dataset
    cfg = on_blocks(cfg)
    flow = make_flow(cfg, index, "test")
    assert isinstance(flow, BlockFlow)
    with pytest.raises(UrbannavError, match=message + r" in memory \(\d+ MB > flow.dense_max_mb=0\); raise flow.dense_max_mb"):
        if consumer == "clairvoyant":
            make_plans(cfg, flow, sample_pairs(cfg, 2, 0, split="test"), model="clairvoyant")
        else:
            flow_variant(flow, consumer, cfg)
    assert scaled_flow(flow, 1.0) is flow and flow_variant(flow, "real", cfg) is flow  # these need nothing more


def test_wind_scale_on_the_block_pool_equals_the_scaled_dense_split_bit_for_bit(dataset):
    """The zero-shot "wind" condition (evaluate.wind_scale) on a split too large for memory: the pool
    scales each block as it reads it, so velocities, whole snapshots and a whole evaluation equal the
    dense split scaled elementwise, bit for bit; and the scaled evaluation differs from the nominal one."""
    from urbannav_cli.evaluate.protocol import evaluate_method, scaled_flow, with_condition

    index, cfg = dataset
    cfg = {**cfg, "evaluate": {**cfg["evaluate"], "n_pairs": 16}}
    dense = scaled_flow(make_flow(cfg, index, "test"), 1.2)
    blocks = scaled_flow(make_flow(on_blocks(cfg, pool_mb=3.5), index, "test"), 1.2)
    assert isinstance(blocks, BlockFlow) and isinstance(dense, DenseFlow)
    rng = np.random.default_rng(1)
    points = rng.uniform([-2.3, -0.2, -1.2], [5.3, 3.2, 1.2], (2000, 3))
    times = rng.uniform(dense.t0, dense.t_end, 2000)
    assert np.array_equal(dense.velocity(points, times), blocks.velocity(points, times))
    assert np.array_equal(blocks.data[1], dense.data[1])
    # the random points read every block of the split: the reach's speed bound is the scaled field's peak
    assert blocks.u_bound() == pytest.approx(np.linalg.norm(dense.data, axis=-1).max(), rel=1e-6)
    with pytest.raises(UrbannavError, match=r"set_scale\(1.5\): \d+ blocks already read unscaled"):
        blocks.scaled(1.5)
    tables = [evaluate_method(with_condition(c, "wind"), "straight", index_dir=index)[0] for c in (cfg, on_blocks(cfg))]
    nominal = evaluate_method(cfg, "straight", index_dir=index)[0]
    for key in ("return", "energy", "outcome", "steps"):
        assert np.array_equal(tables[0][key], tables[1][key]), key
    assert not np.array_equal(tables[0]["energy"], nominal["energy"])


def test_influence_diagnostic_on_the_block_pool_equals_dense_bit_for_bit(dataset):
    """The steady flow variants (time-mean, still, uniform) on a split too large for memory: each is one
    snapshot's blocks, resident in a pool of its own, and gives the dense copies' numbers bit for bit;
    so does the whole diagnostic (straight line in every variant, velocity change along the flights)."""
    import json

    from urbannav_cli.evaluate.influence import diagnose, flow_variant
    from urbannav_cli.evaluate.protocol import evaluation_pairs

    index, cfg = dataset
    cfg = {**cfg, "evaluate": {**cfg["evaluate"], "n_pairs": 16}}
    dense = make_flow(cfg, index, "test")
    blocks = make_flow(on_blocks(cfg, pool_mb=3.5), index, "test")
    rng = np.random.default_rng(2)
    points = rng.uniform([-2.3, -0.2, -1.2], [5.3, 3.2, 1.2], (2000, 3))
    times = rng.uniform(dense.t0, dense.t_end, 2000)
    mean = np.asarray(dense.data).mean(axis=0)
    assert not np.allclose(dense.data[0], mean, atol=1e-3)  # the time-mean is not one of the snapshots
    for name in ("time_mean", "still", "uniform"):
        d, b = flow_variant(dense, name, cfg), flow_variant(blocks, name, cfg)
        assert isinstance(b, BlockFlow) and b.pool is not blocks.pool
        assert np.array_equal(b.data[0], d.data[0]) and np.array_equal(b.data[b.n_times - 1], d.data[0])
        assert np.array_equal(b.velocity(points, times), d.velocity(points, times)), name
        assert b.pool.loads == 0  # all resident from the start: nothing read from disk
    pairs = evaluation_pairs(cfg)
    (summary_d, cols_d), (summary_b, cols_b) = (diagnose(cfg, f, pairs, index_dir=index, log=lambda _: None)
                                                for f in (dense, blocks))
    assert json.dumps(summary_d, sort_keys=True) == json.dumps(summary_b, sort_keys=True)
    assert cols_d.keys() == cols_b.keys() and all(np.array_equal(cols_d[k], cols_b[k]) for k in cols_d)


def copy_dataset(dataset, tmp_path):
    index, cfg = dataset
    root = tmp_path / "copy"
    shutil.copytree(index.parent, root)
    return root, cfg


@pytest.mark.parametrize("damage", ["missing", "corrupted"])
def test_bad_block_file_met_while_stepping_names_file_block_and_snapshot(dataset, tmp_path, damage):
    root, cfg = copy_dataset(dataset, tmp_path)
    env = UrbanFlowNavVec(4, cfg=on_blocks(cfg), index_dir=root / "index")
    bad = root / "blocks" / "blocks_00005.h5"
    if damage == "missing":
        bad.unlink()
    else:
        raw = bytearray(bad.read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        bad.write_bytes(bytes(raw))
    env.reset(seed=0, options={"snapshot": np.full(4, 1)})  # reads snapshots 0..3: not the bad file yet
    with pytest.raises(UrbannavError, match=r"blocks_00005\.h5: .*block \d+ of snapshot 5 \(t=0\.4375\)"):
        for _ in range(5):
            env.step(np.zeros((4, 3)))
