"""The study's report statistics on synthetic evaluation tables with known answers (several seeds):
intervals, IQM, worst seed, ranking with ties, the paper's ordering verdicts, McNemar, the blocked-
segment split, zero-shot tables, the figures; and the workflow's study profile plans."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.config import load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.common.variants import resolve_variant, train_variants, variant_label, variant_names, variant_seeds
from urbannav_cli.report import study as study_stats
from urbannav_cli.report.study import SEEDS_AND_PAIRS, segment_crosses_boxes, verdict

from helpers import smoke_yaml, write_eval

ROOT = Path(__file__).resolve().parents[1]
N = 100
RATES = {"flow-gtrxl": [90, 92, 94, 96, 98], "gtrxl": [89, 91, 93, 95, 97], "lstm": [50, 52, 54, 56, 58],
         "flow-gtrxl-nce0": [60, 62, 64]}
BASELINES = {"zermelo": 80, "straight": 30}
NCE0 = {"arch": "flow-gtrxl", "label": "Flow-aware, λ = 0", "seeds": [0, 1, 2], "set": {"flow_gtrxl": {"aux_coef": 0.0}}}


def seeds_and_pairs_interval(rates: list[int]) -> list[float]:
    """The 95 % interval (points) of the mean success of seeds solving pairs i < r for r in ``rates``,
    computed here from its definition: V = var(per-pair means) / N + var(per-seed means) / n,
    t with the Welch–Satterthwaite degrees of freedom."""
    from scipy import stats

    x = np.array([nested(r) for r in rates], float)
    parts = [(x.mean(axis=0).var(ddof=1) / N, N - 1), (x.mean(axis=1).var(ddof=1) / len(rates), len(rates) - 1)]
    v = sum(p for p, _ in parts)
    dof = v ** 2 / sum(p ** 2 / k for p, k in parts)
    half = stats.t.ppf(0.975, dof) * np.sqrt(v)
    return [100 * (x.mean() - half), 100 * (x.mean() + half)]


def nested(k: int) -> np.ndarray:
    """Success on the first k of the N pairs (so the successes of two tables are nested)."""
    return np.arange(N) < k


def write_episodes(path: Path, rate: float, rng) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "global_step", "return", "length", "outcome", "success", "crash", "out_of_bounds"])
        for i in range(400):
            s = rng.random() < rate * i / 400
            w.writerow([i // 20, i * 50, 50.0 if s else -50.0, 20, 1 if s else 2, int(s), int(not s), 0])
    (path.parent / "checkpoint.pt").write_bytes(b"")  # a finished run (the report never reads it)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    cfg_path = smoke_yaml(tmp, agents={"variants": {"flow-gtrxl-nce0": NCE0}}, report={"moving_average": 50})
    rng = np.random.default_rng(0)
    res = tmp / "results"
    (res / "eval").mkdir(parents=True)
    (res / "zeroshot" / "wind").mkdir(parents=True)
    for method, rates in RATES.items():
        for seed, r in enumerate(rates):
            write_eval(res / "eval" / f"{method}_s{seed}.csv", nested(r), rng, thrust=1.0 + 0.1 * seed)
            write_eval(res / "zeroshot" / "wind" / f"{method}_s{seed}.csv", nested(r - 20), rng)
            if seed < 2 and method in ("flow-gtrxl", "lstm"):
                write_episodes(res / "train" / f"{method}_s{seed}" / "episodes.csv", r / 100, rng)
    for method, k in BASELINES.items():
        write_eval(res / "eval" / f"{method}.csv", nested(k), rng, thrust=2.0)
        write_eval(res / "zeroshot" / "wind" / f"{method}.csv", nested(k - 10), rng, thrust=2.0)
    result = CliRunner().invoke(app, ["report", "--config", str(cfg_path), "--results", str(res), "--out", str(res)])
    assert result.exit_code == 0, result.output
    metrics = json.loads((res / "metrics.json").read_text())
    return {"res": res, "cfg": load_config(cfg_path), "study": metrics["study"], "metrics": metrics,
            "md": (res / "report.md").read_text()}


def test_mean_sd_iqm_interval_and_worst_seed(study):
    s = study["study"]["rates"]["flow-gtrxl"]["success"]
    assert s["mean"] == pytest.approx(94.0) and s["sd"] == pytest.approx(np.std(RATES["flow-gtrxl"], ddof=1))
    assert s["iqm"] == pytest.approx(94.0)  # middle three of five seeds
    # over seeds and pairs: the seeds' spread s²/5 plus the pairs' sampling, Welch–Satterthwaite t
    assert s["ci95"] == pytest.approx(seeds_and_pairs_interval(RATES["flow-gtrxl"])) and s["interval"] == SEEDS_AND_PAIRS
    assert s["ci95"][0] < 90.0 and s["ci95"][1] > 98.0  # wider than the five seeds' range
    assert s["worst"] == {"seed": 0, "value": 90.0}
    crash = study["study"]["rates"]["lstm"]["crash"]
    assert crash["mean"] == pytest.approx(46.0) and crash["worst"] == {"seed": 0, "value": 50.0}
    z = study["study"]["rates"]["zermelo"]["success"]  # one deterministic run: Wilson over the 100 episodes
    assert z["interval"] == "Wilson over episodes" and z["ci95"][0] == pytest.approx(71.1, abs=0.1)
    assert z["ci95"][1] == pytest.approx(86.7, abs=0.1) and np.isnan(z["sd"])


def test_ranking_declares_ties_where_intervals_overlap(study):
    ranks = {r["method"]: r["rank"] for r in study["study"]["ranking"]}
    assert ranks["flow-gtrxl"] == ranks["gtrxl"] == 1  # 94 vs 93, overlapping
    # over seeds and pairs: 94 % [89.0, 99.0] and 93 % [87.7, 98.3] both lie wholly above Zermelo's 80 %
    # [71.1, 86.7] (Wilson over its 100 episodes): rank 3; 62 % [52.2, 71.8] overlaps Zermelo and ties with it
    # at rank 3, 54 % [44.0, 64.0] overlaps 62 % but lies below Zermelo: rank 4 (ties do not chain)
    assert ranks["zermelo"] == ranks["flow-gtrxl-nce0"] == 3 and ranks["lstm"] == 4 and ranks["straight"] == 6


def test_paper_ordering_verdicts(study):
    verdicts = {(c["better"], c["worse"]): c["verdict"] for c in study["study"]["paper_claims"]}
    assert verdicts[("flow-gtrxl", "gtrxl")] == "not resolved at this sample size"
    assert verdicts[("gtrxl", "lstm")] == "reproduced"
    assert verdicts[("lstm", "zermelo")] == "not reproduced"
    assert verdicts[("flow-gtrxl", "zermelo")] == "reproduced"
    assert "PPO+GTrXL beats PPO+LSTM: reproduced" in study["md"]
    assert verdict({"ci95": [1, 2]}, {"ci95": [2, 3]}) == "not resolved at this sample size"
    one_seed = {"ci95": [50, 60], "n_seeds": 1, "worst": {"seed": 0, "value": 55}}
    five_seeds = {"ci95": [10, 20], "n_seeds": 5, "worst": {"seed": 3, "value": 10}}
    baseline = {"ci95": [10, 20], "n_seeds": 1, "worst": {"seed": None, "value": 15}}
    assert verdict(one_seed, five_seeds) == verdict(five_seeds, one_seed) == "not resolved (one training seed)"
    assert verdict(five_seeds | {"ci95": [50, 60]}, baseline) == "reproduced"  # a baseline is one run by nature


def test_mcnemar_within_seeds(study):
    paired = {(p["a"], p["b"]): p for p in study["study"]["paired"]}
    fz = paired[("flow-gtrxl", "zermelo")]  # 90..98 nested over 80: 10..18 discordant, all one way
    assert [t["a_only"] for t in fz["tests"]] == [10, 12, 14, 16, 18] and all(t["b_only"] == 0 for t in fz["tests"])
    assert fz["tests"][0]["p_value"] == pytest.approx(2 * 0.5 ** 10)
    assert fz["a_better"] == 5 and fz["b_better"] == 0
    fg = paired[("flow-gtrxl", "gtrxl")]  # one discordant pair per seed: never significant
    assert fg["no_difference"] == 5 and all(t["a_only"] == 1 for t in fg["tests"])
    ablation = paired[("flow-gtrxl", "flow-gtrxl-nce0")]  # the ablation against its base, on its 3 seeds
    assert len(ablation["tests"]) == 3 and ablation["a_better"] == 3
    assert "Paired per-episode tests (McNemar, within seeds)" in study["md"]


def test_blocked_segment_split(study):
    z = np.linspace(-0.8, 0.8, N)
    blocked = np.abs(z) <= 0.25  # x from -1 to 3 at y = 0.5 passes B1 (and B2's top face) iff |z| <= 1/4
    cr = study["study"]["crossing"]
    assert cr["n_crossing"] == int(blocked.sum()) and cr["n_clear"] == int((~blocked).sum())
    expect = 100 * np.mean([nested(k)[blocked].mean() for k in RATES["lstm"]])
    assert cr["methods"]["lstm"]["crossing"] == pytest.approx(expect)


def test_segment_box_test():
    box = np.array([[[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]])
    start = np.array([[-1.0, 0.5, 0.5], [-1.0, 0.5, 0.5], [-1.0, 2.0, 0.5], [0.5, 0.5, 0.5], [-1.0, 0.5, 0.5]])
    target = np.array([[2.0, 0.5, 0.5], [-0.1, 0.5, 0.5], [2.0, 2.0, 0.5], [0.6, 0.6, 0.6], [-1.0, 0.5, 3.0]])
    np.testing.assert_array_equal(segment_crosses_boxes(start, target, box), [True, False, False, True, False])


def test_thrust_smoothness_scope_and_zero_shot_in_the_report(study):
    a = study["metrics"]["methods"]["flow-gtrxl"]["aggregate"]
    assert a["thrust"]["mean"] == pytest.approx(1.2) and a["action_change"]["mean"] == pytest.approx(0.05)
    wind = study["study"]["zero_shot"]["wind"]
    assert wind["flow-gtrxl"]["mean"] == pytest.approx(74.0) and wind["zermelo"]["mean"] == pytest.approx(70.0)
    change = study["study"]["zero_shot_change"]["wind"]
    flow = change["flow-gtrxl"]
    # every seed loses exactly 20 points (no spread between seeds), so only the pairs' sampling is left: the
    # t interval (N - 1 degrees of freedom) of the mean per-pair change (pair i lost in the seeds with r - 20 <= i < r)
    per_pair = -np.mean([(np.arange(N) >= r - 20) & (np.arange(N) < r) for r in RATES["flow-gtrxl"]], axis=0)
    half = 100 * 1.984217 * per_pair.std(ddof=1) / np.sqrt(N)
    assert flow["mean"] == pytest.approx(-20.0) and flow["ci95"] == pytest.approx([-20.0 - half, -20.0 + half])
    assert change["flow-gtrxl"]["verdict"] == "lower" and change["flow-gtrxl"]["seeds_lower"] == 5
    assert change["zermelo"]["ci95"] is None and change["zermelo"]["p_value"] == pytest.approx(2 * 0.5 ** 10)
    assert change["zermelo"]["verdict"] == "lower"
    # the zero-shot McNemar tests are in the report's one Holm family with the paired tests
    n_tests = study["study"]["paired"][0]["n_tests"]
    paired_tests = sum(len(p["tests"]) for p in study["study"]["paired"])
    zero_shot_tests = sum(len(z["tests"]) for c in study["study"]["zero_shot_change"].values() for z in c.values())
    assert n_tests == paired_tests + zero_shot_tests and change["zermelo"]["n_tests"] == n_tests
    assert change["zermelo"]["p_holm"] >= change["zermelo"]["p_value"]
    md = study["md"]
    assert "Zero-shot: beyond the held-out snapshots" in md and "wind [95% CI]" in md
    assert "wind: Δ success, points" in md and f"-20.0 ([{-20 - half:+.1f}, {-20 + half:+.1f}]; seeds 5/0): lower" in md
    assert "means over ALL episodes, failures included" in md
    assert "Flow-aware, λ = 0" in md  # the registry's label
    assert "Eval. return, norm." in md and "Thrust V/V_max" in md


def test_figures(study):
    res = study["res"]
    for name in ("learning_curves.png", "failure_maps.png", "trajectories_flow-gtrxl.png"):
        if name.startswith("trajectories"):
            continue  # synthetic tables have no trajectories file
        assert (res / name).stat().st_size > 20_000, name


def test_registry_functions():
    cfg = load_config(ROOT / "config" / "study.yaml")
    names = variant_names(cfg)
    assert names[:3] == ["lstm", "gtrxl", "flow-gtrxl"] and "flow-gtrxl-onboard" in names and len(names) == 10
    assert variant_seeds(cfg, "lstm") == [0, 1, 2, 3, 4] and variant_seeds(cfg, "gtrxl-paperheads") == [0, 1, 2]
    arch, agents = resolve_variant(cfg, "gtrxl-paperheads")
    assert arch == "gtrxl" and agents["ppo"]["feedforward_skip"] is False and cfg["agents"]["ppo"]["feedforward_skip"]
    assert resolve_variant(cfg, "flow-gtrxl-nce0")[1]["flow_gtrxl"]["aux_coef"] == 0.0
    assert variant_label(cfg, "flow-gtrxl") == "Flow-aware PPO+GTrXL" and train_variants(cfg) == names
    with pytest.raises(UrbannavError, match="'nope' is not in agents.variants; expected one of lstm"):
        resolve_variant(cfg, "nope")
    cfg["agents"]["train_variants"] = ["lstm", "nope"]
    with pytest.raises(UrbannavError, match="agents.train_variants: 'nope' not in agents.variants"):
        train_variants(cfg)


def test_study_profile_plans_every_run_and_zero_shot_table():
    """`snakemake -n` of the study profile: one train and one evaluate job per (variant, seed), the
    zero-shot tables of every method in every condition, and the second realisation's data rules."""
    # --nolock and --rerun-incomplete: a study job running in this checkout holds its lock and marks its
    # outputs incomplete, and a dry run of the plan must not depend on that
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-n", "--forceall", "--nolock", "--rerun-incomplete",
                           "--configfile", "config/study.yaml", "--quiet", "rules"],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    counts = {}
    for line in (proc.stdout + proc.stderr).splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1].isdigit():
            counts[parts[0]] = int(parts[1])
    runs = 3 * 5 + 5 + 6 * 3
    assert counts["train"] == runs and counts["evaluate_agent"] == runs
    assert counts["evaluate_zero_shot"] == 3 * (runs + 5)  # noise, wind, seed1 × (runs + 4 Zermelo + straight)
    for rule in ("simulate_realisation", "convert_realisation", "decompose_realisation", "index_realisation"):
        assert counts[rule] == 1, rule


