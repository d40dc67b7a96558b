# Shared settings: the resolved profile (defaults ← profile YAML), validated against the schema.
import os

import yaml

from urbannav_cli.common.atomic import atomic_file
from urbannav_cli.common.config import (FLOW_ENV_SECTIONS, defaults, deep_merge, read_yaml, section_hash,
                                        without_neutral_new_keys)
from urbannav_cli.common.config import validate as validate_config
from urbannav_cli.common.manifest import BENCHMARK_DIR, dataset_profile, manifest_root
from urbannav_cli.common.variants import resolve_variant, train_variants, variant_seeds
from urbannav_cli.resources import RULES as RESOURCE_RULES
from urbannav_cli.resources import convert_mb_per_rank, convert_ranks, resources_for, train_gpus
from urbannav_cli.resources import train_priority as _train_priority

# The profile files of this run (every --configfile, in order), else config/config.yaml.
PROFILE_FILES = list(workflow.overwrite_configfiles) or ["config/config.yaml"]
for _profile in PROFILE_FILES:
    read_yaml(_profile)  # refuses a repeated key, which Snakemake's own loader keeps silently
# Snakemake's merged config (every --configfile in order, then --config) over the packaged defaults.
CFG = deep_merge(defaults(), config)
# The packaged schema (urbannav_cli/common/config.schema.yaml) plus the cross-field rules:
# the same check every CLI stage runs.
validate_config(CFG, ", ".join(map(str, PROFILE_FILES)))

PROFILE = CFG["profile"]
DATA = CFG["paths"]["data"]
RESULTS = CFG["paths"]["results"]
LOGS = f"logs/{PROFILE}"
BENCH = BENCHMARK_DIR.format(profile=PROFILE)
# The trained variants (agents.variants, or agents.train_variants) and the (variant, seed) runs.
VARIANTS = train_variants(CFG)
RUNS = [(v, s) for v in VARIANTS for s in variant_seeds(CFG, v)]
RUN_NAMES = [f"{v}_s{s}" for v, s in RUNS]
VARIANT_PATTERN = "|".join(sorted(VARIANTS, key=len, reverse=True))  # longest first: flow-gtrxl-nce0 before flow-gtrxl
# A shared-airspace profile (env.airspace.n_uavs > 1, docs/multi.md): its evaluation and report are
# workflow/rules/multi.smk's.
MULTI = int(CFG["env"]["airspace"]["n_uavs"]) > 1
USER_CASE = CFG["paths"].get("case")  # a user's Nek5000 series: skips `simulate`
CASE = USER_CASE if USER_CASE else f"{DATA}/case/urban.nek5000"
CONVERT_RANKS = convert_ranks(CFG)  # ranks of the MPI `convert` job
ENV_YAML = "../envs/urbannav.yaml"


def write_merged_config(path, cfg):
    """Write ``cfg`` (the merged config this run planned with) to ``path`` as YAML, atomically and
    only when its content changed: every job of the run reads it with ``--config``, so a stage sees
    exactly what Snakemake planned with (all --configfile files and --config values, not only the
    last file). Jobs that Slurm starts re-parse this Snakefile with the same config and find the
    file unchanged. The path is fixed per profile, so it never triggers a rerun itself; what a job
    reads is in its ``settings`` hash (:func:`rerun_key`)."""
    header = "# Written by the Snakefile: the merged config of the last run (do not edit)."
    text = f"{header}\n{yaml.safe_dump(cfg, sort_keys=False)}"
    if os.path.exists(path):
        with open(path) as fh:
            if fh.read() == text:
                return
    with atomic_file(path) as tmp:
        tmp.write_text(text)


CFG_PATH = f"{LOGS}/config.yaml"
write_merged_config(CFG_PATH, CFG)
# The config path the data rules (simulate, convert, decompose, index) are given: keyed by the data
# directory, not the profile, so that a profile reusing another profile's dataset (config/study.yaml
# reads data/default) sees the same `cfg` parameter for those jobs and does not rerun them. What the
# data stages compute is covered by their `settings` hash, which such profiles share. It is its own
# file (never a profile's logs/<profile>/config.yaml, which it would overwrite); Snakemake's
# directory lock does not cover it (it is no job's output): its profile is the one that keeps the
# dataset's records (dataset_profile: data_manifest/default for data/default, whichever profile runs),
# so the data records of two runs at once, or of a profile reusing a dataset, land in one place.
DATA_CFG_PATH = f"logs/data/{os.path.basename(os.path.normpath(DATA))}/config.yaml"
DATA_PROFILE = dataset_profile(manifest_root(CFG), DATA, PROFILE)
write_merged_config(DATA_CFG_PATH, CFG if DATA_PROFILE == PROFILE else deep_merge(CFG, {"profile": DATA_PROFILE}))

# Execution knobs: how a job runs, not what it computes (same outputs for any value), so they are
# left out of the rerun triggers. agents.seeds lists the seeds of *other* train jobs (each job's own
# seed is its wildcard); grid.mpi_ranks only splits the snapshots of `convert` over ranks.
EXECUTION_KNOBS = {
    "grid": ("mpi_ranks", "temporary"),
    "agents": ("seeds", "torch_threads"),
    "zermelo": ("threads",),
    "flow": ("pool_mb", "cache_size", "dense_max_mb"),
}


