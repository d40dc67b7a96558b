# One training rule instance per (variant, seed) of RUNS (agents.variants and their seeds).


rule train:
    input:
        index=f"{DATA}/index",
    output:
        run=directory(f"{RESULTS}/train/{{variant}}_s{{seed}}"),
    wildcard_constraints:
        variant=VARIANT_PATTERN,
        seed=r"\d+",
    params:  # settings: hash of the config sections the stage reads (a change reruns it)
        cfg=CFG_PATH,
        settings=train_rerun_key,
    log:
        f"{LOGS}/train_{{variant}}_s{{seed}}.log",
    benchmark:
        f"{BENCH}/train_{{variant}}_s{{seed}}.tsv"
    threads: TRAIN_THREADS
    priority: train_priority
    resources:
        mem_mb=RESOURCES["train"].mem_mb,
        runtime=RESOURCES["train"].runtime,
        gpu=TRAIN_GPUS,  # 1 when agents.device is cuda: the slurm plugin asks for --gpus=1
    conda:
        ENV_YAML
    shell:
        "OMP_NUM_THREADS={threads} NUMBA_NUM_THREADS={threads} urbannav train --config {params.cfg:q}"
        " --variant {wildcards.variant:q} --seed {wildcards.seed:q} --index {input.index:q}"
        " --out {output.run:q} > {log:q} 2>&1"
