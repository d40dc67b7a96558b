# Data stages: the embedded simulation (unless the profile names a user case), SEM → grid,
# blocks and the KD-tree index.

if not USER_CASE:

    rule simulate:
        output:
            case=directory(f"{DATA}/case"),
        params:
            cfg=DATA_CFG_PATH,
            settings=rerun_key("domain", "snapshots", "simulate"),
        log:
            f"{LOGS}/simulate.log",
        benchmark:
            f"{BENCH}/simulate.tsv"
        threads: THREADS
        resources:
            mem_mb=RESOURCES["simulate"].mem_mb,
            runtime=RESOURCES["simulate"].runtime,
        conda:
            ENV_YAML
        shell:
            "NUMBA_NUM_THREADS={threads} urbannav simulate --config {params.cfg:q} --out {output.case:q} > {log:q} 2>&1"


rule convert:
    # An MPI job in Snakemake's documented pattern: `tasks` ranks started by the `mpi` launcher
    # (mpiexec here; the slurm profile sets `srun` and one CPU per rank). The rank count is stated
    # once, in grid.mpi_ranks; like the launcher it is a resource, not a rerun trigger: every rank
    # count writes the same bits.
    input:
        case=CASE if USER_CASE else f"{DATA}/case",
    output:
        grid=grid_output(f"{DATA}/grid"),  # temp() when grid.temporary (common.smk)
    params:
        cfg=DATA_CFG_PATH,
        settings=rerun_key("domain", "snapshots", "simulate", "grid"),
        series=CASE,
    log:
        f"{LOGS}/convert.log",
    benchmark:
        f"{BENCH}/convert.tsv"
    threads: CONVERT_RANKS  # local scheduling: one core per rank
    resources:
        mem_mb=RESOURCES["convert"].mem_mb,
        mem_mb_per_cpu=CONVERT_MB_PER_RANK,  # one CPU per rank (the slurm profile's cpus_per_task)
        runtime=RESOURCES["convert"].runtime,
        tasks=CONVERT_RANKS,
        mpi="mpiexec",
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS=1 {resources.mpi} -n {resources.tasks} urbannav convert --config {params.cfg:q}"
        " --case {params.series:q} --out {output.grid:q} > {log:q} 2>&1"


rule decompose:
    input:
        grid=f"{DATA}/grid",
    output:
        blocks=directory(f"{DATA}/blocks"),
    params:
        cfg=DATA_CFG_PATH,
        settings=rerun_key("blocks"),
    log:
        f"{LOGS}/decompose.log",
    benchmark:
        f"{BENCH}/decompose.tsv"
    threads: 1
    resources:
        mem_mb=RESOURCES["decompose"].mem_mb,
        runtime=RESOURCES["decompose"].runtime,
    conda:
        ENV_YAML
    shell:
        "urbannav decompose --config {params.cfg:q} --grid {input.grid:q} --out {output.blocks:q} > {log:q} 2>&1"


rule index:
    input:
        blocks=f"{DATA}/blocks",
    output:
        index=directory(f"{DATA}/index"),
    params:
        cfg=DATA_CFG_PATH,
        settings=rerun_key("snapshots", "blocks"),
    log:
        f"{LOGS}/index.log",
    benchmark:
        f"{BENCH}/index.tsv"
    threads: 1
    resources:
        mem_mb=RESOURCES["index"].mem_mb,
        runtime=RESOURCES["index"].runtime,
    conda:
        ENV_YAML
    shell:
        "urbannav index --config {params.cfg:q} --blocks {input.blocks:q} --out {output.index:q} > {log:q} 2>&1"
