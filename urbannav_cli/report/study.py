"""The study's statistics (issue 13): intervals over seeds, paired tests, ranking with ties, the
paper's ordering phrased from the intervals, the success split by a blocked straight segment, and the
zero-shot conditions. Functions take the per-episode tables of :func:`metrics.read_eval_tables`
(``{method: {seed: columns}}``; a baseline has one table under seed ``None``) and return plain dicts;
:func:`study_parts` turns them into report sections.

Intervals: a method with several seeds gets the 95 % interval of :func:`urbannav_cli.common.stats.mean_interval`
over seeds and pairs (the spread between its training runs plus the sampling of the pairs,
Welch–Satterthwaite t; the model of every paired difference here, its coverage checked by simulation
in tests/test_stats.py), clipped to [0, 100]; beside it the interquartile mean over seeds with its
stratified-bootstrap interval (rliable style, 2000 replicates, bootstrap seed 0). A deterministic
baseline (one run) gets the Wilson 95 % interval over its episodes. Rates are % of the evaluation
episodes.
"""

from __future__ import annotations

import math

import numpy as np

from ..common.config import deep_merge
from ..common.stats import (difference_verdict, holm, iqm, mcnemar, mean_interval, paired_difference, rank_with_ties,
                            stratified_bootstrap_ci, wilson_interval)
from ..common.variants import resolve_variant, variant_names
from ..common.vocabulary import FAILURE_COLUMNS, MEMORY_ARCHS
from .metrics import PAPER

# the paper's ordering by success rate, as claims "a beats b" (Tonti & Vinuesa 2025, Table 1)
PAPER_CLAIMS = (("flow-gtrxl", "gtrxl"), ("gtrxl", "lstm"), ("lstm", "zermelo"), ("flow-gtrxl", "zermelo"))


def paper_difference(a: str, b: str) -> float | None:
    """The paper's success of ``a`` − ``b`` in points (its Table 1), where it gives both."""
    return PAPER[a]["success"] - PAPER[b]["success"] if a in PAPER and b in PAPER else None
ALPHA = 0.05  # McNemar significance level per seed


SEEDS_AND_PAIRS = "t over seeds and pairs (common.stats.mean_interval)"


def rate_summary(tables: dict, column: str) -> dict:
    """Rate (%) of ``column`` (a 0/1 column) of one method over its seeds: mean, s.d., 95 % interval,
    IQM (with its bootstrap interval), the worst seed (lowest success / highest crash)."""
    seeds = sorted(tables, key=lambda s: -1 if s is None else s)
    rates = np.array([100.0 * float(np.mean(tables[s][column])) for s in seeds])
    out = {"mean": float(rates.mean()), "sd": float(rates.std(ddof=1)) if len(rates) > 1 else math.nan,
           "n_seeds": len(rates), "per_seed": {str(s): float(r) for s, r in zip(seeds, rates)}}
    if len(rates) > 1:
        n_pairs = min(len(tables[s][column]) for s in seeds)
        m = mean_interval(np.array([np.asarray(tables[s][column][:n_pairs], float) for s in seeds]))
        iqm_point, iqm_lo, iqm_hi = stratified_bootstrap_ci(rates, statistic=iqm)
        out.update(ci95=[max(0.0, 100.0 * m["low"]), min(100.0, 100.0 * m["high"])], interval=SEEDS_AND_PAIRS,
                   iqm=iqm_point, iqm_ci95=[iqm_lo, iqm_hi])
    else:
        values = np.asarray(tables[seeds[0]][column])
        lo, hi = wilson_interval(int(values.sum()), int(values.size))
        out.update(ci95=[100.0 * lo, 100.0 * hi], interval="Wilson over episodes", iqm=float(rates[0]),
                   iqm_ci95=[100.0 * lo, 100.0 * hi])
    worst = int(np.argmin(rates) if column == "success" else np.argmax(rates))
    out["worst"] = {"seed": seeds[worst], "value": float(rates[worst])}
    return out


SEED_TOLERANCE = 5.0  # points: the target, every training seed within this of its method's median success