def test_seed_robustness_names_the_seeds_far_from_the_median_and_what_their_episodes_ended_in():
    """The target (every seed within 5 points of its method's median success) and, where missed, the
    symptom: here seed 2 times out at low thrust (a stalled policy), seed 3 of the other method crashes."""
    n = 100

    def table(success: int, timeout: int = 0, crash: int = 0, thrust: float = 1.8) -> dict:
        ends = np.zeros(n, int)
        ends[success:success + timeout], ends[success + timeout:success + timeout + crash] = 1, 2
        return {"success": (np.arange(n) < success).astype(int), "timeout": (ends == 1).astype(int),
                "crash": (ends == 2).astype(int), "out_of_bounds": np.zeros(n, int),
                "steps": np.full(n, 40), "thrust": np.full(n, thrust)}

    tables = {"a": {0: table(99, 1), 1: table(98, 2), 2: table(80, 20, thrust=0.8)},
              "b": {0: table(95, 5), 1: table(97, 3), 2: table(96, 4), 3: table(88, 2, 10)},
              "one": {0: table(50)}, "zermelo": {None: table(86)}}
    robust = study_stats.seed_robustness(tables, v_max=2.0)
    assert set(robust) == {"a", "b"}  # one seed, or a baseline: no spread to judge
    a, b = robust["a"], robust["b"]
    assert a["median"] == 98.0 and a["largest_distance"] == 18.0 and a["thrust_within"] == pytest.approx(0.9)
    assert [o["seed"] for o in a["off"]] == [2] and a["off"][0]["timeout"] == 20.0
    assert a["off"][0]["thrust"] == pytest.approx(0.4)
    assert b["median"] == 95.5 and [o["seed"] for o in b["off"]] == [3] and b["off"][0]["crash"] == 10.0
    text = json.dumps(study_stats._robustness_parts(robust, {"a": "A", "b": "B"}))
    assert "Met by 0 of the 2 methods" in text and "2 of their 7 seeds" in text
    assert "A, seed 2: mostly timeouts" in text and "B, seed 3: mostly crashes" in text


