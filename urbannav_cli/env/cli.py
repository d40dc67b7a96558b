"""``urbannav env``: fly a batch of episodes with a go-to-target controller (a smoke check of the env
and its flow source), print the outcome rates, optionally save a rendered picture of one episode."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import typer

from ..common.atomic import atomic_file
from ..common.config import load_config
from ..common.errors import fail
from ..common.manifest import write_record
from ..common.progress import make_progress, summary
from ..common.vocabulary import ENDED_OUTCOMES
from .episodes import make_flow, sample_pairs
from .uav_env import UrbanFlowNav
from .vector_env import UrbanFlowNavVec


def go_to_target(obs: np.ndarray, speed: float, turn_max: float) -> np.ndarray:
    """(N, 3) actions turning towards the target at full ``speed`` (from the flat observation)."""
    dpsi = np.clip(obs[:, 2] * np.pi, -turn_max, turn_max)
    dtheta = np.clip(obs[:, 3] * np.pi, -turn_max, turn_max)
    return np.stack([np.full(len(obs), speed), dpsi, dtheta], axis=1)


def command(
    config: Path = typer.Option(..., "--config", help="Profile YAML (config/*.yaml)."),
    index: Path = typer.Option(None, "--index", help="Pipeline index dir (default: the analytic flow)."),
    split: str = typer.Option("test", "--split", help="train | test."),
    episodes: int = typer.Option(64, "--episodes", min=1, help="Episodes, flown as one batch."),
    seed: int = typer.Option(0, "--seed", help="Seed of the start-goal pairs."),
    render: Path = typer.Option(None, "--render", help="Write a PNG of the first episode here."),
) -> None:
    """Fly EPISODES start-goal pairs with a go-to-target controller and report the outcomes."""
    cfg = load_config(config)
    if render is not None and render.suffix.lower() != ".png":
        fail(f"{render}: --render must name a .png file")
    started = time.perf_counter()
    flow = make_flow(cfg, index, split)
    pairs = sample_pairs(cfg, episodes, seed, split)
    venv = UrbanFlowNavVec(episodes, cfg, flow=flow, split=split, autoreset=False)
    obs, _ = venv.reset(seed=seed, options=pairs)
    spec = venv.nav_spec
    with make_progress() as progress:
        task = progress.add_task("env episodes", total=spec.max_steps)
        for _ in range(spec.max_steps):
            obs, *_ = venv.step(go_to_target(obs, spec.speed_max, spec.turn_max))
            progress.advance(task)
            if not venv.batch.active.any():
                break
    totals = venv.batch.episode_totals()
    rates = {o.word: float(np.mean(totals["outcome"] == int(o))) for o in ENDED_OUTCOMES}
    outputs = []
    if render is not None:
        env = UrbanFlowNav(cfg, flow=flow, split=split, render_mode="rgb_array")
        first = {k: v[0] for k, v in pairs.items()}
        o, _ = env.reset(seed=seed, options=first)
        done = False
        while not done:
            o, _, term, trunc, _ = env.step(go_to_target(o[None], spec.speed_max, spec.turn_max)[0])
            done = term or trunc
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        render.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(render) as tmp:
            plt.imsave(tmp, env.render(), format="png")
        outputs.append(render)
    write_record(cfg, "env", {"split": split, "episodes": episodes, "seed": seed, "rates": rates,
                              "index": str(index) if index else None},
                 [index] if index else [], outputs)
    text = ", ".join(f"{k} {100 * v:.0f}%" for k, v in rates.items())
    summary("env", f"{episodes} go-to-target episodes on the {split} split: {text}; "
                   f"mean return {totals['r'].mean():.1f}, {time.perf_counter() - started:.1f} s")
