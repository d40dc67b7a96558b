# Cluster profile (Snakemake >= 8 with `pip install snakemake-executor-plugin-slurm`):
#   snakemake --profile workflow/profiles/slurm --configfile config/paper.yaml
# Set your account/partition below. Resource names are the plugin's (snakemake-executor-plugin-slurm
# docs: slurm_account, slurm_partition, runtime in minutes, mem_mb, mem_mb_per_cpu, cpus_per_task,
# tasks, mpi).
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
  # Memory (mem_mb, MB), runtime (minutes), MPI tasks and GPUs come from the rules
  # (workflow/rules/*.smk), scaled with the profile's grid, snapshot count, training length and
  # agents.device (workflow/rules/common.smk "resources"); only what is site-specific is set here.
  convert:
    # MPI job: the rule asks for `tasks` = grid.mpi_ranks ranks (the rank count is stated only
    # there) and mem_mb_per_cpu per rank, and runs `{resources.mpi} -n {resources.tasks} urbannav
    # convert`; the plugin then submits `sbatch --ntasks=<ranks> --cpus-per-task=1 --mem-per-cpu <MB>`
    # and does not wrap the job in a one-task srun step. Each rank is single-threaded
    # (NUMBA_NUM_THREADS=1). Add e.g. `srun --mpi=pmix` if your site's srun needs a PMI flag for mpi4py.
    mpi: "srun"
    cpus_per_task: 1
# Threads per job (locally --cores; here the CPUs each job asks for: the plugin submits
# --cpus-per-task=<threads>, and the rules pass {threads} to numba/OpenMP). Training runs the env's
# numba threads beside torch; with agents.device: cuda the train rule also asks for gpu=1.
set-threads:
  simulate: 16
  train: 16
  zermelo: 8
  zermelo_model: 8
  evaluate_agent: 4
  evaluate_zermelo: 4
  influence: 4
