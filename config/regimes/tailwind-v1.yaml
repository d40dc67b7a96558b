# Regime screening (issue 30): tailwind, V_max/U_inf = 1.0, over the default dataset (no new simulation).
# max_steps by the rule fixed before the screening: a straight flight at full thrust in still air over
# the longest start-target distance (6.744 h) fits twice over: ceil(2 x 6.744 / (1.0 x 0.0875)) = 155.
# Screening runs the baselines only (no agent is trained here):
#   snakemake --cores 2 --configfile config/regimes/tailwind-v1.yaml -- <the screening targets of scripts/regime_screening.py>
profile: regime-tailwind-v1
paths:
  data: data/default
  results: results/regimes/tailwind-v1
env:
  speed_max: 1.0
  max_steps: 155
agents:
  train_variants: []
