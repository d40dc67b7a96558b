"""Zero-shot transfer between regimes (issue 30): a condition with ``regime: PROFILE`` flies the
agents trained under one profile in another profile's env (its V_max, boxes, max_steps), in the same
flow and reward; the checkpoint is still checked against the profile it was trained in."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.config import load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.evaluate.protocol import evaluate_method, evaluation_pairs, is_regime_condition, with_condition

from helpers import REPO, smoke_yaml

N_PAIRS = 8
SLOW = {"speed_max": 0.9, "max_steps": 60}


def _profile(tmp, name, env=None, **sections):
    """A smoke profile file ``name`` with ``env`` keys and ``sections`` merged in."""
    path = smoke_yaml(tmp, evaluate={"n_pairs": N_PAIRS, "n_trajectories": 0}, **({"env": env} if env else {}),
                      **sections)
    return path.rename(tmp / name)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """A source profile whose evaluate.conditions name a slower regime, and an LSTM trained under it."""
    pytest.importorskip("torch")
    from urbannav_cli.agents.train import train

    tmp = tmp_path_factory.mktemp("transfer")
    regime = _profile(tmp, "slow.yaml", env=SLOW)
    source = _profile(tmp, "source.yaml")
    raw = yaml.safe_load(source.read_text())
    raw["evaluate"].update(conditions={"to-slow": {"regime": str(regime)}}, zero_shot=["to-slow"])
    source.write_text(yaml.safe_dump(raw))
    cfg = load_config(source)
    run = tmp / "lstm_s0"
    train(cfg, "lstm", 0, run)
    return {"tmp": tmp, "source": source, "regime": regime, "cfg": cfg, "checkpoint": run / "checkpoint.pt"}


def test_a_regime_condition_takes_the_other_profiles_env_only(setup):
    cfg = setup["cfg"]
    flown = with_condition(cfg, "to-slow")
    assert is_regime_condition(cfg, "to-slow") and not is_regime_condition(cfg, "noise")
    assert flown["env"] == load_config(setup["regime"])["env"]
    assert flown["env"]["speed_max"] == SLOW["speed_max"] and flown["env"]["max_steps"] == SLOW["max_steps"]
    for section in ("reward", "domain", "snapshots", "flow", "agents", "evaluate"):
        assert flown[section] == cfg[section], section
    assert cfg["env"]["speed_max"] != SLOW["speed_max"]  # the trained config is left alone


def test_transferred_agent_flies_the_other_uav_and_its_pairs(setup):
    cfg, ckpt = setup["cfg"], setup["checkpoint"]
    flown = with_condition(cfg, "to-slow")
    with pytest.raises(UrbannavError, match="trained with .*config hash"):  # the flown env is not its own
        evaluate_method(flown, "lstm", checkpoint=ckpt)
    table, traj, _ = evaluate_method(flown, "lstm", checkpoint=ckpt, trained_cfg=cfg)
    home, _, _ = evaluate_method(cfg, "lstm", checkpoint=ckpt)
    assert len(table["pair_id"]) == N_PAIRS
    np.testing.assert_array_equal(table["start_x"], evaluation_pairs(flown)["start"][:, 0])
    assert table["steps"].max() <= SLOW["max_steps"]
    # the policy's normalised thrust is scaled to the slower UAV's V_max: never above it
    assert 0.0 < table["thrust"].max() <= SLOW["speed_max"] + 1e-6
    assert home["thrust"].max() > SLOW["speed_max"]  # at home it flies faster than the slow UAV can
    again, _, _ = evaluate_method(flown, "lstm", checkpoint=ckpt, trained_cfg=cfg)
    np.testing.assert_array_equal(table["return"], again["return"])


def test_cli_flies_agents_only_under_a_regime_condition(setup, tmp_path):
    runner = CliRunner()
    out = tmp_path / "lstm_s0.csv"
    args = ["evaluate", "--config", str(setup["source"]), "--condition", "to-slow", "--out"]
    result = runner.invoke(app, [*args, str(out), "--method", "lstm", "--checkpoint", str(setup["checkpoint"])])
    assert result.exit_code == 0, result.output
    assert out.is_file()
    refused = tmp_path / "straight.csv"
    result = runner.invoke(app, [*args, str(refused), "--method", "straight"])
    assert isinstance(result.exception, UrbannavError) and "only trained agents" in str(result.exception)
    assert not refused.exists()


@pytest.mark.parametrize("change, message", [
    ({"reward": {"r_step": 0.5}}, "differs from this profile in section 'reward'"),
    ({"paths": {"data": "data/elsewhere"}}, "flies paths.data 'data/elsewhere'"),
    ({"env": {"rays_azimuth": 3}}, "may not change what the UAV observes"),
])
def test_a_regime_that_changes_more_than_the_env_is_refused(setup, tmp_path, change, message):
    regime = _profile(tmp_path, "other.yaml", **change)
    cfg = {**setup["cfg"], "evaluate": {**setup["cfg"]["evaluate"], "conditions": {"x": {"regime": str(regime)}}}}
    with pytest.raises(UrbannavError, match=message):
        flown = with_condition(cfg, "x")
        evaluate_method(flown, "lstm", checkpoint=setup["checkpoint"], trained_cfg=setup["cfg"])


def test_a_missing_regime_file_is_a_one_line_error(setup, tmp_path):
    cfg = {**setup["cfg"], "evaluate": {**setup["cfg"]["evaluate"],
                                        "conditions": {"x": {"regime": str(tmp_path / "none.yaml")}}}}
    with pytest.raises(UrbannavError, match=r"evaluate.conditions.x.regime: .*none.yaml: no such profile file"):
        with_condition(cfg, "x")


PROFILES = sorted(p.relative_to(REPO).as_posix() for p in (REPO / "config").rglob("*.yaml"))


@pytest.mark.parametrize("profile", PROFILES)
def test_every_committed_profile_and_its_regime_conditions_load(profile, monkeypatch):
    monkeypatch.chdir(REPO)  # regime paths are relative to the repository root, as the workflow runs
    cfg = load_config(profile)
    for name in cfg["evaluate"]["zero_shot"]:
        flown = with_condition(cfg, name)
        if is_regime_condition(cfg, name):
            assert flown["env"] != cfg["env"], f"{profile}: {name} flies its own env"
