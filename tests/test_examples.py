"""The examples in examples/ and the README's environment section run as a user runs them (a fresh
Python process from the repository root, on the smoke profile) and do what they say."""

from __future__ import annotations

import csv
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SMOKE = "config/smoke.yaml"


def run(args: list[str], timeout: float = 600, cwd: Path = REPO) -> str:
    """stdout, then stderr, of ``python *args`` run from ``cwd``."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    result = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True,
                            timeout=timeout)
    assert result.returncode == 0, f"{args} failed:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    return result.stdout + result.stderr


def needs(module: str) -> None:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed (pip install -e '.[test]' installs it)")


@pytest.mark.slow
def test_sb3_ppo_example_trains_on_the_batched_env():
    needs("stable_baselines3")
    out = run(["examples/sb3_ppo.py", "--config", SMOKE, "--num-envs", "4", "--total-timesteps", "1024",
               "--eval-episodes", "4"])
    match = re.search(r"sb3 PPO: (\d+) steps on 4 batched envs, (\d+) recent episodes, mean return (\S+)", out)
    assert match, out
    assert int(match[1]) >= 1024 and int(match[2]) > 0 and match[3] != "nan"  # ep_info_buffer, no VecMonitor
    evaluated = re.search(r"sb3 evaluate_policy: 4 episodes, mean return (\S+), mean length (\S+)", out)
    assert evaluated and evaluated[1] != "nan" and 1 <= float(evaluated[2]) <= 100, out
    assert "Monitor" not in out  # neither evaluate_policy's "not wrapped with a Monitor" nor VecMonitor's warning


def cleanrl(tmp_path: Path, *args: str) -> tuple[list[float], str]:
    """Run the CleanRL port from ``tmp_path`` (its runs/ and videos/ land there): the episodic returns it
    printed and its whole output."""
    out = run([str(REPO / "examples/cleanrl_ppo.py"), "--num-minibatches", "4", "--update-epochs", "2", *args],
              cwd=tmp_path)
    returns = [float(r) for r in re.findall(r"^global_step=\d+, episodic_return=(\S+)$", out, flags=re.M)]
    assert all(np.isfinite(returns)), out
    return returns, out


@pytest.mark.slow
@pytest.mark.parametrize("vectorization", ["--batched", "--no-batched"])
def test_cleanrl_ppo_port_trains_on_the_registered_env_and_logs_episodes(tmp_path, vectorization):
    """The CleanRL port on urbannav/UrbanFlowNav-v0: the batched env from gym.make_vec, or CleanRL's
    SyncVectorEnv over make_env; RecordEpisodeStatistics' episodes reach its log (gymnasium 1.x's
    infos["episode"]), one SPS line per iteration, the scalars written, every loss finite."""
    returns, out = cleanrl(tmp_path, vectorization, "--config", str(REPO / SMOKE), "--num-envs", "4",
                           "--num-steps", "32", "--total-timesteps", "512", "--seed", "0")
    assert len(returns) > 0, out
    assert len(re.findall(r"^SPS: \d+$", out, flags=re.M)) == 512 // (4 * 32)
    (run_dir,) = (tmp_path / "runs").iterdir()
    scalars = run_dir / "scalars.csv"  # where tensorboard is not installed; else tensorboard's event file
    if scalars.exists():
        rows = list(csv.DictReader(scalars.open()))
        assert sum(r["tag"] == "charts/episodic_return" for r in rows) == len(returns)
        losses = [float(r["value"]) for r in rows if r["tag"].startswith("losses/") and "explained" not in r["tag"]]
        assert len(losses) == 4 * 6 and all(np.isfinite(losses))
    else:
        assert any(p.name.startswith("events.") for p in run_dir.iterdir())


@pytest.mark.slow
def test_cleanrl_ppo_port_runs_pendulum_as_cleanrl_does(tmp_path):
    """CleanRL's own setting (SyncVectorEnv over a gymnasium env): Pendulum-v1's 200-step episodes are
    logged; CleanRL's script as published logs none under gymnasium 1.x (no final_info) and fails
    before that on TransformObservation's required observation_space."""
    returns, out = cleanrl(tmp_path, "--env-id", "Pendulum-v1", "--no-batched", "--num-envs", "2",
                           "--num-steps", "128", "--total-timesteps", "512")
    assert len(returns) == 2 * (512 // 2 // 200), out


@pytest.mark.slow
def test_cleanrl_ppo_port_records_video_on_single_envs(tmp_path):
    needs("moviepy")
    _, out = cleanrl(tmp_path, "--no-batched", "--capture-video", "--config", str(REPO / SMOKE), "--num-envs", "2",
                     "--num-steps", "64", "--total-timesteps", "128")
    assert list((tmp_path / "videos").rglob("*.mp4")), out


@pytest.mark.slow
def test_torchrl_gymenv_example_checks_specs_and_collects():
    needs("torchrl")
    out = run(["examples/torchrl_gymenv.py", "--config", SMOKE, "--frames", "128"])
    rollout = re.search(r"torchrl rollout: (\d+) steps, done True", out)
    collected = re.search(r"torchrl collector: (\d+) frames, (\d+) episodes ended", out)
    assert rollout and collected, out
    assert 1 <= int(rollout[1]) <= 100 and int(collected[1]) == 128


def readme_env_snippets() -> list[str]:
    text = (REPO / "README.md").read_text()
    section = text.split("## The environment", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


@pytest.mark.slow
def test_readme_environment_snippets_run():
    snippets = readme_env_snippets()
    assert len(snippets) >= 2
    code = "\n".join(snippets)
    if "torchrl" in code and importlib.util.find_spec("torchrl") is None:
        pytest.skip("torchrl is not installed")
    run(["-c", code])
