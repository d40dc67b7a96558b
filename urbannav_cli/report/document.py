"""report.md and report.html from the computed metrics (one structure, two renderings)."""

from __future__ import annotations

import html
import math

from ..common.manifest import BENCHMARK_DIR
from ..common.vocabulary import PAPER_RANKING
from .metrics import PAPER
from .study import SINGLE_SEED, ci_text, verdict

AGENTS = PAPER_RANKING  # the paper's three agents (the variants named after their archs)
PAPER_ORDER = (*PAPER_RANKING, "zermelo")  # the paper's ranking by success rate


def fmt(stat: dict, digits: int = 1) -> str:
    """'mean ± sd' (sd omitted with one seed), '–' when undefined."""
    mean, sd = stat["mean"], stat["sd"]
    if not math.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f}" + (f" ± {sd:.{digits}f}" if math.isfinite(sd) else "")


def thrust_fraction(stat: dict, v_max: float) -> dict:
    """A thrust statistic (U_inf) as a fraction of V_max."""
    return {"mean": stat["mean"] / v_max, "sd": stat["sd"] / v_max}


def table1(evaluation: dict, v_max: float = 2.0) -> tuple[list[str], list[list[str]]]:
    """Header and rows of Table 1: our numbers beside the paper's, one row per method (``v_max``:
    env.speed_max, for the thrust column)."""
    header = ["Method", "Success % (paper)", "Success % (ours)", "Failure % (paper)¹", "Failure % (ours)¹",
              "Crash % (paper)¹", "Crash % (ours)", "Out of bounds %", "Timeout %", "Steps to target (successes)",
              "Energy (all ep.)",
              "Path length (all ep.)", "Eval. return, norm.²", "Thrust V/V_max", "Seeds"]
    rows = []
    for method, m in evaluation["methods"].items():
        a, paper = m["aggregate"], PAPER.get(method)
        failure = {"mean": 100.0 - a["success"]["mean"], "sd": a["success"]["sd"]}
        paper_crash = "–" if not paper or paper["crash"] is None else f"{paper['crash']:.1f}"
        rows.append([m["display"], f"{paper['success']:.1f}" if paper else "–", fmt(a["success"]),
                     f"{100.0 - paper['success']:.1f}" if paper else "–", fmt(failure), paper_crash, fmt(a["crash"]),
                     fmt(a["out_of_bounds"]),
                     fmt(a["timeout"]), fmt(a["steps_to_target"]), fmt(a["energy"], 2), fmt(a["path_length"], 2),
                     fmt(a["normalised_return"], 3), fmt(thrust_fraction(a["thrust"], v_max), 2),
                     str(a["success"]["n_seeds"])])
    return header, rows


def _success_text(summary: dict) -> str:
    """'45.0% [40.0, 50.0]': mean success over seeds and its 95 % interval."""
    return f"{summary['mean']:.1f}% {ci_text(summary)}"


def relation(a: dict, b: dict) -> str:
    """Where success summary ``a`` (:func:`urbannav_cli.report.study.rate_summary`) stands against
    ``b``: 'above', 'below' (the 95 % intervals do not overlap), else the 'not resolved' wording of
    :func:`urbannav_cli.report.study.verdict` (overlap, or an agent with one training seed)."""
    judged = verdict(a, b)
    return {"reproduced": "above", "not reproduced": "below"}.get(judged, judged)