def test_the_report_states_the_seed_target(study):
    # the fixture's multi-seed rows spread 4 points at most around their medians: all within
    assert "## Robustness to the training seed" in study["md"]
    assert "Met by 4 of the 4 methods with several seeds; 0 of their 18 seeds (0 %) lie farther off" in study["md"]


def test_success_differences_name_the_paper_effect_and_refuse_one_seed_verdicts():
    rng = np.random.default_rng(0)
    agent = {s: {"success": (rng.random(400) < 0.99).astype(int)} for s in range(3)}
    zermelo = {None: {"success": (rng.random(400) < 0.6).astype(int)}}
    tables = {"lstm": agent, "zermelo": zermelo, "gtrxl": {0: agent[0]}}
    d = study_stats.success_difference(tables, "lstm", "zermelo", study_stats.paper_difference("lstm", "zermelo"))
    assert d["low"] > 0 and d["verdict"] == "A above B" + (
        "" if d["low"] <= 25.4 <= d["high"] else "; the claimed +25.4 excluded")
    assert study_stats.paper_difference("lstm", "zermelo") == pytest.approx(25.4)
    one = study_stats.success_difference(tables, "gtrxl", "zermelo")
    assert one["verdict"] == study_stats.SINGLE_SEED and one["n_a"] == 1


