# Zero-shot evaluation (issue 13): every trained run and every baseline on the same fixed test pairs,
#  - in each condition of evaluate.zero_shot (evaluate.conditions: sensor noise, a stronger wind), and
#  - when evaluate.realisation_seed = N, in an independent flow realisation: the dataset {DATA}-seed<N>,
#    simulated with simulate.seed N by the same data rules (their `use rule ... with:` copies below).
# Tables: {RESULTS}/zeroshot/<condition>/<method>[_s<seed>].csv. Nothing is retrained or re-planned:
# agents use the checkpoints trained on {DATA}, Zermelo its plans made there (zermelo-mpc re-plans in
# the flow it flies), so every row is zero-shot.

REALISATION_SEED = CFG["evaluate"]["realisation_seed"]
ZERO_SHOT = list(CFG["evaluate"]["zero_shot"])
for _name in ZERO_SHOT:
    if _name not in CFG["evaluate"]["conditions"]:
        raise ValueError(f"evaluate.zero_shot: {_name!r} is not in evaluate.conditions")
# condition -> the profile whose env it flies (evaluate.conditions.<name>.regime), an input of its tables
REGIME_FILES = {c: CFG["evaluate"]["conditions"][c]["regime"] for c in ZERO_SHOT
                if "regime" in CFG["evaluate"]["conditions"][c]}
REALISATION = None if REALISATION_SEED is None else f"seed{REALISATION_SEED}"
REALISATION_DATA = None if REALISATION is None else f"{DATA}-{REALISATION}"
ZERO_SHOT_CONDITIONS = ZERO_SHOT + ([REALISATION] if REALISATION else [])
ZERO_SHOT_METHODS = RUN_NAMES + ZERMELO_METHODS + ["straight"]
# a condition with a `regime` (another profile's env) flies the trained agents only
ZERO_SHOT_TABLES = [f"{RESULTS}/zeroshot/{c}/{m}.csv" for c in ZERO_SHOT_CONDITIONS
                    for m in (RUN_NAMES if c in REGIME_FILES else ZERO_SHOT_METHODS)]


rule evaluate_zero_shot:
    input:
        unpack(zero_shot_inputs),
    output:
        table=f"{RESULTS}/zeroshot/{{condition}}/{{method}}.csv",
    wildcard_constraints:
        condition="|".join(ZERO_SHOT_CONDITIONS) or "(?!)",
        method="|".join(sorted(ZERO_SHOT_METHODS, key=len, reverse=True)),
    params:
        cfg=CFG_PATH,
        settings=rerun_key(*FLOW_ENV_SECTIONS, "zermelo", "evaluate"),
        args=zero_shot_args,
        condition=lambda w: "nominal" if w.condition == REALISATION else w.condition,
    log:
        f"{LOGS}/zeroshot_{{condition}}_{{method}}.log",
    benchmark:
        f"{BENCH}/zeroshot_{{condition}}_{{method}}.tsv"
    threads: ANALYSIS_THREADS
    resources:
        mem_mb=RESOURCES["evaluate_zero_shot"].mem_mb,
        runtime=RESOURCES["evaluate_zero_shot"].runtime,
    conda:
        ENV_YAML
    shell:
        "NUMBA_NUM_THREADS={threads} urbannav evaluate --config {params.cfg:q} {params.args:q}"
        " --condition {params.condition:q} --index {input.index:q} --out {output.table:q} > {log:q} 2>&1"


if REALISATION:
    # The realisation's merged config: the run's, with simulate.seed N, its own data directory and a
    # profile name of its own (its manifest records go to data_manifest/<profile>-seed<N>/).
    REALISATION_CFG = deep_merge(CFG, {"profile": f"{PROFILE}-{REALISATION}", "paths": {"data": REALISATION_DATA},
                                       "simulate": {"seed": int(REALISATION_SEED)}})
    REALISATION_CFG_PATH = f"{LOGS}/config_{REALISATION}.yaml"
    write_merged_config(REALISATION_CFG_PATH, REALISATION_CFG)
    REALISATION_LOGS = f"{LOGS}/{REALISATION}"
    REALISATION_BENCH = BENCHMARK_DIR.format(profile=REALISATION_CFG["profile"])  # where `urbannav data settle` looks

    use rule simulate as simulate_realisation with:
        output:
            case=directory(f"{REALISATION_DATA}/case"),
        params:
            cfg=REALISATION_CFG_PATH,
            settings=section_hash(REALISATION_CFG, "domain", "snapshots", "simulate"),
        log:
            f"{REALISATION_LOGS}/simulate.log",
        benchmark:
            f"{REALISATION_BENCH}/simulate.tsv"

    use rule convert as convert_realisation with:
        input:
            case=f"{REALISATION_DATA}/case",
        output:
            grid=directory(f"{REALISATION_DATA}/grid"),
        params:
            cfg=REALISATION_CFG_PATH,
            settings=section_hash(REALISATION_CFG, "domain", "snapshots", "simulate", "grid"),
            series=f"{REALISATION_DATA}/case/urban.nek5000",
        log:
            f"{REALISATION_LOGS}/convert.log",
        benchmark:
            f"{REALISATION_BENCH}/convert.tsv"

    use rule decompose as decompose_realisation with:
        input:
            grid=f"{REALISATION_DATA}/grid",
        output:
            blocks=directory(f"{REALISATION_DATA}/blocks"),
        params:
            cfg=REALISATION_CFG_PATH,
            settings=section_hash(REALISATION_CFG, "blocks"),
        log:
            f"{REALISATION_LOGS}/decompose.log",
        benchmark:
            f"{REALISATION_BENCH}/decompose.tsv"

    use rule index as index_realisation with:
        input:
            blocks=f"{REALISATION_DATA}/blocks",
        output:
            index=directory(f"{REALISATION_DATA}/index"),
        params:
            cfg=REALISATION_CFG_PATH,
            settings=section_hash(REALISATION_CFG, "snapshots", "blocks"),
        log:
            f"{REALISATION_LOGS}/index.log",
        benchmark:
            f"{REALISATION_BENCH}/index.tsv"
