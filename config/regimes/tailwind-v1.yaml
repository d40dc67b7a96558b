# Regime screening (issue 30): tailwind, V_max/U_inf = 1.0, over the default dataset (no new simulation).
# max_steps by the rule fixed before the screening: a straight flight at full thrust in still air over
# the longest start-target distance (6.744 h) fits twice over: ceil(2 x 6.744 / (1.0 x 0.0875)) = 155.
# Screening runs the baselines only:
#   snakemake --cores 2 --configfile config/regimes/tailwind-v1.yaml -- <the screening targets of scripts/regime_screening.py>
profile: regime-tailwind-v1
paths:
  data: data/default
  results: results/regimes/tailwind-v1
env:
  speed_max: 1.0
  max_steps: 155
# Chosen by the screening (results/regimes/README.md, Dec 24 2026): the regime study trains here, under the
# default recipe: the variants of issue 30 with 3 seeds, 5 for the key comparison (flow-aware against
# its flow-zeroed twin).
# Budget: 2 M steps per run, by the budget rule of `urbannav regimes` (a regime's budget doubles when more
# than half of its runs still rise at its end): 21 of the 22 1 M runs did. Each 1 M run was continued by
# resume, as in tailwind-v0p67.yaml, which equals a 2 M run from the start bit for bit.
agents:
  ppo:
    total_timesteps: 2000000
  variants:
    mlp: {arch: mlp, label: "PPO+MLP (no memory)", seeds: [0, 1, 2]}
    lstm: {seeds: [0, 1, 2]}
    gtrxl: {seeds: [0, 1, 2]}
    flow-gtrxl: {seeds: [0, 1, 2, 3, 4]}
    flow-gtrxl-zeroflow: {arch: flow-gtrxl, label: "Flow-aware, flow zeroed", seeds: [0, 1, 2, 3, 4], set: {flow_gtrxl: {flow_input: zero}}}
    flow-gtrxl-onboard: {arch: flow-gtrxl, label: "Flow-aware, onboard sensing", seeds: [0, 1, 2], set: {flow_gtrxl: {flow_input: onboard}}}
