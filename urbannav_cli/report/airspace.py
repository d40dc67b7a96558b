"""The report of a shared-airspace profile (``env.airspace.n_uavs`` > 1, docs/multi.md): the rates
against N with 95 % intervals over seeds, agents trained together against agents trained alone and
flown together (zero-shot), the baselines flown together, and a 3D picture of one airspace.

Tables read (``urbannav evaluate-airspace``, one row per UAV-episode, :data:`urbannav_cli.evaluate.airspace.TABLE_COLUMNS`):
``<results>/airspace/together/<variant>_s<seed>.csv`` (trained under the profile),
``<results>/airspace/alone/<variant>_s<seed>.csv`` (trained alone, ``--alone``) and
``<results>/airspace/<baseline>.csv`` (``zermelo``, ``zermelo-mpc``, ``straight``). Rates are in % of UAV-episodes;
an agent's interval is :func:`urbannav_cli.common.stats.mean_interval` over its seeds and the
UAV-episodes (as the regime study's), a baseline's (one run) Wilson's over the UAV-episodes.
Trained together against trained alone is the paired difference of success over the same
UAV-episodes (:func:`urbannav_cli.common.stats.paired_difference`). What the UAVs do near each other
is read from the tables' ``closest``, ``near_steps`` and ``thrust_near`` columns (:func:`near_rows`,
:func:`plot_closest`).
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from ..common.errors import fail
from ..common.stats import difference_verdict, mean_interval, normal_quantile, paired_difference, wilson_interval
from ..common.vocabulary import AIRSPACE_RATE_COLUMNS, OUTCOME_NAMES
from .figures import EXTRA_COLORS, _pyplot, variant_colors

GROUPS = ("together", "alone")  # trained under the profile; trained alone, flown zero-shot
GROUP_WORDS = {"together": "trained together", "alone": "trained alone, zero-shot"}
# the baselines' labels, in report order (the tables of urbannav_cli.evaluate.airspace.BASELINES)
BASELINE_WORDS = {"zermelo": "Zermelo, plans made alone", "zermelo-mpc": "Zermelo receding horizon, others as obstacles",
                  "straight": "straight line"}
RUN_NAME = re.compile(r"^(?P<method>.+)_s(?P<seed>\d+)$")
FIGURE = "airspace_trajectories.png"
CLOSEST_FIGURE = "airspace_closest.png"
NEAR_COLUMNS = ("closest", "near_steps", "thrust_near", "thrust")  # floats; older tables lack them
FIGURE_N = 4  # the picture's airspace size
UAV_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", *EXTRA_COLORS)


def read_table(path: Path) -> dict[str, np.ndarray]:
    """The columns of an airspace table: ``n_uavs``, the rate columns (0/1 ints), ``outcome`` (words)."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        fail(f"{path}: unreadable airspace table ({exc})")
    need = ("n_uavs", "outcome", *AIRSPACE_RATE_COLUMNS)
    if not rows or any(c not in rows[0] for c in need):
        fail(f"{path}: not an airspace table (expected the columns {', '.join(need)})")
    out = {c: np.array([int(r[c]) for r in rows]) for c in ("n_uavs", *AIRSPACE_RATE_COLUMNS)}
    out["outcome"] = np.array([r["outcome"] for r in rows])
    if all(c in rows[0] for c in NEAR_COLUMNS):
        try:
            out.update({c: np.array([float(r[c]) if r[c] != "" else np.nan for r in rows]) for c in NEAR_COLUMNS})
        except ValueError as exc:
            fail(f"{path}: a near-others column is not a number ({exc})")
    return out


def read_tables(results: Path) -> dict[tuple[str, str], dict[int, dict]]:
    """``{(group, method): {seed: table}}`` (a baseline: group ``baseline``, seed 0) under ``results/airspace``."""
    root = results / "airspace"
    found: dict[tuple[str, str], dict[int, dict]] = {}
    for group in GROUPS:
        for path in sorted((root / group).glob("*.csv")):
            match = RUN_NAME.match(path.stem)
            if match:
                found.setdefault((group, match["method"]), {})[int(match["seed"])] = read_table(path)
    for name in BASELINE_WORDS:
        if (root / f"{name}.csv").is_file():
            found[("baseline", name)] = {0: read_table(root / f"{name}.csv")}
    return found