def findings(evaluation: dict, rates: dict) -> list[str]:
    """Plain statements comparing our methods with each other and with the paper's ranking (no spin).
    Every ordering is judged from the 95 % success intervals of ``rates`` (the study statistics'
    ``rates``: method → {"success": rate summary}); overlapping intervals are 'not resolved'."""
    methods = evaluation["methods"]
    success = {m: rates[m]["success"] for m in methods if m in rates}
    display = {m: v["display"] for m, v in methods.items()}
    lines = []
    if "zermelo" in success:
        agents = [m for m in AGENTS if m in success]
        for m in agents:
            lines.append(f"{display[m]} ({_success_text(success[m])}) against open-loop Zermelo "
                         f"({_success_text(success['zermelo'])}): {relation(success[m], success['zermelo'])}.")
        if not agents:
            lines.append("No trained agent was evaluated, so the paper's main comparison cannot be made here.")
    mean = {m: v["mean"] for m, v in success.items()}
    if "zermelo" in mean and "zermelo-mpc" in mean:
        diff = mean["zermelo-mpc"] - mean["zermelo"]
        if mean["zermelo"] >= 100.0:
            lines.append("Open-loop Zermelo already succeeds on every pair, so this run cannot test the paper's "
                         "open-loop explanation.")
        else:
            lines.append(f"Re-planning every few steps on the current snapshot changes Zermelo's success by {diff:+.1f} "
                         f"points ({relation(success['zermelo-mpc'], success['zermelo'])} open loop); the Zermelo "
                         "decomposition table below separates how much of that is the optimiser, the planning "
                         "snapshot, unsteadiness and feedback.")
    if "straight" in success:
        others = [m for m in success if m != "straight"]
        judged = {m: relation(success[m], success["straight"]) for m in others}
        above = [display[m] for m in others if judged[m] == "above"]
        unresolved = [display[m] + (" (one training seed)" if judged[m] == SINGLE_SEED else "")
                      for m in others if judged[m] not in ("above", "below")]
        lines.append(f"The straight-line baseline succeeds in {_success_text(success['straight'])} of the pairs; "
                     "methods above it (intervals apart): " + ("; ".join(above) if above else "none")
                     + (f". Not resolved against it: {'; '.join(unresolved)}" if unresolved else "") + ".")
    ours = [m for m in PAPER_ORDER if m in success]
    if len(ours) >= 2:
        ranked = sorted(ours, key=lambda m: -mean[m])
        claims = [f"{display[a]} above {display[b]}: {verdict(success[a], success[b])}"
                  for a, b in zip(ours, ours[1:])]
        lines.append("By mean success the paper's methods order " + " > ".join(display[m] for m in ranked)
                     + (" (the paper's order)" if ranked == ours else
                        f"; the paper's order is {' > '.join(display[m] for m in ours)}")
                     + ". Judged from the 95% intervals, the paper's claims read: " + "; ".join(claims) + ".")
    direct = {m: methods[m]["aggregate"]["path_length"]["mean"] for m in AGENTS if m in methods}
    if len(direct) >= 2:
        thrust = {m: methods[m]["aggregate"]["thrust"]["mean"] for m in direct}
        shortest = min(direct, key=direct.get)
        lines.append(f"Shortest mean path among the agents: {display[shortest]} ({direct[shortest]:.2f} h over all "
                     "episodes, failures included); read it against thrust: "
                     + ", ".join(f"{display[m]} {direct[m]:.2f} h at mean thrust {thrust[m]:.2f} U_inf"
                                 for m in direct)
                     + ". A path is short for a slow, cautious agent as well as for a direct one.")
    return lines