def seed_robustness(tables: dict, v_max: float) -> dict:
    """Per method with two or more training seeds: the median success over its seeds (%), the largest
    distance of a seed from it (points), and for every seed farther than :data:`SEED_TOLERANCE` what its
    episodes ended in (crash, out of bounds, timeout, % of episodes) and its thrust (V/V_max, the mean
    over all its steps): a stalled policy times out at low thrust, a reckless one crashes."""
    out = {}
    for method, by_seed in tables.items():
        seeds = sorted(s for s in by_seed if s is not None)
        if len(seeds) < 2:
            continue
        success = {s: 100.0 * float(np.mean(by_seed[s]["success"])) for s in seeds}
        median = float(np.median(list(success.values())))
        off, thrust_within = [], []
        for seed in seeds:
            t = by_seed[seed]
            steps = np.maximum(np.asarray(t["steps"], float), 1.0)
            thrust = (float(np.sum(np.asarray(t["thrust"], float) * steps) / np.sum(steps)) / v_max
                      if "thrust" in t else math.nan)
            if abs(success[seed] - median) > SEED_TOLERANCE:
                off.append({"seed": seed, "success": success[seed], "thrust": thrust,
                            **{c: 100.0 * float(np.mean(t[c])) for c in FAILURE_COLUMNS}})
            else:
                thrust_within.append(thrust)
        out[method] = {"n_seeds": len(seeds), "median": median, "off": off,
                       "largest_distance": max(abs(v - median) for v in success.values()),
                       "thrust_within": float(np.mean(thrust_within))}  # never empty: the median seed is within
    return out


def _robustness_parts(robust: dict, display: dict) -> list[tuple]:
    """The "Robustness to the training seed" section (:func:`seed_robustness`)."""
    n_seeds = sum(r["n_seeds"] for r in robust.values())
    n_off = sum(len(r["off"]) for r in robust.values())
    met = [m for m, r in robust.items() if not r["off"]]
    rows = []
    for m, r in robust.items():
        seeds = "; ".join(f"s{o['seed']}: {o['success']:.1f} ({o['success'] - r['median']:+.1f}), crash "
                          f"{o['crash']:.1f}, out of bounds {o['out_of_bounds']:.1f}, timeout {o['timeout']:.1f}, "
                          f"thrust {o['thrust']:.2f}" for o in r["off"]) or "none"
        rows.append([display[m], str(r["n_seeds"]), f"{r['median']:.1f}", f"{r['largest_distance']:.1f}", seeds])
    causes = []
    for m, r in robust.items():
        for o in r["off"]:
            failures = o["crash"] + o["out_of_bounds"] + o["timeout"]
            kind = ("mostly timeouts: the policy stalls short of the target" if o["timeout"] > failures / 2
                    else "mostly crashes and exits: the policy flies but misses")
            causes.append(f"{display[m]}, seed {o['seed']}: {kind} (mean thrust {o['thrust']:.2f} V_max, against "
                          f"{r['thrust_within']:.2f} for its seeds within {SEED_TOLERANCE:g} points).")
    summary = (f"Target: every training seed within {SEED_TOLERANCE:g} points of its method's median success. Met by "
               f"{len(met)} of the {len(robust)} methods with several seeds; {n_off} of their {n_seeds} seeds "
               f"({100.0 * n_off / max(n_seeds, 1):.0f} %) lie farther off.")
    return [("heading", "Robustness to the training seed"),
            ("para", summary + " Per seed farther off: success % (points from the median), the % of episodes that "
                     "crashed, left the domain or timed out, and the mean thrust over all its steps (V/V_max)."),
            ("table", (["Method", "Seeds", "Median success %", "Largest distance (points)", "Seeds farther off"], rows))] + (
        [("list", causes)] if causes else [])


def overlap(a: list, b: list) -> bool:
    return a[0] <= b[1] and b[0] <= a[1]


SINGLE_SEED = "not resolved (one training seed)"


def single_training_seed(summary: dict) -> bool:
    """True for an agent's summary (a seeded method) with one training seed: its interval covers the
    sampling of pairs only, not the spread between training runs (tens of points on the default flow,
    docs/agents.md). A deterministic baseline (no seed) is one run by nature."""
    return summary.get("worst", {}).get("seed") is not None and summary.get("n_seeds", 2) == 1


