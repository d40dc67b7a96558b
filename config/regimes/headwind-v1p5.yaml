# Regime screening (issue 30): headwind, V_max/U_inf = 1.5, over the default dataset (no new simulation).
# max_steps by the rule fixed before the screening: a straight flight at full thrust in still air over
# the longest start-target distance (6.744 h) fits twice over: ceil(2 x 6.744 / (1.5 x 0.0875)) = 103.
# Screening runs the baselines only (no agent is trained here):
#   snakemake --cores 2 --configfile config/regimes/headwind-v1p5.yaml -- <the screening targets of scripts/regime_screening.py>
profile: regime-headwind-v1p5
paths:
  data: data/default
  results: results/regimes/headwind-v1p5
env:
  speed_max: 1.5
  max_steps: 103
  start_box: [[2.2, 4.6], [0.1, 1.5], [-0.8, 0.8]]    # swapped: the UAV starts behind B2
  target_box: [[-1.8, -0.6], [0.1, 1.5], [-0.8, 0.8]]   # and its target lies before B1
agents:
  train_variants: []
