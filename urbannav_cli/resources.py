"""What each workflow rule asks a scheduler for: memory (MB) and runtime (minutes), scaled with the
profile's sizes so that the same rules ask a cluster for sensible amounts at the default, paper-local
and paper scales; and the order the trainings start in.

The Snakefile (``workflow/rules/*.smk``) calls :func:`resources_for` and :func:`train_priority` and
holds no sizing of its own. Locally only ``mem_mb`` and the thread counts take effect (and only with
``--resources``); the slurm profile turns them into sbatch options. Sources of the constants are
given where they are set. A module beside ``cli.py``, above every stage package: it reads the block
layout (``blocks``), the flow-source rule (``common.sizes``, the rule ``make_flow`` follows) and the
influence diagnostic's copies (``evaluate``), and imports neither torch nor the flow package.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .blocks.layout import BlockLayout
from .common.sizes import MIB, dense_split_mb, fits_dense
from .common.variants import resolve_variant
from .common.vocabulary import Arch
from .evaluate import INFLUENCE_DENSE_COPIES


class Resources(NamedTuple):
    """A rule's request: ``mem_mb`` (MB, 2**20 bytes) and ``runtime`` (minutes)."""

    mem_mb: int
    runtime: int


def grid_points(cfg: dict) -> int:
    """Points of the structured grid (``grid.shape``)."""
    return math.prod(cfg["grid"]["shape"])


def grid_snapshot_mb(cfg: dict) -> float:
    """MB of one grid snapshot: float32 (u, v, w) + uint8 solid per point (grid/io.py)."""
    return grid_points(cfg) * 13 / MIB


def block_snapshot_mb(cfg: dict) -> float:
    """MB of one snapshot of the blocks: n_blocks padded blocks of float32 (u, v, w) (blocks/layout.py)."""
    layout = BlockLayout(tuple(cfg["grid"]["shape"]), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), int(cfg["blocks"]["size"]))
    return layout.n_blocks * layout.block_points**3 * 12 / MIB


def convert_ranks(cfg: dict) -> int:
    """MPI ranks of the ``convert`` job (``grid.mpi_ranks``, at least 1)."""
    return max(1, int(cfg["grid"]["mpi_ranks"]))


def convert_mb_per_rank(cfg: dict) -> int:
    """Memory (MB) of one ``convert`` rank: peak RSS 1.46 GB on a 250^3 grid (15.6 M points, 1 rank,
    the plan and two output buffers; benchmarks/bench_convert.py --paper-local, /usr/bin/time) ->
    ~100 B per point over ~0.5 GB of imports; 1.5x margin."""
    return int(1.5 * (512 + grid_points(cfg) * 100 / MIB))


def flow_mb(cfg: dict, split: str, copies: int = 1) -> int:
    """Memory (MB) of the flow a train/evaluate/zermelo job holds for ``split``: the dense split (every
    snapshot of it on the grid, float32 (u, v, w)) ``copies`` times, or the block pool (``flow.pool_mb``)
    once those exceed ``flow.dense_max_mb`` (:func:`~urbannav_cli.common.sizes.fits_dense`, the rule of
    ``make_flow``). On the pool, a consumer of several copies (the influence diagnostic) holds steady
    variants of one snapshot's blocks instead: at most 4 of them at once (the time mean being summed in
    float64 from one snapshot read, then the mean and one variant)."""
    lo, hi = cfg["snapshots"][split]
    dense = dense_split_mb(hi - lo, cfg["grid"]["shape"])
    if not fits_dense(cfg, dense, copies):
        return int(cfg["flow"]["pool_mb"] + (4 * block_snapshot_mb(cfg) if copies > 1 else 0))
    return int(copies * dense)


def _eval_minutes(cfg: dict) -> int:
    """Evaluation time: per pair, a few times the default profile's measured figures (1000 pairs:
    evaluate 5-66 s on 2 shared cores)."""
    return 20 + math.ceil(cfg["evaluate"]["n_pairs"] * 0.5 / 60)


def _eval(cfg: dict) -> Resources:
    return Resources(int(1.3 * (2000 + flow_mb(cfg, "test"))), _eval_minutes(cfg))


def _zermelo(cfg: dict) -> Resources:
    # planning time: per pair, a few times the default profile's (1000 pairs: 74-182 s on 2 shared cores)
    return Resources(_eval(cfg).mem_mb, 30 + math.ceil(cfg["evaluate"]["n_pairs"] * 1.0 / 60))


def airspace_episodes(cfg: dict) -> int:
    """UAV-episodes of the evaluation against N: ``n_airspaces`` × the sum of ``n_uavs_list``."""
    air = cfg["evaluate"]["airspace"]
    return int(air["n_airspaces"]) * sum(int(n) for n in air["n_uavs_list"])


