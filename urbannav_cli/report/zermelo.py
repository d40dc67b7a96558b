"""The report's Zermelo section: convergence of the plans and the open-loop decomposition (issue 12).

Reads ``RESULTS/zermelo_plans*/plans.npz`` (one directory per planning model, see
:mod:`urbannav_cli.zermelo.plans`) and the Zermelo rows of the evaluation metrics. Self-contained:
:func:`zermelo_metrics` returns the numbers (for metrics.json), :func:`zermelo_parts` the report parts.

Decomposition rows, all on the same evaluation pairs:

1. open loop, replayed in its frozen planning snapshot (the planner's own model: trilinear, the
   planner's RK4 substeps; from ``model_outcome`` of the plans) — the optimiser alone;
2. the paper's protocol: planned in one random frozen snapshot, replayed in the time-varying env;
3. planned in the start snapshot, replayed in the time-varying env;
4. receding horizon in the current snapshot;
5. clairvoyant: planned once in the true time-varying flow, replayed open loop in the env.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..common.vocabulary import ENDED_OUTCOMES, RATE_COLUMNS
from ..zermelo.plans import read_plans
from .metrics import read_csv

PLAN_DIRS = {"frozen-random": "zermelo_plans", "frozen-start": "zermelo_plans_start",
             "clairvoyant": "zermelo_plans_clairvoyant"}
MODEL_TEXT = {"frozen-random": "one random frozen snapshot (paper)", "frozen-start": "the start snapshot (frozen)",
              "clairvoyant": "the time-varying flow (clairvoyant)"}
ROWS = (
    ("1", "own model", "frozen random snapshot", "that same frozen snapshot (planner's model)", "open loop"),
    ("2", "zermelo", "frozen random snapshot (paper)", "time-varying flow (env)", "open loop"),
    ("3", "zermelo-start", "frozen start snapshot", "time-varying flow (env)", "open loop"),
    ("4", "zermelo-mpc", "current snapshot, every replan_every steps", "time-varying flow (env)", "receding horizon"),
    ("5", "zermelo-clairvoyant", "time-varying flow (clairvoyant)", "time-varying flow (env)", "open loop"),
)


def plan_statistics(results: Path) -> dict:
    """Per planning model present under ``results``: plans, % converged, % feasible in own model, % both,
    mean SLSQP iterations, median seconds per solve, and the own-model outcome rates."""
    out = {}
    for model, name in PLAN_DIRS.items():
        if not (Path(results) / name / "plans.npz").is_file():
            continue
        arrays, _ = read_plans(Path(results) / name)
        conv, feas = arrays["converged"].astype(bool), arrays["feasible"].astype(bool)
        codes = arrays["model_outcome"]
        out[model] = {
            "plans": len(conv), "converged": 100.0 * float(conv.mean()), "feasible": 100.0 * float(feas.mean()),
            "converged_and_feasible": 100.0 * float((conv & feas).mean()),
            "mean_iterations": float(arrays["iterations"].mean()),
            "median_seconds": float(np.median(arrays["seconds"])),
            "own_model": {o.word: 100.0 * float(np.mean(codes == int(o))) for o in ENDED_OUTCOMES},
        }
    return out


def solved_elsewhere(results: Path, evaluation: dict) -> dict:
    """The paper-protocol plans infeasible in their own model, and which evaluated methods reach the
    target on those pairs in the env: {"infeasible": [pair ids], "solved_by": {method: [pair ids]},
    "solved_by_none": [pair ids]}; {} without those plans. A success in the env shows that a path
    exists in the time-varying flow, not necessarily in the frozen planning snapshot."""
    if not (Path(results) / PLAN_DIRS["frozen-random"] / "plans.npz").is_file():
        return {}
    arrays, _ = read_plans(Path(results) / PLAN_DIRS["frozen-random"])
    bad = [int(p) for p in arrays["pair_id"][~arrays["feasible"].astype(bool)]]
    solved_by, anyone = {}, set()
    for method, info in evaluation["methods"].items():
        hit = set()
        for path in info["tables"].values():
            table = read_csv(Path(path), ("pair_id", "success"))
            ok = {int(p) for p, s in zip(table["pair_id"], table["success"]) if s}
            hit |= ok & set(bad)
        solved_by[method] = sorted(hit)
        anyone |= hit
    return {"infeasible": bad, "solved_by": solved_by, "solved_by_none": sorted(set(bad) - anyone)}


# The open-loop methods and the plans they replay (zermelo-mpc re-plans, so it has no single T_f)
OPEN_LOOP_PLANS = {"zermelo": "frozen-random", "zermelo-start": "frozen-start", "zermelo-clairvoyant": "clairvoyant"}
REPLAY_PROTOCOLS = {
    "hold": "after T_f the UAV holds the plan's final thrust with no turn and flies on until the episode ends "
            "(env.max_steps); the default, and the reading of the paper taken here: its Zermelo success and crash "
            "rates add up to 100 %, so no flight there ended short of the target without crashing",
    "stop": "the flight ends at the planned end time T_f: a flight that has not reached the target by then is a "
            "timeout",
}


def replay_protocols(cfg: dict, results: Path, evaluation: dict) -> dict:
    """Per open-loop Zermelo method, its outcome rates (%) under both replay protocols (:data:`REPLAY_PROTOCOLS`).

    Exact, from the evaluated (hold) table and the plans: the two protocols fly the same steps up to
    ceil(T_f / dt) (:meth:`ZermeloProblem.planned_steps`), so an episode that ended within them has
    the same outcome under both, and one that ended later is a timeout under "stop". Also the number
    of successes that arrived after T_f. {} without the tables or plans."""
    from ..zermelo.planner import ZermeloProblem  # numba kernels: imported only when a report needs them

    problem, out = ZermeloProblem.from_config(cfg), {}
    for method, model in OPEN_LOOP_PLANS.items():
        info = evaluation["methods"].get(method)
        plans_dir = Path(results) / PLAN_DIRS[model]
        if info is None or not (plans_dir / "plans.npz").is_file():
            continue
        arrays, _ = read_plans(plans_dir)
        planned = {int(p): problem.planned_steps(x) for p, x in zip(arrays["pair_id"], arrays["params"])}
        table = read_csv(Path(next(iter(info["tables"].values()))), ("pair_id", "outcome", "steps"))
        late = np.array([int(s) > planned[int(p)] for p, s in zip(table["pair_id"], table["steps"])])
        hold = np.asarray(table["outcome"]).astype(str)
        stop = np.where(late, "timeout", hold)
        out[method] = {"hold": {o: 100.0 * float(np.mean(hold == o)) for o in RATE_COLUMNS},
                       "stop": {o: 100.0 * float(np.mean(stop == o)) for o in RATE_COLUMNS},
                       "successes_after_t_final": int(np.sum(late & (hold == "success"))),
                       "successes": int(np.sum(hold == "success")), "episodes": int(hold.size),
                       "median_planned_steps": float(np.median(list(planned.values())))}
    return out


def zermelo_metrics(results: Path, evaluation: dict, cfg: dict | None = None) -> dict:
    """{"plans": plan_statistics, "decomposition": [row dicts], "infeasible": solved_elsewhere,
    "replay": replay_protocols (with ``cfg``)} (rates in %); empty when no plans."""
    plans = plan_statistics(results)
    if not plans:
        return {}
    methods = evaluation["methods"]
    rows = []
    for number, source, planned, replayed, loop in ROWS:
        if source == "own model":
            rates = plans.get("frozen-random", {}).get("own_model")
        elif source in methods:
            a = methods[source]["aggregate"]
            rates = {o: a[o]["mean"] for o in RATE_COLUMNS}
        else:
            rates = None
        if rates is not None:
            rows.append({"row": number, "method": source, "planned_in": planned, "replayed_in": replayed,
                         "loop": loop, **rates})
    out = {"plans": plans, "decomposition": rows, "infeasible": solved_elsewhere(results, evaluation)}
    if cfg is not None:
        out["replay"] = replay_protocols(cfg, results, evaluation)
    return out


def statements(metrics: dict) -> list[str]:
    """Sentences that only restate differences read off the two tables."""
    lines = []
    plans = metrics["plans"]
    if "frozen-random" in plans:
        p = plans["frozen-random"]
        lines.append(f"Of the {p['plans']} paper-protocol plans, {p['converged']:.1f}% converged (SLSQP), "
                     f"{p['feasible']:.1f}% are feasible in their own model and {p['converged_and_feasible']:.1f}% are both.")
    bad = metrics.get("infeasible") or {}
    if bad.get("infeasible"):
        n_bad, none = len(bad["infeasible"]), len(bad["solved_by_none"])
        by = ", ".join(f"{m} {len(v)}" for m, v in bad["solved_by"].items() if v) or "none"
        lines.append(f"{n_bad} paper-protocol plans are infeasible in their own model; on {n_bad - none} of these "
                     f"pairs some evaluated method reaches the target in the env (a path exists in the time-varying "
                     f"flow; pairs per method: {by}), on {none} none does.")
    rows = {r["row"]: r for r in metrics["decomposition"]}
    pairs = [("1", "2", "replaying in the time-varying flow instead of the planning snapshot"),
             ("2", "3", "planning in the start snapshot instead of a random one"),
             ("3", "4", "re-planning in the current snapshot (feedback) instead of open loop from the start snapshot"),
             ("3", "5", "planning in the true time-varying flow instead of the start snapshot"),
             ("5", "4", "receding horizon instead of the clairvoyant open-loop plan")]
    for a, b, what in pairs:
        if a in rows and b in rows:
            d = rows[b]["success"] - rows[a]["success"]
            lines.append(f"Row {a} → row {b} ({what}): success {rows[a]['success']:.1f}% → {rows[b]['success']:.1f}% "
                         f"({d:+.1f} points).")
    if "1" in rows:
        lines.append("Row 1 is measured in the planner's own model (trilinear, the planner's RK4 substeps), rows 2–5 "
                     "in the env (Catmull-Rom in space and time, the env's substeps), so rows 1 and 2 also differ by "
                     "that model mismatch.")
    return lines


def zermelo_parts(metrics: dict) -> list[tuple]:
    """Report parts (kind, payload) of the Zermelo section; [] when there are no plans."""
    if not metrics:
        return []
    plan_rows = [[MODEL_TEXT[m], str(p["plans"]), f"{p['converged']:.1f}", f"{p['feasible']:.1f}",
                  f"{p['converged_and_feasible']:.1f}", f"{p['mean_iterations']:.1f}", f"{p['median_seconds']:.3f}"]
                 for m, p in metrics["plans"].items()]
    dec_rows = [[r["row"], r["planned_in"], r["replayed_in"], r["loop"]] + [f"{r[o]:.1f}" for o in RATE_COLUMNS]
                for r in metrics["decomposition"]]
    return [
        ("heading", "Zermelo: convergence of the plans"),
        ("para", "Converged: SLSQP met its convergence test (zermelo.ftol, |ΔJ| in units of J; it minimises "
                 "J / max(1, J(x0)) on exact gradients) at the kept solution; a \"success\" with no evaluation "
                 "past the start is not counted. Feasible: replayed open loop in its own planning model, the plan "
                 "reaches the target without hitting a building, the ground or the domain boundary. The best "
                 "zermelo.starts cold starts are optimised, and the further ones (up to zermelo.fallback_starts) "
                 "only while none ends feasible. Seconds are per solve (all starts), on the machine that ran "
                 "`urbannav zermelo`."),
        ("table", (["planned in", "plans", "converged %", "feasible %", "both %", "mean iterations",
                    "median s/plan"], plan_rows)),
        ("heading", "Zermelo: what open-loop execution costs (same pairs in every row)"),
        ("table", (["row", "planned in", "replayed in", "loop", "success %", "crash %", "out of bounds %",
                    "timeout %"], dec_rows)),
        ("list", statements(metrics)),
        *replay_parts(metrics.get("replay") or {}),
    ]


def replay_parts(replay: dict) -> list[tuple]:
    """The report parts comparing the two replay protocols of the open-loop plans; [] without them."""
    if not replay:
        return []
    rows = [[method, f"{r['median_planned_steps']:.0f}", f"{r['hold']['success']:.1f}", f"{r['stop']['success']:.1f}",
             f"{r['successes_after_t_final']} of {r['successes']}", f"{r['hold']['crash']:.1f}",
             f"{r['stop']['crash']:.1f}", f"{r['stop']['timeout']:.1f}"] for method, r in replay.items()]
    return [
        ("heading", "Zermelo: the replay after the planned end time T_f"),
        ("list", [f"**{name}**: {text}." for name, text in REPLAY_PROTOCOLS.items()]),
        ("table", (["method", "median planned steps", "success % (hold)", "success % (stop)",
                    "successes after T_f", "crash % (hold)", "crash % (stop)", "timeout % (stop)"], rows)),
    ]


def insert_after_findings(parts: list[tuple], extra: list[tuple]) -> list[tuple]:
    """``parts`` with ``extra`` placed right after the "What the numbers say" list (else at the end)."""
    for i, (kind, payload) in enumerate(parts):
        if kind == "heading" and payload == "What the numbers say" and i + 1 < len(parts):
            return parts[:i + 2] + extra + parts[i + 2:]
    return parts + extra
