"""Summarise the PPO recipe probe (issue 13, "training that is robust to the seed").

Each probe run is ``urbannav train --variant mlp`` on the default dataset with one config overlay of
``results/recipe/configs/`` (the study profile plus agents.ppo changes), 1 M environment steps unless the
run name says otherwise, then ``urbannav evaluate`` on the 1000 fixed test pairs. This script reads the
committed run folders (``results/recipe/runs/<overlay>_s<seed>[_<steps>]/progress.csv`` and
``eval.csv``), plus the study's own MLP runs (overlay ``study``: the unchanged recipe, trained on
another machine; ``results/study/train/mlp_s*``), and writes ``results/recipe/summary.csv`` and
``results/recipe/probe_curves.png``.

    python scripts/recipe_summary.py
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

ROOT = Path(__file__).resolve().parents[1] / "results" / "recipe"
NAME = re.compile(r"(?P<overlay>[a-z0-9]+)_s(?P<seed>\d+)(?:_(?P<steps>\d+))?$")
WINDOW = 20  # iterations in the moving average of the curves (started at a full window)


def main() -> None:
    study = ROOT.parent / "study"
    sources = [(run, NAME.match(run.name), run / "eval.csv") for run in sorted((ROOT / "runs").iterdir())]
    sources += [(run, NAME.match("study_" + run.name.removeprefix("mlp_")), study / "eval" / f"{run.name}.csv")
                for run in sorted((study / "train").glob("mlp_s*"))]
    rows, curves = [], {}
    for run, m, eval_csv in sources:
        if not m or not (run / "progress.csv").is_file():
            continue
        prog = pd.read_csv(run / "progress.csv")
        name = f"{m['overlay']}_s{m['seed']}" + (f"_{m['steps']}" if m["steps"] else "")
        row = {"run": name, "overlay": m["overlay"], "seed": int(m["seed"]),
               "env_steps": int(prog.global_step.iloc[-1]),
               "train_success_last20it": round(float(prog.success.tail(WINDOW).mean()), 3),
               "final_entropy": round(float(prog.entropy.iloc[-1]), 2),
               "sps": round(float(prog.global_step.iloc[-1] / prog.wall_time.iloc[-1]))}
        hit = prog.global_step[prog.success.rolling(WINDOW).mean() >= 0.9]
        row["steps_to_train_success_0.9"] = int(hit.iloc[0]) if len(hit) else None
        if eval_csv.is_file():
            ev = pd.read_csv(eval_csv)
            row.update(test_success=round(float(ev.success.mean()), 3), test_timeout=round(float(ev.timeout.mean()), 3),
                       test_crash=round(float(ev.crash.mean()), 3), test_mean_thrust=round(float(ev.thrust.mean()), 2))
        rows.append(row)
        curves[name] = (m["overlay"], prog.global_step.to_numpy(), prog.success.rolling(WINDOW).mean().to_numpy())
    table = pd.DataFrame(rows)
    table.to_csv(ROOT / "summary.csv", index=False)
    print(table.to_string(index=False))

    overlays = sorted({o for o, _, _ in curves.values()})
    colours = dict(zip(overlays, plt.cm.tab10(np.arange(len(overlays)))))
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, (overlay, steps, success) in curves.items():
        ax.plot(steps / 1e6, success, color=colours[overlay], lw=1.2)
        ax.annotate(name.split("_", 1)[1], (steps[-1] / 1e6, success[-1]), fontsize=7, color=colours[overlay])
    for overlay in overlays:
        ax.plot([], [], color=colours[overlay], label=overlay)
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel(f"training success (moving mean of {WINDOW} iterations)")
    ax.set_ylim(0, 1.02)
    ax.set_title("PPO+MLP recipe probe on the default flow: each line is one training run")
    ax.legend(title="overlay", loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(ROOT / "probe_curves.png", dpi=130)


if __name__ == "__main__":
    main()