def _airspace(cfg: dict, minutes_per_episode: float) -> Resources:
    """The evaluation against N, or its Zermelo plans: the test split, per UAV-episode the single-UAV
    figures (evaluation 0.5 s, planning 1 s a pair, a few times the measured ones)."""
    return Resources(_eval(cfg).mem_mb, 20 + math.ceil(airspace_episodes(cfg) * minutes_per_episode))


def _influence(cfg: dict, runs: int) -> Resources:
    """The influence diagnostic: the test split, its time mean and one variant at once; ``runs``
    evaluations of the test pairs."""
    return Resources(int(1.3 * (2000 + flow_mb(cfg, "test", copies=INFLUENCE_DENSE_COPIES))), _eval_minutes(cfg) * runs)


def _convert(cfg: dict) -> Resources:
    # 0.18 us per point and snapshot on one loaded core (bench_convert.py --paper-local), asked for with
    # a 3x margin, plus the plan build
    minutes = 15 + math.ceil(cfg["snapshots"]["count"] * grid_points(cfg) * 0.55e-6 / convert_ranks(cfg) / 60)
    return Resources(convert_ranks(cfg) * convert_mb_per_rank(cfg), minutes)


def _decompose(cfg: dict) -> Resources:
    # one grid snapshot in, its blocks out (one buffer), imports; writes at >= 20 MB/s
    grid, blocks = grid_snapshot_mb(cfg), block_snapshot_mb(cfg)
    return Resources(int(1.5 * (1000 + grid + blocks)), 15 + math.ceil(cfg["snapshots"]["count"] * (grid + blocks) / 20 / 60))


def _index(cfg: dict) -> Resources:
    # block bounds and centres, the KD-tree: kB per block; the block files are hashed at >= 200 MB/s
    return Resources(2000, 15 + math.ceil(cfg["snapshots"]["count"] * block_snapshot_mb(cfg) / 200 / 60))


def _train(cfg: dict) -> Resources:
    # + torch, the rollout buffers and the env batch. Time: at >= 500 steps/s (the default profile's
    # slowest variant, flow-gtrxl, made 1 M steps in 888 s = 1.1 k steps/s on 2 shared cores:
    # results/default/report.md), plus start-up.
    return Resources(int(1.3 * (3000 + flow_mb(cfg, "train"))),
                     30 + math.ceil(cfg["agents"]["ppo"]["total_timesteps"] / 500 / 60))


RULES = {
    "simulate": lambda cfg: Resources(4000, 60),
    "convert": _convert,
    "decompose": _decompose,
    "index": _index,
    "train": _train,
    "zermelo": _zermelo,
    "zermelo_model": _zermelo,
    "evaluate_agent": _eval,
    "evaluate_zermelo": _eval,
    "evaluate_straight": _eval,
    # each run in the real flow and in every influence.agent_flows variant
    "influence_agent": lambda cfg: _influence(cfg, 1 + len(cfg["influence"]["agent_flows"])),
    "influence": lambda cfg: _influence(cfg, 4),  # the straight line in the real flow and three variants
    "report": lambda cfg: Resources(2000, 20),
    "evaluate_zero_shot": lambda cfg: Resources(4000, 60),
    "zermelo_airspace": lambda cfg: _airspace(cfg, 1.0 / 60),
    "evaluate_airspace": lambda cfg: _airspace(cfg, 0.5 / 60),
}


def resources_for(cfg: dict, rule: str) -> Resources:
    """The :class:`Resources` (memory MB, runtime minutes) of workflow rule ``rule`` (a key of
    :data:`RULES`; the ``*_realisation`` copies of the data rules use their rule's) under the merged
    config ``cfg``."""
    if rule not in RULES:
        raise KeyError(f"resources_for: no resources for rule {rule!r}; expected one of {', '.join(RULES)}")
    return RULES[rule](cfg)


def train_gpus(cfg: dict) -> int:
    """GPUs of a training job: 1 for the PPO updates when ``agents.device`` is ``cuda``, else 0 (``auto``
    runs on whatever the node has)."""
    return 1 if cfg["agents"]["device"] == "cuda" else 0


# Archs from the longest training to the shortest (1 M steps, 2 threads alone, results/default of Dec 21:
# flow-gtrxl 1075 s, gtrxl 360 s, lstm 315 s; the study's mlp runs trained faster than its lstm runs).
# The longest trainings start first (longest-processing-time scheduling), so on 2 cores the flow-aware
# run does not wait behind the short ones.
TRAIN_LONGEST_FIRST = (Arch.FLOW_GTRXL, Arch.GTRXL, Arch.LSTM, Arch.MLP)


def train_priority(cfg: dict, variant: str) -> int:
    """Snakemake priority of the training job of ``variant``: longer trainings first (the order of
    :data:`TRAIN_LONGEST_FIRST`, by the variant's arch)."""
    arch, _ = resolve_variant(cfg, variant)
    return len(TRAIN_LONGEST_FIRST) - TRAIN_LONGEST_FIRST.index(arch)
