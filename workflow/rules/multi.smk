# Several UAVs in one airspace (issue 35, docs/multi.md): a profile whose env.airspace.n_uavs > 1
# (config/multi.yaml). The variants train together with rule train; every run, the agents trained
# alone (evaluate.airspace.alone_runs: another profile's train folder, flown zero-shot), the Zermelo
# plans made for each UAV alone (replayed open loop, zermelo; re-planned in receding horizon around the
# others' present positions, zermelo-mpc) and the straight line fly the fixed N-UAV sets of
# evaluate.airspace (urbannav evaluate-airspace); the report is the airspace report (urbannav report). Tables:
#   {RESULTS}/airspace/together/<variant>_s<seed>.csv, {RESULTS}/airspace/alone/<variant>_s<seed>.csv,
#   {RESULTS}/airspace/zermelo.csv, {RESULTS}/airspace/zermelo-mpc.csv, {RESULTS}/airspace/straight.csv

ALONE_RUNS = CFG["evaluate"]["airspace"].get("alone_runs")  # a train folder of runs made alone, or None
AIRSPACE_BASELINES = ["zermelo", "zermelo-mpc", "straight"]  # urbannav_cli.evaluate.airspace.BASELINES
AIRSPACE_PLANNED = ["zermelo", "zermelo-mpc"]  # the baselines flying the plans of rule zermelo_airspace
AIRSPACE_TABLES = ([f"{RESULTS}/airspace/together/{name}.csv" for name in RUN_NAMES]
                   + ([f"{RESULTS}/airspace/alone/{name}.csv" for name in RUN_NAMES] if ALONE_RUNS else [])
                   + [f"{RESULTS}/airspace/{method}.csv" for method in AIRSPACE_BASELINES])


rule zermelo_airspace:
    """Zermelo plans for every UAV-episode of the evaluate.airspace sets, each UAV alone."""
    input:
        index=f"{DATA}/index",
    output:
        plans=directory(f"{RESULTS}/zermelo_plans_airspace"),
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "zermelo", "evaluate"),
    log:
        f"{LOGS}/zermelo_airspace.log",
    benchmark:
        f"{BENCH}/zermelo_airspace.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["zermelo_airspace"].mem_mb,
        runtime=RESOURCES["zermelo_airspace"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav zermelo --config {params.cfg:q} --index {input.index:q} --airspace"
        " --out {output.plans:q} > {log:q} 2>&1"


rule evaluate_airspace_agent:
    """A run trained together (train/) or alone (evaluate.airspace.alone_runs, flown zero-shot) on the sets."""
    input:
        index=f"{DATA}/index",
        run=lambda w: f"{RESULTS}/train/{w.variant}_s{w.seed}" if w.group == "together" else
        f"{ALONE_RUNS}/{w.variant}_s{w.seed}",
    output:
        table=f"{RESULTS}/airspace/{{group}}/{{variant}}_s{{seed}}.csv",
    wildcard_constraints:
        group="together|alone",
        variant=VARIANT_PATTERN,
        seed=r"\d+",
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "evaluate"),
        alone=lambda w: ["--alone"] if w.group == "alone" else [],
    log:
        f"{LOGS}/airspace_{{group}}_{{variant}}_s{{seed}}.log",
    benchmark:
        f"{BENCH}/airspace_{{group}}_{{variant}}_s{{seed}}.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["evaluate_airspace"].mem_mb,
        runtime=RESOURCES["evaluate_airspace"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav evaluate-airspace --config {params.cfg:q} --method {wildcards.variant:q}"
        " {params.alone:q} --index {input.index:q} --checkpoint {input.run:q}/checkpoint.pt --out {output.table:q}"
        " > {log:q} 2>&1"


rule evaluate_airspace_baseline:
    """The Zermelo plans made alone, replayed or re-planned around the others, and the straight line,
    flown together on the sets."""
    input:
        index=f"{DATA}/index",
        plans=lambda w: [f"{RESULTS}/zermelo_plans_airspace"] if w.method in AIRSPACE_PLANNED else [],
    output:
        table=f"{RESULTS}/airspace/{{method}}.csv",
    wildcard_constraints:
        method="|".join(AIRSPACE_BASELINES),
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "zermelo", "evaluate"),
        plans=lambda w, input: ["--plans", input.plans[0]] if input.plans else [],
    log:
        f"{LOGS}/airspace_{{method}}.log",
    benchmark:
        f"{BENCH}/airspace_{{method}}.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["evaluate_airspace"].mem_mb,
        runtime=RESOURCES["evaluate_airspace"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav evaluate-airspace --config {params.cfg:q} --method {wildcards.method:q}"
        " {params.plans:q} --index {input.index:q} --out {output.table:q} > {log:q} 2>&1"


rule report:
    input:
        tables=AIRSPACE_TABLES,
        runs=RUN_DIRS,
    output:
        md=report(f"{RESULTS}/report.md", category="Report"),
        metrics=f"{RESULTS}/metrics.json",
        html=f"{RESULTS}/report.html",
        curves=report(f"{RESULTS}/learning_curves.png", category="Figures"),
        trajectories=report(f"{RESULTS}/airspace_trajectories.png", category="Figures"),
    params:
        cfg=CFG_PATH,
        settings=rerun_key("report"),
        results=lambda w, output: os.path.dirname(output.md),
        bench=BENCH,
    log:
        f"{LOGS}/report.log",
    benchmark:
        f"{BENCH}/report.tsv"
    threads: 1
    resources:
        mem_mb=RESOURCES["report"].mem_mb,
        runtime=RESOURCES["report"].runtime,
    conda:
        ENV_YAML
    shell:
        "urbannav report --config {params.cfg:q} --results {params.results:q} --bench-dir {params.bench:q}"
        " --out {params.results:q} > {log:q} 2>&1"
