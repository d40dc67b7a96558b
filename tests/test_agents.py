"""PPO agents: memory consistency, InfoNCE, gradients, learning, resume and bad input."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from urbannav_cli.agents import load_policy
from urbannav_cli.agents.checkpoint import load_checkpoint
from urbannav_cli.agents.networks import ContrastiveFlowLoss, info_nce, lstm_segments, make_agent
from urbannav_cli.agents.policy import env_config_hash
from urbannav_cli.agents.ppo import PPO, gaussian_logprob_entropy
from urbannav_cli.agents.standin import StandInNavVec
from urbannav_cli.agents.train import schedule_depends_on_budget, staging_dir, train
from urbannav_cli.common.config import deep_merge, load_config
from urbannav_cli.common.errors import UrbannavError
from train_hooks import Interrupt, stop_after

VARIANTS = ["lstm", "gtrxl", "flow-gtrxl"]


@pytest.fixture(scope="module")
def cfg():
    return load_config("config/smoke.yaml")


def standin_factory(**kwargs):
    def factory(cfg, variant, num_envs):
        return StandInNavVec(num_envs, obs_mode="dict" if variant == "flow-gtrxl" else "flat",
                             flow_history=cfg["env"]["flow_history"], **kwargs)
    return factory


def make_ppo(cfg, variant, num_envs=6, num_steps=24, max_steps=9, seed=0, critic="shared"):
    torch.manual_seed(seed)
    cfg = deep_merge(cfg, {"agents": {"ppo": {"critic": critic}}})
    env = standin_factory(max_steps=max_steps)(cfg, variant, num_envs)
    space = env.single_observation_space
    obs_dim = (space["main_obs"] if variant == "flow-gtrxl" else space).shape[0]
    agent = make_agent(variant, obs_dim, 3, cfg)
    ppo_cfg = dict(cfg["agents"]["ppo"], num_steps=num_steps, num_minibatches=2)
    return PPO(agent, env, ppo_cfg, seed, env.single_action_space.high, total_iterations=10)


def recompute(ppo, rollout, episode_starts=None, start_state=None):
    agent = ppo.agent
    envs = torch.arange(ppo.num_envs)
    with torch.no_grad():
        out = agent.forward_sequence(rollout.obs, rollout.episode_starts if episode_starts is None else episode_starts,
                                     agent.select_state(rollout.start_state if start_state is None else start_state,
                                                        envs), rollout.records)
        logprob, _ = gaussian_logprob_entropy(out.mean, agent.heads.log_std, rollout.actions)
    return logprob, out.value


@pytest.mark.parametrize("critic", ["shared", "separate"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_update_recomputes_rollout_logprobs_and_values(cfg, variant, critic):
    """Episodes of ≤ 9 steps in 24-step rollouts: resets inside the rollout, and a carried-over
    hidden state / memory window at step 0 of the second rollout."""
    ppo = make_ppo(cfg, variant, critic=critic)
    ppo.collect()
    rollout, episodes = ppo.collect()
    assert rollout.episode_starts[1:].any() and not rollout.episode_starts[0].all() and episodes
    logprob, value = recompute(ppo, rollout)
    torch.testing.assert_close(logprob, rollout.logprobs, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(value, rollout.values, atol=1e-5, rtol=1e-5)
    # the test is sensitive: ignoring the resets, or the stored start state, changes the result
    _, wrong_value = recompute(ppo, rollout, episode_starts=torch.zeros_like(rollout.episode_starts))
    assert (wrong_value - rollout.values).abs().max() > 1e-3
    empty = ppo.agent.initial_state(ppo.num_envs)
    if variant != "lstm":  # an empty window at step 0 must also be visible
        empty = (empty[0], rollout.start_state[1])
    _, wrong_value = recompute(ppo, rollout, start_state=empty)
    assert (wrong_value - rollout.values).abs().max() > 1e-3


class RecordingEnv:
    """Wraps a vector env and keeps every step's raw reward and truncation flags."""

    def __init__(self, env):
        self.env, self.rewards, self.truncated = env, [], []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, actions):
        out = self.env.step(actions)
        self.rewards.append(np.asarray(out[1], np.float32))
        self.truncated.append(np.asarray(out[3], bool))
        return out


