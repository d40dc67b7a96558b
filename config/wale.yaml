# WALE profile: the default turbulent flow (h/32, Re_h = 10^4, the SEM inflow) with the wall-vanishing
# WALE subgrid model (Nicoud & Ducros 1999) instead of Smagorinsky; see docs/simulate.md.
# Everything not stated here comes from urbannav_cli/common/defaults.yaml.
profile: wale
paths:
  data: data/wale
  results: results/wale
simulate:
  sgs_model: wale
