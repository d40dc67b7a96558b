# Several UAVs in one airspace (issue 35, docs/multi.md) in the paper's regime (config/regimes/tailwind-v2.yaml:
# V_max/U_inf = 2, 100 steps, the default recipe and budget, 1 M steps) over the default dataset, with
# airspaces of 4 UAVs: config/multi.yaml's study in the easy regime, beside the harder one it flies.
#   snakemake --cores 2 --configfile config/multi-paper.yaml
# trains the variants together, flies them, the tailwind-v2 runs trained alone (zero-shot) and the
# baselines on the fixed N-UAV sets of evaluate.airspace, and writes the report under results/multi-paper/.
profile: multi-paper
paths:
  data: data/default
  results: results/multi-paper
env:
  airspace:
    n_uavs: 4
    separation: 0.2
    on_conflict: end
    conflict_penalty: -50.0   # a conflict costs what a crash costs
    neighbours: 0             # the others are seen in the rays only, as by the agents trained alone
agents:
  variants:                   # shared-policy PPO, 1 M steps (the regime's budget), two seeds each
    mlp: {arch: mlp, label: "PPO+MLP (no memory)", seeds: [0, 1]}
    gtrxl: {seeds: [0, 1]}
    flow-gtrxl: {seeds: [0, 1]}
  train_variants: [mlp, gtrxl, flow-gtrxl]
evaluate:
  airspace:
    n_uavs_list: [1, 2, 4, 8]
    n_airspaces: 100          # 100, 200, 400, 800 UAV-episodes at N = 1, 2, 4, 8
    alone_runs: results/regimes/tailwind-v2/train   # its mlp, gtrxl, flow-gtrxl runs of seeds 0 and 1, trained alone
