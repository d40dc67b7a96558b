# The regime study (issue 30) in the paper's regime: tailwind, V_max/U_inf = 2, max_steps 100 (the
# default env), trained under the default recipe with the regime study's variants, so that it is one
# row of the regime map beside the other regimes. results/study stays the record of the previous recipe.
# The paper regime's agents are also flown zero-shot in the other regimes (evaluate.zero_shot).
#   snakemake --cores 2 --configfile config/regimes/tailwind-v2.yaml
profile: regime-tailwind-v2
paths:
  data: data/default
  results: results/regimes/tailwind-v2
agents:
  variants:
    mlp: {arch: mlp, label: "PPO+MLP (no memory)", seeds: [0, 1, 2]}
    lstm: {seeds: [0, 1, 2]}
    gtrxl: {seeds: [0, 1, 2]}
    flow-gtrxl: {seeds: [0, 1, 2, 3, 4]}
    flow-gtrxl-zeroflow: {arch: flow-gtrxl, label: "Flow-aware, flow zeroed", seeds: [0, 1, 2, 3, 4], set: {flow_gtrxl: {flow_input: zero}}}
    flow-gtrxl-onboard: {arch: flow-gtrxl, label: "Flow-aware, onboard sensing", seeds: [0, 1, 2], set: {flow_gtrxl: {flow_input: onboard}}}
evaluate:
  conditions:
    to-tailwind-v1: {regime: config/regimes/tailwind-v1.yaml}
    to-tailwind-v0p67: {regime: config/regimes/tailwind-v0p67.yaml}
    to-headwind-v2: {regime: config/regimes/headwind-v2.yaml}
  zero_shot: [to-tailwind-v1, to-tailwind-v0p67, to-headwind-v2]