def rerun_key(*sections):
    """The `settings` parameter that reruns a job when what it reads changes: a hash of the config
    ``sections`` the stage reads, without the :data:`EXECUTION_KNOBS` and the neutral new keys
    (``urbannav_cli.common.config.NEUTRAL_NEW_KEYS``)."""
    stripped = {s: without_neutral_new_keys({k: v for k, v in CFG[s].items() if k not in EXECUTION_KNOBS.get(s, ())},
                                            (s,))
                if isinstance(CFG.get(s), dict) else CFG.get(s) for s in sections}
    return section_hash(stripped, *sections)


def train_rerun_key(wildcards):
    """The `settings` of one training job: what `urbannav train --variant V` reads, i.e. the env
    sections and V's arch and resolved agents section (the registry itself, the execution knobs and
    agents.train_variants left out), so adding or relabelling another variant reruns nothing."""
    arch, agents = resolve_variant(CFG, wildcards.variant)
    skip = ("variants", "train_variants", *EXECUTION_KNOBS["agents"])
    own = {"env": rerun_key(*FLOW_ENV_SECTIONS), "arch": arch,
           "agents": without_neutral_new_keys({k: v for k, v in agents.items() if k not in skip}, ("agents",))}
    return section_hash(own, "env", "arch", "agents")


def _available_cores(default=2):
    """--cores when given; commands that set none (--report, --lint) plan with ``default``."""
    try:
        return max(1, int(workflow.cores))
    except Exception:  # snakemake raises when no --cores was given
        return default


THREADS = _available_cores()
# A training job's cores: its torch threads (agents.torch_threads, 1 by default). Rollout and update
# alternate in one process, so the env's numba steps run on the same cores between updates and a job
# never keeps more than these busy; on 2 cores two trainings then run at once. The update, ~90 % of a
# run, is single-threaded either way: on the same 2-core machine a flow-GTrXL 1 M-step run took 1075 s
# with 2 threads alone, and the study's flow-GTrXL ablations 1170-1211 s with 1 thread, two at once.
# `--set-threads train=N` (the slurm profile's 16) overrides it; the outputs do not depend on the
# thread count (docs/architecture.md "Determinism").
TRAIN_THREADS = min(THREADS, int(CFG["agents"]["torch_threads"]))
# Planning, evaluation and the influence diagnostic split their pairs over numba threads, with the same
# bits for any count (tests/test_determinism.py). A job asking for every core waits until no training
# holds one, so each asks for half the cores: on 2 cores they run one thread each beside a training,
# two at once otherwise. Measured on the default profile before this (Dec 21, 2 cores): the three
# Zermelo models waited for the flow-aware training's last minutes with one core idle.
ANALYSIS_THREADS = max(1, THREADS // 2)

def train_priority(wildcards):
    """Snakemake priority of one training job: longer trainings first (urbannav_cli.resources.train_priority)."""
    return _train_priority(CFG, wildcards.variant)


# The grid as a Snakemake temp() output (grid.temporary, e.g. the paper-local profile): deleted once
# decompose has written the blocks, so the run's disk peak is case + grid + blocks during decompose
# and case + blocks after it. The convert record carries grid.temporary, so `urbannav data verify`
# expects the grid gone; rule all then does not ask for it.
GRID_TEMP = bool(CFG["grid"]["temporary"])


def grid_output(path):
    return temp(directory(path)) if GRID_TEMP else directory(path)


# ---------------------------------------------------------------------------------- resources
# Per-job memory (MB) and runtime (minutes), scaled with the profile's sizes: urbannav_cli/resources.py
# (resources_for), which the rules read as RESOURCES[rule].mem_mb and RESOURCES[rule].runtime.
RESOURCES = {rule: resources_for(CFG, rule) for rule in RESOURCE_RULES}
CONVERT_MB_PER_RANK = convert_mb_per_rank(CFG)  # the slurm profile's mem_mb_per_cpu (one CPU per rank)
TRAIN_GPUS = train_gpus(CFG)  # 1 when agents.device is cuda


# ---- zero-shot evaluation (workflow/rules/study.smk; REALISATION*, REGIME_FILES, ZERMELO_PLANS are defined there and in
# evaluate.smk, read when Snakemake calls these) ----

def zero_shot_index(condition):
    """The flow index a condition is flown in (the realisation's own, else the training dataset's)."""
    return f"{REALISATION_DATA}/index" if condition == REALISATION else f"{DATA}/index"


def zero_shot_inputs(w):
    """Inputs of one zero-shot table: the flow index, and the run directory or the Zermelo plans."""
    inputs = {"index": zero_shot_index(w.condition), "trained": f"{DATA}/index"}
    if w.condition in REGIME_FILES:  # the regime's profile: a change to it re-flies the condition
        inputs["regime"] = REGIME_FILES[w.condition]
    if w.method in ZERMELO_PLANS:
        inputs["plans"] = f"{RESULTS}/{ZERMELO_PLANS[w.method]}"
    elif w.method != "straight":
        inputs["run"] = f"{RESULTS}/train/{w.method}"
    return inputs


def zero_shot_args(w, input):
    """The `urbannav evaluate` arguments of one zero-shot table, one word each (the rule quotes every
    one with ``{params.args:q}``, so a path with a space stays one argument)."""
    if w.method in ZERMELO_PLANS:
        return ["--method", w.method, "--plans", input.plans]
    if w.method == "straight":
        return ["--method", "straight"]
    variant = w.method.rsplit("_s", 1)[0]
    return ["--method", variant, "--checkpoint", f"{input.run}/checkpoint.pt", "--trained-index", input.trained]