def verdict(better: dict, worse: dict) -> str:
    """'reproduced' when the claimed better method's success interval lies wholly above the other's,
    'not reproduced' when wholly below, else 'not resolved at this sample size'; 'not resolved (one
    training seed)' whenever an agent of the pair has one training seed, whatever its interval."""
    if single_training_seed(better) or single_training_seed(worse):
        return SINGLE_SEED
    if better["ci95"][0] > worse["ci95"][1]:
        return "reproduced"
    if better["ci95"][1] < worse["ci95"][0]:
        return "not reproduced"
    return "not resolved at this sample size"


def paired_tests(tables: dict, a: str, b: str) -> dict:
    """McNemar tests of success of ``a`` against ``b`` on the same pairs, one per seed (a baseline's
    single table is paired with every seed of the other). Counts seeds where a (or b) is significantly
    better at level :data:`ALPHA`."""
    sa, sb = sorted(tables[a], key=str), sorted(tables[b], key=str)
    if None in sa or None in sb:
        pairs = [(x, y) for x in sa for y in sb]
    else:
        pairs = [(s, s) for s in sa if s in sb]
    tests = []
    for x, y in pairs:
        t = mcnemar(tables[a][x]["success"], tables[b][y]["success"])
        tests.append({"seed": x if x is not None else y, **t})
    return {"a": a, "b": b, "tests": tests, **significance_counts(tests, "p_value")}


def significance_counts(tests: list[dict], p_key: str) -> dict:
    """How many of one comparison's per-seed McNemar ``tests`` find A (or B) better at :data:`ALPHA`,
    judged on the p-value ``p_key`` of each (raw ``p_value`` or Holm's ``p_holm``)."""
    a_better = sum(t[p_key] < ALPHA and t["a_only"] > t["b_only"] for t in tests)
    b_better = sum(t[p_key] < ALPHA and t["b_only"] > t["a_only"] for t in tests)
    return {"a_better": a_better, "b_better": b_better, "no_difference": len(tests) - a_better - b_better}


def success_difference(tables: dict, a: str, b: str, claimed: float | None = None) -> dict:
    """Success of ``a`` − ``b`` in points on the same pairs, with the 95 % interval of
    :func:`urbannav_cli.common.stats.paired_difference` over both methods' seeds and the pairs, and
    its verdict (``claimed``: the paper's difference, named when the interval excludes it). An agent with
    one training seed leaves it not resolved: its interval covers the pairs, not the spread between runs."""
    def runs(m):
        return np.stack([np.asarray(tables[m][s]["success"], np.float64) for s in sorted(tables[m], key=str)])

    d = paired_difference(100.0 * runs(a), 100.0 * runs(b))
    one_seed_agent = any(list(tables[m]) != [None] and len(tables[m]) == 1 for m in (a, b))
    judged = SINGLE_SEED if one_seed_agent else difference_verdict(d["low"], d["high"], claimed)
    return {"a": a, "b": b, **d, "claimed": claimed, "verdict": judged}


COMMON_PAIR_METRICS = {"time": "time to target (h/U∞)", "energy": "energy"}  # per episode: steps × env.dt, energy


def common_pair_difference(tables: dict, a: str, b: str, dt: float) -> dict:
    """Time to target and energy of ``a`` − ``b`` on the pairs that every run of both methods solves
    (success saturates; these do not): per pair the mean over each method's seeds, the difference
    with the 95 % interval of :func:`paired_difference` over seeds and those pairs. Time is steps ×
    ``dt`` (h/U∞). ``{"a", "b", "n_common", "n_pairs", "time": {...}, "energy": {...}}``; a metric is
    None where fewer than 2 pairs are common."""
    def runs(m, column):
        return np.stack([np.asarray(tables[m][s][column], np.float64) for s in sorted(tables[m], key=str)])

    solved = np.concatenate([runs(a, "success"), runs(b, "success")]).min(axis=0) > 0
    out = {"a": a, "b": b, "n_common": int(solved.sum()), "n_pairs": int(solved.size)}
    for key, column, scale in (("time", "steps", dt), ("energy", "energy", 1.0)):
        out[key] = (paired_difference(scale * runs(a, column)[:, solved], scale * runs(b, column)[:, solved])
                    if solved.sum() >= 2 else None)
    return out


def difference_pairs(cfg: dict, methods: list[str]) -> list[tuple[str, str]]:
    """The differences the report gives intervals for: the paper's claims, the ablations against their
    reference (:func:`comparisons`), and every trained variant against open-loop Zermelo."""
    pairs = comparisons(cfg, methods)
    pairs += [(v, "zermelo") for v in variant_names(cfg) if v in methods and "zermelo" in methods
              and (v, "zermelo") not in pairs]
    return pairs


