"""The report's flow-influence section, from RESULTS/influence/influence.json (``urbannav influence``).

Self-contained: :func:`read_influence` loads and checks the file, :func:`influence_parts` returns
the section as ``(kind, payload)`` parts of :func:`urbannav_cli.report.document.sections`, and
:func:`plot_influence` draws the changed-outcome fractions with their 95 % intervals.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..common.errors import fail
from .metrics import DISPLAY

RELATIVE_PATH = Path("influence") / "influence.json"
FIGURE = "influence.png"
VARIANT_NAMES = {"real": "real flow", "time_mean": "time-mean field", "uniform": "uniform wind", "still": "still air"}
REQUIRED = ("n_pairs", "seed", "uniform_wind", "straight.real.success", "straight.time_mean.changed",
            "straight.uniform.changed", "straight.still.changed", "agents", "velocity_change.eulerian",
            "velocity_change.lagrangian", "velocity_change.dt", "velocity_change.speed_max")


def _get(data: dict, dotted: str):
    for key in dotted.split("."):
        if not isinstance(data, dict) or key not in data:
            raise KeyError(dotted)
        data = data[key]
    return data


def read_influence(results: Path) -> dict | None:
    """The diagnostic of ``results`` (None when ``results/influence/influence.json`` does not exist);
    one-line error naming the file when it is not JSON or lacks a key of :data:`REQUIRED`."""
    path = Path(results) / RELATIVE_PATH
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        fail(f"{path}: not a readable JSON file ({exc})")
    for key in REQUIRED:
        try:
            _get(data, key)
        except KeyError:
            fail(f"{path}: missing key {key!r} (re-run `urbannav influence`)")
    return data


def pct(stat: dict) -> str:
    """'12.3 [10.4, 14.5] (123/1000)': a fraction in %, its Wilson 95 % interval and the counts."""
    lo, hi = stat["ci95"]
    if not math.isfinite(stat["fraction"]):
        return "–"
    return f"{100 * stat['fraction']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] ({stat['k']}/{stat['n']})"


def _run_name(run: str, variant: str, names: dict | None = None) -> str:
    seed = run.rsplit("_s", 1)[-1] if "_s" in run else "?"
    return f"{(names or DISPLAY).get(variant, variant)} (seed {seed})"


def straight_table(data: dict) -> tuple[list[str], list[list[str]]]:
    header = ["flow", "success % [95% CI] (k/n)", "outcome changed vs real flow % [95% CI] (k/n)"]
    rows = []
    for name in ("real", "time_mean", "uniform", "still"):
        s = data["straight"][name]
        rows.append([VARIANT_NAMES[name], pct(s["success"]), pct(s["changed"]) if "changed" in s else "–"])
    return header, rows


def agents_table(data: dict, names: dict | None = None) -> tuple[list[str], list[list[str]]]:
    """One row per agent: success in the real flow, then success and changed outcomes per variant flown."""
    flown = [n for n in ("time_mean", "uniform", "still") if any(n in a for a in data["agents"].values())]
    header = ["agent", "success %, real flow"]
    for name in flown:
        header += [f"success %, {VARIANT_NAMES[name]}", f"changed vs real, {VARIANT_NAMES[name]}"]
    rows = []
    for run, a in sorted(data["agents"].items()):
        row = [_run_name(run, a.get("variant", run), names), pct(a["real"]["success"])]
        for name in flown:
            v = a.get(name)
            row += [pct(v["success"]), pct(v["changed"])] if v else ["–", "–"]
        rows.append(row)
    return header, rows


def variant_groups(data: dict) -> dict[str, list[str]]:
    """The agents' runs grouped by variant: {variant: [run, ...]}, both sorted."""
    groups: dict[str, list[str]] = {}
    for run, a in sorted(data["agents"].items()):
        groups.setdefault(a.get("variant", run), []).append(run)
    return dict(sorted(groups.items()))


def _spread(values: list[float]) -> str:
    """'99.1 [98.0, 100.0]': mean and the range over seeds, in %."""
    return f"{100 * sum(values) / len(values):.1f} [{100 * min(values):.1f}, {100 * max(values):.1f}]"


