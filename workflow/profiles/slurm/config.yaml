# Cluster profile (Snakemake >= 8 with `pip install snakemake-executor-plugin-slurm`):
#   snakemake --profile workflow/profiles/slurm --configfile config/paper.yaml
# Set your account/partition below. MPI `convert` runs as `srun -n <grid.mpi_ranks>` inside its job.
executor: slurm
jobs: 50
latency-wait: 60
rerun-incomplete: true
printshellcmds: true
default-resources:
  slurm_account: "your_account"
  slurm_partition: "main"
  mem_mb: 8000
  runtime: 120
set-resources:
  convert:
    tasks: 32
    mem_mb_per_cpu: 4000
  train:
    cpus_per_task: 16
    runtime: 1440