def holm_corrected(paired: list[dict], changes: list[dict] = ()) -> list[dict]:
    """Every McNemar test of one report as one family: those of each comparison (``paired``, from
    :func:`paired_tests`) and those of each zero-shot change (``changes``, from :func:`zero_shot_change`).
    Each test gets its Holm-adjusted p-value (``p_holm``); a comparison's counts of seeds where A (or B)
    is better, a change's counts of seeds lower / higher and a single run's zero-shot verdict use it at
    :data:`ALPHA`; ``n_tests`` is the size of the family. (A zero-shot change over several seeds is
    judged by its interval, which is not adjusted.) Returns ``paired``."""
    tests = [t for p in paired for t in p["tests"]] + [t for z in changes for t in z["tests"]]
    for t, adjusted in zip(tests, holm([t["p_value"] for t in tests])):
        t["p_holm"] = adjusted
    for p in paired:
        p.update(significance_counts(p["tests"], "p_holm"), n_tests=len(tests))
    for z in changes:
        counts = significance_counts(z["tests"], "p_holm")  # a: in the condition, b: nominal
        z.update(seeds_higher=counts["a_better"], seeds_lower=counts["b_better"], n_tests=len(tests))
        if z["ci95"] is None:
            z["p_holm"] = z["tests"][0]["p_holm"]
            z["verdict"] = "lower" if z["seeds_lower"] else "higher" if z["seeds_higher"] else "no change resolved"
    return paired


def comparisons(cfg: dict, methods: list[str]) -> list[tuple[str, str]]:
    """The pairs tested: the paper's claims, each variant against the memory variant of its
    architecture (ablations), the memoryless MLP against every memory variant (the variants named
    after the :data:`~urbannav_cli.common.vocabulary.MEMORY_ARCHS`)."""
    pairs = [c for c in PAPER_CLAIMS if c[0] in methods and c[1] in methods]
    for v in variant_names(cfg):
        if v not in methods or v in MEMORY_ARCHS:
            continue
        arch, _ = resolve_variant(cfg, v)
        refs = [arch] if arch in MEMORY_ARCHS else list(MEMORY_ARCHS)
        pairs += [(r, v) for r in refs if r in methods]
    return pairs