def rate_interval(seeds: dict[int, dict], n_uavs: int, rate: str) -> dict | None:
    """The mean rate (%) at ``n_uavs`` with its 95 % interval (``mean``, ``low``, ``high``, ``n_seeds``,
    ``n_episodes``); None when no run flew that N. Runs over the same sets (equal episode counts)."""
    rows = [t[rate][t["n_uavs"] == n_uavs] for _, t in sorted(seeds.items())]
    rows = [r for r in rows if r.size]
    if not rows:
        return None
    if len({r.size for r in rows}) > 1:
        fail(f"rate {rate} at N = {n_uavs}: the runs flew sets of different sizes ({sorted({r.size for r in rows})})")
    return percent_interval(rows)


def percent_interval(rows: list[np.ndarray]) -> dict:
    """The mean % of 0/1 flags ``rows`` (one (P,) array per seed, the same P UAV-episodes) with its 95 %
    interval: :func:`mean_interval` over seeds and UAV-episodes, Wilson's for one run."""
    a = 100.0 * np.stack(rows).astype(np.float64)
    if len(rows) == 1:
        low, high = wilson_interval(int(rows[0].sum()), rows[0].size)
        return {"mean": float(a.mean()), "low": 100 * low, "high": 100 * high, "n_seeds": 1, "n_episodes": a.shape[1]}
    s = mean_interval(a)  # an interval of a mean %, shown within [0, 100], as the regime map does
    return {"mean": s["mean"], "low": max(s["low"], 0.0), "high": min(s["high"], 100.0), "n_seeds": len(rows),
            "n_episodes": a.shape[1]}


def airspace_metrics(tables: dict) -> dict:
    """``{"<group>/<method>": {"group", "method", "seeds", "rates": {rate: {N: interval}}}}`` and the N flown."""
    ns = sorted({int(n) for seeds in tables.values() for t in seeds.values() for n in np.unique(t["n_uavs"])})
    rows = {}
    for (group, method), seeds in tables.items():
        rates = {rate: {n: rate_interval(seeds, n, rate) for n in ns} for rate in AIRSPACE_RATE_COLUMNS}
        rows[f"{group}/{method}"] = {"group": group, "method": method, "seeds": sorted(seeds), "rates": rates}
    return {"n_uavs": ns, "rows": rows}


def _cell(stat: dict | None) -> str:
    return "–" if stat is None else f"{stat['mean']:.1f} [{stat['low']:.1f}, {stat['high']:.1f}]"


def row_label(row: dict, labels: dict) -> str:
    if row["group"] == "baseline":
        return BASELINE_WORDS[row["method"]]
    n = len(row["seeds"])
    return f"{labels.get(row['method'], row['method'])}, {GROUP_WORDS[row['group']]} ({n} seed{'' if n == 1 else 's'})"


def rate_table(metrics: dict, rate: str, labels: dict) -> tuple[list[str], list[list[str]]]:
    """Header and rows of one rate (%) against N: a row per method and training group."""
    header = ["Method", *(f"N = {n}" for n in metrics["n_uavs"])]
    rows = [[row_label(r, labels), *(_cell(r["rates"][rate][n]) for n in metrics["n_uavs"])]
            for r in metrics["rows"].values()]
    return header, rows


def breakdown_table(metrics: dict, n_uavs: int, labels: dict) -> tuple[list[str], list[list[str]]]:
    """Every rate (%) at one N: success, crash, out of bounds, timeout, conflict."""
    header = ["Method", *(c.replace("_", " ") + " %" for c in AIRSPACE_RATE_COLUMNS)]
    rows = [[row_label(r, labels), *(_cell(r["rates"][c].get(n_uavs)) for c in AIRSPACE_RATE_COLUMNS)]
            for r in metrics["rows"].values()]
    return header, rows