def constants_rows(cfg: dict) -> list[list[str]]:
    rows = []
    for section in ("env", "reward", "zermelo"):
        for key, value in cfg.get(section, {}).items():
            rows.append([f"{section}.{key}", str(value)])
    return rows


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def html_table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def sections(cfg: dict, evaluation: dict, rates: dict, times: dict, figures: dict, window: int,
             rss: dict | None = None, speed: dict | None = None) -> list[tuple]:
    """[(kind, payload)]: kind in title/heading/para/list/table/image; ``rates``: the study statistics'
    per-method rate summaries (:func:`findings`)."""
    n_pairs = cfg["evaluate"]["n_pairs"]
    out = [("title", f"urbannav report — profile {cfg['profile']}"),
           ("para", f"All methods ran on the same {n_pairs} start–goal pairs (seed {cfg['evaluate']['seed']}, "
                    "test-split snapshots). Agents act deterministically (distribution mean). Rates are % of episodes; "
                    "steps to target are means over the successful episodes only; energy (∫‖u_g − u_flow‖dt) and "
                    "path length are means over ALL episodes, failures included, so a method whose failures end "
                    "early (e.g. the straight line's crashes) looks cheaper for that reason alone; thrust is the "
                    "mean commanded V over all steps of all episodes, over V_max. ² The evaluation return, "
                    "normalised: (R − min R_all)/(max R_all − min R_all) over every evaluated episode of every method "
                    f"(range {evaluation['return_range'][0]:.1f} … {evaluation['return_range'][1]:.1f}); it is not "
                    "the training return of the learning curves, which is normalised over the training episodes. "
                    "Mean ± s.d. over training seeds (s.d. omitted with one seed)."),
           ("heading", "Table 1: our results beside the paper's"),
           ("table", table1(evaluation, float(cfg["env"]["speed_max"]))),
           ("para", "¹ Failure is 100 − success. Crash is a hit of a building or the ground; out of bounds and "
                    "timeouts are listed separately. The paper's Zermelo row gives a crash rate equal to its failure "
                    "rate (38.7 = 100 − 61.3), so it counts every failure as a crash and has no crash-only figure "
                    "(–); its agents' crash rates (0.2, 0.4, 0.5 %) are crashes only, beside 2.2, 3.9 and 12.8 % of "
                    "failures that are not."),
           ("heading", "What the numbers say"),
           ("list", findings(evaluation, rates))]
    if "learning_curves" in figures:
        out += [("heading", "Learning curves (paper Figure 1)"),
                ("para", f"{window}-episode moving averages, from the first full window on, of the training return "
                         "(min–max normalised over every training episode of every run: a different range from "
                         "Table 1's evaluation return), success and crash rates against env steps: PPO+LSTM blue, "
                         "PPO+GTrXL orange, flow-aware PPO+GTrXL green; line the mean over seeds, band min–max."),
                ("image", figures["learning_curves"])]
    traj = {k: v for k, v in figures.items() if k.startswith("trajectories_")}
    if traj:
        out.append(("heading", "Trajectories"))
        for key, name in traj.items():
            method = key[len("trajectories_"):]
            out += [("para", evaluation["methods"].get(method, {}).get("display", method)), ("image", name)]
    if times:
        rss = rss or {}
        rows = [[stage, f"{s:.1f}", f"{rss[stage]:.0f}" if stage in rss else "–"] for stage, s in times.items()]
        rows.append(["total of the listed jobs", f"{sum(times.values()):.1f}",
                     f"{max(rss.values()):.0f} (largest)" if rss else "–"])
        trained = (f" The training-speed table below has the wall time of every finished training run ({len(speed)})."
                   if speed else "")
        out += [("heading", "Wall time and peak memory per stage (Snakemake benchmarks, from a single run)"),
                ("para", "One run of each stage on this machine, not an average over repeats; other work on the machine "
                         "at the time changes them. Peak RSS is Snakemake's max_rss of the job, summed over its "
                         "processes (every rank of an MPI convert). Snakemake's benchmark files are not committed "
                         f"({BENCHMARK_DIR.format(profile=cfg['profile'])}), so the table lists only the jobs that "
                         "ran in this checkout, and its total is theirs, not the whole profile's: a profile run over "
                         f"several sittings or machines lists only the last ones' jobs.{trained}"),
                ("table", (["stage", "seconds", "peak RSS (MB)"], rows))]
    if speed:
        rows = [[run, f"{v['steps']:,}", f"{v['wall_s']:.1f}", f"{v['first_iteration_s']:.1f}", f"{v['sps_overall']:.0f}",
                 "–" if v["sps_after_first_iteration"] is None else f"{v['sps_after_first_iteration']:.0f}",
                 "dense split" if v["pool_hit_rate"] is None else f"{v['pool_hit_rate']:.4f}"] for run, v in speed.items()]
        out += [("heading", "Training speed (from each run's progress.csv)"),
                ("para", "Env steps per second with the env included; overall counts the whole run, the first "
                         "iteration's cold start (an empty block pool, a cold page cache) included. The hit rate is "
                         "the block pool's mean over the iterations (the fraction of block lookups already "
                         "resident); runs on the dense in-memory split have none. One run each, on whatever else "
                         "the machine was doing at the time."),
                ("table", (["run", "env steps", "wall s", "first iteration s", "SPS overall",
                            "SPS after the first iteration", "pool hit rate"], rows))]
    out += [("heading", "Env, reward and Zermelo constants used"), ("table", (["key", "value"], constants_rows(cfg)))]
    return out


def render_markdown(parts: list[tuple]) -> str:
    text = []
    for kind, payload in parts:
        if kind == "title":
            text.append(f"# {payload}")
        elif kind == "heading":
            text.append(f"## {payload}")
        elif kind == "para":
            text.append(payload)
        elif kind == "list":
            text.append("\n".join(f"- {line}" for line in payload))
        elif kind == "table":
            text.append(markdown_table(*payload))
        elif kind == "image":
            text.append(f"![{payload}]({payload})")
    return "\n\n".join(text) + "\n"


def render_html(parts: list[tuple]) -> str:
    body = []
    for kind, payload in parts:
        if kind == "title":
            body.append(f"<h1>{html.escape(payload)}</h1>")
        elif kind == "heading":
            body.append(f"<h2>{html.escape(payload)}</h2>")
        elif kind == "para":
            body.append(f"<p>{html.escape(payload)}</p>")
        elif kind == "list":
            body.append("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in payload) + "</ul>")
        elif kind == "table":
            body.append(html_table(*payload))
        elif kind == "image":
            body.append(f'<img src="{html.escape(payload)}" alt="{html.escape(payload)}" style="max-width:100%">')
    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}th{background:#eee}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>urbannav report</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n")