def agents_summary_table(data: dict, names: dict | None = None) -> tuple[list[str], list[list[str]]]:
    """One row per variant over its seeds: mean and [worst, best] seed of the success in each flow and of
    the changed-outcome fraction, and the success lost in the time-mean field (real − time-mean) per seed."""
    flown = [n for n in ("time_mean", "uniform", "still") if any(n in a for a in data["agents"].values())]
    header = ["variant", "seeds", "success %, real flow"]
    for name in flown:
        header += [f"success %, {VARIANT_NAMES[name]}", f"changed vs real %, {VARIANT_NAMES[name]}"]
    if "time_mean" in flown:
        header.append("success lost in the time-mean field, points (real − time-mean), per seed")
    rows = []
    for variant, runs in variant_groups(data).items():
        agents = [data["agents"][run] for run in runs]
        row = [(names or DISPLAY).get(variant, variant), str(len(runs)),
               _spread([a["real"]["success"]["fraction"] for a in agents])]
        for name in flown:
            got = [a[name] for a in agents if name in a]
            row += ([_spread([v["success"]["fraction"] for v in got]), _spread([v["changed"]["fraction"] for v in got])]
                    if len(got) == len(agents) else ["–", "–"])
        if "time_mean" in flown:
            lost = [100 * (a["real"]["success"]["fraction"] - a["time_mean"]["success"]["fraction"])
                    for a in agents if "time_mean" in a]
            row.append(", ".join(f"{v:+.1f}" for v in lost) if len(lost) == len(agents) else "–")
        rows.append(row)
    return header, rows


def velocity_lines(data: dict, names: dict | None = None) -> list[str]:
    vc = data["velocity_change"]
    dt, vmax = vc["dt"], vc["speed_max"]
    e = vc["eulerian"]
    lines = [(f"Eulerian, at {e['n_points']} fixed fluid grid points of the start/target boxes' bounding box over "
              f"{e['n_times']} steps of Δt = {dt:g}: rms |Δu| = {e['rms']:.4f} U∞ = {e['relative']:.4f} V_max "
              f"(V_max = {vmax:g} U∞).")]
    for run, v in sorted(vc["lagrangian"].items()):
        who = "straight line" if run == "straight" else _run_name(run, data["agents"].get(run, {}).get("variant", run),
                                                                   names)
        line = (f"Along the {who} trajectories in the real flow ({v['n_steps']} steps): rms |Δu| = {v['rms']:.4f} U∞ "
                f"= {v['relative']:.4f} V_max")
        if "rms_fluctuation" in v:
            line += (f"; of which the time-mean field met along the same path {v['relative_mean']:.4f} V_max and the "
                     f"fluctuation u − ū {v['relative_fluctuation']:.4f} V_max")
        lines.append(line + ".")
    return lines


