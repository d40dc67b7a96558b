"""The regime map (issue 30): every method's success against V_max/U∞ across the regimes of one flow,
in a tailwind and a headwind panel, with the key verdicts per regime and the paper regime's agents
flown zero-shot in the others.

A regime is a profile over the same dataset that changes the env only (``config/regimes/*.yaml``).
Each regime's numbers are read from what its own profile committed (``paths.results``: ``eval/``,
and ``zeroshot/to-<regime>/`` for transfer), with the study's statistics
(:mod:`urbannav_cli.report.study`): success with its 95 % interval over seeds and pairs, differences
with :func:`urbannav_cli.common.stats.paired_difference`. A regime with baselines only (one that
failed the screening) still gives its baseline points. Nothing here trains or evaluates.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..common.config import load_config
from ..common.errors import fail
from .metrics import display_names, learning_logs, read_eval_tables, training_speed
from .study import common_pair_difference, paper_difference, rate_summary, success_difference

# The verdicts every studied regime gives (issue 30): (A, B) on the same pairs.
KEY_DIFFERENCES = (("flow-gtrxl", "gtrxl"), ("gtrxl", "lstm"), ("flow-gtrxl", "flow-gtrxl-zeroflow"))
OPEN_LOOP = "zermelo"  # every learned variant is also compared with the paper's open-loop Zermelo
BASELINE_LINES = ("straight", "zermelo", "zermelo-start", "zermelo-clairvoyant", "zermelo-mpc")  # drawn dashed
# The map's colours: the paper's three agents as in its Figure 1 (figures.VARIANT_COLORS), the other
# regime-study variants and the baselines each their own; any further method takes the next unused one.
MAP_COLORS = {"straight": "0.55", "zermelo": "black", "zermelo-start": "tab:brown", "zermelo-clairvoyant": "tab:olive",
              "zermelo-mpc": "tab:cyan", "mlp": "tab:purple", "flow-gtrxl-zeroflow": "tab:red",
              "flow-gtrxl-onboard": "tab:pink"}
SPARE_COLORS = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666")
PAPER_SPEED = 2.0  # V_max/U∞ of the paper's regime (tailwind), marked on the map
SPREAD_TARGET = 10.0  # points: a regime where the learned variants spread this much separates them


def wind_direction(env: dict) -> str:
    """"headwind" when the start box lies wholly downstream of the target box (the UAV flies against
    the mean wind, which blows along +x), else "tailwind"."""
    return "headwind" if env["start_box"][0][0] > env["target_box"][0][1] else "tailwind"


def regime_name(profile: str | Path, cfg: dict) -> str:
    """A regime's short name: its profile name without the ``regime-`` prefix."""
    return str(cfg["profile"]).removeprefix("regime-") or Path(profile).stem