def together_minus_alone(tables: dict, n_values: list[int], labels: dict) -> tuple[list[str], list[list[str]], dict]:
    """Success of each variant trained together minus the same variant trained alone (zero-shot), in
    points at each N, over the same UAV-episodes: :func:`paired_difference` (seeds of either group,
    the UAV-episodes paired), its verdict (:func:`difference_verdict`: "A above B": together above).
    Header, rows and ``{variant: {N: difference}}``."""
    header = ["Variant", *(f"N = {n}" for n in n_values)]
    rows, out = [], {}
    for (group, method), together in tables.items():
        alone = tables.get(("alone", method))
        if group != "together" or alone is None:
            continue
        cells, out[method] = [], {}
        for n in n_values:
            a = [t["success"][t["n_uavs"] == n] for _, t in sorted(together.items())]
            b = [t["success"][t["n_uavs"] == n] for _, t in sorted(alone.items())]
            if not all(x.size for x in a + b) or len({x.size for x in a + b}) > 1 or a[0].size < 2:
                cells.append("–")
                continue
            d = paired_difference(100.0 * np.stack(a), 100.0 * np.stack(b))
            out[method][n] = {**d, "verdict": difference_verdict(d["low"], d["high"])}
            cells.append(f"{d['difference']:+.1f} [{d['low']:+.1f}, {d['high']:+.1f}]: {out[method][n]['verdict']}")
        rows.append([labels.get(method, method), *cells])
    return header, rows, out


def near_rows(tables: dict, n_uavs: int, labels: dict) -> tuple[list[str], list[list[str]], dict]:
    """What the UAVs of each row did near the others at N = ``n_uavs``: the % of UAV-episodes that came
    near another (``near_steps`` > 0: within ``NEAR_SEPARATIONS`` separations at a step's end; mean over
    seeds, :func:`mean_interval`), the % of those that ended in conflict and the median closest approach
    of all (h) (pooled over seeds; Wilson), and the mean commanded thrust near another minus the
    episode's mean thrust (U∞; the near UAV-episodes pooled, normal 95 % interval). Rows whose tables
    lack the near columns are left out. Header, rows, metrics."""
    from ..evaluate.runner import NEAR_SEPARATIONS

    header = ["Method", f"came within {NEAR_SEPARATIONS:g} s %", "of those, conflict %", "closest approach, median (h)",
              "thrust near − episode mean (U∞)"]
    rows, out = [], {}
    z = normal_quantile(0.95)
    for (group, method), seeds in tables.items():
        flown = [t for _, t in sorted(seeds.items()) if "closest" in t and (t["n_uavs"] == n_uavs).any()]
        if not flown:
            continue
        at = [{c: t[c][t["n_uavs"] == n_uavs] for c in (*NEAR_COLUMNS, "conflict")} for t in flown]
        if len({len(x["closest"]) for x in at}) > 1:
            fail(f"near-others at N = {n_uavs}: the runs of {group}/{method} flew sets of different sizes")
        near = np.stack([x["near_steps"] > 0 for x in at])
        came = percent_interval(list(near))
        k, m = int(sum((x["conflict"][x["near_steps"] > 0] == 1).sum() for x in at)), int(near.sum())
        low, high = wilson_interval(k, m) if m else (np.nan, np.nan)
        closest = np.concatenate([x["closest"] for x in at])
        dthrust = np.concatenate([(x["thrust_near"] - x["thrust"])[x["near_steps"] > 0] for x in at])
        half = z * float(np.std(dthrust, ddof=1)) / np.sqrt(dthrust.size) if dthrust.size > 1 else np.nan
        key = f"{group}/{method}"
        out[key] = {"near": {k2: came[k2] for k2 in ("mean", "low", "high")},
                    "conflict_when_near": {"mean": 100.0 * k / m if m else np.nan, "low": 100 * low, "high": 100 * high,
                                           "n": m},
                    "closest_median": float(np.median(closest)),
                    "thrust_near_minus_mean": {"mean": float(dthrust.mean()) if dthrust.size else np.nan,
                                               "low": float(dthrust.mean() - half) if dthrust.size else np.nan,
                                               "high": float(dthrust.mean() + half) if dthrust.size else np.nan}}
        o = out[key]
        row = {"group": group, "method": method, "seeds": sorted(seeds)}
        rows.append([row_label(row, labels), _cell(o["near"]),
                     f"{o['conflict_when_near']['mean']:.1f} [{o['conflict_when_near']['low']:.1f}, "
                     f"{o['conflict_when_near']['high']:.1f}] of {m}" if m else "–",
                     f"{o['closest_median']:.2f}" if np.isfinite(o["closest_median"]) else "–",
                     "–" if not dthrust.size else f"{o['thrust_near_minus_mean']['mean']:+.3f} "
                     f"[{o['thrust_near_minus_mean']['low']:+.3f}, {o['thrust_near_minus_mean']['high']:+.3f}]"])
    return header, rows, out


