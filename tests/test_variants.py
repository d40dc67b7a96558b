"""The variant registry (agents.variants), the MLP arch and the flow inputs of the flow-aware agent."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from urbannav_cli.agents import load_policy
from urbannav_cli.agents.checkpoint import load_checkpoint, migrate
from urbannav_cli.agents.flow_input import FlowInputWrapper, cyclic_permutation
from urbannav_cli.agents.networks import MLPAgent, make_agent
from urbannav_cli.agents.policy import build_agent
from urbannav_cli.agents.standin import StandInNavVec
from urbannav_cli.agents.train import train
from urbannav_cli.agents.variants import resolve_variant, variant_label, variant_names, variant_seeds
from urbannav_cli.common.config import deep_merge, load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.flow.dense import from_function
from train_hooks import Interrupt, stop_after

ROOT = Path(__file__).resolve().parents[1]
ABLATIONS = {  # the study's kind of entries, for the tests
    "mlp": {"arch": "mlp", "label": "PPO+MLP"},
    "flow-gtrxl-nce0": {"arch": "flow-gtrxl", "label": "λ = 0", "seeds": [3, 4], "set": {"flow_gtrxl": {"aux_coef": 0.0}}},
    "flow-gtrxl-zeroflow": {"arch": "flow-gtrxl", "label": "zero", "set": {"flow_gtrxl": {"flow_input": "zero"}}},
    "flow-gtrxl-shuffled": {"arch": "flow-gtrxl", "label": "shuffle", "set": {"flow_gtrxl": {"flow_input": "shuffle"}}},
    "flow-gtrxl-onboard": {"arch": "flow-gtrxl", "label": "onboard", "set": {"flow_gtrxl": {"flow_input": "onboard"}}},
}


@pytest.fixture(scope="module")
def cfg():
    return load_config(ROOT / "config" / "smoke.yaml", overrides={"agents": {"variants": ABLATIONS}})


# ---------------------------------------------------------------- registry
def test_registry_keeps_the_default_three_and_resolves_set_overrides(cfg):
    assert variant_names(load_config()) == ["lstm", "gtrxl", "flow-gtrxl"]
    assert variant_names(cfg)[:3] == ["lstm", "gtrxl", "flow-gtrxl"] and "flow-gtrxl-onboard" in variant_names(cfg)
    assert variant_label(cfg, "flow-gtrxl") == "Flow-aware PPO+GTrXL"
    assert variant_seeds(cfg, "lstm") == cfg["agents"]["seeds"] and variant_seeds(cfg, "flow-gtrxl-nce0") == [3, 4]
    arch, agents = resolve_variant(cfg, "flow-gtrxl-nce0")
    assert arch == "flow-gtrxl" and agents["flow_gtrxl"]["aux_coef"] == 0.0
    assert agents["flow_gtrxl"]["temperature"] == cfg["agents"]["flow_gtrxl"]["temperature"]  # the rest is kept
    assert cfg["agents"]["flow_gtrxl"]["aux_coef"] == 0.1  # the profile itself is unchanged
    assert resolve_variant(cfg, "lstm") == ("lstm", cfg["agents"])


def test_registry_refuses_unknown_names_and_bad_entries_in_one_line(cfg):
    with pytest.raises(UrbannavError, match=r"--variant: 'nonesuch' is not in agents.variants; expected one of "
                                            r"lstm, gtrxl, flow-gtrxl, mlp"):
        resolve_variant(cfg, "nonesuch")
    bad = [({"x": {"arch": "mlp", "label": "x", "set": {"ppo": {"learning_rat": 1.0}}}},
            r"smoke.yaml: agents.variants.x.set.ppo.learning_rat: unknown key"),
           ({"x": {"arch": "mlp", "label": "x", "set": {"ppo": {"learning_rate": -1.0}}}},
            r"agents.variants.x.set.ppo.learning_rate: -1.0 is less than or equal"),
           ({"x": {"arch": "lstm", "label": "x", "set": {"flow_gtrxl": {"flow_input": "zero"}}}},
            r"agents.variants.x: flow_input 'zero' needs arch flow-gtrxl"),
           ({"x": {"arch": "transformer", "label": "x"}}, r"agents.variants.x.arch"),
           ({"x": {"arch": "mlp"}}, r"agents.variants.x: 'label' is a required property"),
           ({"x_y": {"arch": "mlp", "label": "x"}}, r"agents.variants")]
    for entry, message in bad:
        with pytest.raises(UrbannavError, match=message) as info:
            load_config(ROOT / "config" / "smoke.yaml", overrides={"agents": {"variants": entry}})
        assert "\n" not in str(info.value)
    with pytest.raises(UrbannavError, match=r"flow_gtrxl.flow_input"):
        load_config(ROOT / "config" / "smoke.yaml", overrides={"agents": {"flow_gtrxl": {"flow_input": "wind"}}})


def test_train_cli_refuses_an_unknown_variant_listing_the_names(tmp_path):
    from urbannav_cli.cli import app

    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", "--config", str(ROOT / "config" / "smoke.yaml"), "--variant", "lstmm",
                                      "--out", str(out)])
    assert result.exit_code != 0
    assert "expected one of lstm, gtrxl, flow-gtrxl" in str(result.exception) and not out.exists()


# ---------------------------------------------------------------- MLP
def test_mlp_agent_is_memoryless_and_its_update_recomputes_the_rollout(cfg):
    torch.manual_seed(0)
    agent = make_agent("mlp", 17, 3, cfg)
    assert isinstance(agent, MLPAgent) and agent.initial_state(5) == ()
    width = cfg["agents"]["mlp"]["encoder_dim"]
    assert agent.encoder[0].out_features == agent.encoder[2].out_features == width
    assert agent.heads.actor.in_features == width
    obs = {"main_obs": torch.randn(6, 4, 17)}
    starts = torch.zeros(6, 4, dtype=torch.bool)
    seq = agent.forward_sequence(obs, starts, (), None)
    for t in range(6):  # step by step, with or without episode starts: the same outputs
        out, state, record = agent.step({"main_obs": obs["main_obs"][t]}, (), torch.ones(4, dtype=torch.bool))
        assert state == () and record is None
        torch.testing.assert_close(out.mean, seq.mean[t])
        torch.testing.assert_close(out.value, seq.value[t])
    (seq.mean.sum() + seq.value.sum()).backward()
    assert all(p.grad is not None for n, p in agent.named_parameters() if n != "heads.log_std")


def standin(cfg, arch, num_envs):
    return StandInNavVec(num_envs, obs_mode="dict" if arch == "flow-gtrxl" else "flat",
                         flow_history=cfg["env"]["flow_history"], max_steps=12)


def tiny(cfg, iterations=2):
    return deep_merge(cfg, {"agents": {"ppo": {"num_envs": 4, "num_steps": 16, "num_minibatches": 2, "update_epochs": 2,
                                               "total_timesteps": 4 * 16 * iterations, "checkpoint_every": 1}}})


@pytest.mark.parametrize("variant", ["mlp", "flow-gtrxl-nce0", "flow-gtrxl-zeroflow", "flow-gtrxl-shuffled"])
def test_train_records_the_variant_and_its_policy_loads(cfg, tmp_path, variant):
    """Stand-in env (no flow data): the checkpoint records the name, arch, merged agents section and
    flow input; load_policy rebuilds it; a resume continues bit for bit (the MLP's empty state, and
    shuffle's generator, whose state travels with the env state)."""
    run_cfg = tiny(cfg)
    train(run_cfg, variant, 1, tmp_path / "run", env_factory=standin, show_progress=False)
    saved = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    arch, agents = resolve_variant(run_cfg, variant)
    assert (saved["variant"], saved["arch"], saved["agents_cfg"]) == (variant, arch, agents)
    assert saved["flow_input"] == agents["flow_gtrxl"]["flow_input"]
    assert migrate(saved) is saved  # written in the current shape: nothing to migrate
    policy = load_policy(tmp_path / "run" / "checkpoint.pt", run_cfg)
    assert (policy.variant, policy.arch, policy.flow_input) == (variant, arch, saved["flow_input"])
    if variant not in ("mlp", "flow-gtrxl-shuffled"):
        return
    # killed after iteration 2 of 3 and resumed == the uninterrupted run (shuffle's generator included)
    longer = tiny(cfg, 3)
    train(longer, variant, 1, tmp_path / "full", env_factory=standin, show_progress=False)
    with pytest.raises(Interrupt):
        train(longer, variant, 1, tmp_path / "cut", env_factory=standin, show_progress=False,
              on_iteration=stop_after(2))
    train(longer, variant, 1, tmp_path / "cut", env_factory=standin, show_progress=False, resume=True)
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")["agent"]
    b = load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["agent"]
    for name in a:
        torch.testing.assert_close(a[name], b[name], atol=0, rtol=0)


@pytest.mark.parametrize("legacy", [False, True], ids=["as-committed", "pre-registry"])
@pytest.mark.parametrize("name", ["lstm", "gtrxl", "flow-gtrxl"])
def test_committed_default_checkpoints_still_build_and_act(name, legacy):
    """results/default/train/*, as committed and in the shape written before the variant registry
    (no ``arch``, no ``flow_input``: the variant name is the arch, the flow input is the simulated
    flow; :func:`migrate` fills them in): the weights load into the network (strict) and it acts."""
    path = ROOT / "results" / "default" / "train" / f"{name}_s0" / "checkpoint.pt"
    if not path.exists():
        pytest.skip(f"{path} not committed")
    saved = load_checkpoint(path)
    assert saved["arch"] == name and saved["flow_input"] == "simulated"
    if legacy:
        saved = {k: v for k, v in saved.items() if k not in ("arch", "flow_input")}
    saved = migrate(saved)
    assert saved["arch"] == name and saved["flow_input"] == "simulated"
    agent = build_agent(saved)
    agent.load_state_dict(saved["agent"])  # strict: every tensor matches
    obs = {"main_obs": torch.zeros(2, saved["obs_dim"])}
    if agent.obs_mode == "dict":
        env = saved["model_cfg"]["env"]
        obs |= {"flow_obs": torch.zeros(2, 8, 3), "flow_patch": torch.zeros(2, env["flow_patch_channels"], 5, 5)}
    out, _, _ = agent.step(obs, agent.initial_state(2), torch.ones(2, dtype=torch.bool))
    assert out.mean.shape == (2, 3) and torch.isfinite(out.mean).all()


# ---------------------------------------------------------------- zero / shuffle
class RecordingFlowEnv(StandInNavVec):
    """The stand-in with distinct, known flow inputs per UAV (row i holds i + 1) and its raw obs kept."""

    def _obs(self):
        obs = super()._obs()
        n = self.num_envs
        obs["flow_obs"] = np.broadcast_to(np.arange(1.0, n + 1)[:, None, None] + 100 * self.steps[:, None, None],
                                          obs["flow_obs"].shape).astype(np.float32).copy()
        obs["flow_patch"] = np.broadcast_to(-np.arange(1.0, n + 1)[:, None, None, None],
                                            obs["flow_patch"].shape).astype(np.float32).copy()
        self.raw = obs
        return obs


def test_flow_input_zero_really_zeroes_obs_and_final_obs():
    env = FlowInputWrapper(RecordingFlowEnv(4, obs_mode="dict", max_steps=3), "zero", seed=0)
    obs, _ = env.reset(seed=0)
    ended = 0
    for _ in range(5):
        assert not obs["flow_obs"].any() and not obs["flow_patch"].any()
        np.testing.assert_array_equal(obs["main_obs"], env.env.raw["main_obs"])
        assert np.abs(env.env.raw["flow_obs"]).min() >= 1  # the env itself did give non-zero flow
        obs, _, term, trunc, info = env.step(np.zeros((4, 3)))
        if (term | trunc).any():
            ended += 1
            assert not info["final_obs"]["flow_obs"].any() and not info["final_obs"]["flow_patch"].any()
    assert ended


def test_flow_input_shuffle_gives_each_uav_another_uavs_flow_deterministically():
    def run(seed):
        env = FlowInputWrapper(RecordingFlowEnv(6, obs_mode="dict", max_steps=50), "shuffle", seed=seed)
        obs, _ = env.reset(seed=0)
        seen = []
        for _ in range(5):
            raw, perm = env.env.raw, env.last_permutation
            assert sorted(perm) == list(range(6)) and np.all(perm != np.arange(6))  # no UAV keeps its own
            np.testing.assert_array_equal(obs["flow_obs"], raw["flow_obs"][perm])
            np.testing.assert_array_equal(obs["flow_patch"], raw["flow_patch"][perm])  # the same permutation
            np.testing.assert_array_equal(obs["main_obs"], raw["main_obs"])
            seen.append(perm.copy())
            obs, *_ = env.step(np.zeros((6, 3)))
        return np.array(seen)

    first = run(7)
    np.testing.assert_array_equal(first, run(7))
    assert not np.array_equal(first, run(8))
    assert len({tuple(p) for p in first}) > 1  # a fresh permutation every step
    rng = np.random.default_rng(0)
    for n in (2, 3, 10):
        p = cyclic_permutation(rng, n)
        seen, i = [], 0
        for _ in range(n):
            seen.append(i)
            i = p[i]
        assert sorted(seen) == list(range(n))  # one n-cycle
    with pytest.raises(UrbannavError, match="shuffle needs at least 2 UAVs"):
        FlowInputWrapper(StandInNavVec(1, obs_mode="dict"), "shuffle", 0)


# ---------------------------------------------------------------- onboard
def analytic_flow(cfg, func, shape):
    lo, hi = cfg["snapshots"]["train"]
    dom = cfg["domain"]
    flow = from_function(func, [dom["x"][0], dom["y"][0], dom["z"][0]], [dom["x"][1], dom["y"][1], dom["z"][1]],
                         shape, np.arange(lo, hi) * cfg["snapshots"]["dt"])
    return flow._replace(first_snapshot=lo)


def onboard_env(cfg, flow, n, flow_obs="onboard"):
    from urbannav_cli.env import UrbanFlowNavVec

    return UrbanFlowNavVec(n, cfg=cfg, flow=flow, obs_mode="dict", flow_obs=flow_obs, parallel=False)


def test_onboard_history_in_a_uniform_wind_is_the_wind_and_has_no_patch(cfg):
    wind = (0.7, -0.1, 0.2)
    flow = analytic_flow(cfg, lambda x, y, z, t: tuple(np.full_like(x, c) for c in wind), (8, 6, 5))
    env = onboard_env(cfg, flow, 5)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(6):  # random thrust and turns: the measurement removes the UAV's own air velocity
        np.testing.assert_allclose(obs["flow_obs"], np.broadcast_to(wind, obs["flow_obs"].shape), atol=1e-6)
        assert not obs["flow_patch"].any()
        obs, *_ = env.step(rng.uniform(-1, 1, (5, 3)) * env.single_action_space.high)


def test_onboard_history_is_the_step_mean_wind_of_an_analytic_shear(cfg):
    """u = a x, flying along +x at speed V: x(t) = (x0 + V/a) e^{a t} − V/a, so the onboard entry
    (x(Δt) − x0)/Δt − V is the path mean of the wind, not the wind a·x(Δt) at the step's end
    (which the simulated history holds)."""
    a, speed, x0 = 0.25, 1.0, -1.0
    flow = analytic_flow(cfg, lambda x, y, z, t: (a * x, np.zeros_like(x), np.zeros_like(x)), (29, 7, 9))
    dt = cfg["env"]["dt"]
    options = {"start": np.array([[x0, 2.0, 0.3]]), "target": np.array([[4.0, 2.5, 0.9]]), "snapshot": np.array([0]),
               "heading": np.array([[0.0, 0.0]])}
    onboard, simulated = onboard_env(cfg, flow, 1), onboard_env(cfg, flow, 1, "simulated")
    obs_b, _ = onboard.reset(seed=0, options=options)
    obs_s, _ = simulated.reset(seed=0, options=options)
    np.testing.assert_allclose(obs_b["flow_obs"][0, :, 0], a * x0, atol=1e-6)  # reset: the flow at the start
    x = x0
    for _ in range(3):
        x_next = (x + speed / a) * math.exp(a * dt) - speed / a
        obs_b, *_ = onboard.step(np.array([[speed, 0.0, 0.0]]))
        obs_s, *_ = simulated.step(np.array([[speed, 0.0, 0.0]]))
        assert obs_b["flow_obs"][0, -1, 0] == pytest.approx((x_next - x) / dt - speed, abs=2e-6)
        assert obs_s["flow_obs"][0, -1, 0] == pytest.approx(a * x_next, abs=2e-6)
        assert abs(obs_b["flow_obs"][0, -1, 0] - obs_s["flow_obs"][0, -1, 0]) > 1e-3
        assert onboard.batch.state[0, 0] == pytest.approx(x_next, abs=1e-9)
        x = x_next
    np.testing.assert_array_equal(obs_b["main_obs"], obs_s["main_obs"])  # only the flow inputs differ


def test_env_refuses_an_unknown_flow_obs(cfg):
    flow = analytic_flow(cfg, lambda x, y, z, t: (x * 0, x * 0, x * 0), (8, 6, 5))
    with pytest.raises(UrbannavError, match="flow_obs: expected one of simulated, onboard, got 'gps'"):
        onboard_env(cfg, flow, 2, "gps")


# ---------------------------------------------------------------- real training smoke runs
@pytest.mark.slow
@pytest.mark.parametrize("variant", ["mlp", "flow-gtrxl", "flow-gtrxl-zeroflow", "flow-gtrxl-shuffled",
                                     "flow-gtrxl-onboard"])
def test_smoke_training_and_evaluation_with_the_real_env(cfg, tmp_path, variant):
    """The smoke profile on the packaged analytic flow: two PPO iterations, then the evaluation
    protocol on the checkpoint under its registry name (the env reproduces its flow input)."""
    from urbannav_cli.evaluate.protocol import evaluate_method

    run_cfg = tiny(cfg)
    row = train(run_cfg, variant, 0, tmp_path / "run", show_progress=False)
    assert row["iteration"] == 2 and math.isfinite(row["pg_loss"]) and math.isfinite(row["v_loss"])
    table, _, extra = evaluate_method(run_cfg, variant, checkpoint=tmp_path / "run" / "checkpoint.pt")
    assert len(table["pair_id"]) == run_cfg["evaluate"]["n_pairs"]
    assert extra["flow_input"] == resolve_variant(run_cfg, variant)[1]["flow_gtrxl"]["flow_input"]
    assert extra["arch"] == resolve_variant(run_cfg, variant)[0]