def regime_summary(profile: str | Path) -> dict:
    """One regime's numbers (JSON-ready): its env, per method the success summary, the key differences,
    the spread of the regime study's six learned variants (:data:`README_METHODS`) and, for the
    flow-aware agent against its zeroed twin, time and energy
    on the pairs both solve. Refuses a profile whose results directory holds no evaluation tables."""
    cfg = load_config(profile)
    results = Path(cfg["paths"]["results"])
    if not (results / "eval").is_dir():
        fail(f"{profile}: its results directory {results} has no eval/ tables; run its profile first")
    _, tables = read_eval_tables(results, cfg)
    labels = display_names(cfg)
    learned = [m for m in tables if set(tables[m]) != {None}]
    out = {"regime": regime_name(profile, cfg), "profile": str(profile), "results": str(results),
           "speed_max": float(cfg["env"]["speed_max"]), "max_steps": int(cfg["env"]["max_steps"]),
           "wind": wind_direction(cfg["env"]), "labels": {m: labels.get(m, m) for m in tables},
           "success": {m: rate_summary(tables[m], "success") for m in tables}, "learned": learned}
    out["differences"] = [success_difference(tables, a, b, paper_difference(a, b))
                          for a, b in KEY_DIFFERENCES if a in tables and b in tables]
    if OPEN_LOOP in tables:
        out["differences"] += [success_difference(tables, m, OPEN_LOOP, paper_difference(m, OPEN_LOOP))
                               for m in learned]
    core = [m for m in learned if m in README_METHODS]  # the regime study's six variants
    if core:
        means = [out["success"][m]["mean"] for m in core]
        out["learned_spread"] = float(max(means) - min(means))
    if "flow-gtrxl" in tables and "flow-gtrxl-zeroflow" in tables:
        out["flow_vs_zeroed_common"] = common_pair_difference(tables, "flow-gtrxl", "flow-gtrxl-zeroflow",
                                                              float(cfg["env"]["dt"]))
    out["transfer"] = transfer_summary(cfg, results, tables)
    trained = (results / "train").is_dir()
    out["flattening"] = flattening(learning_logs(results)) if trained else {}
    speed = training_speed(results) if trained else {}
    # what the committed runs were trained with (a profile's budget may be ahead of them while they extend)
    out["budget_steps"] = sorted({run["steps"] for run in speed.values()})
    out["train_wall_s"] = sorted(run["wall_s"] for run in speed.values())
    return out


FLAT_SHARE = 0.2  # the learning-curve rule compares the training success of the last fifth of the steps ...
FLAT_POINTS = 1.0  # ... with the fifth before it: flattened when it rose by less than this (points)
RISING_SHARE = 0.5  # the budget rule: a regime's budget doubles when more than this share of its runs still rise


def budget_short(flat: dict) -> bool:
    """The budget rule of the regime study (fixed after the 1 M runs' learning curves were counted and
    before any longer run): a regime's budget is too short, and doubles, when more than
    :data:`RISING_SHARE` of its runs have not flattened at its end. ``flat``: :func:`flattening`."""
    return bool(flat) and sum(not v["flattened"] for v in flat.values()) > RISING_SHARE * len(flat)


def flattening(logs: dict) -> dict:
    """The budget rule of the regime study, fixed before its runs: a run's learning curve has flattened
    when its training success over the episodes of the last :data:`FLAT_SHARE` of its env steps is less
    than :data:`FLAT_POINTS` points above that of the share before it. ``logs``: :func:`learning_logs`.
    ``{run: {"rise": points, "flattened": bool}}``."""
    out = {}
    for variant, seeds in logs.items():
        for seed, log in seeds.items():
            steps, success = np.asarray(log["global_step"], float), np.asarray(log["success"], float)
            end = float(steps.max())
            late = steps > end * (1 - FLAT_SHARE)
            before = (steps > end * (1 - 2 * FLAT_SHARE)) & ~late
            rise = 100.0 * (float(success[late].mean()) - float(success[before].mean()))
            out[f"{variant}_s{seed}"] = {"rise": rise, "flattened": bool(rise < FLAT_POINTS)}
    return out


def transfer_summary(cfg: dict, results: Path, tables: dict) -> dict:
    """``{condition: {"regime": profile, "success": {method: rate_summary}}}`` of the zero-shot
    conditions of ``cfg`` that fly another regime (``evaluate.conditions.<name>.regime``) and have tables."""
    out = {}
    for name, condition in (cfg["evaluate"].get("conditions") or {}).items():
        if "regime" not in condition or not (results / "zeroshot" / name).is_dir():
            continue
        _, flown = read_eval_tables(results, cfg, f"zeroshot/{name}")
        if flown:
            out[name] = {"regime": condition["regime"], "success": {m: rate_summary(flown[m], "success")
                                                                     for m in flown}}
    return out