def plot_closest(tables: dict, n_uavs: int, separation: float, out: Path, labels: dict) -> bool:
    """The empirical distribution of each UAV-episode's closest approach to another UAV at N =
    ``n_uavs`` (h, step ends), one curve per row (pooled over seeds; trained together solid, alone
    dashed, baselines dotted), with the separation and the "near" radius marked. False when no table
    has the near columns."""
    from ..evaluate.runner import NEAR_SEPARATIONS

    curves = []
    for (group, method), seeds in tables.items():
        values = [t["closest"][t["n_uavs"] == n_uavs] for _, t in sorted(seeds.items()) if "closest" in t]
        values = [v for v in values if v.size]
        if values:
            row = {"group": group, "method": method, "seeds": sorted(seeds)}
            curves.append((row_label(row, labels), group, method, np.sort(np.concatenate(values))))
    if not curves:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 5.0))
    style = {"together": "-", "alone": "--", "baseline": ":"}
    colors = variant_colors(dict.fromkeys(c[2] for c in curves))  # one colour per method, in both groups
    for label, group, method, x in curves:
        y = np.arange(1, x.size + 1) / x.size
        ax.step(x, 100 * y, where="post", ls=style[group], lw=1.8, color=colors[method], label=label)
    ax.axvline(separation, color="black", lw=1.2, label=f"separation s = {separation:g} h (conflict)")
    ax.axvline(NEAR_SEPARATIONS * separation, color="0.4", lw=1, ls="-.", label=f"{NEAR_SEPARATIONS:g} s (near)")
    ax.set_xlim(0, 5 * separation)
    ax.set_ylim(0, 100)
    ax.set_xlabel("closest approach to another UAV over the episode (h)")
    ax.set_ylabel("UAV-episodes that came at least this close (%)")
    ax.set_title(f"How close the UAVs came, airspaces of {n_uavs} UAVs, test split")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return True


def _trajectories(path: Path, n_uavs: int) -> dict | None:
    """The kept trajectories of the N = ``n_uavs`` set in ``path`` (None: none kept there)."""
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as f:
        if f"positions_n{n_uavs}" not in f.files:
            return None
        return {k: f[f"{k}_n{n_uavs}"] for k in ("positions", "conflict", "start", "target", "outcome")}


