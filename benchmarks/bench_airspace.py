"""Env steps per second of the shared airspace (docs/multi.md) against the env with one UAV an airspace.

One UrbanFlowNavVec of 64 env rows (config/multi.yaml trains 16 airspaces x 4 UAVs) for each
``env.airspace`` of config/multi.yaml's env: n_uavs 1 (the reference: every UAV alone, the env as it
was before the airspace), n_uavs 4 with neighbours 0 (config/multi.yaml), n_uavs 4 with neighbours 3,
n_uavs 8 with neighbours 0; on one flow, with the same random actions and SAME_STEP autoreset (an
airspace restarts once all its UAVs ended), as training steps them. Each is reset with seed 0 and
stepped ``--steps`` steps, the best of ``--rounds`` passes alternating between the four (a loaded
machine drifts): on numba's threads in wall time (as training runs), then with ``parallel=False`` in
this process's CPU time (``time.process_time``: what other jobs on the machine disturb least). An
env step is one row's step, idle UAVs waiting for their airspace included (as training's step budget
counts them); the share of rows flown, and the flown UAV-steps per second, are printed beside. Then
``--rounds`` more alternating passes with the airspace hooks timed (``urbannav_cli.env.airspace``,
wrapped from outside: ``before_step``/``after_step``, the step's conflicts, rays among the others and
neighbours; ``draw_episodes``/``after_reset``/``finished``, the restarts): their share of a step's
time in the fastest of these passes. Without a pipeline index (``--index DIR``) the flow is the
packaged analytic flow. Writes the record ``results/benchmarks/bench_airspace/``
(``benchmarks/records.py``), its headline n_uavs 4, neighbours 0 against the reference in both
modes, in env steps and in flown UAV-steps; ``--note`` goes into it (say there whether the machine
was busy). Asserts nothing about time.

    .venv/bin/python benchmarks/bench_airspace.py [--steps 200] [--rounds 3] [--index DIR] [--note TEXT] [--record PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numba
import numpy as np

from bench_env import steps_per_second
from records import Headline, machine, write_record

from urbannav_cli.common.config import load_config
from urbannav_cli.env import UrbanFlowNavVec, make_flow
from urbannav_cli.env import airspace as A

PROFILE = Path(__file__).resolve().parents[1] / "config" / "multi.yaml"
# (name, n_uavs, neighbours); the first is the reference
AIRSPACES = (("alone", 1, 0), ("n4_k0", 4, 0), ("n4_k3", 4, 3), ("n8_k0", 8, 0))
# the airspace module's functions the env calls, by the part of the step they belong to
HOOKS = {"step": ("before_step", "after_step"), "restart": ("draw_episodes", "after_reset", "finished")}


class HookTimer:
    """Within ``with``: the seconds of ``clock`` spent in each of the :data:`HOOKS` (the env calls them
    as attributes of the module, so wrapping the attribute times every call) and the rows flown (the
    active rows as each step begins)."""

    def __init__(self, clock) -> None:
        self.clock = clock
        self.seconds = {name: 0.0 for names in HOOKS.values() for name in names}
        self.flown = 0
        self._saved: dict = {}

    def _timed(self, name: str, fn):
        def timed(*args, **kwargs):
            if name == "before_step":
                self.flown += int(args[0].active.sum())
            t = self.clock()
            out = fn(*args, **kwargs)
            self.seconds[name] += self.clock() - t
            return out
        return timed

    def __enter__(self) -> "HookTimer":
        for name in self.seconds:
            self._saved[name] = getattr(A, name)
            setattr(A, name, self._timed(name, self._saved[name]))
        return self

    def __exit__(self, *exc) -> None:
        for name, fn in self._saved.items():
            setattr(A, name, fn)


def hook_profile(venv, actions, clock) -> dict:
    """One pass of ``actions`` after a reset with seed 0 (its first step untimed, as
    :func:`steps_per_second`'s) with the airspace hooks timed in seconds of ``clock``: the step's time
    and the hooks' (ms per step), their shares, and the share of rows flown."""
    venv.reset(seed=0)
    venv.step(actions[0])
    with HookTimer(clock) as hooks:
        t = clock()
        for a in actions:
            venv.step(a)
        wall = clock() - t
    per_step = {part: sum(hooks.seconds[n] for n in names) / len(actions) for part, names in HOOKS.items()}
    step = wall / len(actions)
    return {"step_ms": step * 1e3, "step_hooks_ms": per_step["step"] * 1e3, "restart_hooks_ms": per_step["restart"] * 1e3,
            "step_hooks_share": per_step["step"] / step, "restart_hooks_share": per_step["restart"] / step,
            "hook_ms": {n: s / len(actions) * 1e3 for n, s in hooks.seconds.items()},
            "flown_share": hooks.flown / actions.shape[0] / actions.shape[1]}


def measure(flow, actions, parallel: bool, clock, rounds: int) -> dict:
    """Each of :data:`AIRSPACES` on ``flow``: the best env steps/s of ``rounds`` passes of ``actions``
    alternating between them, and its :func:`hook_profile` from the fastest of ``rounds`` more; with
    the ratios to the first (the reference), in env steps and in flown UAV-steps."""
    n = actions.shape[1]
    envs = {name: UrbanFlowNavVec(n, load_config(PROFILE, {"env": {"airspace": {"n_uavs": n_uavs, "neighbours": k}}}),
                                  flow=flow, parallel=parallel) for name, n_uavs, k in AIRSPACES}
    best = dict.fromkeys(envs, 0.0)
    for _ in range(rounds):
        for name, venv in envs.items():
            venv.reset(seed=0)
            best[name] = max(best[name], steps_per_second(venv, actions, clock=clock))
    profiles: dict = {}
    for _ in range(rounds):  # the least disturbed pass of each (the shortest step) gives its shares
        for name, venv in envs.items():
            prof = hook_profile(venv, actions, clock)
            if name not in profiles or prof["step_ms"] < profiles[name]["step_ms"]:
                profiles[name] = prof
    ref = AIRSPACES[0][0]
    ref_sps, ref_flown = best[ref], best[ref] * profiles[ref]["flown_share"]
    out = {}
    for name, n_uavs, k in AIRSPACES:
        sps, prof = best[name], profiles[name]
        flown = sps * prof["flown_share"]
        out[name] = {"n_uavs": n_uavs, "neighbours": k, "sps": sps, "ratio_to_reference": sps / ref_sps,
                     "flown_sps": flown, "flown_ratio_to_reference": flown / ref_flown, **prof}
    return out


def report(title: str, figures: dict) -> None:
    print(title)
    for name, n_uavs, k in AIRSPACES:
        f = figures[name]
        label = "n_uavs 1 (reference)   " if name == AIRSPACES[0][0] else f"n_uavs {n_uavs}, neighbours {k}"
        print(f"  {label}: {f['sps']:8.0f} env steps/s = {f['ratio_to_reference']:.2f} x reference; rows flown "
              f"{100 * f['flown_share']:3.0f} %, {f['flown_sps']:8.0f} flown UAV-steps/s = "
              f"{f['flown_ratio_to_reference']:.2f} x")
        print(f"      one step {f['step_ms']:.2f} ms: airspace step hooks {f['step_hooks_ms']:.3f} ms "
              f"({100 * f['step_hooks_share']:.1f} %), restart hooks {f['restart_hooks_ms']:.3f} ms "
              f"({100 * f['restart_hooks_share']:.1f} %)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=64, help="env rows (a multiple of every n_uavs measured)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3, help="alternating passes of the four airspaces")
    ap.add_argument("--index", default=None, help="pipeline index dir (default: the analytic flow)")
    ap.add_argument("--note", default="", help="a note for the record (e.g. what else ran on the machine)")
    ap.add_argument("--record", default=None,
                    help="record path (default: a new file in results/benchmarks/bench_airspace/)")
    args = ap.parse_args()
    started = machine()

    t = time.perf_counter()
    flow = make_flow(load_config(PROFILE), args.index, "train")
    build_s = time.perf_counter() - t
    source = f"dataset {args.index}" if args.index else "analytic flow"
    print(f"flow: {source}, {flow.data.shape[1:4]} points x {flow.n_times} snapshots, "
          f"{flow.data.nbytes / 2**20:.0f} MiB, built in {build_s:.1f} s")
    threads = numba.get_num_threads()
    results: dict = {"note": args.note, "profile": "config/multi.yaml", "numba_threads": threads,
                     "flow": {"points": [int(v) for v in flow.data.shape[1:4]], "snapshots": int(flow.n_times),
                              "mib": flow.data.nbytes / 2 ** 20, "build_s": build_s}}
    n = args.envs
    space = UrbanFlowNavVec(n, load_config(PROFILE), flow=flow).single_action_space
    actions = np.random.default_rng(0).uniform(space.low, space.high, (args.steps, n, 3)).astype(np.float32)
    actions[..., 0] = np.abs(actions[..., 0])  # mostly forward: episodes of realistic length (as bench_env)

    results["threads"] = measure(flow, actions, True, time.perf_counter, args.rounds)
    results["serial"] = measure(flow, actions, False, time.process_time, args.rounds)
    passes = f"best of {args.rounds} alternating passes of {args.steps} steps"
    report(f"UrbanFlowNavVec({n}), config/multi.yaml env, {threads} numba threads, wall time; {passes}:",
           results["threads"])
    report(f"the same, parallel=False, CPU time of this process (less disturbed by other jobs); {passes}:",
           results["serial"])

    env = f"UrbanFlowNavVec({n}) of {n // 4} airspaces x 4 UAVs, neighbours 0"
    alone = f"the same {n} rows with one UAV an airspace (n_uavs 1), same run"
    headline = []
    for mode, how in (("threads", f"{threads} numba threads, wall time"), ("serial", "parallel=False, CPU time")):
        f, ref = results[mode]["n4_k0"], results[mode][AIRSPACES[0][0]]
        what = f"config/multi.yaml env, {source}; {passes}"
        headline.append(Headline.compare(f"{env}, {how} ({what}; idle rows counted)", f["sps"], "env steps/s",
                                         alone, ref["sps"]))
        headline.append(Headline.compare(f"{env}, {how}, flown UAV-steps ({what}; the idle rows, "
                                         f"{100 - 100 * f['flown_share']:.0f} %, left out)", f["flown_sps"],
                                         "UAV-steps/s", alone, ref["flown_sps"]))
    path = write_record("bench_airspace", vars(args), results, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
