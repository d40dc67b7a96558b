# Several UAVs in one airspace (issue 35, docs/multi.md): a skeleton. The tailwind regime chosen by the
# regime screening (config/regimes/tailwind-v1.yaml: V_max/U_inf = 1) over the default dataset, with
# airspaces of 4 UAVs. Training flies 16 airspaces x 4 UAVs = 64 env rows with one shared policy
# (urbannav train, unchanged PPO). The pipeline rules of the multi study (evaluation against N,
# zero-shot against trained-together, the Zermelo baselines, the report section) are still to come.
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
    neighbours: 3             # every other UAV of the airspace in the observation
agents:
  variants:                   # the memoryless MLP beside the paper's three (shared-policy PPO covers all four)
    mlp: {arch: mlp, label: "PPO+MLP (no memory)"}