def test_mcnemar_counts_use_holm_over_every_test_of_the_report():
    paired = [{"tests": [{"p_value": 0.03, "a_only": 9, "b_only": 1}]},
              {"tests": [{"p_value": 0.04, "a_only": 8, "b_only": 1}, {"p_value": 0.001, "a_only": 1, "b_only": 20}]}]
    out = study_stats.holm_corrected(paired)
    assert [t["p_holm"] for p in out for t in p["tests"]] == pytest.approx([0.06, 0.06, 0.003])
    assert (out[0]["a_better"], out[0]["no_difference"]) == (0, 1)  # 0.03 alone would have counted
    assert (out[1]["a_better"], out[1]["b_better"], out[1]["n_tests"]) == (0, 1, 3)


def test_time_and_energy_are_compared_on_the_commonly_solved_pairs_only():
    """A flies every pair 2 steps longer than B and spends 0.5 more; pair 0 is failed by one of A's seeds
    and pair 1 by B, with absurd steps there, so only pairs 2.. enter."""
    n, dt = 12, 0.25
    steps_b = np.arange(n, dtype=float) + 10
    success = np.ones(n)
    a = {}
    for seed in (0, 1, 2):
        ok = success.copy()
        if seed == 1:
            ok[0] = 0
        a[seed] = {"success": ok, "steps": np.where(ok > 0, steps_b + 2, 999.0), "energy": 1.0 + 0.1 * steps_b + 0.5}
    ok_b = success.copy()
    ok_b[1] = 0
    b = {None: {"success": ok_b, "steps": np.where(ok_b > 0, steps_b, 999.0), "energy": 1.0 + 0.1 * steps_b}}
    c = study_stats.common_pair_difference({"a": a, "b": b}, "a", "b", dt)
    assert (c["n_common"], c["n_pairs"]) == (n - 2, n)
    assert c["time"]["difference"] == pytest.approx(2 * dt) and c["time"]["low"] == pytest.approx(2 * dt)
    assert c["energy"]["difference"] == pytest.approx(0.5) and c["energy"]["high"] == pytest.approx(0.5)
    none = study_stats.common_pair_difference({"a": a, "b": {None: {**b[None], "success": np.zeros(n)}}}, "a", "b", dt)
    assert none["n_common"] == 0 and none["time"] is None and none["energy"] is None


def test_the_report_has_the_common_pair_table(study):
    common = study["study"]["common_pairs"]
    first = common[0]
    a, b = first["a"], first["b"]
    assert first["n_common"] == min(RATES.get(a, [BASELINES.get(a)]) + RATES.get(b, [BASELINES.get(b)]))
    assert "Time and energy on the pairs both methods solve" in study["md"]
