"""Summarise the PPO recipe probe (issue 13, "training that is robust to the seed").

Each probe run is ``urbannav train --variant V`` on the default dataset with one config overlay of
``results/recipe/configs/`` (the defaults plus agents.ppo changes), 1 M environment steps unless the
run name says otherwise, then ``urbannav evaluate`` on the 1000 fixed test pairs. Run folders are
``results/recipe/runs/<overlay>[<variant>]_s<seed>[_<steps>]/`` (``progress.csv``, ``eval.csv``): the
overlay's config name, then the variant without hyphens when it is not the MLP (``thrust05gtrxl_s0``:
PPO+GTrXL under ``thrust05.yaml``). This script reads them, plus the study's own runs of the same
variants made under the recipe before ``thrust_init`` (overlay ``study``: thrust_init 0;
``results/study-thrust0/train/<variant>_s*``), and writes
``results/recipe/summary.csv`` and ``results/recipe/probe_curves.png`` (one panel per variant).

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
TITLES = {"mlp": "PPO+MLP", "lstm": "PPO+LSTM", "gtrxl": "PPO+GTrXL", "flow-gtrxl": "Flow-aware PPO+GTrXL"}
VARIANT_SUFFIXES = {"flowgtrxl": "flow-gtrxl", "gtrxl": "gtrxl", "lstm": "lstm"}  # else the MLP


def split_overlay(name: str) -> tuple[str, str]:
    """A run-folder overlay name → (config overlay, variant): ``thrust05gtrxl`` → (thrust05, gtrxl)."""
    for suffix, variant in VARIANT_SUFFIXES.items():
        if name.endswith(suffix) and name != suffix:
            return name[: -len(suffix)], variant
    return name, "mlp"


def main() -> None:
    study = ROOT.parent / "study-thrust0"
    sources = [(run, NAME.match(run.name), run / "eval.csv") for run in sorted((ROOT / "runs").iterdir())]
    probed = {split_overlay(NAME.match(r.name)["overlay"])[1] for r, m, _ in sources if m}
    for variant in sorted(probed):
        suffix = "" if variant == "mlp" else variant.replace("-", "")
        sources += [(run, NAME.match(f"study{suffix}_" + run.name.removeprefix(f"{variant}_")),
                     study / "eval" / f"{run.name}.csv")
                    for run in sorted((study / "train").glob(f"{variant}_s*")) if (run / "checkpoint.pt").is_file()]
    rows, curves = [], {}
    for run, m, eval_csv in sources:
        if not m or not (run / "progress.csv").is_file():
            continue
        prog = pd.read_csv(run / "progress.csv")
        name = f"{m['overlay']}_s{m['seed']}" + (f"_{m['steps']}" if m["steps"] else "")
        overlay, variant = split_overlay(m["overlay"])
        row = {"run": name, "variant": variant, "overlay": overlay, "seed": int(m["seed"]),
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
        curves[name] = (variant, overlay, prog.global_step.to_numpy(), prog.success.rolling(WINDOW).mean().to_numpy())
    table = pd.DataFrame(rows)
    table.to_csv(ROOT / "summary.csv", index=False)
    print(table.to_string(index=False))

    overlays = sorted({o for _, o, _, _ in curves.values()})
    colours = dict(zip(overlays, plt.cm.tab10(np.arange(len(overlays)))))
    variants = [v for v in ("mlp", "lstm", "gtrxl", "flow-gtrxl") if any(c[0] == v for c in curves.values())]
    fig, axes = plt.subplots(1, len(variants), figsize=(5.5 * len(variants), 4.5), sharey=True, squeeze=False)
    for ax, variant in zip(axes[0], variants):
        for name, (v, overlay, steps, success) in curves.items():
            if v != variant:
                continue
            ax.plot(steps / 1e6, success, color=colours[overlay], lw=1.2)
            ax.annotate(name.split("_", 1)[1], (steps[-1] / 1e6, success[-1]), fontsize=7, color=colours[overlay])
        for overlay in sorted({c[1] for c in curves.values() if c[0] == variant}):
            ax.plot([], [], color=colours[overlay], label="study (thrust_init 0)" if overlay == "study" else overlay)
        ax.set_xlabel("environment steps (millions)")
        ax.set_title(TITLES[variant], fontsize=10)
        ax.set_ylim(0, 1.02)
        ax.legend(title="overlay", loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"training success (moving mean of {WINDOW} iterations)")
    fig.suptitle("Recipe probe on the default flow: each line is one training run", fontsize=11)
    fig.tight_layout()
    fig.savefig(ROOT / "probe_curves.png", dpi=130)


if __name__ == "__main__":
    main()