def plot_influence(data: dict, path: Path, names: dict | None = None) -> None:
    """Horizontal bars: changed-outcome fraction (%) per method and flow variant, Wilson 95 % error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [("Straight line", data["straight"], None)]
    groups = variant_groups(data)
    if any(len(runs) > 1 for runs in groups.values()):  # a bar per variant: the mean over its seeds
        rows += [(f"{(names or DISPLAY).get(v, v)} ({len(runs)} seed{'s' if len(runs) > 1 else ''})", None,
                  [data["agents"][r] for r in runs])
                 for v, runs in groups.items()]
    else:
        rows += [(_run_name(run, a.get("variant", run), names), a, None) for run, a in sorted(data["agents"].items())]
    colors = {"time_mean": "tab:purple", "uniform": "tab:orange", "still": "tab:gray"}
    fig, ax = plt.subplots(figsize=(7.5, 1.6 + 0.7 * len(rows)))
    height = 0.25
    labelled = set()
    for r, (_label, res, seeds) in enumerate(rows):
        for j, name in enumerate(("time_mean", "uniform", "still")):
            if seeds is not None:  # mean over the seeds, error bar: worst to best seed
                got = [a[name]["changed"]["fraction"] for a in seeds if name in a]
                if len(got) != len(seeds):
                    continue
                value, lo, hi = sum(got) / len(got), min(got), max(got)
            elif name in res and "changed" in res[name]:
                value, (lo, hi) = res[name]["changed"]["fraction"], res[name]["changed"]["ci95"]
            else:
                continue
            y = r + (j - 1) * height
            ax.barh(y, 100 * value, height, color=colors[name],
                    label=None if name in labelled else VARIANT_NAMES[name])
            labelled.add(name)
            if value == 0.0:  # no outcome changed: a tick, so it does not read as "not flown"
                ax.plot(0.0, y, marker="|", ms=9, mew=2, color=colors[name])
            ax.errorbar(100 * value, y, xerr=[[100 * (value - lo)], [100 * (hi - value)]], color="k", capsize=3, lw=1)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([label for label, _, _ in rows])
    ax.invert_yaxis()
    bars = ("error bars: 95 % Wilson intervals" if len(rows) == 1 or rows[1][2] is None else
            "error bars: straight line, 95 % Wilson interval;\nagents, mean over seeds, from the worst to the best seed")
    ax.set_xlabel(f"pairs whose outcome changes vs the real flow (% of {data['n_pairs']})\n"
                  f"{bars}\na bar at 0 is drawn as a tick; no bar: variant not flown")
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, fontsize=8, frameon=False)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def influence_parts(data: dict, figure: str | None, names: dict | None = None) -> list[tuple]:
    """The report section as ``(kind, payload)`` parts; ``names``: method → display name (the profile's
    :func:`~urbannav_cli.report.metrics.display_names`; default, the packaged defaults')."""
    u = data["uniform_wind"]
    wind = f"u = ({u[0]:g}, {u[1]:g}, {u[2]:g}) U∞" + (" (the inlet free stream, a tailwind)" if u == [1, 0, 0] else "")
    out = [("heading", "Does the wind matter? (flow-influence diagnostic)"),
           ("para", (f"The same {data['n_pairs']} test pairs (seed {data['seed']}) flown in the real test-split flow "
                     "and in three variants of it on the same grid and time axis: its time-mean field (the mean over "
                     "the split's snapshots, frozen: the difference from the real flow is the unsteadiness), a uniform "
                     f"wind {wind} and still air. A pair's outcome is success, crash, out of bounds or timeout; "
                     "brackets are binomial 95 % (Wilson) intervals, k/n the counts.")),
           ("para", "Straight line (full thrust towards the target, ignoring flow and buildings):"),
           ("table", straight_table(data))]
    if data["agents"]:
        if any(len(runs) > 1 for runs in variant_groups(data).values()):
            out += [("para", "Trained agents (deterministic), on the same pairs, per variant over its training seeds "
                             "(mean [worst seed, best seed]):"), ("table", agents_summary_table(data, names))]
        out += [("para", "Trained agents (deterministic), on the same pairs, per run:"), ("table", agents_table(data, names))]
    else:
        out.append(("para", "No trained agent was compared."))
    out += [("para", ("Change in flow velocity met over one env step Δt, |Δu| = |u(x_{k+1}, t_k + Δt) − u(x_k, t_k)|, "
                      "relative to V_max:")),
            ("list", velocity_lines(data, names))]
    if figure:
        out.append(("image", figure))
    return out


def add_section(parts: list[tuple], results: Path, out: Path,
                names: dict | None = None) -> tuple[list[tuple], dict | None, str | None]:
    """``parts`` with the influence section inserted before the constants table (appended when there is
    none), the diagnostic's data and its figure's file name; unchanged when ``results`` has no diagnostic."""
    data = read_influence(results)
    if data is None:
        return parts, None, None
    plot_influence(data, Path(out) / FIGURE, names)
    section = influence_parts(data, FIGURE, names)
    at = next((i for i, (kind, payload) in enumerate(parts)
               if kind == "heading" and str(payload).startswith("Env, reward")), len(parts))
    return parts[:at] + section + parts[at:], data, FIGURE
