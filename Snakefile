# urbannav pipeline: simulate → convert → decompose → index → train ×3 / zermelo → evaluate → report.
# Rules only call the `urbannav` CLI; all logic lives in the package (docs/architecture.md).
# Every job reads the merged config of the run, logs/<profile>/config.yaml (workflow/rules/common.smk).
#   snakemake --cores 2                                   # default profile (config/config.yaml)
#   snakemake --cores 2 --configfile config/smoke.yaml    # smoke profile (CI, minutes)
#   snakemake --cores 2 --configfile config/study.yaml    # the study: seeds, ablations, zero-shot (hours)
#   snakemake --cores 2 --configfile config/multi.yaml    # several UAVs in one airspace (docs/multi.md)
#   snakemake --profile workflow/profiles/slurm --configfile config/paper.yaml   # cluster

from snakemake.utils import min_version, validate

min_version("8.0")

configfile: "config/config.yaml"


include: "workflow/rules/common.smk"
include: "workflow/rules/flow.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/study.smk"
if MULTI:
    include: "workflow/rules/multi.smk"

report: "workflow/report/workflow.rst"


# The data stages' outputs are targets too: Snakemake deletes an output before re-running its rule, so
# after an interrupted `--forcerun convert` the grid is gone while everything downstream is still
# there; as a target, the missing grid is rebuilt (and, being newer, re-runs its downstream stages)
# instead of "Nothing to be done".
localrules: all  # only collects the targets: never a cluster job


# A temporary grid (grid.temporary) is not a target: it is deleted once the blocks are written.
rule all:
    input:
        f"{RESULTS}/report.md",
        [] if GRID_TEMP else f"{DATA}/grid",
        f"{DATA}/blocks",
        f"{DATA}/index",
    default_target: True
