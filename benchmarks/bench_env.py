"""Env steps per second: the natively batched UrbanFlowNavVec against gymnasium's SyncVectorEnv.

Both run 64 UAVs with full physics (40 RK4 substeps with the flow at every stage, 45 rays) on the
default config's dataset-sized DenseFlow (113×49×33 points × 200 train snapshots). Without a
pipeline index (``--index DIR``) that DenseFlow is the packaged analytic flow. Prints the ratios
and a profile of where one batched step's time goes (flow queries, rays, the rest, Python).
With ``--index`` it also runs the same steps on the block pool (flow.dense_max_mb = 0, a warm pool
of ``--pool-mb``) and prints its steps/s as a ratio to the dense env of the same run, the pool's hit
rate and the peak RSS. Writes the record ``results/benchmarks/bench_env/`` (``benchmarks/records.py``),
its headline the batched env on all threads and on one against SyncVectorEnv and, with ``--index``,
the block pool against the dense env. Asserts nothing about time.

    .venv/bin/python benchmarks/bench_env.py [--envs 64] [--steps 200] [--index DIR [--pool-mb 2048]] [--record PATH]
"""

from __future__ import annotations

import argparse
import resource
import time

import gymnasium as gym
import numba
import numpy as np
from numba import njit

from records import Headline, machine, write_record

from urbannav_cli.common.config import load_config
from urbannav_cli.env import UrbanFlowNav, UrbanFlowNavVec, make_flow
from urbannav_cli.env import kernels as K
from urbannav_cli.flow.kernels import velocity_at


def steps_per_second(venv, actions, repeats=1, clock=time.perf_counter) -> float:
    """Best env steps (UAV-steps) per second over ``repeats`` passes of ``actions`` (steps, N, 3), in
    seconds of ``clock`` (wall time; ``time.process_time`` for this process's CPU time)."""
    venv.step(actions[0])
    best = 0.0
    for _ in range(repeats):
        t = clock()
        for a in actions:
            venv.step(a)
        best = max(best, actions.shape[0] * actions.shape[1] / (clock() - t))
    return best


def seconds_per_call(fn, reps) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps


@njit
def flow_queries(data, fg, points, times, out):
    for q in range(points.shape[0]):
        out[q, 0], out[q, 1], out[q, 2] = velocity_at(data, fg[0], fg[1], fg[2], fg[3], fg[4], fg[5], fg[6],
                                                      fg[7], points[q, 0], points[q, 1], points[q, 2], times[q])


@njit
def cast_all_rays(state, buildings, p, elevations, azimuths, rays):
    for i in range(state.shape[0]):
        K.sense(state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4], buildings, p, elevations,
                azimuths, rays[i])


def block_pool_figures(cfg: dict, args, actions, dense_flow) -> dict:
    """The same steps on the block pool (flow.dense_max_mb = 0) beside the dense env, passes of the two
    alternating (the best of each kept; a loaded machine drifts): a warm pool (a first, untimed pass of
    the same steps as the timed ones fills it; ``--pool-mb``), then the pool's hit rate, stall and prefetch loads, and this
    process's peak RSS; returns these figures."""
    n = args.envs
    block_cfg = {**cfg, "flow": {**cfg["flow"], "dense_max_mb": 0, "pool_mb": args.pool_mb}}
    flow = make_flow(block_cfg, args.index, "train")
    print(f"block pool vs dense, {args.rounds} alternating rounds of {len(actions)} steps:")
    figures: dict = {}
    for parallel in (True, False):
        dense = UrbanFlowNavVec(n, cfg, flow=dense_flow, parallel=parallel)
        venv = UrbanFlowNavVec(n, block_cfg, flow=flow, parallel=parallel)
        venv.reset(seed=0)  # warm-up pass: the very steps that are timed (steps_per_second's first step included),
        steps_per_second(venv, actions)  # so the pool holds the blocks those episodes read
        before = dict(flow.counts)
        best = {"dense": 0.0, "blocks": 0.0}
        for _ in range(args.rounds):
            for name, env in (("dense", dense), ("blocks", venv)):
                env.reset(seed=0)
                best[name] = max(best[name], steps_per_second(env, actions))
        warm = {k: flow.counts[k] - before[k] for k in before}
        hit = warm["hits"] / max(warm["needed"], 1)
        label = f"{numba.get_num_threads()} threads" if parallel else "parallel=False"
        print(f"UrbanFlowNavVec({n}), {label}: dense {best['dense']:8.0f}, blocks {best['blocks']:8.0f} env steps/s "
              f"= {best['blocks'] / best['dense']:.2f} x dense (target >= 0.6 x); timed passes: hit rate {hit:.4f}, "
              f"{warm['stall_loads']} stall loads, {warm['prefetch_loads']} prefetched")
        figures["threads" if parallel else "serial"] = {
            "numba_threads": numba.get_num_threads() if parallel else 1, "dense_sps": best["dense"],
            "blocks_sps": best["blocks"], "ratio_blocks_dense": best["blocks"] / best["dense"], "hit_rate": hit,
            "stall_loads": int(warm["stall_loads"]), "prefetch_loads": int(warm["prefetch_loads"])}
    stats = flow.stats()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 10
    print(f"  pool {stats['flow_pool_mb']:.0f} MB, {stats['flow_resident_mb']:.0f} MB resident (split {flow.dense_mb:.0f} "
          f"MB dense); since opening: hit rate {stats['flow_hit_rate']:.4f}, {stats['flow_stall_loads']} stall "
          f"loads, {stats['flow_prefetch_loads']} prefetched; peak RSS {rss:.0f} MB (the dense split included)")
    figures.update({"pool_mb": float(stats["flow_pool_mb"]), "resident_mb": float(stats["flow_resident_mb"]),
                    "dense_mb": float(flow.dense_mb), "hit_rate_since_open": float(stats["flow_hit_rate"]),
                    "stall_loads_since_open": int(stats["flow_stall_loads"]),
                    "prefetch_loads_since_open": int(stats["flow_prefetch_loads"]), "peak_rss_mb": rss})
    return figures


