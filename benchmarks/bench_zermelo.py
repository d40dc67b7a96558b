"""Zermelo planning speed and quality: the planner against the previous one, both measured in the
same run on the same pairs and planning snapshots with the same compiled rollout.

    .venv/bin/python benchmarks/bench_zermelo.py [--pairs 40] [--config config/config.yaml] [--index DIR]
        [--record PATH]

The reference is the planner before issue 12's last changes: SLSQP on the unscaled J (it stalls at
starts deep in the collision penalty, reporting success), the best ``zermelo.starts`` of the cold
starts by initial cost, no fallback starts. The planner scales J by max(1, J(x0)) and tries the
further starts (``zermelo.fallback_starts``) when none ends feasible.

Prints, per planner and thread count (1, 2): the distribution of wall seconds per plan (median,
10th/90th percentile, max), the median CPU seconds per plan (thread time: on a loaded machine the
wall time includes waiting for a core, the CPU time does not), SLSQP iterations, starts optimised,
the fraction converged and feasible in its own model; the clairvoyant (time-varying) planner on 2
threads; the ratio of the medians planner / reference; the cost of one exact gradient against one
forward-difference gradient. Targets (issue 12): median <= 0.1 s per plan on 2 threads, clairvoyant
<= 1 s per plan. Writes the record ``results/benchmarks/bench_zermelo/`` (``benchmarks/records.py``), its
headline the planner's median seconds per plan against the reference's on 1 and 2 threads and the exact
gradient against forward differences. Asserts nothing.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.optimize import minimize

from records import Headline, machine, write_record

from urbannav_cli.common.config import load_config
from urbannav_cli.env.episodes import make_flow, sample_pairs
from urbannav_cli.zermelo import rollout as ro
from urbannav_cli.zermelo.blas import single_threaded_blas
from urbannav_cli.zermelo.planner import PlanResult, ZermeloProblem
from urbannav_cli.zermelo.plans import initial_states, plan_models, planning_snapshots

FD_STEP = 1e-6  # forward-difference step of the first planner (normalised variables), for the gradient timing


def solve_reference(problem: ZermeloProblem, model, state0, target) -> PlanResult:
    """The previous planner: the best ``problem.n_starts`` cold starts by initial cost, SLSQP on the
    unscaled J, the best feasible (else lowest-cost) solution kept."""
    tic = time.perf_counter()
    lo, hi = np.array(problem.bounds()).T
    guesses = problem.guesses(state0, target)
    order = np.argsort([problem.cost(g, model, state0, target) for g in guesses], kind="stable")
    grad = np.empty(problem.n_params)
    best = None

    def fun(p):
        j, _ = problem.cost_and_gradient(p, model, state0, target, grad)
        return j, grad.copy()

    for i in order[:problem.n_starts]:
        res = minimize(fun, guesses[i], jac=True, method="SLSQP", bounds=problem.bounds(),
                       options={"maxiter": problem.max_iterations, "ftol": problem.ftol})
        params = np.clip(res.x, lo, hi)
        j, j0 = problem.cost(params, model, state0, target), problem.cost(guesses[i], model, state0, target)
        ok = bool(res.success)
        if not np.isfinite(j) or j0 < j:
            params, j, ok = guesses[i], j0, False
        cand = (problem.feasible(params, model, state0, target), j, params, int(res.nit), ok, 1 + int(i))
        if best is None or (cand[0], -cand[1]) > (best[0], -best[1]):
            best = cand
    feasible, j, params, nit, ok, which = best
    return PlanResult(params, float(j), nit, ok, time.perf_counter() - tic, bool(feasible), which,
                      min(problem.n_starts, len(order)))


def timed(solve, problem, models, states, targets, threads):
    """[(PlanResult, CPU seconds)] of ``solve`` on every pair, ``threads`` pairs at a time."""

    def one(i):
        cpu = time.thread_time()
        res = solve(problem, models[i], states[i], targets[i])
        return res, time.thread_time() - cpu

    with single_threaded_blas(), ThreadPoolExecutor(threads) as pool:
        return list(pool.map(one, range(len(states))))


def planner(problem, model, state0, target):
    return problem.solve(model, state0, target)


def describe(name: str, out: list, wall: float) -> dict:
    """Print one line; returns its figures (``median``: the median wall seconds per plan)."""
    results = [r for r, _ in out]
    s = np.array([r.seconds for r in results])
    cpu = np.array([c for _, c in out])
    conv = np.array([r.converged for r in results])
    feas = np.array([r.feasible for r in results])
    print(f"  {name:<36} s/plan median {np.median(s):.4f}  p10 {np.percentile(s, 10):.4f}  "
          f"p90 {np.percentile(s, 90):.4f}  max {s.max():.4f}  (wall {wall / len(s):.4f} s/plan; CPU median "
          f"{np.median(cpu):.4f} p90 {np.percentile(cpu, 90):.4f}); "
          f"iterations {np.mean([r.iterations for r in results]):.1f}; "
          f"starts {np.mean([r.starts_run for r in results]):.2f}; converged {conv.mean():.1%}; "
          f"feasible {feas.mean():.1%}; both {(conv & feas).mean():.1%}")
    return {"median": float(np.median(s)), "p10": float(np.percentile(s, 10)), "p90": float(np.percentile(s, 90)),
            "max": float(s.max()), "wall_per_plan": wall / len(s), "cpu_median": float(np.median(cpu)),
            "cpu_p90": float(np.percentile(cpu, 90)), "iterations": float(np.mean([r.iterations for r in results])),
            "starts": float(np.mean([r.starts_run for r in results])), "converged": float(conv.mean()),
            "feasible": float(feas.mean()), "both": float((conv & feas).mean())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="config/config.yaml")
    ap.add_argument("--index", default=None, help="flow index directory (default: the analytic flow)")
    ap.add_argument("--pairs", type=int, default=40)
    ap.add_argument("--record", default=None, help="record path (default: a new file in results/benchmarks/bench_zermelo/)")
    args = ap.parse_args()
    started = machine()
    cfg = load_config(args.config)
    flow = make_flow(cfg, args.index, "test")
    pairs = sample_pairs(cfg, args.pairs, int(cfg["evaluate"]["seed"]), "test")
    problem = ZermeloProblem.from_config(cfg)
    states, targets = initial_states(pairs), pairs["target"]
    frozen = plan_models(flow, pairs, planning_snapshots(cfg, flow, args.pairs), "frozen-random")
    clairvoyant = plan_models(flow, pairs, np.asarray(pairs["snapshot"]), "clairvoyant")
    for solve in (planner, solve_reference):  # compile
        timed(solve, problem, frozen[:2], states[:2], targets[:2], 1)
    timed(planner, problem, clairvoyant[:1], states[:1], targets[:1], 1)
    print(f"{args.pairs} pairs of {args.config} ({'index ' + args.index if args.index else 'analytic flow'}):")
    medians, results = {}, {}
    for threads in (1, 2):
        for name, solve in (("planner", planner), ("reference", solve_reference)):
            tic = time.perf_counter()
            out = timed(solve, problem, frozen, states, targets, threads)
            figures = describe(f"{name}, {threads} thread(s)", out, time.perf_counter() - tic)
            results[f"{name}_{threads}_threads"] = figures
            medians[(name, threads)] = figures["median"]
    tic = time.perf_counter()
    out = timed(planner, problem, clairvoyant, states, targets, 2)
    results["clairvoyant_2_threads"] = describe("clairvoyant (time-varying), 2 thr.", out, time.perf_counter() - tic)
    what = f"{args.pairs} pairs of {args.config}, {'index ' + args.index if args.index else 'analytic flow'}"
    headline = []
    for threads in (1, 2):
        results[f"ratio_planner_reference_{threads}_threads"] = medians[("planner", threads)] / medians[("reference", threads)]
        headline.append(Headline.compare(
            f"Zermelo planner, median wall seconds per plan on {threads} thread(s) ({what}, frozen-random snapshots)",
            medians[("planner", threads)], "s", "the previous planner (unscaled J, no fallback starts), same run",
            medians[("reference", threads)], higher_is_better=False))
    for threads in (1, 2):
        print(f"median s/plan on {threads} thread(s): planner {medians[('planner', threads)]:.4f} "
              f"(target <= 0.1 on 2), reference {medians[('reference', threads)]:.4f} -> ratio planner/reference "
              f"{medians[('planner', threads)] / medians[('reference', threads)]:.2f}")
    # one gradient: exact forward mode against forward differences
    model, s0, tg = frozen[0], states[0], targets[0]
    params = problem.guesses(s0, tg)[0]
    grad = np.empty(problem.n_params)
    path = np.empty((problem.max_steps + 1, 3))
    reps = 100
    tic = time.perf_counter()
    for _ in range(reps):
        problem.cost_and_gradient(params, model, s0, tg, grad)
    t_exact = (time.perf_counter() - tic) / reps
    tic = time.perf_counter()
    for _ in range(reps):
        ro.plan_cost_and_gradient(params, problem.knots, s0, tg, model.data[0], model.origin, model.spacing,
                                  problem.buildings, problem.lower, problem.upper, problem.weights, FD_STEP, grad, path)
    t_fd = (time.perf_counter() - tic) / reps
    print(f"one gradient: exact forward mode {t_exact * 1e3:.3f} ms, forward differences {t_fd * 1e3:.3f} ms "
          f"-> ratio fd/exact {t_fd / t_exact:.2f}")
    results["gradient_ms"] = {"exact": t_exact * 1e3, "forward_differences": t_fd * 1e3, "ratio_fd_exact": t_fd / t_exact}
    headline.append(Headline.compare(
        f"Zermelo cost + gradient, exact forward mode ({problem.n_params} parameters, {args.config}; mean of {reps})",
        t_exact * 1e3, "ms", "forward differences, same run", t_fd * 1e3, higher_is_better=False))
    path = write_record("bench_zermelo", vars(args), results, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