def segment_crosses_boxes(start: np.ndarray, target: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N,) bool: does the segment start→target ((N, 3) each, h) pass through any box
    ((nb, 3, 2): [[x0, x1], [y0, y1], [z0, z1]])? Slab test on the parameter t ∈ [0, 1]."""
    start, target = np.asarray(start, float), np.asarray(target, float)
    d = target - start
    hit = np.zeros(len(start), bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for box in np.asarray(boxes, float).reshape(-1, 3, 2):
            t0 = (box[:, 0][None] - start) / d
            t1 = (box[:, 1][None] - start) / d
            lo = np.where(d == 0, np.where((start >= box[:, 0]) & (start <= box[:, 1]), -np.inf, np.inf),
                          np.minimum(t0, t1))
            hi = np.where(d == 0, np.where((start >= box[:, 0]) & (start <= box[:, 1]), np.inf, -np.inf),
                          np.maximum(t0, t1))
            enter, leave = np.max(lo, axis=1), np.min(hi, axis=1)
            hit |= (enter <= leave) & (leave >= 0.0) & (enter <= 1.0)
    return hit


def crossing_split(cfg: dict, tables: dict) -> dict | None:
    """Success (% mean over seeds) on the pairs whose straight segment crosses a building and on the
    others; None when the tables have no start/target columns (written before the study)."""
    first = next(iter(next(iter(tables.values())).values()))
    if "start_x" not in first:
        return None
    start = np.stack([first[f"start_{a}"] for a in "xyz"], axis=1)
    target = np.stack([first[f"target_{a}"] for a in "xyz"], axis=1)
    crosses = segment_crosses_boxes(start, target, cfg["domain"]["buildings"])
    out = {"n_crossing": int(crosses.sum()), "n_clear": int((~crosses).sum()), "methods": {}}
    for method, seeds in tables.items():
        rates = np.array([[np.mean(t["success"][crosses]) if crosses.any() else np.nan,
                           np.mean(t["success"][~crosses]) if (~crosses).any() else np.nan]
                          for t in seeds.values()]) * 100.0
        out["methods"][method] = {"crossing": float(np.mean(rates[:, 0])), "clear": float(np.mean(rates[:, 1]))}
    return out


def zero_shot_change(nominal: dict, shifted: dict) -> dict:
    """How a condition moves one method's success, on the same pairs: per seed Δ = success in the
    condition − nominal success (points), their mean, and per seed an exact McNemar test of the two
    outcome columns. With several seeds the 95 % interval is :func:`mean_interval` of the per-seed,
    per-pair changes (paired by seed and by pair; the spread of the seeds' Δ plus the sampling of the
    pairs), and the verdict reads it ("lower" / "higher" when the interval excludes 0); a single
    run (a baseline, or one seed) has no spread between runs, so its verdict is its McNemar test at
    level :data:`ALPHA`. Otherwise "no change resolved"."""
    seeds = sorted((s for s in nominal if s in shifted), key=lambda s: -1 if s is None else s)
    deltas = np.array([100.0 * (np.mean(shifted[s]["success"]) - np.mean(nominal[s]["success"])) for s in seeds])
    tests = [mcnemar(shifted[s]["success"], nominal[s]["success"]) for s in seeds]
    lower = sum(t["p_value"] < ALPHA and t["b_only"] > t["a_only"] for t in tests)
    higher = sum(t["p_value"] < ALPHA and t["a_only"] > t["b_only"] for t in tests)
    out = {"mean": float(deltas.mean()), "n_seeds": len(seeds), "per_seed": {str(s): float(d) for s, d in zip(seeds, deltas)},
           "seeds_lower": lower, "seeds_higher": higher, "tests": tests}
    if len(seeds) > 1:
        n = min(len(nominal[s]["success"]) for s in seeds)
        change = mean_interval(np.array([np.asarray(shifted[s]["success"][:n], float)
                                         - np.asarray(nominal[s]["success"][:n], float) for s in seeds]))
        lo, hi = 100.0 * change["low"], 100.0 * change["high"]
        out.update(ci95=[lo, hi], verdict="lower" if hi < 0 else "higher" if lo > 0 else "no change resolved")
    else:
        out.update(ci95=None, p_value=tests[0]["p_value"],
                   verdict="lower" if lower else "higher" if higher else "no change resolved")
    return out


def study_statistics(cfg: dict, tables: dict, evaluation: dict, zero_shot: dict | None = None) -> dict:
    """Everything the study section reports (JSON-ready). ``zero_shot``: {condition: tables}."""
    methods = list(tables)
    rates = {m: {c: rate_summary(tables[m], c) for c in ("success", "crash")} for m in methods}
    success = [rates[m]["success"] for m in methods]
    ranking = rank_with_ties(methods, [s["ci95"] for s in success], [s["mean"] for s in success])
    claims = [{"better": a, "worse": b, "verdict": verdict(rates[a]["success"], rates[b]["success"])}
              for a, b in PAPER_CLAIMS if a in rates and b in rates]
    out = {"rates": rates, "ranking": [{"rank": r, "method": m} for r, m in ranking], "paper_claims": claims,
           "paired": [paired_tests(tables, a, b) for a, b in comparisons(cfg, methods)],
           "differences": [success_difference(tables, a, b, paper_difference(a, b))
                           for a, b in difference_pairs(cfg, methods)],
           "common_pairs": [common_pair_difference(tables, a, b, float(cfg["env"]["dt"]))
                            for a, b in difference_pairs(cfg, methods)],
           "crossing": crossing_split(cfg, tables),
           "seed_robustness": seed_robustness(tables, float(cfg["env"]["speed_max"])),
           "aggregate": {m: evaluation["methods"][m]["aggregate"] for m in methods}}
    if zero_shot:
        out["zero_shot"] = {c: {m: rate_summary(t[m], "success") for m in t} for c, t in zero_shot.items()}
        out["zero_shot_change"] = {c: {m: zero_shot_change(tables[m], t[m]) for m in t if m in tables}
                                   for c, t in zero_shot.items()}
    holm_corrected(out["paired"], [z for c in out.get("zero_shot_change", {}).values() for z in c.values()])
    return out


# ---- report sections ---------------------------------------------------------------------------

def _pm(stat: dict, digits: int = 1) -> str:
    mean, sd = stat["mean"], stat["sd"]
    if not math.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f}" + (f" ± {sd:.{digits}f}" if math.isfinite(sd) else "")


def ci_text(stat: dict) -> str:
    """The 95 % interval of a rate summary, "[lo, hi]" to one decimal."""
    return f"[{stat['ci95'][0]:.1f}, {stat['ci95'][1]:.1f}]"


def _condition_text(cfg: dict, name: str) -> str:
    """What zero-shot condition ``name`` changes, in words with units."""
    cond = cfg["evaluate"]["conditions"].get(name)
    if cond is None:
        return "an independent flow realisation (another simulate.seed), the agents trained on the default one"
    cond = dict(cond)
    regime = cond.pop("regime", None)
    evaluate = deep_merge(cfg["evaluate"], cond)  # the condition over the nominal evaluate section
    noise, scale, words = evaluate["sensor_noise"], evaluate["wind_scale"], []
    if regime is not None:
        words.append(f"the env of the regime profile `{regime}` (its V_max, boxes and max_steps; the same flow and "
                     "reward), the agents trained in this profile flown zero-shot, their normalised actions scaled "
                     "to that UAV's limits")
    if any(noise[k] for k in ("rays", "position", "velocity")):
        words.append(f"ray readings ± uniform {noise['rays']} of the sensor range, Gaussian position noise "
                     f"s.d. {noise['position']} h and flow-velocity noise s.d. {noise['velocity']} U_inf")
    if scale != 1.0:
        words.append(f"the whole flow field (mean and fluctuations) × {scale}")
    return ", ".join(words) or "as nominal"


def _change_text(z: dict) -> str:
    """One cell of the zero-shot change table (:func:`zero_shot_change`)."""
    if z["ci95"] is None:
        spread = f"McNemar p = {z['p_value']:.2g}" + (f", Holm {z['p_holm']:.2g}" if "p_holm" in z else "")
    else:
        spread = f"[{z['ci95'][0]:+.1f}, {z['ci95'][1]:+.1f}]; seeds {z['seeds_lower']}/{z['seeds_higher']}"
    return f"{z['mean']:+.1f} ({spread}): {z['verdict']}"


def study_table(stats: dict, display: dict, v_max: float) -> tuple[list[str], list[list[str]]]:
    header = ["Method", "Seeds", "Success %", "Success 95% CI", "Success IQM", "Worst seed", "Crash %",
              "Crash 95% CI", "Thrust V/V_max", "Mean abs. Δa per step", "Energy (all ep.)", "Path length (all ep.)"]
    rows = []
    for m, r in stats["rates"].items():
        s, c, a = r["success"], r["crash"], stats["aggregate"][m]
        worst = s["worst"]
        thrust = {"mean": a["thrust"]["mean"] / v_max, "sd": a["thrust"]["sd"] / v_max}
        rows.append([display[m], str(s["n_seeds"]), _pm(s), ci_text(s), f"{s['iqm']:.1f}",
                     "–" if worst["seed"] is None else f"s{worst['seed']}: {worst['value']:.1f}", _pm(c), ci_text(c),
                     _pm(thrust, 2), _pm(a["action_change"], 3), _pm(a["energy"], 2), _pm(a["path_length"], 2)])
    return header, rows


def _table_section(heading: str, text: str, header: list[str], rows: list[list[str]]) -> list[tuple]:
    """One report section: its heading, the paragraph that says how to read it, and its table."""
    return [("heading", heading), ("para", text), ("table", (header, rows))]


def _zero_shot_parts(stats: dict, display: dict, cfg: dict) -> list[tuple]:
    """The zero-shot sections: each method's success in each condition, then the change each condition makes."""
    parts: list[tuple] = []
    conditions = list(stats["zero_shot"])
    header = ["Method", "nominal success % [95% CI]"] + [f"{c} [95% CI]" for c in conditions]
    rows = []
    for m, r in stats["rates"].items():
        cells = [display[m], f"{_pm(r['success'])} {ci_text(r['success'])}"]
        for c in conditions:
            z = stats["zero_shot"][c].get(m)
            cells.append("–" if z is None else f"{_pm(z)} {ci_text(z)}")
        rows.append(cells)
    parts += [("heading", "Zero-shot: beyond the held-out snapshots"),
              ("para", "The same pairs, no retraining and no re-planning (Zermelo replays its plans; its receding-"
                       "horizon version re-plans in the flow it flies). Conditions (evaluate.conditions): "
                       + "; ".join(f"{c}: {_condition_text(cfg, c)}" for c in conditions) + "."),
              ("table", (header, rows))]
    changes = stats.get("zero_shot_change", {})
    rows = []
    for m in stats["rates"]:
        cells = [display[m]]
        for c in conditions:
            z = changes.get(c, {}).get(m)
            cells.append("–" if z is None else _change_text(z))
        rows.append(cells)
    parts += [("para", "The change each condition makes, on the same pairs: Δ = success in the condition − "
                       "nominal success (points), the mean over seeds with its 95% interval over seeds and pairs "
                       "(common.stats.mean_interval of the per-seed, per-pair changes); for a single run "
                       "(a baseline) the exact McNemar test of its outcomes in the "
                       "two conditions instead. The verdict says lower or higher only where the interval "
                       f"excludes 0 (single run: its Holm-adjusted McNemar p < {ALPHA}); the counts are the seeds "
                       "whose own McNemar test is significant after Holm's adjustment, lower / higher. These tests "
                       "are in the report's one family with the paired tests above."),
              ("table", (["Method"] + [f"{c}: Δ success, points" for c in conditions], rows))]
    return parts