@pytest.mark.parametrize("variant", ["lstm", "gtrxl"])
def test_time_limit_truncation_is_bootstrapped_with_the_final_obs_value(cfg, variant):
    """Rewards of truncated steps get γ·V(final_obs) (with the episode's own state); others are untouched."""
    ppo = make_ppo(cfg, variant, max_steps=7)
    ppo.cfg = dataclasses.replace(ppo.cfg, norm_reward=False)
    ppo.reward_scaler.enabled = False
    ppo.venv = RecordingEnv(ppo.venv)
    finals = []
    original = ppo._final_values

    def spy(final_obs, rows):
        values = original(final_obs, rows)
        finals.append(values)
        return values

    ppo._final_values = spy
    rollout, _ = ppo.collect()
    raw, truncated = np.stack(ppo.venv.rewards), np.stack(ppo.venv.truncated)
    assert truncated.any()
    bonus = rollout.rewards.numpy() - raw
    np.testing.assert_array_equal(bonus[~truncated], 0.0)
    expected = np.concatenate([ppo.cfg.gamma * v for v in finals])
    np.testing.assert_allclose(bonus[truncated], expected, rtol=1e-5, atol=1e-6)
    assert np.all(np.abs(expected) > 0)
    # the final obs is valued with the ended episode's state, not a fresh one
    rows = np.flatnonzero(truncated[-1]) if truncated[-1].any() else None
    if rows is not None:
        final = ppo.venv.env._obs()  # noqa: SLF001 - any obs; only the state dependence is checked
        obs = {k: torch.from_numpy(np.asarray(v)[rows]) for k, v in
               (final.items() if isinstance(final, dict) else {"main_obs": final}.items())}
        with torch.no_grad():
            carried = ppo.agent.step(obs, ppo.agent.select_state(ppo.state, torch.from_numpy(rows)),
                                     torch.zeros(len(rows), dtype=torch.bool))[0].value
            fresh = ppo.agent.step(obs, ppo.agent.initial_state(len(rows)), torch.ones(len(rows), dtype=torch.bool))[0].value
        assert (carried - fresh).abs().max() > 1e-6


def test_lstm_segments_cut_at_episode_starts():
    starts = torch.tensor([[False, True], [True, False], [False, False], [False, True]])  # (T=4, B=2)
    segment, position, continues, count, longest = lstm_segments(starts)
    # env 0: [0] [1,2,3]; env 1: [0,1,2] [3]
    assert count == 4 and longest == 3
    assert segment.T.tolist() == [[0, 1, 1, 1], [2, 2, 2, 3]]
    assert position.T.tolist() == [[0, 0, 1, 2], [0, 1, 2, 0]]
    assert continues.tolist() == [True, False, False, False]


def test_info_nce_matches_hand_computation():
    pred = torch.tensor([[1.0, 0.0], [0.6, 0.8]])
    true = torch.tensor([[0.8, 0.6], [0.0, 1.0]])
    tau = 0.5
    s = [[(pred[i] @ true[j]).item() / tau for j in range(2)] for i in range(2)]
    hand = -0.5 * sum(math.log(math.exp(s[i][i]) / (math.exp(s[i][0]) + math.exp(s[i][1]))) for i in range(2))
    assert info_nce(pred, true, tau).item() == pytest.approx(hand, rel=1e-6)
    # no negatives: -sim+
    assert info_nce(pred[1:], true[1:], tau).item() == pytest.approx(-(0.8 / tau), rel=1e-6)


