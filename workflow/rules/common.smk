# Shared settings: the resolved profile (defaults ← profile YAML), validated against the schema.
import os

import yaml

from urbannav_cli.common.atomic import atomic_file
from urbannav_cli.common.config import defaults, deep_merge, read_yaml, section_hash
from urbannav_cli.common.config import validate as validate_config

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
BENCH = f"{LOGS}/bench"
VARIANTS = ["lstm", "gtrxl", "flow-gtrxl"]
SEEDS = CFG["agents"]["seeds"]
USER_CASE = CFG["paths"].get("case")  # a user's Nek5000 series: skips `simulate`
CASE = USER_CASE if USER_CASE else f"{DATA}/case/urban.nek5000"
CONVERT_RANKS = max(1, int(CFG["grid"]["mpi_ranks"]))  # ranks of the MPI `convert` job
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

# Execution knobs: how a job runs, not what it computes (same outputs for any value), so they are
# left out of the rerun triggers. agents.seeds lists the seeds of *other* train jobs (each job's own
# seed is its wildcard); grid.mpi_ranks only splits the snapshots of `convert` over ranks.
EXECUTION_KNOBS = {
    "grid": ("mpi_ranks",),
    "agents": ("seeds", "torch_threads"),
    "zermelo": ("threads",),
    "flow": ("pool_mb", "cache_size", "dense_max_mb"),
}


def rerun_key(*sections):
    """The `settings` parameter that reruns a job when what it reads changes: a hash of the config
    ``sections`` the stage reads, without the :data:`EXECUTION_KNOBS`."""
    stripped = {s: {k: v for k, v in CFG[s].items() if k not in EXECUTION_KNOBS.get(s, ())}
                if isinstance(CFG.get(s), dict) else CFG.get(s) for s in sections}
    return section_hash(stripped, *sections)


def _available_cores(default=2):
    """--cores when given; commands that set none (--report, --lint) plan with ``default``."""
    try:
        return max(1, int(workflow.cores))
    except Exception:  # snakemake raises when no --cores was given
        return default


THREADS = _available_cores()
