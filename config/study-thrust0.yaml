# The study profile (issue 13) under the recipe before agents.ppo.thrust_init (thrust_init 0: the untrained
# policy's mean thrust is 0), kept as the record of the drift basin (docs/agents.md): 17 runs made on
# Dec 18 and Dec 20 2026 under profile `study`, moved here from results/study when the default became 0.5.
# It differs from config/study.yaml only in the profile name, its results folder and thrust_init.
#   snakemake --cores 2 --configfile config/study-thrust0.yaml
# Every train and evaluate job is one (variant, seed) and resumable on its own, so the study can be run
# over several sittings. Variant names, labels and seeds: agents.variants (urbannav_cli/common/variants.py).
profile: study-thrust0
paths:
  data: data/default          # the default profile's dataset, reused as it is
  results: results/study-thrust0
agents:
  ppo: {thrust_init: 0.0, update_epochs: 10, num_minibatches: 4, learning_rate: 3.0e-4}   # the recipe of these runs
  variants:
    lstm: {seeds: [0, 1, 2, 3, 4]}
    gtrxl: {seeds: [0, 1, 2, 3, 4]}
    flow-gtrxl: {seeds: [0, 1, 2, 3, 4]}
    mlp: {arch: mlp, label: "PPO+MLP (no memory)", seeds: [0, 1, 2, 3, 4]}
    flow-gtrxl-nce0:          # λ = 0: no InfoNCE auxiliary loss
      arch: flow-gtrxl
      label: "Flow-aware, λ = 0"
      seeds: [0, 1, 2]
      set: {flow_gtrxl: {aux_coef: 0.0}}
    flow-gtrxl-zeroflow:      # flow_obs and flow_patch zeroed
      arch: flow-gtrxl
      label: "Flow-aware, flow zeroed"
      seeds: [0, 1, 2]
      set: {flow_gtrxl: {flow_input: zero}}
    flow-gtrxl-shuffled:      # flow inputs permuted between the UAVs of the batch every step
      arch: flow-gtrxl
      label: "Flow-aware, flow shuffled"
      seeds: [0, 1, 2]
      set: {flow_gtrxl: {flow_input: shuffle}}
    gtrxl-paperheads:         # the paper's heads: the memory output only
      arch: gtrxl
      label: "PPO+GTrXL, paper heads"
      seeds: [0, 1, 2]
      set: {ppo: {feedforward_skip: false}}
    flow-gtrxl-paperheads:
      arch: flow-gtrxl
      label: "Flow-aware, paper heads"
      seeds: [0, 1, 2]
      set: {ppo: {feedforward_skip: false}}
    flow-gtrxl-onboard:       # flow history = ground velocity − commanded air velocity, no flow patch
      arch: flow-gtrxl
      label: "Flow-aware, onboard sensing"
      seeds: [0, 1, 2]
      set: {flow_gtrxl: {flow_input: onboard}}
evaluate:
  zero_shot: [noise, wind]    # evaluate.conditions (defaults.yaml): noisy sensors, 20 % stronger wind
  realisation_seed: 1         # and an independent flow realisation: data/default-seed1 (simulate.seed 1)