def figure_sources(results: Path, n_uavs: int = FIGURE_N) -> tuple[list[tuple[str, dict]], int]:
    """The picture's panels, (label, trajectories) each, and the airspace they show. Panels: the
    Zermelo plans made alone, and the first trained-together run (flow-aware first; else the first
    zero-shot run). The airspace is fixed by the baseline alone: the first kept airspace in which the
    Zermelo plans made alone end in a conflict (0 when none does or the baseline is absent), so that
    the learned agents are shown where plans that ignore each other fail."""
    root = results / "airspace"
    panels = []
    zermelo = _trajectories(root / "zermelo_trajectories.npz", n_uavs)
    if zermelo is not None:
        panels.append((BASELINE_WORDS["zermelo"], zermelo))
    for group in GROUPS:
        runs = sorted((root / group).glob("*_trajectories.npz"), key=lambda p: (not p.name.startswith("flow-"), p.name))
        found = [(p, _trajectories(p, n_uavs)) for p in runs]
        found = [(p, t) for p, t in found if t is not None]
        if found:
            path, data = found[0]
            panels.append((f"{path.name[:-len('_trajectories.npz')]}, {GROUP_WORDS[group]}", data))
            break
    airspace = 0
    if zermelo is not None:
        hit = zermelo["conflict"].reshape(-1, n_uavs, zermelo["conflict"].shape[1]).any(axis=(1, 2))
        airspace = int(np.argmax(hit)) if hit.any() else 0
    return panels, airspace


def _boxes(ax, domain: dict) -> None:
    """The buildings as grey boxes; plot axes (x, z, y): streamwise, spanwise, height."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    for b in np.asarray(domain["buildings"], float).reshape(-1, 3, 2):
        (x0, x1), (y0, y1), (z0, z1) = b
        corners = np.array([[x, z, y] for x in (x0, x1) for z in (z0, z1) for y in (y0, y1)])
        faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
        ax.add_collection3d(Poly3DCollection([corners[f] for f in faces], facecolor="0.6", edgecolor="0.35",
                                             alpha=0.35, linewidths=0.5))


def _airspace_panel(ax, data: dict, airspace: int, n_uavs: int, domain: dict, title: str) -> dict:
    """One 3D panel: the UAVs of ``airspace`` (rows a·N …) coloured by UAV, starts (circles), targets
    (stars), step ends in conflict (red crosses), the buildings. Axes in h: x streamwise, z spanwise,
    y height. Returns the legend handles, outcomes and conflict step ends."""
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    _boxes(ax, domain)
    rows = slice(airspace * n_uavs, (airspace + 1) * n_uavs)
    handles, outcomes, marked = [], [], 0
    for i, (pos, hit, start, target, outcome) in enumerate(zip(*(data[k][rows] for k in (
            "positions", "conflict", "start", "target", "outcome")))):
        color = UAV_COLORS[i % len(UAV_COLORS)]
        pts = np.isfinite(pos[:, 0])
        ax.plot(pos[pts, 0], pos[pts, 2], pos[pts, 1], color=color, lw=1.8)
        ax.scatter(*start[[0, 2, 1]], color=color, marker="o", s=30, depthshade=False)
        ax.scatter(*target[[0, 2, 1]], color=color, marker="*", s=120, edgecolor="k", depthshade=False)
        where = hit & pts
        if where.any():
            marked += int(where.sum())
            ax.scatter(pos[where, 0], pos[where, 2], pos[where, 1], color="red", marker="x", s=70, linewidths=2,
                       depthshade=False)
        word = OUTCOME_NAMES[int(outcome)]
        outcomes.append(word)
        handles.append(Line2D([], [], color=color, lw=1.8, label=f"UAV {i}: {word.replace('_', ' ')}"))
    ax.set_xlim(*domain["x"])
    ax.set_ylim(*domain["z"])
    ax.set_zlim(*domain["y"])
    ax.set_box_aspect([domain[k][1] - domain[k][0] for k in ("x", "z", "y")])
    ax.yaxis.set_major_locator(MaxNLocator(nbins=3))  # the narrow spanwise axis
    ax.set_xlabel("x / h (streamwise)", labelpad=8)
    ax.set_ylabel("z / h (spanwise)", labelpad=10)
    ax.set_zlabel("y / h (height)", labelpad=6)
    ax.view_init(elev=24, azim=-62)
    ax.set_title(title, fontsize=10)
    ax.legend(handles=handles, loc="upper left", fontsize=8, frameon=False)
    return {"outcomes": outcomes, "conflict_steps": marked}


def plot_airspace(panels: list[tuple[str, dict]], airspace: int, domain: dict, out: Path,
                  n_uavs: int = FIGURE_N) -> list[dict]:
    """3D trajectories of airspace ``airspace`` of the N = ``n_uavs`` set, one panel per (label,
    trajectories) of ``panels`` (:func:`figure_sources`), side by side, the same UAV-episodes in each.
    Returns each panel's facts (label, outcomes, conflict step ends)."""
    plt = _pyplot()
    from matplotlib.lines import Line2D

    fig = plt.figure(figsize=(7.5 * len(panels), 6.5))
    facts = []
    for k, (label, data) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1, projection="3d")
        facts.append({"label": label, **_airspace_panel(ax, data, airspace, n_uavs, domain, label)})
    common = [Line2D([], [], color="k", marker="o", ls="", label="start"),
              Line2D([], [], color="k", marker="*", ms=11, ls="", label="target"),
              Line2D([], [], color="red", marker="x", ms=9, mew=2, ls="", label="conflict (step end)"),
              Line2D([], [], color="0.6", lw=6, alpha=0.5, label="buildings")]
    fig.legend(handles=common, loc="lower center", ncol=4, fontsize=9, frameon=False)
    fig.suptitle(f"Airspace {airspace} of the N = {n_uavs} set (test split): the same {n_uavs} UAV-episodes "
                 "in each panel")
    fig.subplots_adjust(left=0.0, right=1.0, top=0.88, bottom=0.06, wspace=0.02)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return facts


