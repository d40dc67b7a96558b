# The training-recipe measurement (docs/agents.md, "The recipe: learning against wall time"): the
# study's four variants, each under two candidate recipes with fewer and larger gradient steps per
# rollout than the old one (10 epochs x 4 minibatches = 40 steps of 1024 samples), on the default
# dataset, in the paper's regime, at the study's budget (1 M steps). The old recipe's runs are the
# committed study (results/study/train). The rule, fixed before the runs: a candidate keeps the
# learning when, for every variant, its test success is within 0.5 points of the study's mean and
# its env steps to 0.95 training success are within 1.25x the study's median; of the candidates that
# keep it on seed 0, the one with the least training wall time becomes the default and is run on
# seeds 1 and 2 as well. Seed 0 (Dec 24 2026) left no candidate keeping it for all four variants:
# e4m4 kept it for three (the MLP's steps to 0.95 were 1.47x), e4m2 for one (the LSTM); e4m4, also the
# faster in total wall time, was then run on seeds 1 and 2, and the verdict is on its three seeds
# (results/recipe-speed/README.md). On three seeds e4m4 kept the test success of all four variants but
# not the steps to 0.95 of the MLP (1.42x) and PPO+GTrXL (1.27x); its updates were smaller than the
# old recipe's (approximate KL 0.003-0.006 per iteration, study 0.009; clip fraction 0.03-0.07 against
# 0.13). So a third candidate, fixed before its runs: e4m4 at twice the learning rate (e4m4lr6,
# 6e-4), run on seeds 0-2 at once. It replaces e4m4 if it keeps the learning for more of the four
# variants on three seeds; if both keep it for all four, the one with less training wall time wins.
# It kept the learning of all four (the MLP's steps to 0.95 at 1.25x, the limit) and is the default
# since Dec 24 2026.
#   snakemake --cores 2 --configfile config/recipe-speed.yaml
profile: recipe-speed
paths:
  data: data/default          # the default profile's dataset, reused as it is
  results: results/recipe-speed
agents:
  variants:
    mlp-e4m4: {arch: mlp, label: "PPO+MLP, 4 epochs x 4 minibatches", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 4, learning_rate: 3.0e-4}}}
    lstm-e4m4: {arch: lstm, label: "PPO+LSTM, 4 epochs x 4 minibatches", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 4, learning_rate: 3.0e-4}}}
    gtrxl-e4m4: {arch: gtrxl, label: "PPO+GTrXL, 4 epochs x 4 minibatches", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 4, learning_rate: 3.0e-4}}}
    flow-gtrxl-e4m4: {arch: flow-gtrxl, label: "Flow-aware, 4 epochs x 4 minibatches", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 4, learning_rate: 3.0e-4}}}
    mlp-e4m2: {arch: mlp, label: "PPO+MLP, 4 epochs x 2 minibatches", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 2, learning_rate: 3.0e-4}}}
    lstm-e4m2: {arch: lstm, label: "PPO+LSTM, 4 epochs x 2 minibatches", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 2, learning_rate: 3.0e-4}}}
    gtrxl-e4m2: {arch: gtrxl, label: "PPO+GTrXL, 4 epochs x 2 minibatches", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 2, learning_rate: 3.0e-4}}}
    flow-gtrxl-e4m2: {arch: flow-gtrxl, label: "Flow-aware, 4 epochs x 2 minibatches", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 2, learning_rate: 3.0e-4}}}
    mlp-e4m4lr6: {arch: mlp, label: "PPO+MLP, 4 x 4, lr 6e-4", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 4, learning_rate: 6.0e-4}}}
    lstm-e4m4lr6: {arch: lstm, label: "PPO+LSTM, 4 x 4, lr 6e-4", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 4, learning_rate: 6.0e-4}}}
    gtrxl-e4m4lr6: {arch: gtrxl, label: "PPO+GTrXL, 4 x 4, lr 6e-4", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 4, learning_rate: 6.0e-4}}}
    flow-gtrxl-e4m4lr6: {arch: flow-gtrxl, label: "Flow-aware, 4 x 4, lr 6e-4", seeds: [0, 1, 2], set: {ppo: {update_epochs: 4, num_minibatches: 4, learning_rate: 6.0e-4}}}
evaluate:
  zero_shot: []
