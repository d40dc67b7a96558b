# Packaged defaults. A profile in config/ overrides only what it changes (deep merge).
# Lengths in units of the upstream building height h, velocities in U_inf, times in h/U_inf.
profile: default

paths:
  data: data/default          # large artifacts (case, grid, blocks, index): git-ignored
  results: results/default    # checkpoints, evaluations, report
  manifest: data_manifest     # data_manifest/<profile>/<stage>.json

domain:
  x: [-2.0, 5.0]
  y: [0.0, 3.0]               # vertical, ground at y = 0
  z: [-1.0, 1.0]
  buildings:                  # axis-aligned boxes [[x0, x1], [y0, y1], [z0, z1]]
    - [[-0.25, 0.25], [0.0, 1.0], [-0.25, 0.25]]   # B1
    - [[1.25, 1.75], [0.0, 0.5], [-0.25, 0.25]]    # B2

snapshots:
  count: 300
  dt: 0.0875
  train: [0, 200]             # half-open snapshot index ranges
  test: [200, 300]

simulate:
  cells_per_h: 16             # lattice resolution; see README for the choice
  re_h: 1000.0
  u_lattice: 0.08             # U_inf in lattice units
  smagorinsky: 0.15
  spinup: 10.0                # h/U_inf before the first saved snapshot
  inflow_ti: 0.08             # target turbulence intensity at the inlet
  boundary_layer_exponent: 0.142857   # 1/7 power law
  lx1: 4                      # GLL points per element edge in the written case
  element_cells: 4            # lattice cells per element edge
  restart_every: 2000         # lattice steps between restart files
  seed: 0

grid:
  shape: [113, 49, 33]        # points along x, y, z (h/16 spacing over the domain)
  mpi_ranks: 2                # ranks for `mpiexec -n` in the Snakemake convert rule

blocks:
  size: 10                    # cells per block edge (paper: 10)

flow:
  k_neighbors: 8
  cache_precision: 3          # decimals of the quantised (t, position) cache key
  cache_size: 200000          # entries
  pool_mb: 1024               # in-memory block pool bound (LRU)
  mode: tricubic              # tricubic | trilinear

env:
  dt: 0.0875
  substeps: 40
  max_steps: 100
  rays_elevation: 9
  rays_azimuth: 5
  ray_max_distance: 2.0
  target_radius: 0.2
  speed_max: 2.0
  turn_max: 0.7853981633974483
  flow_history: 8             # L
  flow_patch_channels: 3      # C (u, v, w)
  flow_patch_size: 5          # P
  flow_patch_spacing: 0.1
  start_box: [[-1.8, -0.6], [0.1, 1.5], [-0.8, 0.8]]
  target_box: [[2.2, 4.6], [0.1, 1.5], [-0.8, 0.8]]

reward:
  sigma: 10.0
  xi: 0.5
  beta: 5.0
  r_free: 0.05
  best_direction_coef: 0.06
  r_step: 0.05
  prox_coef: 0.2
  energy_coef: 0.2
  target_bonus: 50.0
  collision_penalty: -50.0
  out_of_bounds_penalty: -50.0
  near_target_bonus: 5.0

agents:
  seeds: [0]
  ppo:
    num_envs: 32
    num_steps: 128
    total_timesteps: 500000
    learning_rate: 3.0e-4
    anneal_lr: true
    gamma: 0.99
    gae_lambda: 0.95
    num_minibatches: 4
    update_epochs: 4
    clip_coef: 0.2
    clip_vloss: true
    ent_coef: 0.0
    ent_coef_final: 0.0
    vf_coef: 0.5
    max_grad_norm: 0.5
    norm_adv: true
    norm_obs: true
    checkpoint_every: 10
  lstm:
    hidden_size: 64
  gtrxl:
    num_transformer_units: 1
    attention_dim: 64
    attention_num_heads: 2
    attention_memory_inference: 16
    init_gru_gate_bias: 2.0
  flow_gtrxl:
    aux_coef: 0.1             # lambda
    temperature: 0.1          # tau
    projection_dim: 32

zermelo:
  n_control_points: 8
  control_weights: [0.01, 0.01, 0.01]   # diag(R) over (yaw rate, pitch rate, thrust)
  obstacle_alpha: 1.0
  obstacle_beta: 8.0
  kappa: 20.0
  replan_every: 5
  max_iterations: 60

evaluate:
  n_pairs: 1000
  seed: 12345

report: {}