def block_headline(args, figures: dict) -> list[Headline]:
    """The block pool's steps/s against the dense env's, on all numba threads and on one."""
    return [Headline.compare(
        f"UrbanFlowNavVec({args.envs}) on the block pool, {label} ({args.index} train split, warm pool of "
        f"{figures['pool_mb']:.0f} MB; best of {args.rounds} alternating passes of {args.steps} steps)", f["blocks_sps"],
        "env steps/s", "the same env on the dense split, same run", f["dense_sps"])
        for label, f in ((f"{figures['threads']['numba_threads']} numba threads", figures["threads"]),
                         ("parallel=False", figures["serial"]))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--index", default=None, help="pipeline index dir (default: the analytic flow); with it the "
                    "block-pool figures are printed beside the dense ones")
    ap.add_argument("--pool-mb", type=float, default=2048, help="block pool for the block-pool figures (MB)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating dense/block passes")
    ap.add_argument("--blocks-only", action="store_true", help="with --index: only the dense/block comparison")
    ap.add_argument("--record", default=None, help="record path (default: a new file in results/benchmarks/bench_env/)")
    args = ap.parse_args()
    started = machine()

    cfg = load_config()
    t = time.perf_counter()
    flow = make_flow(cfg, args.index, "train")
    source = "pipeline index" if args.index else "analytic flow (no dataset given)"
    build_s = time.perf_counter() - t
    print(f"flow: {source}, {flow.data.shape[1:4]} points x {flow.n_times} snapshots, "
          f"{flow.data.nbytes / 2**20:.0f} MiB, built in {build_s:.1f} s")
    results: dict = {"flow": {"points": [int(v) for v in flow.data.shape[1:4]], "snapshots": int(flow.n_times),
                              "mib": flow.data.nbytes / 2 ** 20, "build_s": build_s}}
    n = args.envs
    rng = np.random.default_rng(0)
    venv = UrbanFlowNavVec(n, cfg, flow=flow)
    low, high = venv.single_action_space.low, venv.single_action_space.high
    actions = rng.uniform(low, high, (args.steps, n, 3)).astype(np.float32)
    actions[..., 0] = np.abs(actions[..., 0])  # mostly forward: episodes of realistic length

    threads = numba.get_num_threads()
    if args.blocks_only and args.index:
        results["block_pool"] = block_pool_figures(cfg, args, actions, flow)
        headline = block_headline(args, results["block_pool"])
        path = write_record("bench_env", vars(args), results, started, args.record, headline)
        print(f"record: {path}")
        return
    venv.reset(seed=0)
    batched = steps_per_second(venv, actions, repeats=2)
    serial = UrbanFlowNavVec(n, cfg, flow=flow, parallel=False)
    serial.reset(seed=0)
    batched_serial = steps_per_second(serial, actions, repeats=2)

    sync = gym.vector.SyncVectorEnv([lambda: UrbanFlowNav(cfg, flow=flow) for _ in range(n)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    sync.reset(seed=0)
    reference = steps_per_second(sync, actions[:max(20, args.steps // 4)])

    print(f"UrbanFlowNavVec({n}), {threads} numba threads : {batched:9.0f} env steps/s")
    print(f"UrbanFlowNavVec({n}), parallel=False    : {batched_serial:9.0f} env steps/s")
    print(f"SyncVectorEnv({n} x UrbanFlowNav)        : {reference:9.0f} env steps/s")
    print(f"ratio batched ({threads} threads) / SyncVectorEnv : {batched / reference:6.1f} x  (target >= 10 x)")
    print(f"ratio batched (1 thread) / SyncVectorEnv  : {batched_serial / reference:6.1f} x")
    print(f"best batched / 20k env steps/s target     : {max(batched, batched_serial) / 20000:6.2f}")
    results.update({"numba_threads": threads, "batched_sps": batched, "batched_serial_sps": batched_serial,
                    "sync_vector_env_sps": reference, "ratio_batched_sync": batched / reference,
                    "ratio_batched_serial_sync": batched_serial / reference,
                    "best_batched_over_20k": max(batched, batched_serial) / 20000})
    what = (f"{'dataset ' + args.index if args.index else 'analytic flow'}, {flow.data.shape[1]}x{flow.data.shape[2]}x"
            f"{flow.data.shape[3]} x {flow.n_times} snapshots; best of 2 passes of {args.steps} steps")
    headline = [Headline.compare(f"UrbanFlowNavVec({n}) batched env, {label} ({what})", value, "env steps/s",
                                 f"SyncVectorEnv of {n} UrbanFlowNav, same run", reference)
                for label, value in ((f"{threads} numba threads", batched), ("parallel=False", batched_serial))]
    if args.index:
        results["block_pool"] = block_pool_figures(cfg, args, actions, flow)
        headline += block_headline(args, results["block_pool"])

    # ---- profile of one step of n UAVs, all active, on one thread --------------------------------
    core = serial._core
    serial.reset(seed=1)
    a = core.checked_actions(actions[0])
    fields = ("state", "time", "steps", "d_target", "active", "ep_totals")
    saved = {f: getattr(core, f).copy() for f in fields}

    def restore():
        for f in fields:
            getattr(core, f)[...] = saved[f]

    def full_step():
        restore()
        core.step(a)

    def kernel_only():
        restore()
        core._step_kernel(core.active, a, core.state, core.ground_velocity, core.target, core.time,
                          core.steps, core.d_target, core.data, core.flow_geom, core.spec.buildings,
                          core.spec.params, core.spec.elevations, core.spec.azimuths, core.rays, core.obs,
                          core.flow_hist, core.patch, False, core.reward, core.terms, core.outcome,
                          core.energy, core.path, core.flow_now, core.ep_totals)

    per_uav = 4 * int(cfg["env"]["substeps"]) + 1
    queries = n * per_uav
    # the same number of queries along straight 2 U_inf paths from each UAV, in time order (the
    # access pattern of the RK4 loop)
    frac = np.tile(np.arange(per_uav) / per_uav, n)
    step_len = 2.0 * float(cfg["env"]["dt"])
    qpts = np.repeat(saved["state"][:, :3], per_uav, axis=0) + step_len * frac[:, None] * np.array([1.0, 0.0, 0.0])
    qt = np.repeat(saved["time"], per_uav) + frac * float(cfg["env"]["dt"])
    out = np.empty((queries, 3))
    t_restore = seconds_per_call(restore, 200)
    t_flow = seconds_per_call(lambda: flow_queries(core.data, core.flow_geom, qpts, qt, out), 20)
    rays = np.empty((n, core.spec.n_rays))
    t_rays = seconds_per_call(lambda: cast_all_rays(saved["state"], core.spec.buildings, core.spec.params,
                                                    core.spec.elevations, core.spec.azimuths, rays), 50)
    t_kernel = seconds_per_call(kernel_only, 20) - t_restore
    t_step = seconds_per_call(full_step, 20) - t_restore
    print(f"profile: one step of {n} UAVs on 1 thread = {t_step * 1e3:.2f} ms")
    print(f"  flow queries ({queries} = {n} x (4 RK4 stages x {cfg['env']['substeps']} substeps + 1)): "
          f"{t_flow * 1e3:.2f} ms ({100 * t_flow / t_step:.0f} %)")
    print(f"  rays ({n} x {core.spec.n_rays} + forward): {t_rays * 1e3:.3f} ms ({100 * t_rays / t_step:.1f} %)")
    rest = max(t_kernel - t_flow - t_rays, 0.0)
    print(f"  rest of the kernel (RK4 algebra, events, reward, obs): {rest * 1e3:.2f} ms "
          f"({100 * rest / t_step:.0f} %)")
    print(f"  Python around the kernel (action checks, totals): {(t_step - t_kernel) * 1e3:.3f} ms "
          f"({100 * (t_step - t_kernel) / t_step:.1f} %)")
    results["profile_ms"] = {"step": t_step * 1e3, "flow_queries": t_flow * 1e3, "queries": int(queries),
                             "rays": t_rays * 1e3, "rest_of_kernel": rest * 1e3, "python": (t_step - t_kernel) * 1e3}
    path = write_record("bench_env", vars(args), results, started, args.record, headline)
    print(f"record: {path}")


if __name__ == "__main__":
    main()