def airspace_parts(cfg: dict, results: Path, out: Path, labels: dict) -> tuple[list[tuple], dict]:
    """The report section (document parts) and its metrics; the picture is written into ``out``."""
    tables = read_tables(results)
    if not tables:
        return [], {}
    metrics = airspace_metrics(tables)
    air = cfg["env"]["airspace"]
    parts: list[tuple] = [
        ("heading", "Several UAVs in one airspace"),
        ("para", f"Each N of {metrics['n_uavs']} flies the same fixed set of "
                 f"{cfg['evaluate']['airspace']['n_airspaces']} airspaces of N UAVs on the test split "
                 f"(evaluate.airspace, seed {cfg['evaluate']['seed']}); separation {air['separation']:g} h, a "
                 f"conflict {'ends both episodes' if air['on_conflict'] == 'end' else 'costs a penalty each step'}. "
                 "Rates in % of UAV-episodes: mean over training seeds with the 95 % interval over seeds and "
                 "UAV-episodes (`common.stats.mean_interval`; Wilson over the UAV-episodes for a one-run "
                 "baseline). Trained together: under this profile; trained alone: one UAV an airspace, flown "
                 "with the others zero-shot (they see them in their rays only); Zermelo: plans made for each UAV "
                 "alone, flown together, replayed or (receding horizon) re-planned every "
                 f"{cfg['zermelo']['replan_every']} steps in the current snapshot around cubes of half-width "
                 f"{air['separation']:g} h at the others' present positions. – : not flown at that N (an agent "
                 "observing k neighbours needs N ≥ k + 1)."),
    ]
    for rate, title in (("success", "Success % against N"), ("conflict", "Conflict % against N"),
                        ("crash", "Building crash % against N")):
        parts += [("para", f"**{title}**"), ("table", rate_table(metrics, rate, labels))]
    for n in metrics["n_uavs"]:
        if n == FIGURE_N or n == max(metrics["n_uavs"]):
            parts += [("para", f"**Every outcome at N = {n}**"), ("table", breakdown_table(metrics, n, labels))]
    header, rows, metrics["together_minus_alone"] = together_minus_alone(tables, metrics["n_uavs"], labels)
    if rows:
        parts += [("para", "**Trained together minus trained alone (zero-shot)**: success, points, paired 95 % "
                           "interval over the seeds of both and the same UAV-episodes; \"A above B\": together above."),
                  ("table", (header, rows))]
    sep = float(air["separation"])
    metrics["near"] = {}
    for n in sorted({FIGURE_N, max(metrics["n_uavs"])}):
        header, rows, metrics["near"][n] = near_rows(tables, n, labels)
        if rows:
            parts += [("para", f"**Near each other, N = {n}**: UAV-episodes that came within two separations of "
                               "another at a step's end (mean over seeds, 95 % interval), the share of those that "
                               "ended in conflict (pooled over seeds, Wilson), the median closest approach, and the "
                               "commanded thrust while near minus the episode's mean (pooled, normal 95 % interval)."),
                      ("table", (header, rows))]
    n_max = max(metrics["n_uavs"])
    if plot_closest(tables, n_max, sep, out / CLOSEST_FIGURE, labels):
        metrics["closest_figure"] = {"file": CLOSEST_FIGURE, "n_uavs": n_max}
        parts += [("para", f"Closest approaches at N = {n_max}, at step ends: the curve at the separation is near "
                           "the conflict rate, not equal to it (a conflict is read over the whole step, so its step "
                           "ends may lie farther apart; a UAV that reaches its target, crashes or leaves the domain "
                           "in the step it comes within s of another keeps that outcome)."),
                  ("image", CLOSEST_FIGURE)]
    panels, airspace = figure_sources(results)
    if panels:
        facts = plot_airspace(panels, airspace, cfg["domain"], out / FIGURE)
        metrics["figure"] = {"file": FIGURE, "airspace": airspace, "panels": facts}
        told = "; ".join(f"{f['label']}: {', '.join(f['outcomes'])}, {f['conflict_steps']} step ends in conflict"
                         for f in facts)
        parts += [("para", f"Airspace {airspace} of the N = {FIGURE_N} set, chosen by the baseline alone (the first "
                           "kept airspace where the Zermelo plans made alone end in a conflict): " + told + "."),
                  ("image", FIGURE)]
    return parts, metrics


