# Regime screening (issue 30): tailwind, V_max/U_inf = 0.67, over the default dataset (no new simulation).
# max_steps by the rule fixed before the screening: a straight flight at full thrust in still air over
# the longest start-target distance (6.744 h) fits twice over: ceil(2 x 6.744 / (0.67 x 0.0875)) = 231.
# Screening runs the baselines only (no agent is trained here):
#   snakemake --cores 2 --configfile config/regimes/tailwind-v0p67.yaml -- <the screening targets of scripts/regime_screening.py>
profile: regime-tailwind-v0p67
paths:
  data: data/default
  results: results/regimes/tailwind-v0p67
env:
  speed_max: 0.67
  max_steps: 231
agents:
  train_variants: []
