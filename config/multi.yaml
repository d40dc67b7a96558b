# Several UAVs in one airspace (issue 35, docs/multi.md). The tailwind regime chosen by the regime
# screening (config/regimes/tailwind-v1.yaml: V_max/U_inf = 1) over the default dataset, with
# airspaces of 4 UAVs. Training flies 16 airspaces x 4 UAVs = 64 env rows with one shared policy
# (urbannav train; an idle UAV, waiting for its airspace, makes no transitions).
#   snakemake --cores 2 --configfile config/multi.yaml
# trains the variants below, flies every run, the regime study's runs trained alone (zero-shot) and the
# baselines (Zermelo plans made for each UAV alone, the straight line) on the fixed N-UAV sets of
# evaluate.airspace, and writes the report under results/multi/.
profile: multi
paths:
  data: data/default
  results: results/multi
env:
  speed_max: 1.0              # as config/regimes/tailwind-v1.yaml
  max_steps: 155
  airspace:
    n_uavs: 4
    separation: 0.2
    on_conflict: end
    conflict_penalty: -50.0   # a conflict costs what a crash costs
    # No neighbour observation: the others are seen in the rays only (spheres of the separation radius).
    # The observation is then the one of a UAV alone, so the agents trained together and those trained
    # alone (tailwind-v1, flown zero-shot) fly every N of the evaluation with the same inputs, and the
    # two differ only in having trained with others. (k neighbours observed need N >= k + 1 to be flown.)
    neighbours: 0
agents:
  ppo:
    # The regime's budget (config/regimes/tailwind-v1.yaml), fixed by the regime study's budget rule before
    # any airspace run: 2 M steps (env rows x steps, idle UAVs included). A finished 1 M run continues by
    # resume to the same bits as a 2 M run from the start (docs/architecture.md, "Reliability rules").
    total_timesteps: 2000000
  variants:                   # shared-policy PPO, two seeds each
    mlp: {arch: mlp, label: "PPO+MLP (no memory)", seeds: [0, 1]}
    gtrxl: {seeds: [0, 1]}
    flow-gtrxl: {seeds: [0, 1]}
  train_variants: [mlp, gtrxl, flow-gtrxl]
evaluate:
  airspace:
    n_uavs_list: [1, 2, 4, 8]
    n_airspaces: 100          # 100, 200, 400, 800 UAV-episodes at N = 1, 2, 4, 8
    alone_runs: results/regimes/tailwind-v1/train   # its mlp, gtrxl, flow-gtrxl runs of seeds 0 and 1, trained alone