def shared_airspace(cfg: dict) -> bool:
    """Whether ``cfg`` is a shared-airspace profile (``env.airspace.n_uavs`` > 1): its report is this one."""
    return int(cfg["env"]["airspace"]["n_uavs"]) > 1


def build_airspace_report(cfg: dict, results: Path, out: Path) -> dict:
    """report.md, report.html, metrics.json, learning_curves.png (the runs trained together) and
    :data:`FIGURE` of a shared-airspace profile, written into ``out``; returns the metrics."""
    import json

    from . import document, figures
    from .metrics import display_names, learning_curves, learning_logs

    labels = display_names(cfg)
    window = int(cfg["report"]["moving_average"])
    air = cfg["env"]["airspace"]
    parts: list[tuple] = [("title", f"urbannav report: {cfg.get('profile')}"),
                          ("para", f"Profile `{cfg.get('profile')}`: training airspaces of {air['n_uavs']} UAVs, "
                                   f"{air['neighbours']} neighbours observed, V_max {cfg['env']['speed_max']:g} U∞, "
                                   f"dataset `{cfg['paths']['data']}` (docs/multi.md).")]
    made = []
    curves = learning_curves(learning_logs(results), window)
    if curves:
        figures.plot_learning_curves(curves, out / "learning_curves.png", window, labels)
        made.append("learning_curves.png")
        parts += [("heading", "Learning curves (trained together)"),
                  ("para", f"{window}-episode moving averages over the UAV-episodes of training, mean over seeds "
                           "with the min–max band."), ("image", "learning_curves.png")]
    section, metrics = airspace_parts(cfg, results, out, labels)
    if not section:
        fail(f"{results / 'airspace'}: no airspace tables (urbannav evaluate-airspace) to report")
    parts += section
    made += [f for key, f in (("figure", FIGURE), ("closest_figure", CLOSEST_FIGURE)) if key in metrics]
    (out / "report.md").write_text(document.render_markdown(parts))
    (out / "report.html").write_text(document.render_html(parts))
    result = {"profile": cfg.get("profile"), "airspace": metrics, "figures": made, "methods": list(metrics["rows"]),
              "constants": {s: cfg.get(s) for s in ("env", "reward", "evaluate")}}
    (out / "metrics.json").write_text(json.dumps(result, indent=2, sort_keys=True, default=float) + "\n")
    return result
