# Zermelo plans, zero-shot evaluation of every method on the same fixed test pairs, the report.

AGENT_TABLES = [f"{RESULTS}/eval/{name}.csv" for name in RUN_NAMES]
RUN_DIRS = [f"{RESULTS}/train/{name}" for name in RUN_NAMES]
ZERMELO_METHODS = ["zermelo", "zermelo-start", "zermelo-clairvoyant", "zermelo-mpc"]
BASELINE_TABLES = expand(f"{RESULTS}/eval/{{method}}.csv", method=ZERMELO_METHODS + ["straight"])
# method -> the plans directory it replays (urbannav zermelo --model ...; see urbannav_cli/zermelo/plans.py)
ZERMELO_PLANS = {"zermelo": "zermelo_plans", "zermelo-mpc": "zermelo_plans", "zermelo-start": "zermelo_plans_start",
                 "zermelo-clairvoyant": "zermelo_plans_clairvoyant"}


rule zermelo:
    input:
        index=f"{DATA}/index",
    output:
        plans=directory(f"{RESULTS}/zermelo_plans"),
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "zermelo", "evaluate"),
    log:
        f"{LOGS}/zermelo.log",
    benchmark:
        f"{BENCH}/zermelo.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["zermelo"].mem_mb,
        runtime=RESOURCES["zermelo"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav zermelo --config {params.cfg:q} --index {input.index:q}"
        " --out {output.plans:q} > {log:q} 2>&1"


rule zermelo_model:
    """Plans made in the start snapshot or in the true time-varying flow (the decomposition rows 3 and 5)."""
    input:
        index=f"{DATA}/index",
    output:
        plans=directory(f"{RESULTS}/zermelo_plans_{{model}}"),
    wildcard_constraints:
        model="start|clairvoyant",
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "zermelo", "evaluate"),
        model=lambda w: {"start": "frozen-start", "clairvoyant": "clairvoyant"}[w.model],
    log:
        f"{LOGS}/zermelo_{{model}}.log",
    benchmark:
        f"{BENCH}/zermelo_{{model}}.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["zermelo_model"].mem_mb,
        runtime=RESOURCES["zermelo_model"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav zermelo --config {params.cfg:q} --index {input.index:q}"
        " --model {params.model:q} --out {output.plans:q} > {log:q} 2>&1"


rule evaluate_agent:
    input:
        index=f"{DATA}/index",
        run=f"{RESULTS}/train/{{variant}}_s{{seed}}",
    output:
        table=f"{RESULTS}/eval/{{variant}}_s{{seed}}.csv",
    wildcard_constraints:
        variant=VARIANT_PATTERN,
        seed=r"\d+",
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "evaluate"),
    log:
        f"{LOGS}/evaluate_{{variant}}_s{{seed}}.log",
    benchmark:
        f"{BENCH}/evaluate_{{variant}}_s{{seed}}.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["evaluate_agent"].mem_mb,
        runtime=RESOURCES["evaluate_agent"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav evaluate --config {params.cfg:q} --method {wildcards.variant:q}"
        " --index {input.index:q} --checkpoint {input.run:q}/checkpoint.pt --out {output.table:q} > {log:q} 2>&1"


rule evaluate_zermelo:
    input:
        index=f"{DATA}/index",
        plans=lambda w: f"{RESULTS}/{ZERMELO_PLANS[w.method]}",
    output:
        table=f"{RESULTS}/eval/{{method}}.csv",
    wildcard_constraints:
        method="|".join(ZERMELO_METHODS),
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "zermelo", "evaluate"),
    log:
        f"{LOGS}/evaluate_{{method}}.log",
    benchmark:
        f"{BENCH}/evaluate_{{method}}.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["evaluate_zermelo"].mem_mb,
        runtime=RESOURCES["evaluate_zermelo"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav evaluate --config {params.cfg:q} --method {wildcards.method:q}"
        " --index {input.index:q} --plans {input.plans:q} --out {output.table:q} > {log:q} 2>&1"


rule evaluate_straight:
    input:
        index=f"{DATA}/index",
    output:
        table=f"{RESULTS}/eval/straight.csv",
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "evaluate"),
    log:
        f"{LOGS}/evaluate_straight.log",
    benchmark:
        f"{BENCH}/evaluate_straight.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["evaluate_straight"].mem_mb,
        runtime=RESOURCES["evaluate_straight"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav evaluate --config {params.cfg:q} --method straight --index {input.index:q}"
        " --out {output.table:q} > {log:q} 2>&1"


rule influence_agent:
    # one trained agent in the real test flow and each influence.agent_flows variant: a job per run,
    # so the study's diagnostic resumes run by run
    input:
        index=f"{DATA}/index",
        run=f"{RESULTS}/train/{{variant}}_s{{seed}}",
    output:
        record=f"{RESULTS}/influence_agents/{{variant}}_s{{seed}}.json",
    wildcard_constraints:
        variant=VARIANT_PATTERN,
        seed=r"\d+",
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "evaluate", "influence"),
    log:
        f"{LOGS}/influence_{{variant}}_s{{seed}}.log",
    benchmark:
        f"{BENCH}/influence_{{variant}}_s{{seed}}.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["influence_agent"].mem_mb,
        runtime=RESOURCES["influence_agent"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav influence --config {params.cfg:q} --index {input.index:q} --run {input.run:q}"
        " --out {output.record:q} > {log:q} 2>&1"


rule influence:
    # the straight line in every flow variant, the velocity change, and the agents' records merged
    input:
        index=f"{DATA}/index",
        records=[f"{RESULTS}/influence_agents/{name}.json" for name in RUN_NAMES],
    output:
        summary=f"{RESULTS}/influence/influence.json",
        outcomes=f"{RESULTS}/influence/outcomes.csv",
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "evaluate", "influence"),
        records=lambda w, input: [word for path in input.records for word in ("--record", path)],  # quoted one by one
        out=lambda w, output: os.path.dirname(output.summary),
    log:
        f"{LOGS}/influence.log",
    benchmark:
        f"{BENCH}/influence.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["influence"].mem_mb,
        runtime=RESOURCES["influence"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav influence --config {params.cfg:q} --index {input.index:q} {params.records:q}"
        " --out {params.out:q} > {log:q} 2>&1"


# A shared-airspace profile has its own report rule (workflow/rules/multi.smk).
if not MULTI:

    rule report:
        input:
            tables=AGENT_TABLES + BASELINE_TABLES,
            plans=sorted({f"{RESULTS}/{d}" for d in ZERMELO_PLANS.values()}),
            influence=f"{RESULTS}/influence/influence.json",
            runs=RUN_DIRS,
            zero_shot=lambda w: ZERO_SHOT_TABLES,  # workflow/rules/study.smk
        output:
            md=report(f"{RESULTS}/report.md", category="Report"),
            metrics=f"{RESULTS}/metrics.json",
            curves=report(f"{RESULTS}/learning_curves.png", category="Figures"),
            html=f"{RESULTS}/report.html",
            trajectories=report(
                expand(f"{RESULTS}/trajectories_{{method}}.png", method=VARIANTS + ZERMELO_METHODS + ["straight"]),
                category="Figures",
            ),
            influence=report(f"{RESULTS}/influence.png", category="Figures"),
            failure_maps=report(f"{RESULTS}/failure_maps.png", category="Figures"),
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
