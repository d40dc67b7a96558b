"""Summarise the training-recipe measurement (``config/recipe-speed.yaml``) against the committed study.

Reads the runs of ``results/recipe-speed`` (variants ``<variant>-<recipe>``: ``e4m4`` is 4 epochs x
4 minibatches, ``e4m2`` 4 x 2, ``e4m4lr6`` 4 x 4 at a learning rate of 6e-4) and the same variants'
runs of ``results/study`` (the old recipe, 10 epochs x 4 minibatches), and applies the rule fixed in
``config/recipe-speed.yaml``: a recipe keeps the learning of a variant when

- its mean test success over its seeds is within :data:`SUCCESS_TOLERANCE` points of the study's, and
- the median over its seeds of the env steps to a training success of :data:`TRAIN_SUCCESS` (the first
  iteration whose finished episodes reach it) is at most :data:`STEPS_TOLERANCE` x the study's median.

Test success is also compared as a difference (recipe − study) on the same 1000 test pairs, with the
95 % interval of :func:`urbannav_cli.common.stats.paired_difference` (each side's spread between
training seeds and the sampling of the pairs). Writes ``results/recipe-speed/summary.csv`` (one row per run),
``comparison.csv`` (one row per variant and recipe), ``learning_curves.png`` and ``README.md``.

    python scripts/recipe_speed_summary.py
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from urbannav_cli.common.stats import paired_difference  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results"
OUT = RESULTS / "recipe-speed"
STUDY = RESULTS / "study"
VARIANTS = {"mlp": "PPO+MLP", "lstm": "PPO+LSTM", "gtrxl": "PPO+GTrXL", "flow-gtrxl": "Flow-aware PPO+GTrXL"}
RECIPES = {"study": "10 epochs x 4 minibatches (study)", "e4m4": "4 epochs x 4 minibatches",
           "e4m2": "4 epochs x 2 minibatches", "e4m4lr6": "4 epochs x 4 minibatches, learning rate 6e-4"}
SUCCESS_TOLERANCE = 0.5  # points of test success
STEPS_TOLERANCE = 1.25  # x the study's median env steps to TRAIN_SUCCESS
TRAIN_SUCCESS = 0.95
WINDOW = 5  # iterations in the moving mean of the plotted curves
RUN = re.compile(r"(?P<variant>.+?)(?:-(?P<recipe>e\d+m\d+(?:lr\d+)?))?_s(?P<seed>\d+)$")


def runs() -> list[dict]:
    """Every finished run of both folders: variant, recipe, seed, its progress and its test table."""
    found = []
    for folder, study in ((STUDY, True), (OUT, False)):
        for run in sorted((folder / "train").glob("*_s*")):
            m = RUN.match(run.name)
            if not m or m["variant"] not in VARIANTS or (m["recipe"] is None) != study:
                continue
            table = folder / "eval" / f"{run.name}.csv"
            if not (run / "checkpoint.pt").is_file() or not table.is_file():
                continue
            found.append({"run": run.name, "variant": m["variant"], "recipe": m["recipe"] or "study",
                          "seed": int(m["seed"]), "progress": pd.read_csv(run / "progress.csv"),
                          "test": pd.read_csv(table).sort_values("pair_id")})
    return found


def steps_to(progress: pd.DataFrame, level: float) -> float:
    """Env steps at the first iteration whose training success reaches ``level`` (nan if none)."""
    hit = progress.global_step[progress.success >= level]
    return float(hit.iloc[0]) if len(hit) else float("nan")


def main() -> None:
    found = runs()
    rows = [{"run": r["run"], "variant": r["variant"], "recipe": r["recipe"], "seed": r["seed"],
             "env_steps": int(r["progress"].global_step.iloc[-1]),
             f"steps_to_train_success_{TRAIN_SUCCESS}": steps_to(r["progress"], TRAIN_SUCCESS),
             "train_wall_s": round(float(r["progress"].wall_time.iloc[-1]), 1),
             "sps": round(float(r["progress"].global_step.iloc[-1] / r["progress"].wall_time.iloc[-1])),
             "test_success": round(100 * float(r["test"].success.mean()), 2)} for r in found]
    table = pd.DataFrame(rows)
    OUT.mkdir(parents=True, exist_ok=True)
    table.to_csv(OUT / "summary.csv", index=False)
    comparison = []
    for variant in VARIANTS:
        base = [r for r in found if r["variant"] == variant and r["recipe"] == "study"]
        if not base:
            continue
        base_steps = float(np.median([steps_to(r["progress"], TRAIN_SUCCESS) for r in base]))
        base_success = float(np.mean([100 * r["test"].success.mean() for r in base]))
        for recipe in [k for k in RECIPES if k != "study"]:
            mine = [r for r in found if r["variant"] == variant and r["recipe"] == recipe]
            if not mine:
                continue
            d = paired_difference(100.0 * np.stack([r["test"].success.to_numpy() for r in mine]),
                                  100.0 * np.stack([r["test"].success.to_numpy() for r in base]))
            diff, lo, hi = d["difference"], d["low"], d["high"]
            steps = float(np.median([steps_to(r["progress"], TRAIN_SUCCESS) for r in mine]))
            success = float(np.mean([100 * r["test"].success.mean() for r in mine]))
            comparison.append({
                "variant": variant, "recipe": recipe, "seeds": len(mine), "study_seeds": len(base),
                "test_success": round(success, 2), "study_test_success": round(base_success, 2),
                "difference": round(diff, 2), "difference_ci95_lo": round(lo, 2), "difference_ci95_hi": round(hi, 2),
                "median_steps_to_0.95": steps, "study_median_steps_to_0.95": base_steps,
                "steps_ratio": round(steps / base_steps, 3),
                "keeps_success": abs(success - base_success) <= SUCCESS_TOLERANCE,
                "keeps_speed_of_learning": steps <= STEPS_TOLERANCE * base_steps,
                "train_wall_s_median": float(np.median([r["progress"].wall_time.iloc[-1] for r in mine]))})
    comp = pd.DataFrame(comparison)
    comp.to_csv(OUT / "comparison.csv", index=False)
    print(table.to_string(index=False))
    print(comp.to_string(index=False))
    plot(found)
    write_readme(comp)


def plot(found: list[dict]) -> None:
    colours = {"study": "0.55", "e4m4": "tab:blue", "e4m2": "tab:orange", "e4m4lr6": "tab:green"}
    fig, axes = plt.subplots(1, len(VARIANTS), figsize=(4.6 * len(VARIANTS), 4.2), sharey=True)
    for ax, (variant, title) in zip(axes, VARIANTS.items()):
        for r in found:
            if r["variant"] != variant:
                continue
            p = r["progress"]
            ax.plot(p.global_step / 1e6, p.success.rolling(WINDOW, min_periods=1).mean(),
                    color=colours[r["recipe"]], lw=1.0 if r["recipe"] == "study" else 1.4)
        ax.axhline(TRAIN_SUCCESS, color="k", lw=0.6, ls=":")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("environment steps (millions)")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    for recipe, colour in colours.items():
        axes[-1].plot([], [], color=colour, label=RECIPES[recipe])
    axes[-1].legend(loc="lower right", fontsize=8)
    axes[0].set_ylabel(f"training success (moving mean of {WINDOW} iterations)")
    fig.suptitle("Learning under each recipe on the default flow; each line is one training run "
                 f"(dotted: {TRAIN_SUCCESS})", fontsize=11)
    fig.tight_layout()
    fig.savefig(OUT / "learning_curves.png", dpi=120)


def write_readme(comp: pd.DataFrame) -> None:
    lines = ["# The training recipe: learning against wall time", "",
             "Generated by `python scripts/recipe_speed_summary.py` from the runs of "
             "`snakemake --cores 2 --configfile config/recipe-speed.yaml` and the committed study "
             "(`results/study`, the old recipe). The rule is the one fixed in `config/recipe-speed.yaml`: "
             f"test success within {SUCCESS_TOLERANCE} points of the study's and median env steps to "
             f"{TRAIN_SUCCESS} training success within {STEPS_TOLERANCE}x the study's median. "
             "The difference is recipe − study on the same 1000 test pairs, with the 95 % interval of "
             "`common.stats.paired_difference` (each side's seed spread and the pairs' sampling). "
             "Training wall times are of two trainings at once on 2 cores.", "",
             "| variant | recipe | seeds | test success % (study) | difference [95 %] | steps to 0.95, median (study) "
             "| ratio | keeps success | keeps speed of learning | train wall s, median |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for _, c in comp.iterrows():
        lines.append(f"| {VARIANTS[c.variant]} | {RECIPES[c.recipe]} | {c.seeds} | {c.test_success:.2f} "
                     f"({c.study_test_success:.2f}) | {c.difference:+.2f} [{c.difference_ci95_lo:+.2f}, "
                     f"{c.difference_ci95_hi:+.2f}] | {c['median_steps_to_0.95']:,.0f} "
                     f"({c['study_median_steps_to_0.95']:,.0f}) | {c.steps_ratio:.2f} | "
                     f"{'yes' if c.keeps_success else 'no'} | {'yes' if c.keeps_speed_of_learning else 'no'} | "
                     f"{c.train_wall_s_median:.0f} |")
    verdict = []
    for recipe, rows in comp.groupby("recipe", sort=False):
        kept = rows[rows.keeps_success & rows.keeps_speed_of_learning]
        seeds = "on three seeds" if (rows.seeds >= 3).all() else "on seed 0 (screened out: not run on more seeds)"
        verdict.append(f"- {RECIPES[recipe]}: keeps the learning of {len(kept)} of {len(rows)} variants {seeds} "
                       f"({', '.join(VARIANTS[v] for v in kept.variant) or 'none'}); summed median training wall time "
                       f"{rows.train_wall_s_median.sum():.0f} s.")
    lines += ["", "Verdict by the rule:", "", *verdict, "", "![learning curves](learning_curves.png)", ""]
    (OUT / "README.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