def study_parts(stats: dict, display: dict, cfg: dict, figures: dict) -> list[tuple]:
    """The study's report sections ((kind, payload) as in :mod:`document`)."""
    v_max = float(cfg["env"]["speed_max"])
    parts = [("heading", "The study: every method over its seeds, with intervals"),
             ("para", "Rates are % of the evaluation episodes. Mean ± s.d. over training seeds. For a method with "
                      "several seeds the 95% CI is the t interval over seeds and pairs: its variance adds the spread "
                      "between training runs (s²/n over the per-seed rates) and the sampling of the pairs, with "
                      "Welch–Satterthwaite degrees of freedom (common.stats.mean_interval; 3 seeds leave about 2, so "
                      "the interval is wide), clipped to [0, 100]; the IQM is the interquartile mean over seeds "
                      "(rliable style); a deterministic baseline has one run, "
                      "its interval is the Wilson interval over its episodes; so is an agent's with one seed, and that "
                      "interval then covers the sampling of pairs only, not the spread between training runs. "
                      "Worst seed: the seed with the lowest "
                      "success. Thrust: the mean commanded V over all steps of all episodes, over V_max. Mean abs. Δa "
                      "per step: the mean over steps of |a_t − a_{t−1}| averaged over (V, Δψ, Δϑ), each over its bound "
                      "(0 = constant control). Energy and path length are means over ALL episodes, failures "
                      "included: a method whose failures end early (crashes) looks cheaper for that reason alone."),
             ("table", study_table(stats, display, v_max))]
    if stats.get("seed_robustness"):
        parts += _robustness_parts(stats["seed_robustness"], display)
    rank_rows = [[str(r["rank"]), display[r["method"]], ci_text(stats["rates"][r["method"]]["success"])]
                 for r in stats["ranking"]]
    parts += [("heading", "Ranking by success (ties where the 95% intervals overlap)"),
              ("para", "A method's rank is 1 + the number of methods whose success interval lies wholly above its "
                       "own; methods whose intervals overlap share a rank unless a third separates them."),
              ("table", (["Rank", "Method", "Success 95% CI"], rank_rows))]
    if stats["paper_claims"]:
        lines = []
        for c in stats["paper_claims"]:
            a, b = stats["rates"][c["better"]]["success"], stats["rates"][c["worse"]]["success"]
            single = [display[m] for m in (c["better"], c["worse"]) if single_training_seed(stats["rates"][m]["success"])]
            note = (f"; one training seed of {', '.join(single)}: its interval covers the pairs, not the seed-to-seed "
                    f"spread" if single else "")
            lines.append(f"{display[c['better']]} beats {display[c['worse']]}: {c['verdict']} "
                         f"({ci_text(a)} vs {ci_text(b)}{note}).")
        parts += [("heading", "The paper's ordering, judged from the intervals"),
                  ("para", "Reproduced: the claimed better method's success interval lies wholly above the other's; "
                           "not reproduced: wholly below; otherwise not resolved at this sample size. An agent with "
                           "one training seed leaves the claim not resolved, whatever its interval."),
                  ("list", lines)]
    if stats["paired"]:
        rows = [[display[p["a"]], display[p["b"]], str(len(p["tests"])), str(p["a_better"]), str(p["b_better"]),
                 str(p["no_difference"]),
                 ", ".join(f"{t['a_only']}/{t['b_only']}" for t in p["tests"])] for p in stats["paired"]]
        n_tests = stats["paired"][0].get("n_tests", sum(len(p["tests"]) for p in stats["paired"]))
        parts += [("heading", "Paired per-episode tests (McNemar, within seeds)"),
                  ("para", f"Each seed's success on the same pairs, exact McNemar test; a baseline's single run is "
                           f"paired with every seed. The {n_tests} tests of this report are one family: a seed counts "
                           f"as better where its Holm-adjusted p-value is below {ALPHA}. Discordant pairs: A only / "
                           "B only, one per seed."),
                  ("table", (["A", "B", "Seeds", "A better", "B better", "No significant difference",
                              "Discordant A/B"], rows))]
    if stats.get("differences"):
        rows = [[display[d["a"]], display[d["b"]], f"{d['difference']:+.2f}", f"[{d['low']:+.2f}, {d['high']:+.2f}]",
                 f"{d['n_a']} / {d['n_b']}", "–" if d["claimed"] is None else f"{d['claimed']:+.1f}", d["verdict"]]
                for d in stats["differences"]]
        parts += _table_section(
            "Differences in success on the same pairs, with intervals over seeds and pairs",
            "Success of A − B in points, over the same test pairs. The 95% interval is D ± t·se, where "
            "se² adds each side's spread between training seeds (s²/n over its per-seed rates; none "
            "for a one-run baseline) and the sampling of the pairs (the variance of the per-pair "
            "differences / pairs), with Welch–Satterthwaite degrees of freedom: a normal-theory "
            "interval, near nominal in simulation, slightly wide (common.stats.paired_difference). "
            "A above B / B above A: the interval excludes 0; a paper difference outside the interval "
            "is named as excluded.",
            ["A", "B", "A − B (points)", "95% interval", "Seeds A / B", "Paper's A − B", "Verdict"], rows)
    if stats.get("common_pairs"):
        def cell(d):
            if d is None:
                return "–", "–"
            return f"{d['difference']:+.3f}", f"[{d['low']:+.3f}, {d['high']:+.3f}] {difference_verdict(d['low'], d['high'])}"

        rows = [[display[c["a"]], display[c["b"]], f"{c['n_common']} of {c['n_pairs']}", *cell(c["time"]),
                 *cell(c["energy"])] for c in stats["common_pairs"]]
        parts += _table_section(
            "Time and energy on the pairs both methods solve",
            "On the pairs that every run of A and of B solves: A − B of the time to target "
            "(steps × Δt, in h/U∞) and of the energy, per pair the mean over each side's seeds, "
            "with the 95% interval over seeds and those pairs (as above). \"A above B\" here means "
            "that A takes longer or spends more.",
            ["A", "B", "Common pairs", "Δ time", "95% interval", "Δ energy", "95% interval"], rows)
    if stats.get("crossing"):
        cr = stats["crossing"]
        rows = [[display[m], f"{v['crossing']:.1f}", f"{v['clear']:.1f}"] for m, v in cr["methods"].items()]
        parts += [("heading", "Success split by whether the straight segment crosses a building"),
                  ("table", (["Method", f"Blocked pairs (n = {cr['n_crossing']}) %",
                              f"Clear pairs (n = {cr['n_clear']}) %"], rows))]
    if stats.get("zero_shot"):
        parts += _zero_shot_parts(stats, display, cfg)
    if "failure_maps" in figures:
        parts += [("heading", "Failure maps"),
                  ("para", "Top view (x–z, h) of each pair's start (circle) and target (cross), coloured by the "
                           "outcome of the method's first seed: green success, red crash, orange out of bounds, "
                           "gray timeout; buildings gray."),
                  ("image", figures["failure_maps"])]
    return parts
