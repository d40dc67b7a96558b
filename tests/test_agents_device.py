"""agents.device: the update's device (cpu / auto / cuda); rollouts on the CPU, bits unchanged on the CPU."""

from __future__ import annotations

import csv

import pytest
import torch
import yaml
from typer.testing import CliRunner

from urbannav_cli.agents.checkpoint import load_checkpoint
from urbannav_cli.agents.ppo import resolve_device
from urbannav_cli.agents.standin import StandInNavVec
from urbannav_cli.agents.train import train
from urbannav_cli.common.config import deep_merge, load_config, read_yaml
from urbannav_cli.common.errors import UrbannavError


@pytest.fixture(scope="module")
def cfg():
    return load_config("config/smoke.yaml")


def factory(cfg, variant, num_envs):
    return StandInNavVec(num_envs, obs_mode="dict" if variant == "flow-gtrxl" else "flat",
                         flow_history=cfg["env"]["flow_history"], max_steps=10)


def small(cfg, device):
    return deep_merge(cfg, {"agents": {"device": device, "ppo": {"num_envs": 4, "num_steps": 16,
                                                                 "num_minibatches": 2, "total_timesteps": 128}}})


def test_device_default_is_cpu_and_auto_resolves_to_what_torch_sees(cfg):
    assert cfg["agents"]["device"] == "cpu"
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error on a machine without a GPU")
def test_cuda_without_a_gpu_is_a_one_line_error(cfg, tmp_path):
    with pytest.raises(UrbannavError, match=r"agents\.device: cuda.*no CUDA GPU"):
        train(small(cfg, "cuda"), "lstm", 0, tmp_path / "run", env_factory=factory, show_progress=False)
    assert not (tmp_path / "run").exists()  # refused before anything is written
    from urbannav_cli.cli import app

    profile = tmp_path / "cuda.yaml"
    profile.write_text(yaml.safe_dump(deep_merge(read_yaml("config/smoke.yaml"), {"agents": {"device": "cuda"}})))
    out = tmp_path / "cli"
    result = CliRunner().invoke(app, ["train", "--config", str(profile), "--variant", "lstm", "--out", str(out)])
    message = str(result.exception)
    assert result.exit_code != 0 and "agents.device" in message and "\n" not in message
    assert not (out / "checkpoint.pt").exists() and not (out / "progress.csv").exists()


def test_bad_device_name_is_refused_by_the_schema(cfg, tmp_path):
    from urbannav_cli.common.config import validate

    with pytest.raises(UrbannavError, match="device"):
        validate(deep_merge(cfg, {"agents": {"device": "tpu"}}))


@pytest.mark.parametrize("variant", ["lstm", "flow-gtrxl"])
def test_auto_on_this_machine_trains_the_same_bits_as_cpu(cfg, tmp_path, variant):
    if torch.cuda.is_available():
        pytest.skip("auto is cuda here")
    runs = {}
    for device in ("cpu", "auto"):
        train(small(cfg, device), variant, 1, tmp_path / device, env_factory=factory, show_progress=False)
        with open(tmp_path / device / "progress.csv") as f:
            runs[device] = [{k: v for k, v in r.items() if k not in ("wall_time", "sps")} for r in csv.DictReader(f)]
        weights = load_checkpoint(tmp_path / device / "checkpoint.pt")["agent"]
        assert all(t.device.type == "cpu" for t in weights.values())  # checkpoints load on the CPU
        runs[device + "_weights"] = weights
    assert runs["cpu"] == runs["auto"]
    for name, value in runs["cpu_weights"].items():
        torch.testing.assert_close(value, runs["auto_weights"][name], atol=0, rtol=0)


@pytest.mark.parametrize("variant", ["lstm", "gtrxl"])
def test_a_separate_learner_copy_trains_the_same_bits_and_acts_with_the_updated_weights(cfg, variant):
    """The code path of a GPU update (a learner copy of the agent, the rollout moved to it, weights
    copied back to the acting agent), run with the copy on the CPU: identical to training in place."""
    import copy

    from urbannav_cli.agents.networks import make_agent
    from urbannav_cli.agents.ppo import PPO

    weights = []
    for separate in (False, True):
        torch.manual_seed(0)
        env = factory(cfg, variant, 4)
        agent = make_agent(variant, env.single_observation_space.shape[0], 3, cfg)
        ppo = PPO(agent, env, dict(cfg["agents"]["ppo"], num_steps=16, num_minibatches=2), 0,
                  env.single_action_space.high, total_iterations=3)
        if separate:
            ppo.learner = copy.deepcopy(agent)
            ppo.optimizer = torch.optim.Adam(ppo.learner.parameters(), lr=ppo.cfg.learning_rate, eps=1e-5)
        for _ in range(3):
            ppo.iterate()
        if separate:  # the acting agent holds what the learner learnt
            for a, b in zip(ppo.agent.state_dict().values(), ppo.learner.state_dict().values()):
                assert torch.equal(a, b)
        weights.append(ppo.agent.state_dict())
    assert weights[0].keys() == weights[1].keys()
    for name in weights[0]:
        torch.testing.assert_close(weights[0][name], weights[1][name], atol=0, rtol=0, msg=name)