def test_contrastive_loss_normalises_and_prefers_matching_pairs():
    torch.manual_seed(0)
    loss = ContrastiveFlowLoss(3, 8, 0.1)
    flows = torch.randn(16, 3)
    emb = loss.embed(flows)
    torch.testing.assert_close(emb.norm(dim=-1), torch.ones(16))
    matched = loss(flows, flows).item()
    shuffled = loss(flows, flows[torch.randperm(16)]).item()
    assert matched < shuffled


@pytest.mark.parametrize("critic", ["shared", "separate"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_gradients_reach_every_parameter(cfg, variant, critic):
    ppo = make_ppo(cfg, variant, critic=critic)
    ppo.collect()
    rollout, _ = ppo.collect()
    ppo.agent.zero_grad()
    ppo.cfg = dataclasses.replace(ppo.cfg, ent_coef=0.01)
    loss, stats = ppo.minibatch_loss(rollout, torch.arange(ppo.num_envs), ent_coef=0.01)
    loss.backward()
    missing = [name for name, p in ppo.agent.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, f"no gradient reaches {missing}"
    if variant == "flow-gtrxl":
        assert stats["aux_loss"] > 0


@pytest.mark.parametrize("variant", VARIANTS)
def test_separate_critic_keeps_value_gradients_out_of_the_policy_trunk(cfg, variant):
    ppo = make_ppo(cfg, variant, critic="separate")
    rollout, _ = ppo.collect()
    envs = torch.arange(ppo.num_envs)
    out = ppo.agent.forward_sequence(rollout.obs, rollout.episode_starts,
                                     ppo.agent.select_state(rollout.start_state, envs), rollout.records)
    ppo.agent.zero_grad()
    out.value.square().mean().backward()
    reached = {name for name, p in ppo.agent.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}
    assert reached and all(name.startswith(("heads.critic", "heads.critic_encoder")) for name in reached), reached


def easy_cfg(cfg, total_iterations, variant="lstm"):
    return deep_merge(cfg, {"agents": {"torch_threads": 1, "ppo": {
        "num_envs": 16, "num_steps": 64, "total_timesteps": 16 * 64 * total_iterations, "checkpoint_every": 1000,
        "learning_rate": 1e-3, "update_epochs": 4, "num_minibatches": 4}}})


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_short_run_learns_to_reach_a_close_target(cfg, tmp_path):
    """Close targets, weak wind: success over the last 200 episodes beats the first 200 clearly."""
    run_cfg = easy_cfg(cfg, 30)
    train(run_cfg, "lstm", 0, tmp_path / "run", env_factory=standin_factory(target_distance=(0.5, 1.0), wind=0.1,
                                                                              max_steps=40), show_progress=False)
    episodes = read_csv(tmp_path / "run" / "episodes.csv")
    success = np.array([int(e["success"]) for e in episodes])
    assert len(success) > 600
    first, last = success[:200].mean(), success[-200:].mean()
    assert last > first + 0.3, (first, last)
    rows = read_csv(tmp_path / "run" / "progress.csv")
    assert [int(r["iteration"]) for r in rows] == list(range(1, 31))
    assert all(r["approx_kl"] and r["explained_variance"] for r in rows)


@pytest.mark.parametrize("variant", ["lstm", "flow-gtrxl"])
def test_resume_after_kill_matches_uninterrupted_run(cfg, tmp_path, variant):
    run_cfg = deep_merge(easy_cfg(cfg, 4), {"agents": {"ppo": {"num_envs": 4, "num_steps": 16,
                                                               "total_timesteps": 4 * 16 * 4, "checkpoint_every": 2}}})
    factory = standin_factory(max_steps=12)
    train(run_cfg, variant, 3, tmp_path / "full", env_factory=factory, show_progress=False)
    with pytest.raises(Interrupt):  # killed after iteration 3; the last checkpoint is iteration 2
        train(run_cfg, variant, 3, tmp_path / "cut", env_factory=factory, on_iteration=stop_after(3),
              show_progress=False)
    assert not (tmp_path / "cut" / "checkpoint.pt").exists()
    train(run_cfg, variant, 3, tmp_path / "cut", resume=True, env_factory=factory, show_progress=False)
    volatile = {"wall_time", "sps"}
    full, cut = read_csv(tmp_path / "full" / "progress.csv"), read_csv(tmp_path / "cut" / "progress.csv")
    assert len(full) == len(cut) == 4
    for a, b in zip(full, cut):
        assert {k: v for k, v in a.items() if k not in volatile} == {k: v for k, v in b.items() if k not in volatile}
    assert read_csv(tmp_path / "full" / "episodes.csv") == read_csv(tmp_path / "cut" / "episodes.csv")
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")["agent"]
    b = load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["agent"]
    for name in a:
        torch.testing.assert_close(a[name], b[name], atol=0, rtol=0)


def test_a_staged_run_killed_and_run_again_resumes_by_itself_and_matches_the_uninterrupted_run(cfg, tmp_path):
    """The CLI's layout (``staging=staging_dir(out)``): while training, only the hidden partial run
    exists; killed, it stays and ``out`` does not; the same call again (no ``resume``) continues it
    and renames it to ``out``, with the uninterrupted run's curve, episodes and weights."""
    run_cfg = deep_merge(easy_cfg(cfg, 4), {"agents": {"ppo": {"num_envs": 4, "num_steps": 16,
                                                               "total_timesteps": 4 * 16 * 4, "checkpoint_every": 2}}})
    factory = standin_factory(max_steps=12)
    train(run_cfg, "gtrxl", 3, tmp_path / "full", env_factory=factory, show_progress=False)
    out = tmp_path / "cut"
    staging = staging_dir(out)
    assert staging == tmp_path / ".cut.partial"
    with pytest.raises(Interrupt):
        train(run_cfg, "gtrxl", 3, out, env_factory=factory, on_iteration=stop_after(3), show_progress=False,
              staging=staging)
    assert not out.exists() and sorted(p.name for p in (staging / "checkpoints").iterdir()) == ["iter_000002.pt"]
    out.mkdir()  # an empty output folder (Snakemake's, or the user's) is taken over
    train(run_cfg, "gtrxl", 3, out, env_factory=factory, show_progress=False, staging=staging)
    assert not staging.exists() and (out / "checkpoint.pt").is_file()
    volatile = {"wall_time", "sps"}
    full, cut = read_csv(tmp_path / "full" / "progress.csv"), read_csv(out / "progress.csv")
    assert [{k: v for k, v in r.items() if k not in volatile} for r in full] == \
        [{k: v for k, v in r.items() if k not in volatile} for r in cut]
    assert read_csv(tmp_path / "full" / "episodes.csv") == read_csv(out / "episodes.csv")
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")["agent"]
    b = load_checkpoint(out / "checkpoint.pt")["agent"]
    for name in a:
        torch.testing.assert_close(a[name], b[name], atol=0, rtol=0)


@pytest.mark.parametrize("how", ["cli-override", "config"])
def test_a_finished_run_extended_to_a_larger_budget_matches_a_run_trained_with_it_from_the_start(cfg, tmp_path,
                                                                                                  how):
    """Without a budget-dependent schedule (constant learning rate, constant entropy coefficient, the
    default recipe), a finished run resumed with a larger budget, given as ``--total-timesteps`` or
    in the config, continues to the curve, episodes and weights of the longer run; the budget in its
    checkpoint is then the new one."""
    short = deep_merge(easy_cfg(cfg, 2), {"agents": {"ppo": {"num_envs": 4, "num_steps": 16,
                                                             "total_timesteps": 4 * 16 * 2, "checkpoint_every": 2}}})
    long = deep_merge(short, {"agents": {"ppo": {"total_timesteps": 4 * 16 * 4}}})
    assert not schedule_depends_on_budget(long["agents"]["ppo"])
    factory = standin_factory(max_steps=12)
    train(long, "gtrxl", 1, tmp_path / "long", env_factory=factory, show_progress=False)
    train(short, "gtrxl", 1, tmp_path / "grown", env_factory=factory, show_progress=False)
    assert len(read_csv(tmp_path / "grown" / "progress.csv")) == 2
    if how == "cli-override":
        train(short, "gtrxl", 1, tmp_path / "grown", resume=True, total_timesteps=4 * 16 * 4, env_factory=factory,
              show_progress=False)
    else:
        train(long, "gtrxl", 1, tmp_path / "grown", resume=True, env_factory=factory, show_progress=False)
    volatile = {"wall_time", "sps"}
    a, b = read_csv(tmp_path / "long" / "progress.csv"), read_csv(tmp_path / "grown" / "progress.csv")
    assert len(a) == len(b) == 4
    assert [{k: v for k, v in r.items() if k not in volatile} for r in a] == \
        [{k: v for k, v in r.items() if k not in volatile} for r in b]
    assert read_csv(tmp_path / "long" / "episodes.csv") == read_csv(tmp_path / "grown" / "episodes.csv")
    long_ckpt, grown_ckpt = (load_checkpoint(tmp_path / name / "checkpoint.pt") for name in ("long", "grown"))
    for name in long_ckpt["agent"]:
        torch.testing.assert_close(long_ckpt["agent"][name], grown_ckpt["agent"][name], atol=0, rtol=0)
    assert grown_ckpt["total_timesteps"] == 4 * 16 * 4


def test_a_staged_run_refuses_ambiguous_or_changed_runs(cfg, tmp_path):
    """A finished run is never overwritten or mixed with a partial one; a partial run trained with
    other settings is not continued with these (each a one-line error naming the folder); one killed
    before its first checkpoint holds nothing to resume and is started over."""
    run_cfg = deep_merge(easy_cfg(cfg, 3), {"agents": {"ppo": {"num_envs": 4, "num_steps": 16,
                                                               "total_timesteps": 4 * 16 * 3, "checkpoint_every": 1}}})
    factory = standin_factory(max_steps=12)
    out = tmp_path / "run"
    with pytest.raises(Interrupt):
        train(run_cfg, "lstm", 0, out, env_factory=factory, on_iteration=stop_after(2), show_progress=False,
              staging=staging_dir(out))
    other = deep_merge(run_cfg, {"agents": {"ppo": {"learning_rate": 5e-4}}})
    with pytest.raises(UrbannavError, match=r"iter_000002\.pt: checkpoint was trained with other settings "
                                            r"\(agents\.ppo\.learning_rate\)"):
        train(other, "lstm", 0, out, env_factory=factory, show_progress=False, staging=staging_dir(out))
    annealed = deep_merge(run_cfg, {"agents": {"ppo": {"anneal_lr": True}}})
    with pytest.raises(UrbannavError, match=r"agents\.ppo\.anneal_lr"):
        train(annealed, "lstm", 0, out, env_factory=factory, show_progress=False, staging=staging_dir(out))
    with pytest.raises(UrbannavError, match=r"total timesteps 192 → 128: a budget can grow on resume, not shrink"):
        train(run_cfg, "lstm", 0, out, env_factory=factory, show_progress=False, staging=staging_dir(out),
              total_timesteps=128)
    threads = deep_merge(run_cfg, {"agents": {"torch_threads": 2}})  # how it runs, not what: resumes
    train(threads, "lstm", 0, out, env_factory=factory, show_progress=False, staging=staging_dir(out))
    assert (out / "checkpoint.pt").is_file() and not staging_dir(out).exists()
    with pytest.raises(UrbannavError, match=r"run: already holds a run; pass --resume"):
        train(run_cfg, "lstm", 0, out, env_factory=factory, show_progress=False, staging=staging_dir(out))
    (staging_dir(out) / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "iter_000003.pt").rename(staging_dir(out) / "checkpoints" / "iter_000003.pt")
    with pytest.raises(UrbannavError, match=r"run: already holds a run, and .*\.run\.partial an interrupted one"):
        train(run_cfg, "lstm", 0, out, env_factory=factory, show_progress=False, staging=staging_dir(out),
              resume=True)
    (staging_dir(out) / "checkpoints" / "iter_000003.pt").unlink()  # killed before its first checkpoint:
    (staging_dir(out) / "progress.csv").write_text("iteration\n1\n")  # nothing to resume, started over
    train(run_cfg, "lstm", 0, tmp_path / "new", env_factory=factory, show_progress=False, staging=staging_dir(out))
    assert not staging_dir(out).exists()
    assert read_csv(tmp_path / "new" / "episodes.csv") == read_csv(out / "episodes.csv")  # the same run again


def test_train_leaves_global_rng_and_torch_threads_as_the_caller_set_them(cfg, tmp_path):
    """train() seeds its networks in a forked torch RNG and sets no process-wide state: the caller's
    global torch and numpy RNG states and torch's thread count are unchanged, and the same seed
    still gives the same weights."""
    torch.manual_seed(1234)
    np.random.seed(99)
    torch_state, numpy_state = torch.get_rng_state(), np.random.get_state()
    threads = torch.get_num_threads()
    other = int(cfg["agents"]["torch_threads"]) + 1  # not the value train() used to set from the config
    torch.set_num_threads(other)
    try:
        for name in ("a", "b"):
            train(easy_cfg(cfg, 1), "lstm", 5, tmp_path / name, env_factory=standin_factory(), show_progress=False)
        assert torch.get_num_threads() == other
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(torch.get_rng_state(), torch_state)
    after = np.random.get_state()
    assert after[0] == numpy_state[0] and np.array_equal(after[1], numpy_state[1]) and after[2:] == numpy_state[2:]
    a = load_checkpoint(tmp_path / "a" / "checkpoint.pt")["agent"]
    b = load_checkpoint(tmp_path / "b" / "checkpoint.pt")["agent"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], atol=0, rtol=0)


@pytest.fixture(scope="module")
def trained_run(cfg, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("policy") / "run"
    train(easy_cfg(cfg, 1), "flow-gtrxl", 0, run_dir, env_factory=standin_factory(), show_progress=False)
    return run_dir


def test_load_policy_acts_in_env_units(cfg, trained_run):
    run_cfg = easy_cfg(cfg, 1)
    policy = load_policy(trained_run / "checkpoint.pt", run_cfg)
    assert policy.variant == "flow-gtrxl" and policy.obs_mode == "dict"
    env = StandInNavVec(5, obs_mode="dict", flow_history=cfg["env"]["flow_history"])
    obs, _ = env.reset(seed=1)
    state = policy.initial_state(5)
    start = np.ones(5, bool)
    for _ in range(3):
        actions, state = policy.act(obs, state, start)
        assert actions.shape == (5, 3)
        assert np.all(np.abs(actions) <= env.single_action_space.high + 1e-6)
        obs, _, term, trunc, _ = env.step(actions)
        start = term | trunc
    again, _ = policy.act(obs, state, start)
    np.testing.assert_array_equal(again, policy.act(obs, state, start)[0])  # deterministic


def test_load_policy_rejects_missing_file_and_other_env_config(cfg, trained_run, tmp_path):
    with pytest.raises(UrbannavError, match="nothere.pt: checkpoint not found"):
        load_policy(tmp_path / "nothere.pt", cfg)
    other = deep_merge(cfg, {"reward": {"target_bonus": 1.0}})
    assert env_config_hash(other) != env_config_hash(cfg)
    with pytest.raises(UrbannavError, match="checkpoint.pt: trained with env"):
        load_policy(trained_run / "checkpoint.pt", other)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(UrbannavError, match="garbage.pt: not a readable checkpoint"):
        load_policy(garbage, cfg)


def test_resume_refuses_other_variant_and_missing_checkpoint(cfg, trained_run, tmp_path):
    with pytest.raises(UrbannavError, match="checkpoints: --resume given but no checkpoint"):
        train(cfg, "lstm", 0, tmp_path / "empty", resume=True, env_factory=standin_factory())
    with pytest.raises(UrbannavError, match="checkpoint has variant='flow-gtrxl'"):
        train(easy_cfg(cfg, 1), "gtrxl", 0, trained_run, resume=True, env_factory=standin_factory())
    with pytest.raises(UrbannavError, match="already holds checkpoints"):
        train(easy_cfg(cfg, 1), "flow-gtrxl", 0, trained_run, env_factory=standin_factory())


def test_cli_bad_input_exits_nonzero_with_one_line_message(tmp_path):
    from urbannav_cli.cli import app

    runner = CliRunner()
    out = tmp_path / "run"
    result = runner.invoke(app, ["train", "--config", "config/smoke.yaml", "--variant", "nonesuch", "--out", str(out)])
    assert result.exit_code != 0 and "--variant" in str(result.exception)
    assert not out.exists()
    result = runner.invoke(app, ["train", "--config", str(tmp_path / "missing.yaml"), "--variant", "lstm",
                                 "--out", str(out)])
    assert result.exit_code != 0 and "missing.yaml" in str(result.exception)
    result = runner.invoke(app, ["train", "--config", "config/smoke.yaml", "--variant", "lstm", "--out", str(out),
                                 "--total-timesteps", "0"])
    assert result.exit_code != 0 and "--total-timesteps" in str(result.exception)
    assert not out.exists()


@pytest.mark.slow
def test_resume_with_the_real_env_matches_uninterrupted_run(cfg, tmp_path):
    """UrbanFlowNavVec (packaged analytic flow): its episode state survives a checkpoint."""
    pytest.importorskip("urbannav_cli.env")
    run_cfg = deep_merge(cfg, {"agents": {"ppo": {"num_envs": 4, "num_steps": 32, "total_timesteps": 4 * 32 * 3,
                                                  "checkpoint_every": 1}}})
    train(run_cfg, "gtrxl", 1, tmp_path / "full", show_progress=False)
    with pytest.raises(Interrupt):
        train(run_cfg, "gtrxl", 1, tmp_path / "cut", on_iteration=stop_after(2), show_progress=False)
    train(run_cfg, "gtrxl", 1, tmp_path / "cut", resume=True, show_progress=False)
    # the env itself repeats only to ~1e-9 between two identical runs, so floats get a tolerance
    full, cut = read_csv(tmp_path / "full" / "episodes.csv"), read_csv(tmp_path / "cut" / "episodes.csv")
    assert len(full) == len(cut) > 0 and any(int(r["iteration"]) == 3 for r in cut)
    for a, b in zip(full, cut):
        assert float(a.pop("return")) == pytest.approx(float(b.pop("return")), rel=1e-6, abs=1e-6)
        assert a == b
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")["agent"]
    b = load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["agent"]
    for name in a:
        torch.testing.assert_close(a[name], b[name], atol=1e-4, rtol=1e-4)


def test_checkpointed_env_state_excludes_the_flow_data():
    """Resume snapshots hold the episode state only, never the (constant) flow arrays: a dataset
    flow is hundreds of MB and was once pickled into every periodic checkpoint."""
    import pickle

    from urbannav_cli.agents.train import env_snapshot
    from urbannav_cli.common.config import load_config
    from urbannav_cli.env import UrbanFlowNavVec, make_flow

    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "smoke.yaml")
    flow = make_flow(cfg, None, "train")
    flow = flow._replace(data=flow.data.copy())  # writable, as FlowField.dense() returns it
    venv = UrbanFlowNavVec(4, cfg=cfg, flow=flow)
    venv.reset(seed=0)
    assert len(pickle.dumps(env_snapshot(venv))) < flow.data.nbytes / 100


def test_bad_ppo_architecture_options_are_rejected_by_the_schema():
    with pytest.raises(UrbannavError, match="critic"):
        load_config("config/smoke.yaml", overrides={"agents": {"ppo": {"critic": "both"}}})
    with pytest.raises(UrbannavError, match="feedforward_skip"):
        load_config("config/smoke.yaml", overrides={"agents": {"ppo": {"feedforward_skip": "yes"}}})


def test_ppo_config_is_typed_frozen_and_covers_exactly_the_schema(cfg):
    """One documented field per agents.ppo key of the schema; built from the validated config."""
    from urbannav_cli.agents.ppo import PPOConfig
    from urbannav_cli.common.config import _schema

    fields = {f.name for f in dataclasses.fields(PPOConfig)}
    schema_keys = set(_schema()["properties"]["agents"]["properties"]["ppo"]["properties"])
    assert fields == schema_keys == set(cfg["agents"]["ppo"])
    config = PPOConfig.from_config(cfg)
    assert config.num_envs == cfg["agents"]["ppo"]["num_envs"] and isinstance(config.learning_rate, float)
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.gamma = 0.5
    with pytest.raises(UrbannavError, match=r"agents\.ppo\.gamma: missing"):
        PPOConfig.from_dict({k: v for k, v in cfg["agents"]["ppo"].items() if k != "gamma"})


def test_ppo_refuses_minibatches_that_do_not_divide_the_envs(cfg):
    """Once ``chunk`` silently made fewer, unequal minibatches (e.g. 6 envs into 4 → 3 of 2)."""
    env = standin_factory()(cfg, "lstm", 6)
    agent = make_agent("lstm", env.single_observation_space.shape[0], 3, cfg)
    ppo_cfg = dict(cfg["agents"]["ppo"], num_minibatches=4)
    with pytest.raises(UrbannavError, match=r"agents\.ppo\.num_minibatches: 4 does not divide the 6 envs"):
        PPO(agent, env, ppo_cfg, 0, env.single_action_space.high, total_iterations=1)


@pytest.mark.parametrize("variant", ["mlp", "lstm", "gtrxl", "flow-gtrxl"])
def test_thrust_init_sets_the_initial_mean_thrust_and_nothing_else(cfg, variant):
    """``agents.ppo.thrust_init`` is the thrust bias of the mean head: the untrained policy's mean V/V_max
    is that value (up to the 0.01-gain weights), and every other parameter keeps the bits of the default init."""
    env = standin_factory()(cfg, variant, 4)
    space = env.single_observation_space
    obs_dim = (space["main_obs"] if variant == "flow-gtrxl" else space).shape[0]
    agents = {}
    for thrust in (0.0, 0.6):
        torch.manual_seed(3)
        agents[thrust] = make_agent(variant, obs_dim, 3, deep_merge(cfg, {"agents": {"ppo": {"thrust_init": thrust}}}))
    default, pushed = (dict(a.named_parameters()) for a in agents.values())
    differing = [name for name in default if not torch.equal(default[name], pushed[name])]
    assert differing == ["heads.actor.bias"]
    assert torch.equal(pushed["heads.actor.bias"][1:], default["heads.actor.bias"][1:])
    obs, _ = env.reset(seed=0)
    obs = {k: torch.as_tensor(v) for k, v in obs.items()} if isinstance(obs, dict) else {"main_obs": torch.as_tensor(obs)}
    starts = torch.ones(4, dtype=torch.bool)
    with torch.no_grad():
        means = {t: a.step(obs, a.initial_state(4), starts)[0].mean[:, 0] for t, a in agents.items()}
    assert float((means[0.6] - means[0.0]).abs().max() - 0.6) == pytest.approx(0.0, abs=1e-6)
    assert float(means[0.0].abs().max()) < 0.1