def plot_regime_map(regimes: list[dict], path: Path) -> None:
    """Success % against V_max/U∞, one panel per wind direction, one line per method across the regimes
    that have it (markers with 95 % interval bars; baselines dashed), the paper regime marked."""
    from .figures import VARIANT_COLORS, _pyplot

    plt = _pyplot()
    methods = [m for m in dict.fromkeys(m for r in regimes for m in r["success"]) if m in MAP_METHODS]
    labels = {m: lab for r in regimes for m, lab in r["labels"].items()}
    spare = iter(SPARE_COLORS * 4)
    colors = {m: MAP_COLORS.get(m) or VARIANT_COLORS.get(m) or next(spare) for m in methods}
    ticks = sorted({r["speed_max"] for r in regimes} | {PAPER_SPEED})
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2), sharey=True)
    for ax, wind in zip(axes, ("tailwind", "headwind")):
        here = sorted((r for r in regimes if r["wind"] == wind), key=lambda r: r["speed_max"])
        for i, method in enumerate(methods):
            # lines join neighbouring regimes only: a regime without this method breaks its line
            runs: list[list] = [[]]
            for r in here:
                if method in r["success"]:
                    runs[-1].append((r["speed_max"], r["success"][method]))
                elif runs[-1]:
                    runs.append([])
            dashed = method in BASELINE_LINES
            for k, pts in enumerate(p for p in runs if p):
                x = np.array([p[0] for p in pts]) * (1.0 + 0.005 * (i - (len(methods) - 1) / 2))  # bars side by side
                y = np.array([p[1]["mean"] for p in pts])
                err = np.array([[p[1]["mean"] - p[1]["ci95"][0], p[1]["ci95"][1] - p[1]["mean"]] for p in pts]).T
                ax.errorbar(x, y, yerr=err, fmt="s--" if dashed else "o-", ms=4, lw=1.2, capsize=2,
                            color=colors[method], label=labels.get(method, method) if k == 0 else None,
                            alpha=0.85 if dashed else 1.0)
        if wind == "tailwind":
            ax.axvline(PAPER_SPEED, color="0.7", lw=0.8, ls=":")
            ax.text(PAPER_SPEED, 2.0, " paper regime", color="0.4", fontsize=8, rotation=90, va="bottom")
        ax.set_xscale("log")
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.minorticks_off()
        ax.set_xlim(min(ticks) / 1.12, max(ticks) * 1.12)  # the same V_max axis in both panels
        ax.set_ylim(0, 102)
        ax.grid(alpha=0.3)
        ax.set_xlabel("UAV speed V_max / U∞")
        ax.set_title(f"{wind}: " + ("target downstream, with the mean wind" if wind == "tailwind"
                                    else "target upstream, against the mean wind"), fontsize=10)
    axes[0].set_ylabel("success on the 1000 test pairs (%), 95 % interval")
    handles, names = axes[0].get_legend_handles_labels()
    more = {n: h for ax in axes[1:] for h, n in zip(*ax.get_legend_handles_labels())}
    for n, h in more.items():
        if n not in names:
            handles.append(h)
            names.append(n)
    fig.legend(handles, names, loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _interval(stat: dict) -> str:
    lo, hi = stat["ci95"]
    return f"{stat['mean']:.1f} [{lo:.1f}, {hi:.1f}]"


def _budget_cell(regime: dict) -> str:
    """The env steps of a regime's finished runs, in millions (a range while they differ), and whether
    the budget rule finds them too short."""
    steps = regime["budget_steps"]
    if not steps:
        return "–"
    cell = "–".join(f"{round(n / 1e6, 1):g}" for n in sorted({steps[0], steps[-1]})) + " M"
    return cell + (" (too short by the budget rule)" if budget_short(regime["flattening"]) else "")


def markdown(regimes: list[dict], figure: str) -> str:
    """The regime-map page: the figure, the success table, the verdicts per regime and the transfer."""
    methods = list(dict.fromkeys(m for r in regimes for m in r["success"]))
    labels = {m: lab for r in regimes for m, lab in r["labels"].items()}
    lines = ["# The regime map: where the wind matters", "",
             "Generated by `urbannav regimes` from each regime profile's committed results. Success % on the "
             "same 1000 test pairs, mean over training seeds with the 95 % interval over seeds and pairs "
             "(`common.stats.mean_interval`; Wilson over the pairs for a one-run baseline). Differences are "
             "in points on the same pairs, with the 95 % interval of `common.stats.paired_difference`.", "",
             f"![regime map]({figure})", "",
             "| method | " + " | ".join(f"{r['regime']} ({r['wind']}, V_max {r['speed_max']:g})" for r in regimes) + " |",
             "|---|" + "---|" * len(regimes)]
    for m in methods:
        cells = [_interval(r["success"][m]) if m in r["success"] else "–" for r in regimes]
        lines.append(f"| {labels.get(m, m)} | " + " | ".join(cells) + " |")
    spread = ["| learned spread (points) | " + " | ".join(
        f"{r['learned_spread']:.1f}" if "learned_spread" in r else "–" for r in regimes) + " |"]
    flat = ["| runs whose learning curve flattened | " + " | ".join(
        f"{sum(v['flattened'] for v in r['flattening'].values())} of {len(r['flattening'])}" if r["flattening"] else "–"
        for r in regimes) + " |"]
    budget = ["| training budget per run (env steps) | " + " | ".join(_budget_cell(r) for r in regimes) + " |",
              "| training wall time per run (median [range], s) | " + " | ".join(
                  f"{np.median(r['train_wall_s']):.0f} [{min(r['train_wall_s']):.0f}, {max(r['train_wall_s']):.0f}]"
                  if r["train_wall_s"] else "–" for r in regimes) + " |"]
    lines += spread + flat + budget + [
        "", f"A run's learning curve has flattened when its training success over the last {FLAT_SHARE:.0%} of its "
            f"steps rose by less than {FLAT_POINTS:g} point over the {FLAT_SHARE:.0%} before (the rule was fixed "
            "after the headwind runs and before any tailwind run was looked at). Every run of a regime has the "
            "same budget. The budget rule: a regime's budget doubles when more than half of its runs are still "
            "rising at its end (fixed after the 1 M runs' curves were counted, before any longer run); the default "
            "recipe has no schedule that reads the budget, so a run is extended by `urbannav train --resume` and "
            "equals a run trained with the longer budget from the start."]
    late = [f"{r['regime']} {run} (+{v['rise']:.1f})" for r in regimes for run, v in r["flattening"].items()
            if not v["flattened"]]
    if late:
        lines += ["", "Still rising at the end of the budget (points gained over the last fifth): " + ", ".join(late) + "."]
    lines += ["", "## Verdicts per regime", ""]
    for r in regimes:
        if not r["differences"]:
            continue
        lines += [f"### {r['regime']} ({r['wind']}, V_max/U∞ = {r['speed_max']:g}, {r['max_steps']} steps)", "",
                  "| A − B | points [95 %] | seeds A / B | verdict |", "|---|---|---|---|"]
        for d in r["differences"]:
            lines.append(f"| {labels.get(d['a'], d['a'])} − {labels.get(d['b'], d['b'])} | {d['difference']:+.2f} "
                         f"[{d['low']:+.2f}, {d['high']:+.2f}] | {d['n_a']} / {d['n_b']} | {d['verdict']} |")
        common = r.get("flow_vs_zeroed_common")
        if common and common["time"] is not None:
            t, e = common["time"], common["energy"]
            lines += ["", f"On the {common['n_common']} pairs that every run of both solves, the flow-aware agent "
                          f"minus its flow-zeroed twin: time to target {t['difference']:+.3f} h/U∞ "
                          f"[{t['low']:+.3f}, {t['high']:+.3f}], energy {e['difference']:+.3f} "
                          f"[{e['low']:+.3f}, {e['high']:+.3f}]."]
        lines.append("")
    transfers = [(r, name, t) for r in regimes for name, t in r["transfer"].items()]
    if transfers:
        lines += ["## Transfer: the paper regime's agents flown zero-shot in the other regimes", "",
                  "The agents trained in one regime fly another regime's UAV and task (its V_max, boxes and "
                  "max_steps) in the same flow, their normalised actions scaled to that UAV's limits. Beside "
                  "each, the agents trained in that regime (its own column above).", "",
                  "| method | " + " | ".join(f"{name} (zero-shot)" for _, name, _ in transfers) + " |",
                  "|---|" + "---|" * len(transfers)]
        flown_methods = list(dict.fromkeys(m for _, _, t in transfers for m in t["success"]))
        for m in flown_methods:
            cells = [_interval(t["success"][m]) if m in t["success"] else "–" for _, _, t in transfers]
            lines.append(f"| {labels.get(m, m)} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


README_BEGIN, README_END = "<!-- regimes:begin -->", "<!-- regimes:end -->"
README_LABELS = {"zermelo": "Zermelo, open loop (the paper's protocol)"}
README_METHODS = ("flow-gtrxl", "flow-gtrxl-zeroflow", "flow-gtrxl-onboard", "gtrxl", "lstm", "mlp", "zermelo-mpc",
                  "zermelo-clairvoyant", "zermelo", "straight")  # the README's rows, where a regime has them
# the regime study's variants and the baselines: what the map draws (a profile's further ablations are in its table)
MAP_METHODS = (*README_METHODS, "zermelo-start")


def readme_block(regimes: list[dict]) -> str:
    """The README's results table (between :data:`README_BEGIN` and :data:`README_END`): success % with
    its 95 % interval per method and regime, the learned spread, and the flow-aware − flow-zeroed verdict."""
    labels = {**{m: lab for r in regimes for m, lab in r["labels"].items()}, **README_LABELS}
    lines = ["| method | " + " | ".join(f"{r['regime']}: {r['wind']}, V_max {r['speed_max']:g}" for r in regimes) + " |",
             "|---|" + "---|" * len(regimes)]
    for m in README_METHODS:
        if any(m in r["success"] for r in regimes):
            lines.append(f"| {labels.get(m, m)} | " + " | ".join(
                _interval(r["success"][m]) if m in r["success"] else "–" for r in regimes) + " |")
    lines.append("| learned spread (points) | " + " | ".join(
        f"{r['learned_spread']:.1f}" if "learned_spread" in r else "–" for r in regimes) + " |")
    cells = []
    for r in regimes:
        d = next((d for d in r["differences"] if (d["a"], d["b"]) == ("flow-gtrxl", "flow-gtrxl-zeroflow")), None)
        cells.append("–" if d is None else f"{d['difference']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}]: "
                                           f"{d['verdict']}")
    lines.append("| flow-aware − flow zeroed (points) | " + " | ".join(cells) + " |")
    return "\n".join([README_BEGIN, *lines, README_END])


def readme_parts(path: Path) -> tuple[str, str]:
    """The text of ``path`` before and after its regime block; a one-line error without the markers."""
    text = Path(path).read_text() if Path(path).is_file() else ""
    if README_BEGIN not in text or README_END not in text:
        fail(f"{path}: no {README_BEGIN} … {README_END} block to write the regime table into")
    head, rest = text.split(README_BEGIN, 1)
    return head, rest.split(README_END, 1)[1]


def update_readme(path: Path, regimes: list[dict]) -> None:
    """Replace the block between the regime markers of ``path`` with :func:`readme_block`."""
    head, tail = readme_parts(path)
    Path(path).write_text(head + readme_block(regimes) + tail)


def write_regime_map(profiles: list[str | Path], out: Path) -> list[dict]:
    """Write ``out``/regime_map.png, regimes.json and regimes.md from the regimes ``profiles``; returns
    the regime summaries."""
    regimes = [regime_summary(p) for p in profiles]
    out.mkdir(parents=True, exist_ok=True)
    plot_regime_map(regimes, out / "regime_map.png")
    (out / "regimes.json").write_text(json.dumps(regimes, indent=2, sort_keys=True, default=float) + "\n")
    (out / "regimes.md").write_text(markdown(regimes, "regime_map.png"))
    return regimes
