"""``urbannav zermelo``: plan Zermelo's optimal navigation for the evaluation pairs (cached per pair)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer

from ..common.atomic import atomic_dir
from ..common.config import FLOW_ENV_SECTIONS, load_config, section_hash
from ..common.errors import fail
from ..common.manifest import write_record
from ..common.progress import make_progress, summary
from ..env.episodes import make_flow, sample_pairs
from .plans import MODELS, make_plans, plan_config_hash, previous_plans, write_plans


def command(
    config: Path = typer.Option(..., "--config", help="Profile YAML (config/*.yaml)."),
    out: Path = typer.Option(..., "--out", help="Plans directory (plans.npz, plans.json); its plans are the cache."),
    index: Optional[Path] = typer.Option(None, "--index", help="Flow index directory (default: the analytic flow)."),
    n_pairs: Optional[int] = typer.Option(None, "--n-pairs", help="Pairs to plan (default: evaluate.n_pairs)."),
    model: str = typer.Option("frozen-random", "--model",
                              help="Planning model: " + ", ".join(MODELS) + " (frozen-random is the paper's)."),
    airspace: bool = typer.Option(False, "--airspace", help="Plan every UAV-episode of the evaluate.airspace sets, "
                                                            "each UAV alone (for `urbannav evaluate-airspace`)."),
) -> None:
    """B-spline controls minimising J (multi-start SLSQP, exact gradients), trilinear in space, in one
    random frozen test snapshot per pair (default), the start snapshot, or the time-varying flow."""
    cfg = load_config(config)
    pairs = None
    if airspace:  # the sets of the evaluation against N, planned under the profile flown by one UAV alone
        from ..evaluate.airspace import all_sets, alone_config

        if n_pairs is not None:
            fail("--n-pairs: not with --airspace (the evaluate.airspace sets fix the pairs)")
        cfg = alone_config(cfg)
        pairs = all_sets(cfg)[0]
    n = int(len(pairs["start"]) if pairs is not None else cfg["evaluate"]["n_pairs"] if n_pairs is None else n_pairs)
    if n < 1:
        fail(f"--n-pairs {n}: expected a positive number of pairs")
    if model not in MODELS:
        fail(f"--model {model!r}: expected one of {', '.join(MODELS)}")
    tic = time.perf_counter()
    # the whole run holds the write lock of ``out`` (a second zermelo into it is refused at once);
    # the old plans stay readable as the cache until the new folder replaces them
    with atomic_dir(out) as tmp:
        if pairs is None:
            pairs = sample_pairs(cfg, n, int(cfg["evaluate"]["seed"]), split="test")
        flow = make_flow(cfg, index, split="test")
        cache = previous_plans(out)
        with make_progress() as progress:
            task = progress.add_task("zermelo plans", total=n)
            arrays, stats = make_plans(cfg, flow, pairs, model=model, cache=cache,
                                       threads=int(cfg["zermelo"]["threads"]), on_done=lambda: progress.advance(task))
        meta = {"config_hash": plan_config_hash(cfg), "evaluate_seed": int(cfg["evaluate"]["seed"]),
                "zermelo": cfg["zermelo"], "flow_first_snapshot": int(flow.first_snapshot),
                "flow_n_snapshots": int(flow.n_times), **{k: v for k, v in stats.items() if k != "wall_s_per_plan"}}
        write_plans(tmp, arrays, meta)
    stage = ("zermelo" if model == "frozen-random" else f"zermelo-{model}") + ("-airspace" if airspace else "")
    sets = {"airspace": cfg["evaluate"]["airspace"]} if airspace else {}
    write_record(cfg, stage, params={"n_pairs": n, "model": model, **sets, "evaluate_seed": int(cfg["evaluate"]["seed"]),
                                     "zermelo": cfg["zermelo"],
                                     "settings": section_hash(cfg, *FLOW_ENV_SECTIONS, "zermelo", "evaluate"), **stats},
                 inputs=[index] if index is not None else [], outputs=[out])  # the config: "settings"
    summary("zermelo", f"{n} {model} plans ({stats['cached']} cached, {stats['solved']} solved, "
                       f"{stats['wall_s_per_plan']:.3f} s wall per solved plan, median "
                       f"{stats['median_s_per_plan']:.3f} s per solve, "
                       f"{stats['mean_iterations']:.1f} SLSQP iterations on average; "
                       f"{stats['converged']} converged, {stats['feasible']} feasible in their own model), "
                       f"{time.perf_counter() - tic:.1f} s → {out}")
