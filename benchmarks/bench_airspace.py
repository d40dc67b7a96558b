"""Env steps per second of the shared airspace (docs/multi.md) against the env with one UAV an airspace.

One UrbanFlowNavVec of 64 env rows (config/multi.yaml trains 16 airspaces x 4 UAVs) for each
``env.airspace`` of config/multi.yaml's env: n_uavs 1 (the reference: every UAV alone, the env as it
was before the airspace), n_uavs 4 with neighbours 0 (config/multi.yaml), n_uavs 4 with neighbours 3,
n_uavs 8 with neighbours 0; on one flow, with the same random actions, SAME_STEP autoreset (an
airspace restarts once all its UAVs ended) and numba threads, as training steps them. Each is reset
with seed 0 and stepped ``--steps`` steps, the best of ``--rounds`` passes alternating between the
four (a loaded machine drifts). An env step is one row's step, idle UAVs waiting for their airspace
included (as training's step budget counts them); the share of rows flown, and the flown UAV-steps
per second, are printed beside. Then ``--rounds`` more alternating passes with the airspace hooks
timed (``urbannav_cli.env.airspace``, wrapped from outside: ``before_step``/``after_step``, the
step's conflicts, rays among the others and neighbours; ``draw_episodes``/``after_reset``/
``finished``, the restarts): their share of a step's time in the fastest of these passes. Without a
pipeline index (``--index DIR``) the flow is the packaged analytic flow. Writes the record
``results/benchmarks/bench_airspace/`` (``benchmarks/records.py``), its headline n_uavs 4,
neighbours 0 against the reference, in env steps and in flown UAV-steps; ``--note`` goes into it
(say there whether the machine was busy). Asserts nothing about time.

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
    """Within ``with``: the wall seconds spent in each of the :data:`HOOKS` (the env calls them as
    attributes of the module, so wrapping the attribute times every call) and the rows flown (the
    active rows as each step begins)."""

    def __init__(self) -> None:
        self.seconds = {name: 0.0 for names in HOOKS.values() for name in names}
        self.flown = 0
        self._saved: dict = {}

    def _timed(self, name: str, fn):
        def timed(*args, **kwargs):
            if name == "before_step":
                self.flown += int(args[0].active.sum())
            t = time.perf_counter()
            out = fn(*args, **kwargs)
            self.seconds[name] += time.perf_counter() - t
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


def hook_profile(venv, actions) -> dict:
    """One pass of ``actions`` after a reset with seed 0 (its first step untimed, as
    :func:`steps_per_second`'s) with the airspace hooks timed: the step's time and the hooks' (ms per
    step), their shares, and the share of rows flown."""
    venv.reset(seed=0)
    venv.step(actions[0])
    with HookTimer() as hooks:
        t = time.perf_counter()
        for a in actions:
            venv.step(a)
        wall = time.perf_counter() - t
    per_step = {part: sum(hooks.seconds[n] for n in names) / len(actions) for part, names in HOOKS.items()}
    step = wall / len(actions)
    return {"step_ms": step * 1e3, "step_hooks_ms": per_step["step"] * 1e3, "restart_hooks_ms": per_step["restart"] * 1e3,
            "step_hooks_share": per_step["step"] / step, "restart_hooks_share": per_step["restart"] / step,
            "hook_ms": {n: s / len(actions) * 1e3 for n, s in hooks.seconds.items()},
            "flown_share": hooks.flown / actions.shape[0] / actions.shape[1]}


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

    base = load_config(PROFILE)
    t = time.perf_counter()
    flow = make_flow(base, args.index, "train")
    build_s = time.perf_counter() - t
    source = f"dataset {args.index}" if args.index else "analytic flow"
    print(f"flow: {source}, {flow.data.shape[1:4]} points x {flow.n_times} snapshots, "
          f"{flow.data.nbytes / 2**20:.0f} MiB, built in {build_s:.1f} s")
    results: dict = {"note": args.note, "profile": "config/multi.yaml", "numba_threads": numba.get_num_threads(),
                     "flow": {"points": [int(v) for v in flow.data.shape[1:4]], "snapshots": int(flow.n_times),
                              "mib": flow.data.nbytes / 2 ** 20, "build_s": build_s}}
    n = args.envs
    envs = {}
    for name, n_uavs, k in AIRSPACES:
        cfg = load_config(PROFILE, {"env": {"airspace": {"n_uavs": n_uavs, "neighbours": k}}})
        envs[name] = UrbanFlowNavVec(n, cfg, flow=flow)
    reference = envs[AIRSPACES[0][0]]
    rng = np.random.default_rng(0)
    low, high = reference.single_action_space.low, reference.single_action_space.high
    actions = rng.uniform(low, high, (args.steps, n, 3)).astype(np.float32)
    actions[..., 0] = np.abs(actions[..., 0])  # mostly forward: episodes of realistic length (as bench_env)

    best = dict.fromkeys(envs, 0.0)
    for _ in range(args.rounds):
        for name, venv in envs.items():
            venv.reset(seed=0)
            best[name] = max(best[name], steps_per_second(venv, actions))
    profiles: dict = {}
    for _ in range(args.rounds):  # the least disturbed pass of each (the shortest step) gives its shares
        for name, venv in envs.items():
            prof = hook_profile(venv, actions)
            if name not in profiles or prof["step_ms"] < profiles[name]["step_ms"]:
                profiles[name] = prof

    ref_sps = best[AIRSPACES[0][0]]
    ref_flown = ref_sps * profiles[AIRSPACES[0][0]]["flown_share"]
    print(f"UrbanFlowNavVec({n}), {numba.get_num_threads()} numba threads, config/multi.yaml env; best of "
          f"{args.rounds} alternating passes of {args.steps} steps:")
    results["airspaces"] = {}
    for name, n_uavs, k in AIRSPACES:
        sps, prof = best[name], profiles[name]
        flown = sps * prof["flown_share"]
        label = "n_uavs 1 (reference)   " if name == AIRSPACES[0][0] else f"n_uavs {n_uavs}, neighbours {k}"
        print(f"  {label}: {sps:8.0f} env steps/s = {sps / ref_sps:.2f} x reference; rows flown "
              f"{100 * prof['flown_share']:3.0f} %, {flown:8.0f} flown UAV-steps/s = {flown / ref_flown:.2f} x")
        print(f"      one step {prof['step_ms']:.2f} ms: airspace step hooks {prof['step_hooks_ms']:.3f} ms "
              f"({100 * prof['step_hooks_share']:.1f} %), restart hooks {prof['restart_hooks_ms']:.3f} ms "
              f"({100 * prof['restart_hooks_share']:.1f} %)")
        results["airspaces"][name] = {"n_uavs": n_uavs, "neighbours": k, "sps": sps, "ratio_to_reference": sps / ref_sps,
                                      "flown_sps": flown, "flown_ratio_to_reference": flown / ref_flown, **prof}
    env = f"UrbanFlowNavVec({n}) of {n // 4} airspaces x 4 UAVs, neighbours 0"
    how = (f"config/multi.yaml env, {source}, {numba.get_num_threads()} numba threads; best of {args.rounds} "
           f"alternating passes of {args.steps} steps")
    alone = f"the same {n} rows with one UAV an airspace (n_uavs 1), same run"
    flown = results["airspaces"]["n4_k0"]["flown_sps"]
    headline = [Headline.compare(f"{env} ({how}; idle rows counted)", best["n4_k0"], "env steps/s", alone, ref_sps),
                Headline.compare(f"{env}, flown UAV-steps ({how}; the idle rows, {100 - 100 * flown / best['n4_k0']:.0f} "
                                 f"%, left out)", flown, "UAV-steps/s", alone, ref_flown)]
    path = write_record("bench_airspace", vars(args), results, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
